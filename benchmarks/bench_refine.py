"""``calibration refine`` speed: the bundle adjustment over trials' keypoints, on the synthetic lab.

Two rigs, each with one camera turned 1 deg after its 2D were made (the
synthetic detector fitted to OpenPose, its default errors):

- 4 trials x 100 frames x 4 cameras (target: under 10 s);
- 7 cameras x 2,700 frames (3 trials of 900; target: under 60 s).

Prints per rig the median wall time of several runs of
``refine_extrinsics`` (the initial reconstructions included) and of the
held-out check that ``calibration refine`` adds (each camera held out on one
more trial, before and after), frames per second, iterations, peak traced
memory (tracemalloc) and peak RSS.

    .venv/bin/python benchmarks/bench_refine.py [--runs 3] [--only small|large]
"""
import argparse
import os
import resource
import statistics
import time
import tracemalloc

import numpy as np
from sportspose.pipeline.calibration.refine_extrinsics import refine_extrinsics
from sportspose.pipeline.camera.rotation import matrix_to_rodrigues, rodrigues_to_matrix
from sportspose.qa.synth import make_rig, synth_trial
from sportspose.qa.validation.calibration_refine import heldout_means

from loadavg import load_average

FPS = 90.0
ACTIVITIES = ("tennis", "jump", "soccer", "tennis")


def scene(n_cams, n_trials, n_frames):
    """The true rig, the rig with camera 2 turned 1 deg, the trials to refine on and one to judge on."""
    rig = make_rig(seed=1, n_cams=n_cams)
    trials = [(f"t{i}", synth_trial(ACTIVITIES[i % len(ACTIVITIES)], seed=i, n_frames=n_frames, rig=rig,
                                    fps=FPS).keypoints2d, rig.names) for i in range(n_trials + 1)]
    D = rodrigues_to_matrix(np.radians(1.0) * np.array([0.0, 0.6, 0.8]))
    bad = rig.replace_cameras([c.replace(rotation=matrix_to_rodrigues(D @ c.R), translation=D @ c.translation)
                               if i == 1 else c for i, c in enumerate(rig)])
    return rig, bad, trials[:-1], trials[-1:]


def bench(name, n_cams, n_trials, n_frames, runs):
    rig, bad, trials, judge = scene(n_cams, n_trials, n_frames)
    frames = n_trials * n_frames
    times, checks = [], []
    for _ in range(runs):
        t0 = time.perf_counter()
        ref = refine_extrinsics(bad, trials, fps=FPS)
        times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        before = heldout_means(bad, judge, fps=FPS)
        after = heldout_means(ref.cameras, judge, fps=FPS)
        checks.append(time.perf_counter() - t0)
    tracemalloc.start()
    refine_extrinsics(bad, trials, fps=FPS)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    med = statistics.median(times)
    turned = float(np.degrees(np.linalg.norm(matrix_to_rodrigues(ref.cameras[1].R @ rig[1].R.T))))
    print(f"{name}: {n_trials} trials x {n_frames} frames x {n_cams} cameras ({frames} frames, "
          f"{ref.n_observations} detections, {ref.n_points} joint-frames)")
    print(f"  refine: median {med:.2f} s of {runs} ({', '.join(f'{t:.2f}' for t in times)}), "
          f"{frames / med:.0f} frames/s, {ref.info.n_iterations} iterations ({ref.info.message})")
    print(f"  held-out check (1 more trial, before and after): median {statistics.median(checks):.2f} s; "
          f"mean over cameras {np.nanmean(list(before.values())):.1f} -> {np.nanmean(list(after.values())):.1f} px")
    print(f"  turned camera: 1.00 deg off before, {turned:.2f} deg after; in-sample median "
          f"{ref.median_before_px:.1f} -> {ref.median_after_px:.1f} px")
    print(f"  peak traced memory {peak / 2**20:.0f} MiB (refine alone)")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="timed runs per rig (default 3)")
    ap.add_argument("--only", choices=("small", "large"), help="one rig only")
    args = ap.parse_args()
    print(f"load average before: {load_average()} ({os.cpu_count()} CPUs)")
    if args.only != "large":
        bench("small", 4, 4, 100, args.runs)
    if args.only != "small":
        bench("large", 7, 3, 900, args.runs)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS {rss:.0f} MiB; load average after: {load_average()}")


if __name__ == "__main__":
    main()
