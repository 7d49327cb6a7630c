"""Node costs of the temporal path in the units of the data: residuals in multiples of the trial's own noise.

The path (:mod:`.temporal_path`) adds to the paper's edges (Eq. 1: the 3D
distance between consecutive candidates, mm) a cost per candidate. For the
default ``path_cost="robust"`` that cost is the truncated least-squares
(MSAC) score of the candidate point over every active camera of its frame and
joint (seen, and not dropped for low confidence), whether in its subset or not:

    cost(X) = (g * sigma / 2) * sum_c min( r_c(X)^2 / sigma^2, tau^2 )      [mm]

- r_c(X): the residual (px, ideal image) of the candidate point in camera c;
- sigma: the detector's noise, px per axis, estimated robustly from the
  trial itself (:func:`estimate_noise`: 1.4826 x the median absolute residual
  component of the all-camera DLT of every point, each point's residuals
  scaled by sqrt(2n / (2n - 3)) for the 3 coordinates its n cameras fitted,
  then the points re-solved over their agreeing cameras and sigma again);
- tau = sqrt(-2 ln alpha): the residual norm that 2D Gaussian noise of
  sigma per axis exceeds with probability alpha (the Rayleigh tail), with
  alpha = ``outlier_significance`` (default 0.001: tau = 3.72);
- g: mm per px at the subject, the median over the trial's views of
  depth / focal length. The bracket is a negative log-likelihood; g sigma,
  the 3D size of one detection's noise, makes it a length, so that the edges
  read as a Laplace prior on the motion with that scale.

A camera whose residual exceeds tau sigma costs tau^2 whatever it says: it is
an outlier at significance alpha and is left out. After the path has chosen,
the point is re-solved over its consensus (:func:`consensus`: the seen
cameras within tau sigma of it), so an inlier outside the chosen subset is
used too, and a camera is left out only when it is an outlier.

Low detector confidence alone leaves no camera out: the default
``confidence_threshold`` is 0 (the paper's Fig. 2 rule, dropping up to two
cameras below 0.5 before the subsets are formed, stays selectable; even then
the consensus takes back every seen camera that agrees). On Pose2Sim's real
4-camera demo, each camera held out in turn and the trial reconstructed from
the other three (``benchmarks/real_footage.py``), the Fig. 2 rule was what
made the subsets worse than the all-camera DLT on the trial with real
OpenPose errors (P2: 28.1 px against 27.8 px); without it 27.3 px.

The former hand-set constants (2 mm per px of the mean member residual, 5 mm
per camera left out) remain as ``path_cost="distance+reprojection"``.
"""
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.reconstruction.residuals import reprojection_residuals, residual_in_place
from sportspose.pipeline.reconstruction.triangulation import normal_terms, solve_normal

_MAD_TO_SD = 1.482602218505602      # 1 / Phi^-1(3/4): MAD -> SD of a Gaussian
_MEDIAN_SAMPLED = 8192              # np.median beyond this many values by a sample's quantiles (_median)
# Candidates scored together: their camera coordinates (3C x S x rows, float32) in this many bytes, a
# fixed work space for any rig (36 frames of 7 cameras' 120 subsets; 16 to 64 frames measured alike, 8 slower).
_CHUNK_BYTES = 6 * 2**20


@dataclass(frozen=True)
class NoiseEstimate:
    """The trial's detector noise and the scale that turns pixels into millimetres at the subject.

    Attributes
    ----------
    sigma_px : float
        Robust SD of the detection noise per image axis, px.
    mm_per_px : float
        Median over the views of depth / focal length, mm per px.
    n_residuals : int
        Camera residuals the estimate was taken from (0: none; then both are fallbacks).
    """

    sigma_px: float
    mm_per_px: float
    n_residuals: int


def outlier_threshold(significance: float) -> float:
    """tau: the residual norm (in sigma) that 2D Gaussian noise exceeds with probability ``significance``."""
    return float(np.sqrt(-2.0 * np.log(significance)))


