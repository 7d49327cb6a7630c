"""Speed of the association of several people (docs/people.md) against the single-person reconstruction.

A synthetic scene of 900 frames x 7 cameras with 3 people (two crossing, one
walking across), the candidates shuffled per view and frame: the median over
``--runs`` of :func:`associate_people` against :func:`reconstruct_trial` of one
person (the default settings) on the same cameras, interleaved per round;
frames/s, the peak traced memory (tracemalloc) and the ratio (issue 25's
target: association < 3x the single-person reconstruction).

    .venv/bin/python benchmarks/bench_people.py [--runs 3] [--frames 900] [--people 3]
"""
import argparse
import statistics
import time
import tracemalloc

import numpy as np
from loadavg import load_average

from sportspose.pipeline.reconstruction.association import associate_people
from sportspose.pipeline.reconstruction.reconstruct import reconstruct_trial
from sportspose.qa.synth.rig import make_rig
from sportspose.qa.synth.trial import synth_trial

FPS = 90.0


def scene(n_frames: int, n_people: int, seed: int = 0):
    """(rig, people (F, C, P, 17, 3), one person's keypoints (F, C, 17, 3))."""
    rig = make_rig(seed=seed, n_cams=7)
    trial = synth_trial("jump", seed=seed, n_frames=n_frames, rig=rig)
    body = trial.joint_centres - np.r_[trial.joint_centres[:, 11:13, :2].mean(axis=(0, 1)), 0.0]
    s = np.linspace(0, 1, n_frames)[:, None]
    paths = [(-1400, 200), (1400, -200), (0, -1400)][:n_people]
    offsets = [np.c_[x * (1 - 2 * s), y * (1 - 2 * s), 0 * s] for x, y in paths]      # all cross the middle
    joints = np.stack([body + o[:, None] for o in offsets], axis=1)               # (F, P, J, 3)
    rng = np.random.default_rng(seed)
    px = rig.project(joints) + rng.normal(0, 1.5, joints.shape[:3] + (7, 2))
    people = np.moveaxis(np.concatenate([px, np.full(px.shape[:-1] + (1,), 0.9)], axis=-1), 3, 1)
    order = np.argsort(rng.random(people.shape[:3]), axis=-1)
    people = np.take_along_axis(people, order[..., None, None], axis=2)
    single = np.moveaxis(np.concatenate([px[:, 0], np.full(px[:, 0].shape[:-1] + (1,), 0.9)], axis=-1), 2, 1)
    return rig, people, single


def timed(fn):
    tracemalloc.start()
    t0 = time.perf_counter()
    fn()
    wall = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return wall, peak


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--frames", type=int, default=900)
    ap.add_argument("--people", type=int, default=3, choices=(1, 2, 3))
    args = ap.parse_args()
    rig, people, single = scene(args.frames, args.people)
    print(f"load average before: {load_average()}")
    assoc, recon = [], []
    for _ in range(args.runs):
        assoc.append(timed(lambda: associate_people(people, rig, fps=FPS)))
        recon.append(timed(lambda: reconstruct_trial(single, rig, fps=FPS)))
    for name, rows in (("association", assoc), ("single-person reconstruction", recon)):
        wall = statistics.median(r[0] for r in rows)
        peak = max(r[1] for r in rows)
        print(f"{name}: {wall:.3f} s median of {args.runs} ({args.frames / wall:.0f} frames/s), "
              f"peak traced memory {peak / 2**20:.0f} MiB")
    ratio = statistics.median(r[0] for r in assoc) / statistics.median(r[0] for r in recon)
    print(f"{args.frames} frames x 7 cameras x {args.people} people: association / reconstruction = {ratio:.1f}x "
          f"(target < 3x)")
    print(f"load average after: {load_average()}")


if __name__ == "__main__":
    main()
