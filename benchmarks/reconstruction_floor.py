"""The arithmetic floor of the default reconstruction: its bare number crunching, timed on the same input.

The default method (``sportspose reconstruct``) does, per frame and joint of a
trial, four pieces of arithmetic that no implementation of it can skip:

1. subset sums: the per-camera normal-equation terms (10 products per camera)
   summed over every camera subset, one (10, points, C) @ (C, S) product;
2. closed-form solves: the symmetric 3 x 3 system of every subset, by the
   adjugate (``pipeline.linalg.solve_symmetric3``);
3. node cost: every candidate projected into every camera (float32, all
   cameras' coordinates in one product: the pipeline's own kernel), its
   residual squared, truncated and summed over the cameras;
4. path sweep: the beam (``ReconstructionParams.path_beam``, K = 32 by
   default) of each frame and joint, its K candidates of least node cost (one
   argpartition over the candidates), then per frame one (J, K, 5) @ (J, 5, K)
   float32 product for the Eq. 1 distances from the previous frame's beam,
   abs, sqrt, the added costs, and the best predecessor (argmin) and its cost
   (a gather). ``--beam 0`` times the exact path's sweep over all S candidates
   instead (the floor of ``--path-beam 0``).

This script times exactly those, each in chunks of 64 frames (as a tuned
implementation would keep them in cache), on one core, with no validity
masks, compaction, bookkeeping or Python steps beyond one per frame of the
sweep, on the candidates of the same synthetic trial the reconstruction
benchmark uses. Their sum is the floor; ``bench_reconstruct.py`` divides the
default reconstruction's time by it in the same run (target: <= 2.0). The
first three parts and the sweep are the issue's "closed form, subset sums,
path sweep"; the node cost is the default path cost's own arithmetic.

    .venv/bin/python benchmarks/reconstruction_floor.py [--frames 900] [--runs 5] [--beam K]
"""
import argparse
import os
import statistics
import sys
import time

import numpy as np

from sportspose.pipeline.linalg import solve_symmetric3
from sportspose.pipeline.reconstruction.params import ReconstructionParams
from sportspose.pipeline.reconstruction.path_cost import _camera_scores
from sportspose.pipeline.reconstruction.reconstruct import focal_lengths, observations
from sportspose.pipeline.reconstruction.triangulation import camera_subsets, normal_terms
from sportspose.qa.synth import synth_trial

from loadavg import load_average

CHUNK = 64
PARTS = ("subset sums", "closed-form solves", "node cost", "path sweep")


def floor_input(trial):
    """The arrays the floor works on: terms (F, J, C, 10), subsets (S, C), xy (F, J, C, 2), P, focal."""
    conf, seen, _, xy = observations(trial.keypoints2d, trial.rig)
    terms = normal_terms(xy, conf, trial.rig.extrinsics)
    subsets = camera_subsets(xy.shape[2]).astype(float)
    return terms, subsets, xy, trial.rig.extrinsics, focal_lengths(trial.rig)


def _subset_sums(terms, subsets):
    out = []
    for c0 in range(0, terms.shape[0], CHUNK):
        out.append(np.moveaxis(terms[c0:c0 + CHUNK], -1, 0) @ subsets.T)     # (10, f, J, S)
    return out


def _solves(summed):
    return [-solve_symmetric3(*m[:6], *m[6:9]) for m in summed]              # (f, J, S, 3) each


