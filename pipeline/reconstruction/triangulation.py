"""Confidence-weighted linear triangulation and the candidate points of camera subsets (paper Sec. 3.1).

Everything here works on *undistorted, normalised* image coordinates (x/z,
y/z), so a camera is just its extrinsics ``[R | t]`` (mm) and the model's
distortion has been removed once, beforehand (:meth:`CameraGroup.undistort`).

The linear estimate is the inhomogeneous DLT (Hartley & Zisserman, Sec. 12.2):
each camera c that saw the point adds two rows ``x P3 - P1`` and ``y P3 - P2``,
scaled by the detector confidence w_c, and X solves the 3 x 3 normal equations
of ``A [X; 1] = 0`` in the least-squares sense. For exact projections it is the
exact point (as the homogeneous SVD form, ``cv2.triangulatePoints``); it is
solved in closed form, so that all (frames, joints, subsets) are solved at once.
The per-camera terms of those equations (:func:`normal_terms`) are summed over
any set of cameras: over a fixed list of subsets as one matrix product, over a
mask per point by :func:`triangulate_masked`.

Candidates (:class:`CandidateGenerator`, the one generator; :func:`iter_candidates`
runs it over a trial a block of frames at a time):

- ``exhaustive``: every subset of at least ``min_size`` cameras, 120 for 7
  cameras, 247 for 8. It is the default up to :data:`EXHAUSTIVE_MAX_CAMERAS`
  cameras: beyond, the count doubles with every camera (1,013 for 10, 65,519
  for 16).
- ``consensus`` (the default beyond 8 cameras): the RANSAC consensus sets of
  every camera pair. Each pair's point is projected into every active camera;
  the cameras whose residual is within the inlier threshold (tau sigma, the
  path cost's outlier threshold in the trial's own noise) join the pair, and
  the point is re-solved over that set. The candidates are the pairs and
  their (distinct) consensus sets: ``N (N - 1)`` at most, 240 for 16 cameras,
  so the count grows as N^2, not 2^N. Where one camera is wrong, the pairs
  without it grow into the set of all the others, and the pairs with it stay
  small: the same hypotheses the exhaustive search offers the path, and no
  more than a few of them per point.

No candidate uses a camera that is not active (unseen, or dropped for its
confidence) or lies behind one of its cameras.
"""
from dataclasses import dataclass
from itertools import combinations
from math import comb

from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.linalg import solve_symmetric3
from sportspose.pipeline.reconstruction.residuals import residual_in_place
from sportspose.protocols.errors import InputError

# Per-camera normal-equation terms, flattened: the 6 unique entries of the
# symmetric 3x3 matrix M (xx, xy, xz, yy, yz, zz), the 3 of g, and h.
_TERM_IDX = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2), (0, 3), (1, 3), (2, 3), (3, 3))
_N_TERMS = 10
# Below this |det M| / (trace M / 3)^3 the rays are (nearly) parallel: no point.
_DEGENERATE = 1e-9

EXHAUSTIVE_MAX_CAMERAS = 8
GENERATORS = ("auto", "exhaustive", "consensus")
# The most candidates per joint and frame by default: every subset of 8 cameras (247), or the
# consensus sets of 16 (240). A rig that needs more is refused unless the cap is raised.
DEFAULT_MAX_CANDIDATES = 256
# Bitmasks of camera sets are int64.
MAX_CAMERAS = 63
_INLIER_CHUNK_BYTES = 4 * 2**20       # work space of the consensus sets' inlier test
_CHUNK = 64          # frames solved together (their temporaries stay in cache)