def _residuals(points: NDArray[np.float64], xy_j: NDArray[np.float64], extrinsics: ArrayLike,
               focal: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Residual vectors (px, ideal image) of points in every camera and their depths.

    points (..., 3) against observations xy_j (..., C, 2) -> residuals (..., C, 2), depth (..., C):
    :func:`.residuals.reprojection_residuals` times the focal lengths (not finite on or behind a camera).
    """
    norm, depth = reprojection_residuals(points, xy_j, extrinsics)
    f = np.asarray(focal, dtype=float)
    res = np.empty(norm.shape)
    for a in range(2):              # * focal, one image axis at a time: no (..., 2) broadcasts
        np.multiply(norm[..., a], f, out=res[..., a])
    return res, depth


def estimate_noise(xy: NDArray[np.float64], confidence: NDArray[np.float64], active: NDArray[np.bool_], extrinsics: ArrayLike, focal: NDArray[np.float64], *,
                   significance: float = 0.001, iterations: int = 3, fallback_px: float = 2.0,
                   fallback_mm_per_px: float = 3.0, terms: NDArray[np.float64] | None = None) -> NoiseEstimate:
    """Robust detector noise of a trial from the residuals of its DLT over the agreeing cameras.

    The all-camera DLT of every point gives residuals; sigma is 1.4826 x the
    median absolute residual component (each point's residuals scaled by
    sqrt(2n / (2n - 3)) for the 3 coordinates its n cameras fitted). Then, a
    few times, each point is re-solved over its cameras within tau sigma and
    sigma re-estimated from those: the outliers' pull on the points (which
    inflates every residual of a point they touch) is removed, not only their
    own residuals.

    Parameters
    ----------
    xy : ndarray, shape (n_frames, n_joints, n_cams, 2)
        Undistorted normalised coordinates; NaN where unseen.
    confidence : ndarray, shape (n_frames, n_joints, n_cams)
        DLT weights.
    active : ndarray of bool, shape (n_frames, n_joints, n_cams)
        Cameras used per point (seen and kept).
    extrinsics : ndarray, shape (n_cams, 3, 4)
        [R | t] per camera, t in mm.
    focal : ndarray, shape (n_cams,)
        Focal length, px (residuals in ideal-image px).
    significance : float
        Of the outlier threshold tau used between iterations.
    iterations : int
        Re-solutions over the agreeing cameras after the all-camera one.
    fallback_px, fallback_mm_per_px : float
        Used where no point is seen by two cameras (nothing to choose then anyway).
    terms : ndarray, shape (n_frames, n_joints, n_cams, 10), optional
        :func:`normal_terms` of ``xy`` with the active cameras' confidences, if already computed.

    Returns
    -------
    NoiseEstimate
    """
    xy_j = np.asarray(xy, dtype=float)
    n_cams = xy_j.shape[-2]
    act = np.asarray(active, dtype=bool) & np.isfinite(xy_j[..., 0]) & np.isfinite(xy_j[..., 1])
    conf = np.asarray(confidence, dtype=float)
    # Flat over the points: terms (p, C, 10), xy (p, C, 2), act (p, C).
    if terms is None:
        terms = normal_terms(xy_j, np.where(act, conf, 0.0), extrinsics)
    terms = terms.reshape(-1, n_cams, 10)
    xy_j, act = xy_j.reshape(-1, n_cams, 2), act.reshape(-1, n_cams)
    tau = outlier_threshold(significance)
    # Each round re-solves only the points whose cameras changed (the others' residuals stay as they
    # were); the terms of an inactive camera are 0 already, so the first round sums them unmasked.
    use = act
    X = solve_normal(np.moveaxis(_camera_sum(terms), -1, 0))                     # (p, 3)
    res, depth = _residuals(X, xy_j, extrinsics, focal)                        # (p, C, 2), (p, C)
    dist = _norm(res)
    n = _camera_count(use)
    comps_all, solved = _scaled_residuals(res, n), np.isfinite(X).all(axis=-1) & (n >= 2)
    sigma, counted = None, act
    for it in range(int(iterations) + 1):
        ok = use & solved[:, None] & (depth > 0)
        comps = np.compress(ok.ravel(), comps_all.reshape(-1, 2), axis=0)       # (m, 2): comps_all[ok], faster
        if comps.size == 0:
            break
        sigma, counted = max(_MAD_TO_SD * _median(comps.ravel()), 1e-3), ok
        if it == iterations:
            break
        with np.errstate(invalid="ignore"):
            agree = act & (dist <= tau * sigma)
        new_use = np.where((_camera_count(agree) >= 2)[:, None], agree, act)  # points without 2 agreeing: as they are
        redo = np.flatnonzero(_camera_count(new_use != use))
        if redo.size == 0:
            break                           # a fixed point: every later round would be this one
        use = new_use
        # A single point of several is solved as two: numpy's matmul of one row takes BLAS's gemv, other bits.
        pad = redo.size == 1 < len(X)
        rows = np.repeat(redo, 2) if pad else redo
        Xr = solve_normal(np.moveaxis(_camera_sum(terms[rows] * use[rows][..., None]), -1, 0))
        rr, dr = _residuals(Xr, xy_j[rows], extrinsics, focal)
        nr = _camera_count(use[rows])
        if pad:
            Xr, rr, dr, nr = Xr[:1], rr[:1], dr[:1], nr[:1]
        X[redo], res[redo], depth[redo], n[redo] = Xr, rr, dr, nr
        dist[redo] = _norm(rr)
        comps_all[redo], solved[redo] = _scaled_residuals(rr, nr), np.isfinite(Xr).all(axis=-1) & (nr >= 2)
    if sigma is None:
        return NoiseEstimate(float(fallback_px), float(fallback_mm_per_px), 0)
    mm_per_px = _median((depth / np.asarray(focal, dtype=float))[counted])
    return NoiseEstimate(sigma, mm_per_px, int(counted.sum()))


def _camera_sum(terms: NDArray[np.float64]) -> NDArray[np.float64]:
    """terms (p, C, k) summed over the cameras (p, k): in camera order, as ``terms.sum(axis=-2)``, with one
    add per camera instead of numpy's reduction over a short strided axis."""
    out = terms[:, 0].copy()
    for c in range(1, terms.shape[1]):
        out += terms[:, c]
    return out


