"""Intrinsics from a camera's chessboard photos: Pose2Sim's 7 photos of one camera, detection and calibration.

What ``sportspose calibrate int_cam01_img/ --board chessboard.toml`` does (board
detection: findChessboardCornersSB exhaustive + accurate, the classic detector
where it fails, cornerSubPix, the corner-order check; then Zhang with view
rejection and the bundle adjustment), timed in its two stages as the median of
several runs, with photos per second, peak memory, the load average before and
after, and the focal lengths against the rig's QTM calibration. Target: the 7
photos of one camera in under 10 s.

    .venv/bin/python benchmarks/bench_calibrate_photos.py [--camera 01] [--runs 3]
"""
import argparse
import os
import resource
import time
from pathlib import Path

import numpy as np

from sportspose.pipeline.calibration.board_detection import detect_inputs
from sportspose.pipeline.calibration.rig import calibrate_rig
from sportspose.pipeline.camera.importers import load_calibration
from sportspose.protocols.board import ChessBoard

from loadavg import load_average

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "tests" / "data" / "pose2sim_demo" / "calibration"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--camera", default="01", choices=("01", "03"), help="which camera's photos (default 01)")
    ap.add_argument("--runs", type=int, default=3, help="timed runs (default 3)")
    args = ap.parse_args()
    folder = DEMO / "intrinsics" / f"int_cam{args.camera}_img"
    board = ChessBoard(4, 7, 60.0)
    ref = load_calibration(DEMO / "Calib.qca.txt")[f"cam_{args.camera}"]
    print(f"{folder}: {board.describe()}")
    print(f"load average before: {load_average()} ({os.cpu_count()} CPUs)")
    det_t, cal_t = [], []
    for _ in range(args.runs):
        t0 = time.perf_counter()
        obs = detect_inputs([folder], board, progress=False)
        t1 = time.perf_counter()
        res = calibrate_rig(obs, board)
        t2 = time.perf_counter()
        det_t.append(t1 - t0)
        cal_t.append(t2 - t1)
    total = np.array(det_t) + np.array(cal_t)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    n = obs.n_frames
    print(f"total: median {np.median(total):.2f} s over {args.runs} runs (min {total.min():.2f}, max {total.max():.2f}); "
          f"target < 10 s: {'met' if np.median(total) < 10 else 'NOT met'}")
    print(f"  detection: median {np.median(det_t):.2f} s, {n} photos, {n / np.median(det_t):.1f} photos/s "
          f"(detectors: {', '.join(obs.detectors[0])})")
    print(f"  intrinsics and bundle adjustment: median {np.median(cal_t):.2f} s")
    print(f"peak RSS {peak:.0f} MiB; load average after: {load_average()}")
    cam = res.cameras[0]
    s = res.stats[0]
    print(f"result: {s.n_views} views, RMS {s.rms_px:.3f} px; fx {cam.matrix[0, 0]:.1f} fy {cam.matrix[1, 1]:.1f} px "
          f"against QTM {ref.matrix[0, 0]:.1f} {ref.matrix[1, 1]:.1f} "
          f"({100 * (cam.matrix[0, 0] / ref.matrix[0, 0] - 1):+.2f} %, {100 * (cam.matrix[1, 1] / ref.matrix[1, 1] - 1):+.2f} %)")


if __name__ == "__main__":
    main()