def camera_subsets(n_cams: int, *, min_size: int = 2, max_size: int | None = None) -> NDArray[np.bool_]:
    """Every subset of ``min_size`` to ``max_size`` (default all) of ``n_cams`` cameras.

    Parameters
    ----------
    n_cams : int
    min_size, max_size : int

    Returns
    -------
    ndarray of bool, shape (n_subsets, n_cams)
        Ordered by size, then lexicographically; with ``max_size`` None the
        last row uses every camera. ``sum_{i=min_size}^{n} C(n, i)`` rows: 120
        for 7 cameras.
    """
    max_size = n_cams if max_size is None else max_size
    if n_cams < 1 or min_size < 1:
        raise ValueError(f"need n_cams >= 1 and min_size >= 1, got {n_cams} and {min_size}")
    count = sum(comb(n_cams, k) for k in range(min_size, max_size + 1))
    if count > 1_000_000:
        raise InputError(f"{count} subsets of {n_cams} cameras (sizes {min_size} to {max_size}): too many to list")
    rows = np.zeros((count, n_cams), dtype=bool)
    i = 0
    for size in range(min_size, max_size + 1):
        for combo in combinations(range(n_cams), size):
            rows[i, list(combo)] = True
            i += 1
    return rows


def subset_bitmasks(subsets: ArrayLike) -> NDArray[np.int64]:
    """Integer bitmask of each subset: bit c set when camera c is in it.

    Parameters
    ----------
    subsets : ndarray of bool, shape (..., n_cams)

    Returns
    -------
    ndarray of int64, shape (...,)
    """
    subsets = np.asarray(subsets, dtype=bool)
    n_cams = subsets.shape[-1]
    if n_cams > MAX_CAMERAS:
        raise InputError(f"subsets has {n_cams} cameras but a bitmask holds at most {MAX_CAMERAS}")
    # Bit c = camera c: the bits packed little-endian into 8 bytes, read as one integer each.
    packed = np.packbits(subsets, axis=-1, bitorder="little")                  # (..., ceil(C / 8)) uint8
    word = np.zeros(subsets.shape[:-1] + (8,), dtype=np.uint8)
    word[..., :packed.shape[-1]] = packed
    return word.view("<i8")[..., 0].astype(np.int64)


def bitmask_cameras(bitmask: ArrayLike, n_cams: int) -> NDArray[np.bool_]:
    """Boolean camera mask of integer bitmasks: (...,) int -> (..., n_cams) bool."""
    bitmask = np.asarray(bitmask, dtype=np.int64)
    return (bitmask[..., None] >> np.arange(n_cams, dtype=np.int64)) & 1 == 1


def select_cameras(confidence: ArrayLike, seen: ArrayLike, *, threshold: float, max_dropped: int = 2,
                   min_cameras: int = 2) -> NDArray[np.bool_]:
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
    if threshold <= 0:                      # nothing is below it: every seen camera is kept
        return seen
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


def normal_terms(xy: ArrayLike, weights: ArrayLike, extrinsics: ArrayLike) -> NDArray[np.float64]:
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
    x, y = np.where(ok, xy[..., 0], 0.0), np.where(ok, xy[..., 1], 0.0)
    P = np.asarray(extrinsics, dtype=float)
    # The two rows x P3 - P1 and y P3 - P2, component k of each (k = 3: the constant column).
    ax = [x * P[:, 2, k] - P[:, 0, k] for k in range(4)]
    ay = [y * P[:, 2, k] - P[:, 1, k] for k in range(4)]
    out = np.empty(xy.shape[:-1] + (_N_TERMS,))
    for n, (i, j) in enumerate(_TERM_IDX):
        out[..., n] = w2 * (ax[i] * ax[j] + ay[i] * ay[j])
    return out


def solve_normal(terms: NDArray[np.float64]) -> NDArray[np.float64]:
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


def triangulate_weighted(xy: ArrayLike, weights: ArrayLike, extrinsics: ArrayLike) -> NDArray[np.float64]:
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


