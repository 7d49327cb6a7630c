"""Bundle adjustment speed: 7 cameras x 200 board views (synthetic corners, 0.3 px noise).

Prints the median wall time of several runs of ``pipeline.calibration.bundle_adjust.bundle_adjust``
from a perturbed start (0.5 deg / 20 mm on poses, 1 % on focal lengths), the
final mean reprojection error and the peak memory of one run.

    .venv/bin/python benchmarks/bench_bundle_adjustment.py [--views 200] [--runs 5]
"""
import argparse
import os
import time
import tracemalloc

import numpy as np
from sportspose.pipeline.calibration.bundle_adjust import (
    bundle_adjust,
    reprojection_residuals,
)
from sportspose.pipeline.camera.rotation import rodrigues_to_matrix
from sportspose.protocols.board import default_board
from sportspose.qa.synth import make_rig
from sportspose.qa.synth.board_views import sample_board_poses

from loadavg import load_average



def synthetic_problem(n_views, *, seed=0, noise_px=0.3):
    """Observations and a perturbed start for the rig of ``make_rig`` seeing the default board."""
    rig, board = make_rig(), default_board()
    rng = np.random.default_rng(seed)
    R, T = sample_board_poses(rig, board, n_views, rng=rng)
    W = np.einsum("fij,pj->fpi", rodrigues_to_matrix(R), board.points_3d) + T[:, None]
    px = np.stack([cam.project(W) for cam in rig])                         # (cams, views, points, 2)
    # A camera sees the corners in its image of a board whose printed face (-z_board) turns towards it.
    normal = -rodrigues_to_matrix(R)[:, :, 2]                              # (views, 3)
    centre = T + np.einsum("fij,j->fi", rodrigues_to_matrix(R), board.center_3d)
    facing = np.stack([np.einsum("fi,fi->f", normal, cam.center - centre) > 0 for cam in rig])
    seen = np.stack([cam.in_image(px[c]) & (cam.depth(W) > 0) & facing[c][:, None] for c, cam in enumerate(rig)])
    cam_i, view_i, point_i = np.nonzero(seen)
    observed = px[cam_i, view_i, point_i] + rng.normal(0, noise_px, (cam_i.size, 2))
    cams = np.array([np.concatenate([c.rotation, c.translation, [c.matrix[0, 0], c.matrix[1, 1], c.matrix[0, 2],
                                                                 c.matrix[1, 2]], c.distortion,
                                     np.zeros(8 - c.distortion.size)]) for c in rig])   # 8 distortion slots
    boards = np.concatenate([R, T], axis=1)
    start_c = cams.copy()
    start_c[1:, :3] += rng.normal(0, np.deg2rad(0.5), (len(rig) - 1, 3))
    start_c[1:, 3:6] += rng.normal(0, 20, (len(rig) - 1, 3))
    start_c[:, 6:8] *= 1 + rng.normal(0, 0.01, (len(rig), 1))
    start_b = boards + np.concatenate([rng.normal(0, np.deg2rad(0.5), (n_views, 3)), rng.normal(0, 20, (n_views, 3))], 1)
    return start_c, start_b, board.points_3d, cam_i, view_i, point_i, observed


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=200, help="board views (default 200)")
    ap.add_argument("--runs", type=int, default=5, help="timed runs (default 5)")
    ap.add_argument("--solver", choices=("schur", "scipy"), default="schur", help="bundle_adjust solver (default schur)")
    args = ap.parse_args()
    print(f"load average before: {load_average()} ({os.cpu_count()} CPUs)")
    prob = synthetic_problem(args.views)
    cams, boards, pts, ci, vi, pi, obs = prob
    print(f"7 cameras, {args.views} board views, {ci.size} corner observations, "
          f"{7 * 15 - 6 + 6 * args.views} parameters (15 of the 18 slots per camera free)")
    times = []
    for _ in range(args.runs):
        t0 = time.perf_counter()
        c, b, res = bundle_adjust(*prob, solver=args.solver)
        times.append(time.perf_counter() - t0)
    err = np.linalg.norm(reprojection_residuals(c, b, pts, ci, vi, pi, obs), axis=1)
    start = np.linalg.norm(reprojection_residuals(cams, boards, pts, ci, vi, pi, obs), axis=1)
    tracemalloc.start()
    bundle_adjust(*prob, solver=args.solver)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    print(f"bundle adjustment: median {np.median(times):.2f} s over {args.runs} runs "
          f"(min {min(times):.2f}, max {max(times):.2f}); {res.n_iterations} iterations; {res.message}")
    print(f"mean reprojection error: start {start.mean():.2f} px -> {err.mean():.3f} px; "
          f"peak traced memory {peak / 2**20:.0f} MiB")
    print(f"load average after: {load_average()}")


if __name__ == "__main__":
    main()
