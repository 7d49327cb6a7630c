"""Confidence-weighted linear triangulation of every camera subset (paper Sec. 3.1).

Everything here works on *undistorted, normalised* image coordinates (x/z,
y/z), so a camera is just its extrinsics ``[R | t]`` (mm) and the model's
distortion has been removed once, beforehand (:meth:`CameraGroup.undistort`).

The linear estimate is the inhomogeneous DLT (Hartley & Zisserman, Sec. 12.2):
each camera c that saw the point adds two rows ``x P3 - P1`` and ``y P3 - P2``,
scaled by the detector confidence w_c, and X solves the 3 x 3 normal equations
of ``A [X; 1] = 0`` in the least-squares sense. For exact projections it is the
exact point (as the homogeneous SVD form, ``cv2.triangulatePoints``); it is
solved in closed form, so that all (frames, joints, subsets) are solved at once.

Subsets of a camera set are rows of a boolean matrix, shape (n_subsets, n_cams);
the sum of the per-camera normal-matrix terms over a subset is one matrix
product with it, which is what makes all 120 subsets of 7 cameras cheap.
"""
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from itertools import combinations

import numpy as np

from sportspose.pipeline.linalg import solve_symmetric3
from sportspose.pipeline.threads import thread_budget

# Per-camera normal-equation terms, flattened: the 6 unique entries of the
# symmetric 3x3 matrix M (xx, xy, xz, yy, yz, zz), the 3 of g, and h.
_M_IDX = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
_N_TERMS = 10
# Below this |det M| / (trace M / 3)^3 the rays are (nearly) parallel: no point.
_DEGENERATE = 1e-9


def camera_subsets(n_cams, *, min_size=2):
    """Every subset of at least ``min_size`` of ``n_cams`` cameras.

    Parameters
    ----------
    n_cams : int
    min_size : int

    Returns
    -------
    ndarray of bool, shape (n_subsets, n_cams)
        Ordered by size, then lexicographically; the last row uses every camera.
        ``sum_{i=min_size}^{n} C(n, i)`` rows: 120 for 7 cameras.
    """
    if n_cams < 1 or min_size < 1:
        raise ValueError(f"need n_cams >= 1 and min_size >= 1, got {n_cams} and {min_size}")
    rows = []
    for size in range(min_size, n_cams + 1):
        for combo in combinations(range(n_cams), size):
            row = np.zeros(n_cams, dtype=bool)
            row[list(combo)] = True
            rows.append(row)
    return np.array(rows, dtype=bool).reshape(-1, n_cams)


def subset_bitmasks(subsets):
    """Integer bitmask of each subset: bit c set when camera c is in it.

    Parameters
    ----------
    subsets : ndarray of bool, shape (n_subsets, n_cams)

    Returns
    -------
    ndarray of int64, shape (n_subsets,)
    """
    subsets = np.asarray(subsets, dtype=bool)
    return (subsets.astype(np.int64) << np.arange(subsets.shape[1], dtype=np.int64)).sum(axis=1)


def bitmask_cameras(bitmask, n_cams):
    """Boolean camera mask of integer bitmasks: (...,) int -> (..., n_cams) bool."""
    bitmask = np.asarray(bitmask, dtype=np.int64)
    return (bitmask[..., None] >> np.arange(n_cams, dtype=np.int64)) & 1 == 1


def select_cameras(confidence, seen, *, threshold, max_dropped=2, min_cameras=2):
    """The cameras kept for each point after the paper's confidence-based dropping (Fig. 2).

    Among the cameras that saw the point, those whose confidence is below
    ``threshold`` are candidates for removal; the (up to) ``max_dropped`` least
    confident of them are removed, but never so many that fewer than
    ``min_cameras`` remain (a point seen by 3 cameras, 2 of them doubtful, keeps
    2).

    Parameters
    ----------
    confidence : ndarray, shape (..., n_cams)
        Detector confidence in [0, 1]; ignored where not ``seen``.
    seen : ndarray of bool, shape (..., n_cams)
    threshold : float
    max_dropped : int
    min_cameras : int

    Returns
    -------
    ndarray of bool, shape (..., n_cams)
        True for a camera that is seen and kept.
    """
    seen = np.asarray(seen, dtype=bool)
    conf = np.where(seen, np.asarray(confidence, dtype=float), np.inf)
    n_cams = conf.shape[-1]
    # rank[..., c] = position of camera c when sorted by confidence (stable: ties by index).
    order = np.argsort(conf, axis=-1, kind="stable")
    rank = np.empty_like(order)
    np.put_along_axis(rank, order, np.broadcast_to(np.arange(n_cams), order.shape), axis=-1)
    n_low = (seen & (conf < threshold)).sum(axis=-1)
    n_drop = np.minimum(np.minimum(n_low, max_dropped), np.maximum(seen.sum(axis=-1) - min_cameras, 0))
    dropped = rank < n_drop[..., None]
    return seen & ~dropped