def triangulate_masked(terms: NDArray[np.float64], mask: ArrayLike) -> NDArray[np.float64]:
    """The weighted DLT of each point over the cameras of its mask, from the per-camera terms.

    Parameters
    ----------
    terms : ndarray, shape (..., n_cams, 10)
        :func:`normal_terms` of the points.
    mask : ndarray of bool, shape (..., n_cams)
        The cameras to use per point.

    Returns
    -------
    ndarray, shape (..., 3)
        mm; NaN where the mask leaves no two independent rays.
    """
    summed = np.einsum("...ck,...c->k...", terms, np.asarray(mask, dtype=float))
    return solve_normal(summed)


def subset_terms(terms: NDArray[np.float64], subsets: ArrayLike) -> NDArray[np.float64]:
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
    """3D point candidates of a block of frames.

    points : ndarray, shape (n_frames, n_joints, n_candidates, 3)
        mm; NaN where invalid.
    valid : ndarray of bool, shape (n_frames, n_joints, n_candidates)
        The candidate uses only active cameras, is well conditioned, lies in
        front of each of its cameras (and, for consensus sets, is not the
        repeat of another candidate of its point).
    members : ndarray of bool, shape (n_candidates, n_cams) or (n_frames, n_joints, n_candidates, n_cams)
        The cameras of each candidate: the same subsets for every point
        (exhaustive) or a set per point (consensus).
    error : ndarray, shape (n_frames, n_joints, n_candidates), or None
        Mean reprojection error over the candidate's cameras, in pixels of the
        ideal (undistorted) image: the distance in normalised coordinates times
        the camera's focal length; inf where invalid. Computed where asked for.
    """

    points: np.ndarray
    valid: np.ndarray
    members: np.ndarray
    error: np.ndarray | None = None

    @property
    def size(self) -> NDArray[np.int64]:
        """Cameras of each candidate, shape (n_candidates,) or (n_frames, n_joints, n_candidates)."""
        return self.members.sum(axis=-1)

    def cameras_of(self, choice: NDArray[np.integer[Any]]) -> NDArray[np.bool_]:
        """Camera masks of chosen candidates.

        Parameters
        ----------
        choice : ndarray of int, shape (n_frames, n_joints)
            Candidate index; -1 for none.

        Returns
        -------
        ndarray of bool, shape (n_frames, n_joints, n_cams)
            All False where ``choice`` is -1.
        """
        has = choice >= 0
        idx = np.where(has, choice, 0)
        if self.members.ndim == 2:
            return self.members[idx] & has[..., None]
        got = np.take_along_axis(self.members, idx[..., None, None], axis=2)[:, :, 0]
        return got & has[..., None]