def _node_cost(points, xy, P, focal):
    """The node cost of each chunk's candidates, a list of (S, f J) float32.

    The pipeline's own kernel (``path_cost._camera_scores``: the candidates' coordinates
    (3, S m) against all cameras' rotations in one (3C, 3) @ (3, S m) product, then per camera
    the division by depth, the residual, squared, scaled and truncated, in place), summed over
    the cameras, without its set-up: every camera active, one cap, no validity.
    """
    n_cams = P.shape[0]
    R = P[:, :, :3].reshape(-1, 3).astype(np.float32)
    t = P[:, :, 3].reshape(-1, 1).astype(np.float32)
    scale = (focal.astype(np.float32) / np.float32(2.0)) ** 2
    out = []
    for X, obs in zip(points, (xy[c0:c0 + CHUNK] for c0 in range(0, xy.shape[0], CHUNK))):
        f, n_joints, n_sub, _ = X.shape
        X, obs = X.reshape(-1, n_sub, 3), obs.reshape(-1, n_cams, 2)
        total = np.zeros((n_sub, X.shape[0]), np.float32)
        step = max(1, 6 * 2**20 // (12 * n_cams * n_sub))          # rows whose work space stays in cache
        cap = np.full((n_cams, step), np.float32(13.8))
        zeros = np.zeros(n_sub * step, np.float32)
        for r0 in range(0, X.shape[0], step):
            rows = slice(r0, min(r0 + step, X.shape[0]))
            m = rows.stop - rows.start
            Xc = np.ascontiguousarray(X[rows].transpose(2, 1, 0), dtype=np.float32).reshape(3, -1)
            ob = np.ascontiguousarray(obs[rows].transpose(1, 2, 0), dtype=np.float32)          # (C, 2, m)
            work = np.empty((3 * n_cams, n_sub, m), np.float32)
            acc = total[:, rows]
            for _, r2 in _camera_scores(Xc, ob, R, t, scale, cap[:, :m], work, zeros[:n_sub * m]):
                np.add(acc, r2, out=acc)
        out.append(total)
    return out


def _beam(costs, beam):
    """Each chunk's beam: indices (f, J, K) of the K candidates of least node cost (all: None)."""
    if not beam or beam >= costs[0].shape[0]:
        return None
    return [np.argpartition(c.T, beam - 1, axis=-1)[:, :beam] for c in costs]


def _sweep_rows(points, beams):
    """The path's distance rows, (F, J, K, 5) and (F, J, 5, K) float32 (not timed: the sweep's input)."""
    pts = np.concatenate(points)                                               # (F, J, S, 3)
    if beams is not None:
        keep = np.concatenate(beams).reshape(pts.shape[:2] + (-1,))
        pts = np.take_along_axis(pts, keep[..., None], axis=2)
    centre = pts.mean(axis=2, keepdims=True)
    now = pts - centre
    prev = np.concatenate([pts[:1], pts[:-1]]) - centre
    rows = np.concatenate([-2 * now, np.ones(now.shape[:-1] + (1,)), (now * now).sum(-1, keepdims=True)], -1)
    cols = np.concatenate([prev, (prev * prev).sum(-1, keepdims=True), np.ones(prev.shape[:-1] + (1,))], -1)
    return rows.astype(np.float32), np.ascontiguousarray(np.swapaxes(cols, 2, 3)).astype(np.float32)


def _sweep(rows, cols):
    n_frames, n_joints, width, _ = rows.shape
    d = np.empty((n_joints, width, width), np.float32)
    acc = np.zeros((n_joints, width), np.float32)
    flat = np.arange(n_joints * width) * width
    for k in range(1, n_frames):
        np.matmul(rows[k], cols[k], out=d)
        np.abs(d, out=d)
        np.sqrt(d, out=d)
        d += acc[:, None, :]
        best = d.argmin(axis=2)                        # the back-pointers; their cost by a gather
        acc = d.ravel()[flat + best.ravel()].reshape(n_joints, width)   # (faster than d.min(axis=2))
    return acc


class Floor:
    """The floor's input prepared once (untimed); :meth:`time_once` times each part once."""

    def __init__(self, trial, beam=None):
        self.beam = ReconstructionParams().path_beam if beam is None else int(beam)
        self.terms, self.subsets, self.xy, self.P, self.focal = floor_input(trial)
        self.summed = _subset_sums(self.terms, self.subsets)
        self.points = _solves(self.summed)
        self.costs = _node_cost(self.points, self.xy, self.P, self.focal)
        self.rows, self.cols = _sweep_rows(self.points, _beam(self.costs, self.beam))

    def time_once(self):
        """Seconds of each part of :data:`PARTS`, one run each, on one BLAS thread."""
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1, user_api="blas"):
            t0 = time.perf_counter()
            _subset_sums(self.terms, self.subsets)
            t1 = time.perf_counter()
            _solves(self.summed)
            t2 = time.perf_counter()
            _node_cost(self.points, self.xy, self.P, self.focal)
            t3 = time.perf_counter()
            _beam(self.costs, self.beam)
            _sweep(self.rows, self.cols)
            t4 = time.perf_counter()
        return dict(zip(PARTS, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)))


def medians(runs):
    """Median of each part over runs (a list of :meth:`Floor.time_once` dicts), with ``total`` (the sum
    of the medians) and ``total_without_node_cost`` (the issue's three parts)."""
    out = {p: statistics.median(r[p] for r in runs) for p in PARTS}
    out["total"] = sum(out[p] for p in PARTS)
    out["total_without_node_cost"] = out["total"] - out["node cost"]
    return out


def floor_times(trial, runs=5, beam=None):
    """Median seconds of each part of the floor (module docstring) on ``trial``'s candidates.

    Returns
    -------
    dict of str to float
        :data:`PARTS`, ``total`` and ``total_without_node_cost``.
    """
    floor = Floor(trial, beam)
    return medians([floor.time_once() for _ in range(runs)])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=900)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--beam", type=int, default=None, metavar="K",
                    help="the path's beam (default: the reconstruction's default; 0: every candidate)")
    args = ap.parse_args(argv)
    print(f"load average before: {load_average()} ({os.cpu_count()} CPUs)")
    trial = synth_trial("range_of_motion", seed=0, n_frames=args.frames)
    floor = floor_times(trial, args.runs, args.beam)
    for part in PARTS:
        print(f"{part:20s} {floor[part]:.3f} s")
    print(f"{'floor':20s} {floor['total']:.3f} s ({args.frames} frames, median of {args.runs}; "
          f"{floor['total_without_node_cost']:.3f} s without the node cost)")
    print(f"load average after: {load_average()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