def normal_terms(xy, weights, extrinsics):
    """Per-camera terms of the weighted normal equations.

    Parameters
    ----------
    xy : ndarray, shape (..., n_cams, 2)
        Undistorted normalised coordinates; NaN where unseen.
    weights : ndarray, shape (..., n_cams)
        Row weights (confidence); 0 removes a camera. NaN xy is treated as weight 0.
    extrinsics : ndarray, shape (n_cams, 3, 4)
        ``[R | t]`` per camera, t in mm.

    Returns
    -------
    ndarray, shape (..., n_cams, 10)
        M (6 unique entries), g (3), h: summing them over cameras gives the
        normal equations ``M X = -g`` and the algebraic residual
        ``X^T M X + 2 g^T X + h``.
    """
    xy = np.asarray(xy, dtype=float)
    w = np.asarray(weights, dtype=float)
    ok = np.isfinite(xy).all(axis=-1) & np.isfinite(w) & (w > 0)
    w2 = np.where(ok, w * w, 0.0)
    xy = np.where(ok[..., None], xy, 0.0)
    P = np.asarray(extrinsics, dtype=float)
    # rows (..., n_cams, 2, 4): x P3 - P1, y P3 - P2
    rows = xy[..., :, None] * P[:, 2, None, :] - P[:, :2, :]
    a, b = rows[..., :3], rows[..., 3]
    out = np.empty(xy.shape[:-1] + (_N_TERMS,))
    for k, (i, j) in enumerate(_M_IDX):
        out[..., k] = w2 * (a[..., i] * a[..., j]).sum(axis=-1)
    for i in range(3):
        out[..., 6 + i] = w2 * (a[..., i] * b).sum(axis=-1)
    out[..., 9] = w2 * (b * b).sum(axis=-1)
    return out


def solve_normal(terms):
    """Solve the summed normal equations in closed form.

    Parameters
    ----------
    terms : ndarray, shape (10, ...)
        Summed terms, term axis FIRST (as :func:`subset_terms` returns them).

    Returns
    -------
    points : ndarray, shape (..., 3)
        NaN where the system is degenerate (fewer than two independent rays).
    """
    m00, m01, m02, m11, m12, m22, g0, g1, g2, _ = terms
    # the terms hold M and g of  M X + g = 0
    return -solve_symmetric3(m00, m01, m02, m11, m12, m22, g0, g1, g2, rcond=_DEGENERATE)


def triangulate_weighted(xy, weights, extrinsics):
    """Weighted linear DLT of one point per leading index, over the cameras given.

    Parameters
    ----------
    xy : ndarray, shape (..., n_cams, 2)
        Undistorted normalised coordinates; NaN where unseen.
    weights : ndarray, shape (..., n_cams)
        Confidence per camera; 0 (or NaN xy) leaves a camera out.
    extrinsics : ndarray, shape (n_cams, 3, 4)

    Returns
    -------
    ndarray, shape (..., 3)
        mm; NaN where fewer than two cameras give independent rays.
    """
    terms = normal_terms(xy, weights, extrinsics).sum(axis=-2)
    return solve_normal(np.moveaxis(terms, -1, 0))


def subset_terms(terms, subsets):
    """Normal-equation terms summed over each subset.

    Parameters
    ----------
    terms : ndarray, shape (..., n_cams, 10)
    subsets : ndarray of bool, shape (n_subsets, n_cams)

    Returns
    -------
    ndarray, shape (10, ..., n_subsets)
    """
    moved = np.moveaxis(terms, -1, 0)  # (10, ..., n_cams)
    return moved @ np.asarray(subsets, dtype=float).T


