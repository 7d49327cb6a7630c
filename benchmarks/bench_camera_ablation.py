"""Speed of the camera ablation and the rig check: a 7-camera subject of 5 evaluation trials x 900 frames.

Prints the median wall time of several runs of the ablation (every rig of 2..7
cameras from the candidates already computed, judged by held-out error; target
< 60 s), frames per second, the peak traced memory of one run (tracemalloc),
and the load average before and after (the lead re-measures on an idle
machine); then one run of the rig check (each camera held out: 7 x 5
reconstructions) and, for scale, one default reconstruction of a trial. No peer
has either (Pose2Sim, anipose, FreeMoCap), so there is no ratio to print.

    .venv/bin/python benchmarks/bench_camera_ablation.py [--runs 3] [--frames 900] [--trials 5]
"""
import argparse
import os
import statistics
import sys
import time
import tracemalloc

from sportspose.pipeline.reconstruction.reconstruct import reconstruct_trial
from sportspose.qa.synth import make_rig, synth_trial
from sportspose.qa.validation.camera_ablation import ablation
from sportspose.qa.validation.camera_check import check_trials

from loadavg import load_average

ACTIVITIES = ("tennis", "baseball_pitch", "soccer", "volleyball", "jump")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="timed runs of the ablation (median reported)")
    ap.add_argument("--frames", type=int, default=900, help="frames per trial (90 Hz)")
    ap.add_argument("--trials", type=int, default=5, help="evaluation trials")
    ap.add_argument("--skip-check", action="store_true", help="do not time the rig check")
    args = ap.parse_args(argv)
    print(f"load average before: {load_average()} ({os.cpu_count()} CPUs)")
    rig = make_rig()
    trials = [synth_trial(ACTIVITIES[i % len(ACTIVITIES)], seed=i, rig=rig, n_frames=args.frames)
              for i in range(args.trials)]
    data = [(f"{t.activity}_{i}", t.keypoints2d, rig) for i, t in enumerate(trials)]
    n = args.frames * args.trials
    print(f"input: {args.trials} trials x {args.frames} frames x 7 cameras x 17 joints, synthetic lab "
          f"(detector fitted to real detections)")
    t0 = time.perf_counter()
    reconstruct_trial(trials[0].keypoints2d, rig, fps=90.0)
    print(f"one default reconstruction of a trial, for scale: {time.perf_counter() - t0:.2f} s")
    times = []
    for _ in range(args.runs):
        t0 = time.perf_counter()
        result = ablation(data, fps=90.0)
        times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    tracemalloc.start()
    ablation(data[:1], fps=90.0)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    print(f"camera ablation, {len(result.rigs)} rigs: median {med:.1f} s of {args.runs} "
          f"({', '.join(f'{t:.1f}' for t in times)}), {n / med:.0f} frames/s, target < 60 s: "
          f"{'met' if med < 60 else 'NOT met'}; peak traced memory per trial {peak / 2**20:.0f} MiB")
    best = result.table[result.table["which"] == "best"]
    print("best rig per size: " + ", ".join(f"{r.cameras}: {r.value:.1f} px" for r in best.itertuples()))
    if not args.skip_check:
        t0 = time.perf_counter()
        check = check_trials(data, fps=90.0)
        print(f"rig check (7 cameras held out in turn, {args.trials} trials): {time.perf_counter() - t0:.1f} s, "
              f"flagged: {', '.join(check.flagged) or 'none'}")
    print(f"load average after: {load_average()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
