"""Time the input guards of issue 26: what checking a file or a rig costs before the real work.

Prints the median of several runs of:

- the pickle bounds (``pickle_guard.check_pickle``) on a calib.pkl of 7 cameras,
  and on a pickle of float lists near 1 MiB (the largest calib.pkl read);
- the OpenCV YAML bounds (``filestorage_guard.check_filestorage``) on a 1 MiB file
  (the largest read);
- the rig check (``rig_check.check_rig``) on a 7-camera trial of N frames (it
  samples at most 256), against the reconstruction of the same trial;

with peak memory (ru_maxrss) and the load average.

    .venv/bin/python benchmarks/bench_guards.py [--frames 900] [--runs 5]
"""
import argparse
import os
import pickle
import resource
import tempfile
from pathlib import Path

import numpy as np
from sportspose.pipeline.camera.filestorage_guard import MAX_BYTES, check_filestorage
from sportspose.pipeline.camera.pickle_guard import check_pickle
from sportspose.pipeline.reconstruction.reconstruct import reconstruct_trial
from sportspose.pipeline.reconstruction.rig_check import check_rig
from sportspose.qa.synth.rig import make_rig

from loadavg import load_average
from timing import median_time


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=900)
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    print(f"load average before: {load_average()} ({os.cpu_count()} CPUs)")

    cams = {f"CAM{i}": {"f": np.array([1000.0, 1000.0]), "c": np.array([960.0, 600.0]), "k": np.zeros(8),
                        "R": np.eye(3), "T": np.array([0.1 * i, 0.0, 3.0])} for i in range(7)}
    small = pickle.dumps({"calibration": list(cams.values()), "numtimesrot90clockwise": [0] * 7}, protocol=2)
    t = median_time(lambda: check_pickle(small, "calib.pkl"), args.runs)
    print(f"pickle bounds, 7-camera calib.pkl ({len(small):,} bytes): {t * 1e3:.2f} ms")
    rows = [[float(v) for v in range(50)] for _ in range(300)]
    big = pickle.dumps(rows * 1, protocol=4)
    while len(big) < 0.7 * 2**20:
        rows = rows * 2
        big = pickle.dumps(rows, protocol=4)
    t = median_time(lambda: check_pickle(big, "big.pkl", max_elements=10**9), max(1, args.runs // 2))
    print(f"pickle bounds, {len(big) / 2**20:.1f} MiB of float lists: {t:.2f} s ({len(big) / 2**20 / t:.1f} MiB/s)")

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "c.yml"
        body = "%YAML:1.0\n---\n" + "".join(f"k{i}: [ 1., 2., 3., 4. ]\n" for i in range(40_000))
        path.write_text(body[:MAX_BYTES - 100])
        t = median_time(lambda: check_filestorage(path), args.runs)
        print(f"OpenCV YAML bounds, {path.stat().st_size / 2**20:.2f} MiB: {t * 1e3:.1f} ms")

    rig = make_rig(seed=0)
    rng = np.random.default_rng(0)
    X = rng.normal(0, 300, (args.frames, 17, 3)) + [0, 0, 1000]
    px = np.moveaxis(rig.project(X), 2, 1) + rng.normal(0, 2.0, (args.frames, len(rig), 17, 2))
    kp = np.concatenate([px, np.full((args.frames, len(rig), 17, 1), 0.9)], axis=-1)
    t_rig = median_time(lambda: check_rig(kp, rig), args.runs)
    t_rec = median_time(lambda: reconstruct_trial(kp, rig, fps=90.0), max(1, args.runs // 2))
    print(f"rig check, {args.frames} frames x {len(rig)} cameras: {t_rig * 1e3:.1f} ms "
          f"({100 * t_rig / t_rec:.1f} % of the reconstruction's {t_rec:.2f} s, which includes it)")
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")
    print(f"load average after: {load_average()}")


if __name__ == "__main__":
    main()