@dataclass(frozen=True, eq=False)
class CandidateGenerator:
    """How a trial's candidates are formed (module docstring): built by :func:`candidate_generator`.

    Attributes
    ----------
    kind : {"exhaustive", "consensus"}
    n_cams, min_size : int
    subsets : ndarray of bool, shape (n_subsets, n_cams)
        Exhaustive: every subset of >= ``min_size`` cameras; consensus: every pair.
    inlier_limit2 : ndarray, shape (n_cams,), or None
        Consensus: the squared inlier threshold per camera in normalised
        coordinates, (tau sigma / focal)^2.
    """

    kind: str
    n_cams: int
    min_size: int
    subsets: np.ndarray
    inlier_limit2: np.ndarray | None = None

    @property
    def n_candidates(self) -> int:
        """Candidates per joint and frame."""
        n = self.subsets.shape[0]
        return n if self.kind == "exhaustive" else 2 * n

    def with_threshold(self, inlier_px: float, focal: ArrayLike) -> "CandidateGenerator":
        """This generator with the consensus inlier threshold ``inlier_px`` (px, ideal image) set."""
        limit2 = (float(inlier_px) / np.asarray(focal, dtype=float)) ** 2
        return CandidateGenerator(self.kind, self.n_cams, self.min_size, self.subsets, limit2)

    def solve(self, terms: NDArray[np.float64], xy: NDArray[np.float64], active: NDArray[np.bool_], extrinsics: ArrayLike, focal: ArrayLike, *,
              error: bool = False) -> Candidates:
        """The candidates of a block of frames.

        Parameters
        ----------
        terms : ndarray, shape (n, n_joints, n_cams, 10)
            :func:`normal_terms` of the block (weights 0 where a camera is not active).
        xy : ndarray, shape (n, n_joints, n_cams, 2)
            Undistorted normalised coordinates.
        active : ndarray of bool, shape (n, n_joints, n_cams)
            Cameras that may be used (seen and not dropped).
        extrinsics : ndarray, shape (n_cams, 3, 4)
        focal : ndarray, shape (n_cams,)
            Focal length in px, for the reprojection error in pixels.
        error : bool
            Also compute :attr:`Candidates.error`.

        Returns
        -------
        Candidates
        """
        P = np.asarray(extrinsics, dtype=float)
        if terms.shape[2] != self.n_cams or P.shape[0] != self.n_cams:
            raise InputError(f"terms has shape {terms.shape} and extrinsics {P.shape} but the generator was "
                             f"set up for {self.n_cams} cameras")
        inactive = ~np.asarray(active, dtype=bool)
        X, ok = _subset_points(terms, inactive, self.subsets, P)
        if self.kind == "exhaustive":
            members = self.subsets
        else:
            if self.inlier_limit2 is None:
                raise ValueError("the consensus generator needs its inlier threshold (with_threshold)")
            X, ok, members = _consensus(terms, xy, inactive, self.subsets, P, X, ok, self.inlier_limit2,
                                        self.min_size)
        points = np.where(ok[..., None], X, np.nan)
        err = None
        if error:
            err = np.where(ok, _mean_reprojection(points, xy, members, P, focal), np.inf)
        return Candidates(points=points, valid=ok, members=members, error=err)

    def cameras_of(self, choice: NDArray[np.integer[Any]], terms: NDArray[np.float64], xy: NDArray[np.float64], active: NDArray[np.bool_],
                   extrinsics: ArrayLike) -> NDArray[np.bool_]:
        """The camera masks of chosen candidates, recomputed for those alone.

        ``choice`` (n, n_joints) indexes the candidates :meth:`solve` gives for
        the same block (-1: none); the other arguments are as there. For the
        exhaustive search these are rows of :attr:`subsets`; a consensus set is
        grown again from its pair, for the chosen candidates only.

        Returns
        -------
        ndarray of bool, shape (n, n_joints, n_cams)
        """
        has = choice >= 0
        idx = np.where(has, choice, 0)
        n_sub = self.subsets.shape[0]
        if self.kind == "exhaustive":
            return self.subsets[idx] & has[..., None]
        pair = idx % n_sub
        mask = self.subsets[pair] & has[..., None]                                   # (n, J, C)
        grown = has & (idx >= n_sub)
        if grown.any():
            if self.inlier_limit2 is None:
                raise ValueError("the consensus generator needs its inlier threshold (with_threshold)")
            inactive = ~np.asarray(active, dtype=bool)
            sub = terms[grown]                                                         # (m, C, 10)
            X = triangulate_masked(sub, mask[grown])
            mask[grown] = _inliers(X[:, None], xy[grown][:, None], inactive[grown][:, None],
                                   np.asarray(extrinsics, dtype=float), self.inlier_limit2)[:, 0] | mask[grown]
        return mask