def _norm(res: NDArray[np.float64]) -> NDArray[np.float64]:
    """|res| (...,) of residual vectors (..., 2), as ``np.linalg.norm(res, axis=-1)`` without its reduction."""
    return np.sqrt(res[..., 0] * res[..., 0] + res[..., 1] * res[..., 1])


def _camera_count(mask: NDArray[np.bool_]) -> NDArray[np.int64]:
    """mask (p, C) -> (p,): the cameras set per point, as ``mask.sum(axis=-1)`` (one add per camera)."""
    out = mask[:, 0].astype(np.int64)
    for c in range(1, mask.shape[1]):
        out += mask[:, c]
    return out


def _median(v: NDArray[np.float64]) -> float:
    """``np.median`` of v (m,) (overwritten), faster on a large array: its middle order statistics are
    taken among the values between the 0.48 and 0.52 quantiles of a sample of it, where those hold them
    (np.median otherwise, and where there is a NaN)."""
    n = v.size
    if n >= _MEDIAN_SAMPLED:
        sample = v[::16].copy()
        i_lo, i_hi = int(0.48 * sample.size), int(0.52 * sample.size)
        sample.partition((i_lo, i_hi))
        lo, hi = sample[i_lo], sample[i_hi]
        below, above = np.count_nonzero(v < lo), np.count_nonzero(v > hi)
        inside = v[(v >= lo) & (v <= hi)]
        k0, k1 = (n - 1) // 2, n // 2                                           # the same when n is odd
        if below <= k0 and k1 < below + inside.size and below + inside.size + above == n:
            inside.partition((k0 - below, k1 - below))
            a, b = inside[k0 - below], inside[k1 - below]
            return float(a if k0 == k1 else (a + b) / 2.0)                      # as np.median's mean of the two
    return float(np.median(v, overwrite_input=True))


