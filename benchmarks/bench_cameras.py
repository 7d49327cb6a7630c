"""Reconstruction against rig size: 7 to 16 cameras on the same frames (issue 15).

One worker process per rig size holds its synthetic trial (the same motion,
subject and detector settings, seen by ``make_rig(n_cams=N)``: the paper's 7
cameras, the ring layout beyond) and reconstructs it on request; the rounds are
interleaved (each round asks every worker once), so that a change of the
machine's load hits every rig alike. Printed per rig: the candidate generator
and its count, the median wall time, its ratio to the 7-camera time (target:
16 cameras <= 4x), the worker's peak resident memory (target < 2 GB; it
includes making the trial) and the mean 3D error against the truth. At 10
cameras the exhaustive search (every subset, 1,013 candidates) is also run
once, for the accuracy target (consensus within 5 % of its mean error).

    .venv/bin/python benchmarks/bench_cameras.py [--frames 900] [--runs 3] [--cameras 7 10 12 16]
"""
import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

from loadavg import load_average



def worker(n_cams, n_frames):
    """Serve requests on stdin: ``default`` or ``exhaustive``; answer one JSON line each."""
    import numpy as np

    from sportspose.pipeline.reconstruction.reconstruct import ReconstructionParams, reconstruct_trial
    from sportspose.pipeline.reconstruction.triangulation import candidate_generator
    from sportspose.qa.synth import make_rig, synth_trial

    trial = synth_trial("range_of_motion", seed=0, n_frames=n_frames, rig=make_rig(seed=0, n_cams=n_cams))
    rss_input = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10
    reconstruct_trial(trial.keypoints2d[:50], trial.rig, fps=trial.fps)          # warm-up
    gen = candidate_generator(n_cams)
    print(json.dumps({"ready": True, "generator": gen.kind, "candidates": gen.n_candidates,
                      "rss_input_mib": rss_input}), flush=True)
    for line in sys.stdin:
        what = line.strip()
        params = ReconstructionParams() if what == "default" else ReconstructionParams(
            candidates="exhaustive", max_candidates=2**n_cams)
        t0 = time.perf_counter()
        rec = reconstruct_trial(trial.keypoints2d, trial.rig, fps=trial.fps, params=params)
        wall = time.perf_counter() - t0
        err = np.linalg.norm(rec.joints - trial.keypoints3d, axis=-1)
        print(json.dumps({"s": wall, "error_mm": float(np.nanmean(err)),
                          "rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10}), flush=True)


class Worker:
    def __init__(self, n_cams, n_frames):
        self.n_cams = n_cams
        self.proc = subprocess.Popen([sys.executable, __file__, "--worker", str(n_cams), "--frames", str(n_frames)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.info = self._read()

    def _read(self):
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the {self.n_cams}-camera worker stopped")
        return json.loads(line)

    def ask(self, what="default"):
        self.proc.stdin.write(what + "\n")
        self.proc.stdin.flush()
        return self._read()

    def close(self):
        self.proc.stdin.close()
        self.proc.wait(timeout=60)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=900)
    ap.add_argument("--runs", type=int, default=3, help="interleaved rounds (medians reported)")
    ap.add_argument("--cameras", type=int, nargs="+", default=[7, 10, 12, 16])
    ap.add_argument("--no-exhaustive", action="store_true", help="skip the 10-camera exhaustive run")
    ap.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        worker(args.worker, args.frames)
        return 0
    print(f"load average before: {load_average()} ({os.cpu_count()} CPUs)")
    print(f"input: {args.frames} frames of range_of_motion (seed 0), 17 joints, the detector fitted to real "
          "detections; one worker process per rig")
    workers = [Worker(n, args.frames) for n in args.cameras]
    runs = {w.n_cams: [] for w in workers}
    for _ in range(args.runs):
        for w in workers:
            runs[w.n_cams].append(w.ask())
    exhaustive = None
    if not args.no_exhaustive and 10 in runs:
        exhaustive = next(w for w in workers if w.n_cams == 10).ask("exhaustive")
    for w in workers:
        w.close()
    base = statistics.median(r["s"] for r in runs[args.cameras[0]])
    for w in workers:
        rs = runs[w.n_cams]
        med = statistics.median(r["s"] for r in rs)
        print(f"{w.n_cams:3d} cameras  {w.info['generator']:10s} {w.info['candidates']:4d} candidates  median "
              f"{med:6.2f} s  {args.frames / med:6.0f} frames/s  {med / base:4.2f}x the {args.cameras[0]}-camera time  "
              f"peak RSS {max(r['rss_mib'] for r in rs):5.0f} MiB ({w.info['rss_input_mib']:.0f} after making the "
              f"input)  mean 3D error {rs[-1]['error_mm']:5.2f} mm")
    if exhaustive is not None:
        cons = runs[10][-1]["error_mm"]
        print(f" 10 cameras  exhaustive 1013 candidates: {exhaustive['s']:6.2f} s, mean 3D error "
              f"{exhaustive['error_mm']:.2f} mm; consensus {cons:.2f} mm "
              f"({100 * (cons - exhaustive['error_mm']) / exhaustive['error_mm']:+.2f} %, target within 5 %); "
              f"peak RSS {exhaustive['rss_mib']:.0f} MiB")
    print(f"load average after: {load_average()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