def candidate_generator(n_cams: int, *, min_size: int = 2, kind: str = "auto",
                        max_candidates: int = DEFAULT_MAX_CANDIDATES) -> CandidateGenerator:
    """The :class:`CandidateGenerator` of a rig, refused up front where it exceeds the cap.

    Parameters
    ----------
    n_cams : int
    min_size : int
        Fewest cameras per candidate.
    kind : {"auto", "exhaustive", "consensus"}
        ``auto``: exhaustive up to :data:`EXHAUSTIVE_MAX_CAMERAS` cameras, consensus beyond.
    max_candidates : int
        The most candidates per joint and frame (the work and memory of the
        path grow with it): a rig whose generator gives more is an InputError
        that names the count.

    Returns
    -------
    CandidateGenerator
        Without the consensus inlier threshold (:meth:`CandidateGenerator.with_threshold`).
    """
    if kind not in GENERATORS:
        raise InputError(f"candidates is {kind!r} but expected one of {', '.join(GENERATORS)}")
    if not 2 <= n_cams <= MAX_CAMERAS:
        raise InputError(f"{n_cams} cameras, but candidates are formed for 2 to {MAX_CAMERAS} cameras")
    if not 2 <= min_size <= n_cams:
        raise InputError(f"min_cameras is {min_size} but must lie in 2..{n_cams} for {n_cams} cameras")
    if int(max_candidates) < 1:
        raise InputError(f"max_candidates is {max_candidates} but must be at least 1")
    if kind == "auto":
        kind = "exhaustive" if n_cams <= EXHAUSTIVE_MAX_CAMERAS else "consensus"
    if kind == "exhaustive":
        count = sum(comb(n_cams, k) for k in range(min_size, n_cams + 1))
        what = f"every subset of >= {min_size} of {n_cams} cameras"
    else:
        count = 2 * comb(n_cams, 2)
        what = f"every camera pair of {n_cams} cameras and its consensus set"
    if count > max_candidates:
        hint = (f"; the consensus generator gives {2 * comb(n_cams, 2)}" if kind == "exhaustive" and n_cams > 2
                else "")
        raise InputError(f"{what} gives {count} candidates per joint and frame, more than max_candidates "
                         f"{int(max_candidates)} (--max-candidates){hint}")
    subsets = camera_subsets(n_cams, min_size=min_size) if kind == "exhaustive" else camera_subsets(
        n_cams, min_size=2, max_size=2)
    return CandidateGenerator(kind, int(n_cams), int(min_size), subsets)


def iter_candidates(xy: NDArray[np.float64], weights: NDArray[np.float64], active: NDArray[np.bool_], extrinsics: ArrayLike, focal: ArrayLike, *,
                    generator: CandidateGenerator, block_frames: int = 256,
                    error: bool = False) -> Iterator[tuple[int, Candidates]]:
    """The candidates of a trial, a block of frames at a time (:meth:`CandidateGenerator.solve`).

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
    generator : CandidateGenerator
    block_frames : int
        Frames per block: only those frames' candidates are held at once.
    error : bool
        Also compute the candidates' mean reprojection error.

    Yields
    ------
    start : int
        First frame of the block.
    candidates : Candidates
        Of frames ``start`` to ``start + len(candidates.points)``.
    """
    n_frames = xy.shape[0]
    for b0 in range(0, n_frames, max(int(block_frames), 1)):
        sl = slice(b0, min(b0 + int(block_frames), n_frames))
        terms = normal_terms(xy[sl], np.where(active[sl], weights[sl], 0.0), extrinsics)
        yield b0, generator.solve(terms, xy[sl], active[sl], extrinsics, focal, error=error)