@dataclass(frozen=True, eq=False)
class Candidates:
    """3D point candidates of every camera subset.

    points : ndarray, shape (n_frames, n_joints, n_subsets, 3)
        mm; NaN where invalid.
    valid : ndarray of bool, shape (n_frames, n_joints, n_subsets)
        The subset uses only kept cameras, is well conditioned, and the point
        lies in front of each of its cameras.
    error : ndarray, shape (n_frames, n_joints, n_subsets)
        Mean reprojection error over the subset's cameras, in pixels of the
        ideal (undistorted) image: the distance in normalised coordinates times
        the camera's focal length. inf where invalid.
    subsets : ndarray of bool, shape (n_subsets, n_cams)
    """

    points: np.ndarray
    valid: np.ndarray
    error: np.ndarray
    subsets: np.ndarray


class _CandidateSolver:
    """The per-chunk work of :func:`triangulate_candidates`, set up once per trial."""

    def __init__(self, xy, weights, active, extrinsics, focal, subsets):
        xy = np.asarray(xy, dtype=float)
        self.n_frames, self.n_joints, n_cams, _ = xy.shape
        if subsets is None:
            subsets = camera_subsets(n_cams)
        self.subsets = np.asarray(subsets, dtype=bool)
        n_sub = self.subsets.shape[0]
        self.P = np.asarray(extrinsics, dtype=float)
        # The reprojection error is computed in float32: 1e-4 px is plenty for scoring.
        self.R_stack = self.P[:, :, :3].reshape(3 * n_cams, 3).astype(np.float32)  # row 3c + k: axis k of camera c
        self.t_stack = self.P[:, :, 3].reshape(3 * n_cams).astype(np.float32)
        self.focal = np.asarray(focal, dtype=np.float32)
        self.sub_f = self.subsets.astype(float)
        # Memberships (subset s, camera c), grouped by subset: the reprojection
        # error is needed only there (441 of 840 pairs for 7 cameras); sums over a
        # subset's members are a product with the (member, subset) matrix.
        mem_s, self.mem_c = np.nonzero(self.subsets)
        self.member_of = np.zeros((mem_s.size, n_sub), dtype=np.float32)
        self.member_of[np.arange(mem_s.size), mem_s] = 1.0 / self.subsets.sum(axis=1)[mem_s]
        self.flat_idx = mem_s * 3 * n_cams + 3 * self.mem_c    # into the (S * 3C) camera coordinates
        self.xy_j = xy                                                       # (frames, joints, cams, 2)
        self.w_j = np.where(active, weights, 0.0)
        self.inactive = (~np.asarray(active, dtype=bool)).astype(float)
        self.obs = np.where(np.isfinite(self.xy_j), self.xy_j, 0.0).astype(np.float32)

    def solve(self, sl, points, valid, error):
        """Fill ``points[k], valid[k], error[k]`` for the frames ``sl`` (k counted from ``sl.start``)."""
        nf = sl.stop - sl.start
        n_joints, n_sub, n_cams = self.n_joints, self.subsets.shape[0], self.P.shape[0]
        terms = normal_terms(self.xy_j[sl], self.w_j[sl], self.P)            # (f, J, C, 10)
        X = solve_normal(subset_terms(terms, self.subsets))                  # (f, J, S, 3)
        ok = (self.inactive[sl] @ self.sub_f.T) == 0                         # no dropped/unseen camera
        ok &= np.isfinite(X).all(axis=-1)
        Xf = np.where(ok[..., None], X, 0.0).reshape(-1, 3).astype(np.float32)
        cam = (Xf @ self.R_stack.T + self.t_stack).reshape(nf * n_joints, n_sub * 3 * n_cams)
        u = np.take(cam, self.flat_idx, axis=1)                # (f*J, M) camera x, y, z of each member
        v = np.take(cam, self.flat_idx + 1, axis=1)
        w = np.take(cam, self.flat_idx + 2, axis=1)
        o = self.obs[sl].reshape(nf * n_joints, n_cams, 2)
        with np.errstate(divide="ignore", invalid="ignore"):
            ex = u / w - o[:, self.mem_c, 0]
            ey = v / w - o[:, self.mem_c, 1]
        e = np.sqrt(ex * ex + ey * ey) * self.focal[self.mem_c]
        behind = (w <= 0) | ~np.isfinite(e)
        e[behind] = 0.0
        err = (e @ self.member_of).reshape(nf, n_joints, n_sub)
        ok &= ((behind.astype(np.float32) @ self.member_of) == 0).reshape(nf, n_joints, n_sub)
        valid[:nf] = ok
        points[:nf] = np.where(ok[..., None], X, np.nan)
        error[:nf] = np.where(ok, err, np.inf)