def _scaled_residuals(res: NDArray[np.float64], n: NDArray[np.int64]) -> NDArray[np.float64]:
    """|residual components| (p, C, 2) of points solved over n (p,) cameras, scaled by sqrt(2n / (2n - 3))
    (2n residuals, 3 coordinates fitted; meaningful for n >= 2)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        dof = np.sqrt(2.0 * n / (2.0 * n - 3.0))
    return np.abs(res * dof[:, None, None])


def msac_node_cost(points: NDArray[np.float64], valid: NDArray[np.bool_], xy: NDArray[np.float64], active: NDArray[np.bool_], extrinsics: ArrayLike, focal: NDArray[np.float64],
                   noise: NoiseEstimate, tau: float) -> NDArray[np.float64]:
    """Node cost of each candidate (module docstring), mm.

    Parameters
    ----------
    points : ndarray, shape (n, n_joints, n_subsets, 3)
        Candidate points, mm.
    valid : ndarray of bool, shape (n, n_joints, n_subsets)
    xy : ndarray, shape (n, n_joints, n_cams, 2)
        The observations of those frames, normalised coordinates.
    active : ndarray of bool, shape (n, n_joints, n_cams)
    extrinsics : ndarray, shape (n_cams, 3, 4)
    focal : ndarray, shape (n_cams,)
    noise : NoiseEstimate
    tau : float
        :func:`outlier_threshold` of the significance.

    Returns
    -------
    ndarray, shape (n, n_joints, n_subsets)
        0 where invalid (those vertices are never chosen).
    """
    n_sub = points.shape[2]
    out = np.zeros(valid.shape)
    flat = out.reshape(-1, n_sub)                                                  # (n J, S)
    ok = np.asarray(valid, dtype=bool).reshape(-1, n_sub)
    k = np.float64(0.5 * noise.mm_per_px * noise.sigma_px)

    def score(rows: slice, r2: Iterator[tuple[int, NDArray[np.float32]]]) -> None:
        total = np.zeros((n_sub, rows.stop - rows.start), dtype=np.float32)
        for _, r in r2:             # in camera order: the float32 sum of the active cameras' r^2
            np.add(total, r, out=total)
        np.multiply(total.T, k, out=flat[rows], where=ok[rows])                # in float64; 0 where invalid

    # An inactive camera's cap is 0, so that it adds 0 (r^2 >= 0 or NaN, and fmin(NaN, 0) = 0).
    _in_chunks(score, np.asarray(active, dtype=bool), points, xy, extrinsics, focal, noise, tau)
    return out


def view_costs(points: NDArray[np.float64], valid: NDArray[np.bool_], xy: NDArray[np.float64], extrinsics: ArrayLike, focal: NDArray[np.float64], noise: NoiseEstimate,
               tau: float) -> NDArray[np.float32]:
    """Each candidate's truncated squared residual in each camera, min(r^2 / sigma^2, tau^2).

    As :func:`msac_node_cost` before the sum over the active cameras (which a
    caller can then take over any set of cameras: :mod:`qa.validation.camera_ablation`
    takes it over each rig's).

    Returns
    -------
    ndarray of float32, shape (n, n_joints, n_subsets, n_cams)
        tau^2 where the camera has no detection or the point is behind it; 0 where the candidate is invalid.
    """
    n_sub, n_cams = points.shape[2], len(focal)
    out = np.zeros(valid.shape + (n_cams,), dtype=np.float32)
    flat = out.reshape(-1, n_sub, n_cams)

    def score(rows: slice, r2: Iterator[tuple[int, NDArray[np.float32]]]) -> None:
        for c, r in r2:
            flat[rows, :, c] = r.T

    _in_chunks(score, None, points, xy, extrinsics, focal, noise, tau)
    out[~valid] = 0.0
    return out


def node_cost_of_views(views: NDArray[np.float32], cameras: NDArray[np.bool_],
                       noise: NoiseEstimate) -> NDArray[np.float64]:
    """:func:`msac_node_cost` from :func:`view_costs`, over any cameras per candidate: bit for bit the
    cost that :func:`msac_node_cost` gives with ``active`` = ``cameras`` (the same float32 sum in
    camera order, then the same float64 scale), so that the camera ablation's paths of a rig are
    the reconstruction's on that rig.

    Parameters
    ----------
    views : ndarray of float32, shape (..., n_candidates, n_cams)
        :func:`view_costs` (gathered per rig, as the ablation does).
    cameras : ndarray of bool, shape (..., n_cams)
        The cameras summed over per point (the active cameras of a rig); they broadcast over the
        candidates.
    noise : NoiseEstimate

    Returns
    -------
    ndarray, shape (..., n_candidates)
        mm; 0 where ``views`` is 0 on every camera (invalid candidates: :func:`view_costs` zeroes them).
    """
    views = np.asarray(views)
    cams = np.asarray(cameras, dtype=bool)[..., None, :]
    total = np.zeros(np.broadcast_shapes(views.shape[:-1], cams.shape[:-1]), dtype=np.float32)
    zero = np.float32(0.0)
    for c in range(views.shape[-1]):       # in camera order, as msac_node_cost (its inactive cameras add 0)
        np.add(total, np.where(cams[..., c], views[..., c], zero), out=total)
    return total * np.float64(0.5 * noise.mm_per_px * noise.sigma_px)


def _in_chunks(score: Callable[[slice, Iterator[tuple[int, NDArray[np.float32]]]], None], active: NDArray[np.bool_] | None,
               points: NDArray[np.float64], xy: NDArray[np.float64], extrinsics: ArrayLike, focal: NDArray[np.float64], noise: NoiseEstimate,
               tau: float) -> None:
    """Run ``score(rows, r2)`` over chunks of (frame, joint) rows (:data:`_CHUNK_BYTES`): ``rows`` the chunk's
    m rows, ``r2`` their :func:`_camera_scores` (S, m), capped at tau^2 where ``active``
    (n, J, C) (None: every camera) and at 0 elsewhere. Invalid candidates are scored too (callers mask them)."""
    n, n_joints, n_sub, _ = points.shape
    n_cams = len(focal)
    P = np.asarray(extrinsics, dtype=np.float32)
    R, t = P[:, :, :3].reshape(-1, 3), P[:, :, 3].reshape(-1, 1)                  # (3C, 3), (3C, 1)
    scale = np.asarray(focal, dtype=np.float32) ** 2 / np.float32(noise.sigma_px ** 2)
    tau2 = np.float32(tau * tau)
    pts = points.reshape(-1, n_sub, 3)                                             # (n J, S, 3)
    obs = np.ascontiguousarray(np.asarray(xy, dtype=np.float32).reshape(-1, n_cams, 2).transpose(1, 2, 0))   # (C, 2, n J)
    cap = np.full((n_cams, n * n_joints), tau2) if active is None else \
        np.where(np.ascontiguousarray(active.reshape(-1, n_cams).T), tau2, np.float32(0.0))             # (C, n J)
    step = max(1, _CHUNK_BYTES // (12 * n_cams * n_sub))                         # rows per chunk
    X = np.empty(3 * n_sub * step, dtype=np.float32)
    proj = np.empty(3 * n_cams * n_sub * step, dtype=np.float32)
    zeros = np.zeros(n_sub * step, dtype=np.float32)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for r0 in range(0, n * n_joints, step):
            rows = slice(r0, min(r0 + step, n * n_joints))
            m = rows.stop - rows.start
            Xc = X[:3 * n_sub * m].reshape(3, n_sub, m)
            np.copyto(Xc, pts[rows].transpose(2, 1, 0), casting="same_kind")      # (3, S, m); NaN where invalid
            score(rows, _camera_scores(Xc.reshape(3, -1), obs[:, :, rows], R, t, scale, cap[:, rows],
                                       proj[:3 * n_cams * n_sub * m].reshape(3 * n_cams, n_sub, m), zeros[:n_sub * m]))


def _camera_scores(X: NDArray[np.float32], obs: NDArray[np.float32], R: NDArray[np.float32], t: NDArray[np.float32], scale: NDArray[np.float32],
                   cap: NDArray[np.float32], proj: NDArray[np.float32], zeros: NDArray[np.float32]) -> Iterator[tuple[int, NDArray[np.float32]]]:
    """(camera, min(r^2 / sigma^2, cap) (S, m)) for each camera, float32, of the candidates X (3, S m) of
    m rows (the row axis last, so that the row's observations obs (C, 2, m) and caps (C, m) broadcast
    along contiguous axes); ``proj`` (3C, S, m) is the work space (each r^2 a view of it), ``zeros`` (S m,)
    (numpy's min and max against a scalar are not vectorised)."""
    flat = proj.reshape(len(proj), -1)
    np.matmul(R, X, out=flat)                   # camera coordinates, one contiguous row per axis and camera
    flat += t
    zero = zeros.reshape(proj.shape[1:])
    for c in range(len(scale)):
        dx, dy, z = proj[3 * c], proj[3 * c + 1], proj[3 * c + 2]
        # Behind the camera (z <= 0) the residual is not finite (the rule of .residuals), so the cap below.
        residual_in_place(dx, dy, z, obs[c, 0], obs[c, 1], zeros=zero, reciprocal=True)
        np.multiply(dx, dx, out=dx)
        np.multiply(dy, dy, out=dy)
        np.add(dx, dy, out=dx)
        np.multiply(dx, scale[c], out=dx)
        np.fmin(dx, cap[c], out=dx)             # NaN (unseen, degenerate, behind) -> the cap
        yield c, dx


def consensus(points: NDArray[np.float64], xy: NDArray[np.float64], seen: NDArray[np.bool_], extrinsics: ArrayLike, focal: NDArray[np.float64], noise: NoiseEstimate,
              tau: float, *, fallback: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """The cameras that agree with each chosen point: seen, and within tau sigma of it.

    Parameters
    ----------
    points : ndarray, shape (n_frames, n_joints, 3)
        Chosen points, mm; NaN where none.
    xy : ndarray, shape (n_frames, n_joints, n_cams, 2)
    seen : ndarray of bool, shape (n_frames, n_joints, n_cams)
        Cameras with a detection (dropped ones included: one that agrees is taken back).
    extrinsics, focal, noise, tau
        As :func:`msac_node_cost`.
    fallback : ndarray of bool, shape (n_frames, n_joints, n_cams)
        The chosen subsets: kept where fewer than two cameras agree.

    Returns
    -------
    ndarray of bool, shape (n_frames, n_joints, n_cams)
    """
    xy_j = np.asarray(xy, dtype=float)
    det = np.asarray(seen, dtype=bool)
    finite = np.isfinite(points)
    res, _ = _residuals(np.where(finite, points, 0.0), xy_j, extrinsics, focal)
    with np.errstate(invalid="ignore"):     # behind a camera: not finite, so never within tau sigma
        agree = det & (_norm(res) <= tau * noise.sigma_px)
    n_agree = _camera_count(agree.reshape(-1, agree.shape[-1])).reshape(agree.shape[:-1])
    ok = finite[..., 0] & finite[..., 1] & finite[..., 2] & (n_agree >= 2)
    return np.where(ok[..., None], agree, fallback)
