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
from dataclasses import dataclass

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.reconstruction.triangulation import normal_terms, solve_normal

_MAD_TO_SD = 1.482602218505602      # 1 / Phi^-1(3/4): MAD -> SD of a Gaussian
_CHUNK = 64                         # frames of candidates scored together (bounds memory, stays in cache)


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

    points (..., 3) against observations xy_j (..., C, 2) -> residuals (..., C, 2), depth (..., C).
    """
    P = np.asarray(extrinsics, dtype=float)
    cam = (points.reshape(-1, 3) @ P[:, :, :3].reshape(-1, 3).T + P[:, :, 3].reshape(-1)).reshape(
        points.shape[:-1] + P.shape[:1] + (3,))                                          # (..., C, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        res = (cam[..., :2] / cam[..., 2:3] - xy_j) * np.asarray(focal, dtype=float)[:, None]
    return res, cam[..., 2]


def estimate_noise(xy: NDArray[np.float64], confidence: NDArray[np.float64], active: NDArray[np.bool_], extrinsics: ArrayLike, focal: NDArray[np.float64], *,
                   significance: float = 0.001, iterations: int = 3, fallback_px: float = 2.0,
                   fallback_mm_per_px: float = 3.0) -> NoiseEstimate:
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

    Returns
    -------
    NoiseEstimate
    """
    xy_j = np.asarray(xy, dtype=float)                                          # (F, J, C, 2)
    act = np.asarray(active, dtype=bool) & np.isfinite(xy_j).all(axis=-1)
    conf = np.asarray(confidence, dtype=float)
    terms = normal_terms(xy_j, np.where(act, conf, 0.0), extrinsics)           # (F, J, C, 10)
    tau = outlier_threshold(significance)
    use = act
    sigma = None
    for _ in range(int(iterations) + 1):
        X = solve_normal(np.moveaxis((terms * use[..., None]).sum(axis=-2), -1, 0))   # (F, J, 3)
        res, depth = _residuals(X, xy_j, extrinsics, focal)
        n = np.asarray(use.sum(axis=-1))                                        # (F, J)
        with np.errstate(divide="ignore", invalid="ignore"):
            dof = np.sqrt(2.0 * n / (2.0 * n - 3.0))                            # n >= 2: 2n residuals, 3 fitted
        ok = use & (n >= 2)[..., None] & np.asarray(np.isfinite(X).all(axis=-1))[..., None] & (depth > 0)
        comps = np.abs(res * dof[..., None, None])[ok]                          # (m, 2)
        if comps.size == 0:
            break
        sigma, counted = max(_MAD_TO_SD * float(np.median(comps)), 1e-3), ok
        with np.errstate(invalid="ignore"):
            agree = act & (np.linalg.norm(res, axis=-1) <= tau * sigma)
        use = np.where((agree.sum(axis=-1) >= 2)[..., None], agree, act)        # points without 2 agreeing: as they are
    if sigma is None:
        return NoiseEstimate(float(fallback_px), float(fallback_mm_per_px), 0)
    mm_per_px = float(np.median((depth / np.asarray(focal, dtype=float))[counted]))
    return NoiseEstimate(sigma, mm_per_px, int(counted.sum()))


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
    n, n_joints, n_sub, _ = points.shape
    out = np.zeros(valid.shape)

    def score(sl: slice, X: NDArray[np.float32], obs: NDArray[np.float32], scale: NDArray[np.float32], cap: np.float32) -> None:
        act = active[sl].reshape(-1, len(focal))                                       # (f J, C)
        total = np.zeros((obs.shape[0], n_sub), dtype=np.float32)
        for c, r2 in _camera_scores(X, obs, extrinsics, scale, cap, n_sub):
            total += np.where(act[:, c:c + 1], r2, np.float32(0.0))
        out[sl] = total.reshape(sl.stop - sl.start, n_joints, n_sub)

    _in_chunks(score, points, valid, xy, focal, noise, tau)
    out[~valid] = 0.0
    return (0.5 * noise.mm_per_px * noise.sigma_px) * out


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
    n, n_joints, n_sub, _ = points.shape
    out = np.zeros(valid.shape + (len(focal),), dtype=np.float32)

    def score(sl: slice, X: NDArray[np.float32], obs: NDArray[np.float32], scale: NDArray[np.float32], cap: np.float32) -> None:
        for c, r2 in _camera_scores(X, obs, extrinsics, scale, cap, n_sub):
            out[sl, ..., c] = r2.reshape(sl.stop - sl.start, n_joints, n_sub)

    _in_chunks(score, points, valid, xy, focal, noise, tau)
    out[~valid] = 0.0
    return out


def _camera_scores(X: NDArray[np.float32], obs: NDArray[np.float32], extrinsics: ArrayLike, scale: NDArray[np.float32],
                   cap: np.float32, n_sub: int) -> Iterator[tuple[int, NDArray[np.float32]]]:
    """(camera, truncated r^2 (f J, S)) for each camera: float32, one contiguous array per camera."""
    P = np.asarray(extrinsics, dtype=np.float32)
    for c in range(len(P)):
        cam = (X @ P[c, :, :3].T + P[c, :, 3]).reshape(-1, n_sub, 3)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_z = 1.0 / cam[..., 2]
            dx = cam[..., 0] * inv_z - obs[:, :, c, 0]
            dy = cam[..., 1] * inv_z - obs[:, :, c, 1]
        r2 = np.fmin((dx * dx + dy * dy) * scale[c], cap)     # NaN (unseen, degenerate) -> the cap
        r2[cam[..., 2] <= 0] = cap                             # behind the camera: no agreement
        yield c, r2


def _in_chunks(score: Callable[[slice, NDArray[np.float32], NDArray[np.float32], NDArray[np.float32], np.float32], None],
               points: NDArray[np.float64], valid: NDArray[np.bool_], xy: NDArray[np.float64], focal: NDArray[np.float64],
               noise: NoiseEstimate, tau: float) -> None:
    """Run ``score(sl, X, obs, scale, cap)`` over chunks of frames (small enough to stay in cache)."""
    n = points.shape[0]
    scale = np.asarray(focal, dtype=np.float32) ** 2 / np.float32(noise.sigma_px ** 2)
    cap = np.float32(tau * tau)
    for c0 in range(0, n, _CHUNK):
        sl = slice(c0, min(c0 + _CHUNK, n))
        X = np.where(valid[sl][..., None], points[sl], 0.0).astype(np.float32).reshape(-1, 3)
        obs = xy[sl].astype(np.float32).reshape(-1, 1, len(focal), 2)                   # (f J, 1, C, 2)
        score(sl, X, obs, scale, cap)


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
    res, depth = _residuals(np.where(np.isfinite(points), points, 0.0), xy_j, extrinsics, focal)
    with np.errstate(invalid="ignore"):
        agree = det & (np.linalg.norm(res, axis=-1) <= tau * noise.sigma_px) & (depth > 0)
    ok = np.isfinite(points).all(axis=-1) & (agree.sum(axis=-1) >= 2)
    return np.where(ok[..., None], agree, fallback)