def triangulate_candidates(xy, weights, active, extrinsics, focal, *, subsets=None, chunk_frames=32,
                           dtype=np.float64):
    """Triangulate every subset of the active cameras of every frame and joint.

    Parameters
    ----------
    xy : ndarray, shape (n_frames, n_joints, n_cams, 2)
        Undistorted normalised coordinates, cameras last per point (as
        :meth:`CameraGroup.undistort` gives them).
    weights : ndarray, shape (n_frames, n_joints, n_cams)
        Confidence.
    active : ndarray of bool, shape (n_frames, n_joints, n_cams)
        Cameras that may be used (seen and not dropped).
    extrinsics : ndarray, shape (n_cams, 3, 4)
    focal : ndarray, shape (n_cams,)
        Focal length in px, to express the reprojection error in pixels.
    subsets : ndarray of bool, shape (n_subsets, n_cams), optional
        Default: :func:`camera_subsets` of all cameras, size >= 2.
    chunk_frames : int
        Frames processed together (bounds memory: about
        ``chunk_frames * n_joints * n_subsets * n_cams * 40`` bytes).

    Returns
    -------
    Candidates
        Of every frame; :func:`iter_candidates` gives them block by block instead.
    """
    solver = _CandidateSolver(xy, weights, active, extrinsics, focal, subsets)
    n_frames, n_joints, n_sub = solver.n_frames, solver.n_joints, solver.subsets.shape[0]
    points = np.full((n_frames, n_joints, n_sub, 3), np.nan, dtype=dtype)
    valid = np.zeros((n_frames, n_joints, n_sub), dtype=bool)
    error = np.full((n_frames, n_joints, n_sub), np.inf, dtype=dtype)

    def run_chunk(start):  # chunks write disjoint slices, so threads may share the outputs
        sl = slice(start, min(start + chunk_frames, n_frames))
        solver.solve(sl, points[sl], valid[sl], error[sl])

    starts = range(0, n_frames, chunk_frames)
    workers = _chunk_workers(len(starts))
    if workers > 1:
        with ThreadPoolExecutor(workers) as pool:  # numpy releases the GIL in the array work
            list(pool.map(run_chunk, starts))
    else:
        for start in starts:
            run_chunk(start)
    return Candidates(points=points, valid=valid, error=error, subsets=solver.subsets)


def _chunk_workers(n_chunks):
    return max(1, min(n_chunks, thread_budget(), 4))


def iter_candidates(xy, weights, active, extrinsics, focal, *, subsets=None, chunk_frames=32,
                    block_chunks=4, dtype=np.float64):
    """The candidates of :func:`triangulate_candidates`, a block of frames at a time.

    The values are those of :func:`triangulate_candidates` exactly (the same
    chunks, solved the same way); only ``block_chunks * chunk_frames`` frames
    are held at once, so that a whole trial's candidates never are.

    Parameters
    ----------
    xy, weights, active, extrinsics, focal, subsets, chunk_frames, dtype
        As :func:`triangulate_candidates`.
    block_chunks : int
        Chunks per block (solved in parallel threads).

    Yields
    ------
    start : int
        First frame of the block.
    candidates : Candidates
        Of frames ``start`` to ``start + len(candidates.points)``.
    """
    solver = _CandidateSolver(xy, weights, active, extrinsics, focal, subsets)
    n_frames, n_joints, n_sub = solver.n_frames, solver.n_joints, solver.subsets.shape[0]
    block = chunk_frames * block_chunks
    workers = _chunk_workers(block_chunks)
    pool = ThreadPoolExecutor(workers) if workers > 1 else None
    try:
        for b0 in range(0, n_frames, block):
            b1 = min(b0 + block, n_frames)
            points = np.empty((b1 - b0, n_joints, n_sub, 3), dtype=dtype)
            valid = np.empty((b1 - b0, n_joints, n_sub), dtype=bool)
            error = np.empty((b1 - b0, n_joints, n_sub), dtype=dtype)

            def run_chunk(start, b0=b0, b1=b1, points=points, valid=valid, error=error):
                sl = slice(start, min(start + chunk_frames, b1))
                k = slice(start - b0, sl.stop - b0)
                solver.solve(sl, points[k], valid[k], error[k])

            starts = range(b0, b1, chunk_frames)
            if pool is not None and len(starts) > 1:
                list(pool.map(run_chunk, starts))
            else:
                for start in starts:
                    run_chunk(start)
            yield b0, Candidates(points=points, valid=valid, error=error, subsets=solver.subsets)
    finally:
        if pool is not None:
            pool.shutdown()
