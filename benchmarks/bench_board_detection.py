"""Board detection on rendered views with known truth: corner error and time per view, per board type and refinement.

The synthetic 7-camera rig (1920 x 1200 px, real lens distortion) sees each
board of the synthetic lab (``qa.synth.board_views.lab_board``) in random poses,
rendered exactly through the camera model (blur 0.6 px, noise 2 grey levels).
For every detector / refinement it prints the views found, the corner error
against the true projection (median, 95th percentile, and for ArUco markers the
mean shift along the outward diagonal, negative = the marker shrinks), the
median time per view, and the rig calibrated from those corners (camera centre
error after a rigid alignment, error of the camera-to-camera distances, which
the board's scale sets).

    .venv/bin/python benchmarks/bench_board_detection.py [--poses 30] [--boards aruco charuco chessboard]
"""
import argparse
import os
import time
import tracemalloc

import numpy as np

from sportspose.pipeline.calibration.board_detection import ArucoDetector, BoardObservations, make_detector
from sportspose.pipeline.calibration.board_print import board_image
from sportspose.pipeline.calibration.params import CalibrationParams
from sportspose.pipeline.calibration.rig import calibrate_rig
from sportspose.pipeline.camera.rotation import rodrigues_to_matrix
from sportspose.qa.synth import make_rig
from sportspose.qa.synth.board_views import lab_board, render_board_view, sample_board_poses

from loadavg import load_average

ARUCO_REFINEMENTS = ("edges", "subpix", "contour", "apriltag", "none")


def render(kind, n_poses, seed=7):
    """Rendered views: list of (camera index, pose index, image, true corners (n_points, 2))."""
    rig, board = make_rig(), lab_board(kind)
    rng = np.random.default_rng(seed)
    R, T = sample_board_poses(rig, board, n_poses, rng=rng)
    texture = board_image(board, px_per_mm=1.5, white=235, black=25)
    views = []
    for f in range(n_poses):
        Rb = rodrigues_to_matrix(R[f])
        W = board.points_3d @ Rb.T + T[f]
        for c, cam in enumerate(rig):
            to_cam = cam.center - (Rb @ board.center_3d + T[f])
            if (-Rb[:, 2]) @ to_cam <= np.cos(np.deg2rad(80)) * np.linalg.norm(to_cam):
                continue
            truth = cam.project(W)
            if not cam.in_image(truth).any():
                continue
            img = render_board_view(cam, board, R[f], T[f], texture=texture, supersample=2, rng=rng)
            views.append((c, f, img, np.where(cam.in_image(truth)[:, None], truth, np.nan)))
    return rig, board, views


def outward_shift(board, found, truth):
    """Mean shift of ArUco corners along their marker's outward diagonal, px (negative: the marker shrinks)."""
    q = found.reshape(-1, 4, 2)
    t = truth.reshape(-1, 4, 2)
    out = t - t.mean(axis=1, keepdims=True)
    out /= np.linalg.norm(out, axis=-1, keepdims=True)
    return np.nansum((q - t) * out, axis=-1)


def run(rig, board, views, detector, label, n_poses):
    pts = np.full((len(rig), n_poses, board.n_points, 2), np.nan)
    truth = np.full_like(pts, np.nan)
    times, shifts = [], []
    for c, f, img, t in views:
        t0 = time.perf_counter()
        p, _ = detector.detect(img)
        times.append(time.perf_counter() - t0)
        pts[c, f], truth[c, f] = p, t
        if board.type == "aruco":
            ok = np.isfinite(p).all(axis=1).reshape(-1, 4).all(axis=1).repeat(4)
            if ok.any():
                shifts.append(outward_shift(board, np.where(ok[:, None], p, np.nan), t)[ok.reshape(-1, 4)[:, 0]])
    err = np.linalg.norm(pts - truth, axis=-1)
    err = err[np.isfinite(err)]
    found = int(np.isfinite(pts[..., 0]).any(axis=-1).sum())
    shift = f", outward shift {np.nanmean(np.concatenate(shifts)):+.3f} px" if shifts else ""
    line = (f"{label:<24} views {found:>3}/{len(views)}  corner error median {np.median(err):.3f} px, "
            f"p95 {np.percentile(err, 95):.3f} px{shift}; {1000 * np.median(times):.1f} ms per view")
    obs = BoardObservations(rig.names, tuple(c.size for c in rig), pts, np.arange(n_poses))
    try:
        res = calibrate_rig(obs, board, params=CalibrationParams(sync="none"))
        C, Ct = res.cameras.centers, rig.centers
        ca, cb = C.mean(0), Ct.mean(0)
        U, _, Vt = np.linalg.svd((C - ca).T @ (Ct - cb))
        d = np.sign(np.linalg.det(U @ Vt))
        aligned = (C - ca) @ (U @ np.diag([1, 1, d]) @ Vt) + cb
        dist = np.linalg.norm(C[:, None] - C[None], axis=-1) - np.linalg.norm(Ct[:, None] - Ct[None], axis=-1)
        iu = np.triu_indices(len(rig), 1)
        line += (f"\n{'':<24} rig: centres {np.linalg.norm(aligned - Ct, axis=1).max():.1f} mm max, camera distances "
                 f"{np.mean(dist[iu]):+.1f} mm mean ({np.abs(dist[iu]).max():.1f} max), "
                 f"reprojection {res.mean_error_px:.3f} px")
    except Exception as exc:  # a refinement too poor to calibrate is a result too
        line += f"\n{'':<24} rig: not calibrated ({exc})"
    print(line, flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=30, help="board poses per board type (default 30)")
    ap.add_argument("--boards", nargs="+", choices=("aruco", "charuco", "chessboard"),
                    default=["aruco", "charuco", "chessboard"])
    args = ap.parse_args()
    print(f"load average before: {load_average()} ({os.cpu_count()} CPUs)")
    tracemalloc.start()
    for kind in args.boards:
        t0 = time.perf_counter()
        rig, board, views = render(kind, args.poses)
        print(f"\n{board.describe()}: {len(views)} rendered views ({time.perf_counter() - t0:.0f} s to render)")
        if kind == "aruco":
            for refine in ARUCO_REFINEMENTS:
                run(rig, board, views, ArucoDetector(board, refine=refine), f"ArUco, {refine}", args.poses)
        else:
            run(rig, board, views, make_detector(board), "OpenCV " + ("CharucoDetector" if kind == "charuco"
                                                                        else "SB + cornerSubPix"), args.poses)
    print(f"\npeak traced memory {tracemalloc.get_traced_memory()[1] / 2**20:.0f} MiB; "
          f"load average after: {load_average()}")


if __name__ == "__main__":
    main()