def _subset_points(terms: NDArray[np.float64], inactive: NDArray[np.bool_], subsets: NDArray[np.bool_], P: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """DLT of every subset of every point, and which are valid: (n, J, S, 3), (n, J, S).

    Worked in chunks of frames small enough that the solve's dozen temporaries stay in cache.
    """
    n, n_joints = terms.shape[:2]
    n_sub = subsets.shape[0]
    X = np.empty((n, n_joints, n_sub, 3))
    ok = np.empty((n, n_joints, n_sub), dtype=bool)
    sub_t = subsets.T.astype(float)
    sub_32 = subsets.T.astype(np.float32)
    for c0 in range(0, n, _CHUNK):
        sl = slice(c0, min(c0 + _CHUNK, n))
        m = np.moveaxis(terms[sl], -1, 0) @ sub_t                                  # (10, f, J, S)
        # the terms hold M and g of  M X + g = 0
        solve_symmetric3(m[0], m[1], m[2], m[3], m[4], m[5], -m[6], -m[7], -m[8], rcond=_DEGENERATE, out=X[sl])
        good = np.isfinite(X[sl, ..., 0])                    # degenerate: every coordinate NaN
        good &= (inactive[sl].astype(np.float32) @ sub_32) == 0                      # no inactive camera
        good &= ~_behind(X[sl], subsets, P)
        ok[sl] = good
    return X, ok


def _behind(X: NDArray[np.float64], members: NDArray[np.bool_], P: NDArray[np.float64]) -> NDArray[np.bool_]:
    """True where a point (..., S, 3) lies behind (or on the plane of) one of its member cameras
    (members (S, C) or (..., S, C)); a NaN point compares False."""
    out = np.zeros(X.shape[:-1], dtype=bool)
    for c in range(P.shape[0]):             # cameras, few: contiguous (..., S) arrays
        out |= (X @ P[c, 2, :3] <= -P[c, 2, 3]) & members[..., c]
    return out


def _inliers(X: NDArray[np.float64], xy: NDArray[np.float64], inactive: NDArray[np.bool_], P: NDArray[np.float64], limit2: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Cameras whose observation is within the inlier threshold of each point: (..., S, C) bool.

    X (..., S, 3) points, xy (..., 1, C, 2) observations, inactive (..., 1, C), limit2 (C,).
    Worked in float32, in chunks of rows that stay in cache, with all cameras' coordinates from
    one (3C, 3) @ (3, S m) product: each camera's x, y, depth are then contiguous rows, and the
    observations of the m rows broadcast along the contiguous axis.
    """
    n_cams = P.shape[0]
    n_sub = X.shape[-2]
    rows = int(np.prod(X.shape[:-2]))
    finite = np.isfinite(X)
    pts = np.where(finite, X, 0.0).reshape(rows, n_sub, 3)
    obs = np.ascontiguousarray(np.asarray(xy).reshape(rows, n_cams, 2).transpose(1, 2, 0), dtype=np.float32)  # (C, 2, rows)
    R = P[:, :, :3].reshape(3 * n_cams, 3).astype(np.float32)                      # row 3c + k: axis k of camera c
    t = P[:, :, 3].reshape(3 * n_cams, 1).astype(np.float32)
    lim = limit2.astype(np.float32)
    out = np.empty((rows, n_sub, n_cams), dtype=bool)
    step = max(1, _INLIER_CHUNK_BYTES // (12 * n_cams * n_sub))
    zeros = np.zeros(n_sub * step, dtype=np.float32)
    with np.errstate(invalid="ignore"):
        for r0 in range(0, rows, step):
            r = slice(r0, min(r0 + step, rows))
            Xc = np.ascontiguousarray(pts[r].transpose(2, 1, 0), dtype=np.float32).reshape(3, -1)   # (3, S m)
            cam = (R @ Xc + t).reshape(3 * n_cams, n_sub, r.stop - r.start)
            zero = zeros[:cam[0].size].reshape(cam.shape[1:])
            for c in range(n_cams):               # cameras: contiguous (S, m) rows
                dx, dy = cam[3 * c], cam[3 * c + 1]
                # On or behind the camera the residual is not finite (.residuals), never within the limit.
                residual_in_place(dx, dy, cam[3 * c + 2], obs[c, 0, r], obs[c, 1, r], zeros=zero)
                out[r, :, c] = (dx * dx + dy * dy <= lim[c]).T
    out &= ~np.broadcast_to(inactive, X.shape[:-2] + (1, n_cams)).reshape(rows, 1, n_cams)
    out &= finite.all(axis=-1).reshape(rows, n_sub, 1)
    return out.reshape(X.shape[:-1] + (n_cams,))


def _consensus(terms: NDArray[np.float64], xy: NDArray[np.float64], inactive: NDArray[np.bool_], pairs: NDArray[np.bool_], P: NDArray[np.float64], X_pair: NDArray[np.float64], ok_pair: NDArray[np.bool_], limit2: NDArray[np.float64],
               min_size: int) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_]]:
    """Pairs and their consensus sets: points (n, J, 2P, 3), valid (n, J, 2P), members (n, J, 2P, C)."""
    n, n_joints, n_cams = xy.shape[:3]
    n_pairs = pairs.shape[0]
    grown = _inliers(X_pair, xy[:, :, None], inactive[:, :, None], P, limit2) | pairs   # (n, J, P, C)
    grown &= ok_pair[..., None]
    # The re-solved points: the terms summed over each set, (n J, P, C) @ (n J, C, 10).
    summed = grown.reshape(n * n_joints, n_pairs, n_cams).astype(float) @ terms.reshape(n * n_joints, n_cams, -1)
    X_grown = solve_normal(np.moveaxis(summed.reshape(n, n_joints, n_pairs, -1), -1, 0))
    size = grown.sum(axis=-1)
    ok_grown = ok_pair & (size > 2) & (size >= min_size) & np.isfinite(X_grown).all(axis=-1)
    ok_grown &= ~_behind(X_grown, grown, P)
    ok_grown &= ~_repeats(subset_bitmasks(grown), ok_grown)
    members = np.concatenate([np.broadcast_to(pairs, grown.shape), grown], axis=2)
    ok = np.concatenate([ok_pair & (min_size <= 2), ok_grown], axis=2)
    return np.concatenate([X_pair, X_grown], axis=2), ok, members


def _repeats(bits: NDArray[np.int64], ok: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """(..., P) True where a valid set is the same as a valid one of lower index (the first is kept)."""
    key = np.where(ok, bits, -1 - np.arange(bits.shape[-1]))      # invalid ones never match
    order = np.argsort(key, axis=-1, kind="stable")
    sorted_key = np.take_along_axis(key, order, axis=-1)
    dup_sorted = np.zeros(key.shape, dtype=bool)
    dup_sorted[..., 1:] = sorted_key[..., 1:] == sorted_key[..., :-1]
    dup = np.empty_like(dup_sorted)
    np.put_along_axis(dup, order, dup_sorted, axis=-1)
    return dup


def _mean_reprojection(points: NDArray[np.float64], xy: NDArray[np.float64], members: NDArray[np.bool_], P: NDArray[np.float64], focal: ArrayLike) -> NDArray[np.float64]:
    """Mean over each candidate's cameras of its reprojection error, ideal-image px: (n, J, S)
    (summed in float32, divided in float64)."""
    X = np.where(np.isfinite(points), points, 0.0).astype(np.float32)
    f = np.asarray(focal, dtype=np.float32)
    obs = np.where(np.isfinite(xy), xy, 0.0).astype(np.float32)
    members = np.broadcast_to(members, points.shape[:-1] + (P.shape[0],))
    total = np.zeros(points.shape[:-1], dtype=np.float32)
    count = np.zeros(points.shape[:-1], dtype=np.int64)
    for c in range(P.shape[0]):                      # cameras, few: contiguous (n, J, S) arrays
        R, t = P[c, :, :3].astype(np.float32), P[c, :, 3].astype(np.float32)
        cam = np.moveaxis(X @ R.T + t, -1, 0)                                         # (3, n, J, S)
        ex, ey = cam[0], cam[1]
        residual_in_place(ex, ey, cam[2], obs[:, :, None, c, 0], obs[:, :, None, c, 1])
        with np.errstate(invalid="ignore"):
            e = np.sqrt(ex * ex + ey * ey) * f[c]
        # A member camera the point is behind (not finite, .residuals) is left out of the mean.
        counted = members[..., c] & np.isfinite(e)
        total += np.where(counted, e, np.float32(0.0))
        count += counted
    with np.errstate(divide="ignore", invalid="ignore"):
        return total / count
