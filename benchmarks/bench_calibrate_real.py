"""Calibration of real footage end to end: caliscope's four ChArUco webcam videos through detection, intrinsics and BA.

What ``sportspose calibrate cam_0.mp4 ... cam_3.mp4 --board BOARD.toml`` does, timed
in its two stages (board detection with a progress bar per video; view
selection, frame-offset check, intrinsics and bundle adjustment), as the median
of several runs, with frames per second, peak memory, the load average before
and after, and the result's agreement with caliscope's own calibration of the
rig (camera centres after a similarity alignment, focal lengths, rotations,
median reprojection error). Target: under 60 s for the four videos.

    .venv/bin/python benchmarks/bench_calibrate_real.py [--videos DIR] [--runs 3]

DIR holds cam_0.mp4 .. cam_3.mp4 (default ../shared/data/real/caliscope_charuco/calibration/extrinsic);
no peer is installed here to time against (caliscope needs PySide6 and a display).
"""
import argparse
import os
import resource
import time
from pathlib import Path

import numpy as np

from sportspose.pipeline.calibration.board_detection import detect_inputs
from sportspose.pipeline.calibration.params import CalibrationParams
from sportspose.pipeline.calibration.rig import calibrate_rig
from sportspose.pipeline.camera.importers import load_calibration
from sportspose.protocols.board import load_board

from loadavg import load_average

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_VIDEOS = ROOT.parent / "shared" / "data" / "real" / "caliscope_charuco" / "calibration" / "extrinsic"
DATA = ROOT / "tests" / "data" / "caliscope_charuco"


def agreement(result, reference):
    """Centres (mm, after a similarity), rotations (deg, after its rotation), focal lengths (relative)."""
    ours, theirs = result.cameras, reference.subset(result.cameras.names)
    A, B = ours.centers, theirs.centers
    ca, cb = A.mean(0), B.mean(0)
    U, S, Vt = np.linalg.svd((B - cb).T @ (A - ca))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = np.trace(np.diag(S) @ D) / ((A - ca) ** 2).sum()
    centre = np.linalg.norm(s * (A - ca) @ R.T + cb - B, axis=1)
    rot = [np.rad2deg(np.arccos(np.clip((np.trace(a.R @ R.T @ b.R.T) - 1) / 2, -1, 1))) for a, b in zip(ours, theirs)]
    focal = [a.matrix[0, 0] / b.matrix[0, 0] - 1 for a, b in zip(ours, theirs)]
    return s, centre, np.array(rot), np.array(focal)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--videos", type=Path, default=DEFAULT_VIDEOS, help="folder with cam_0.mp4 .. cam_3.mp4")
    ap.add_argument("--board", type=Path, default=DATA / "BOARD.toml", help="BOARD.toml (default: caliscope's board)")
    ap.add_argument("--reference", type=Path, default=DATA / "camera_array.toml", help="caliscope's calibration")
    ap.add_argument("--runs", type=int, default=3, help="timed runs (default 3)")
    args = ap.parse_args()
    videos = sorted(args.videos.glob("cam_*.mp4"))
    if not videos:
        raise SystemExit(f"no cam_*.mp4 in {args.videos}")
    board = load_board(args.board)
    reference = load_calibration(args.reference)
    print(f"{len(videos)} videos in {args.videos}; {board.describe()}")
    print(f"load average before: {load_average()} ({os.cpu_count()} CPUs)")
    det_t, cal_t = [], []
    for run in range(args.runs):
        t0 = time.perf_counter()
        obs = detect_inputs(videos, board, progress=run == 0)            # a bar per video on the first run
        t1 = time.perf_counter()
        res = calibrate_rig(obs, board, params=CalibrationParams())
        t2 = time.perf_counter()
        det_t.append(t1 - t0)
        cal_t.append(t2 - t1)
    total = np.array(det_t) + np.array(cal_t)
    n_frames = obs.n_frames * obs.n_cams
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"total: median {np.median(total):.1f} s over {args.runs} runs (min {total.min():.1f}, max {total.max():.1f}); "
          f"target < 60 s: {'met' if np.median(total) < 60 else 'NOT met'}")
    print(f"  detection: median {np.median(det_t):.1f} s, {n_frames} frames, {n_frames / np.median(det_t):.0f} frames/s")
    print(f"  views, frame offsets, intrinsics, bundle adjustment: median {np.median(cal_t):.1f} s")
    print(f"peak RSS {peak:.0f} MiB; load average after: {load_average()}")
    s, centre, rot, focal = agreement(res, reference)
    med = np.median(np.linalg.norm(res.residuals, axis=1))
    print(f"result: frame offsets {dict(zip(res.cameras.names, res.frame_offsets))}; median reprojection {med:.3f} px; "
          f"{res.selection.summary(res.cameras.names)}")
    print(f"against caliscope: scale {s:.4f}; centres {', '.join(f'{v:.1f}' for v in centre)} mm; focal "
          f"{', '.join(f'{100 * v:+.1f}' for v in focal)} %; rotations {', '.join(f'{v:.2f}' for v in rot)} deg")
    with_theirs = calibrate_rig(obs, board, intrinsics=reference, intrinsics_source=str(args.reference))
    s, centre, rot, _ = agreement(with_theirs, reference)
    med = np.median(np.linalg.norm(with_theirs.residuals, axis=1))
    print(f"with caliscope's intrinsics fixed: centres {', '.join(f'{v:.1f}' for v in centre)} mm; rotations "
          f"{', '.join(f'{v:.2f}' for v in rot)} deg; median reprojection {med:.3f} px")


if __name__ == "__main__":
    main()
