"""Extrinsics refined from the people in view: a bundle adjustment over trials' 2D keypoints.

The rig's cameras and every joint of every frame (a free 3D point) are
adjusted together to the detections, starting from the calibration and the
reconstruction of each trial. Each trial's residuals are divided by its own
detector noise (:func:`~sportspose.pipeline.reconstruction.path_cost.estimate_noise`,
as the reconstruction estimates it), and a robust loss of those whitened
residuals (Cauchy at :data:`F_SCALE` sigma by default) keeps the detector's
strays (a swapped limb, the other person) from pulling the cameras. That
first noise estimate is inflated by the calibration's own error, so each
trial's noise is estimated again from its residuals to the refined rig and
the adjustment rerun on it (:data:`NOISE_ROUNDS` times).

People fill a small part of each view, so a camera turned by an angle a
and one moved sideways by a x its distance to them see nearly the same
pixels: the keypoints pin the sum of the two well and their split poorly, and
a detector's constant offsets per camera and joint (9 px in the synthetic
lab, fitted to OpenPose) are absorbed there. A pose prior holds that split:
each camera's turn and centre move from the calibration refined are costed
as Gaussian, SD :data:`PRIOR_DEG` (0.25 deg) and :data:`PRIOR_MM` (10 mm)
by default; the keypoints outweigh it wherever they do pin a change (a
camera bumped by 1 deg is recovered to < 0.1 deg). ``prior=None`` is the
plain adjustment, its gauge held by one camera's pose and one translation
coordinate of another (the scale).

The adjustment is Levenberg-Marquardt on the normal equations with the points
eliminated (Schur complement: a 3 x 3 block per point, so a step costs one
dense solve in the cameras' parameters), the robust loss by iterative
re-weighting. Nothing in the footage fixes the world frame or the scale
(the prior holds them only softly); so the result is mapped back into the original calibration's gauge by
the similarity (rotation, translation, scale; Umeyama 1991) that best aligns
the refined camera centres to the original ones: the world frame and the
scale stay the original's (the marker system's, for QA), and what the
alignment absorbed is reported.

Intrinsics are held by default. ``intrinsics="free"`` frees each camera's
focal lengths, principal point and first two radial coefficients (k1, k2);
a warning names a camera whose detections cannot pin them (a standard error
of the focal length above 1 %, of the principal point above 1 % of the image,
or detections covering less than a quarter of the image).
"""
import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal, TypeAlias

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import csr_matrix

from sportspose.pipeline.calibration.bundle_adjust import robust_loss
from sportspose.pipeline.camera import projection
from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.camera.model import Camera
from sportspose.pipeline.camera.rotation import (matrix_to_rodrigues, rodrigues_to_matrix, rodrigues_with_jacobian,
                                                  rotation_angle_deg)
from sportspose.protocols.errors import InputError, check_choice

if TYPE_CHECKING:
    from sportspose.pipeline.reconstruction.params import ReconstructionParams

_F = NDArray[np.float64]
_I = NDArray[np.intp]
Intrinsics = Literal["held", "free"]
RobustLoss = Literal["cauchy", "huber", "soft_l1", "linear"]
INTRINSICS: tuple[Intrinsics, ...] = ("held", "free")
LOSSES: tuple[RobustLoss, ...] = ("cauchy", "huber", "soft_l1", "linear")
RefineTrial: TypeAlias = "tuple[str, NDArray[np.float64], Sequence[str]]"
"""A trial to refine on: name, keypoints (n_frames, n_cams, 17, 3) and their camera names."""

F_SCALE = 2.0               # whitened residual (in sigma) where the robust loss turns from quadratic
MIN_TRIAL_POINTS = 20       # joint-frames seen by two cameras a trial needs to take part
MIN_CAMERA_POINTS = 12      # joint-frames a camera must see (with another camera) to be refined
MAX_ITERATIONS = 100
NOISE_ROUNDS = 2            # re-estimations of each trial's noise from the refined rig's residuals
_MAD_TO_SD = 1.482602218505602
# The pose prior: SD of each camera's turn (deg) and centre move (mm) from the calibration refined.
PRIOR_DEG = 0.25
PRIOR_MM = 10.0
# Free intrinsics: columns after the 6 of the pose (fx, fy, cx, cy, k1, k2).
_N_POSE = 6
_N_FREE_INTRINSICS = 6
# Warnings of free intrinsics the keypoints cannot pin.
_FOCAL_SE = 0.01
_CENTRE_SE = 0.01
_MIN_COVERAGE = 0.25


@dataclass(frozen=True)
class Similarity:
    """x -> scale R x + translation (mm), the map from the adjustment's gauge into the original's."""

    rotation: _F
    translation: _F
    scale: float

    @property
    def angle_deg(self) -> float:
        return float(rotation_angle_deg(self.rotation))

    def apply(self, points: ArrayLike) -> _F:
        """Points (..., 3) mapped, mm."""
        return self.scale * np.asarray(points, dtype=float) @ self.rotation.T + self.translation


def umeyama(source: ArrayLike, target: ArrayLike) -> Similarity:
    """The similarity that best maps ``source`` onto ``target`` in least squares (Umeyama 1991).

    Parameters
    ----------
    source, target : ndarray, shape (n, 3)
        Corresponding points, n >= 3, not all on one line.

    Returns
    -------
    Similarity
        ``target ~ scale R source + translation``.
    """
    src, dst = np.asarray(source, dtype=float), np.asarray(target, dtype=float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"source has shape {src.shape} and target {dst.shape} but expected two (n, 3)")
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    var = float(np.mean(np.sum(a * a, axis=1)))
    U, d, Vt = np.linalg.svd(b.T @ a / len(src))
    if src.shape[0] < 3 or var <= 0 or d[1] <= 1e-9 * d[0]:
        raise InputError(f"{src.shape[0]} camera centres on one line or point: the gauge (rotation about them) "
                         "is not fixed by aligning them; the refine needs three cameras not on a line")
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U) * np.linalg.det(Vt))])
    R = U @ S @ Vt
    scale = float(np.sum(d * np.diag(S)) / var)
    return Similarity(R, md - scale * R @ ms, scale)


@dataclass(frozen=True)
class AdjustInfo:
    """How the adjustment ended; costs are the robust cost of the whitened residuals."""

    success: bool
    message: str
    n_iterations: int
    initial_cost: float
    cost: float


@dataclass(frozen=True, eq=False)
class Refinement:
    """A refined rig and what the refine did.

    Attributes
    ----------
    cameras : CameraGroup
        The refined calibration, in the original's order, gauge and metadata.
    original : CameraGroup
    alignment : Similarity
        From the adjustment's gauge into the original's (what it absorbed).
    rotation_change_deg, centre_change_mm : ndarray, shape (n_cams,)
        Per camera, refined against original; 0 for cameras kept fixed.
    refined : tuple of str
        Cameras whose parameters were adjusted.
    fixed : tuple of str
        Cameras kept as they were (in no trial, or seen too little).
    trials : tuple of str
        Trials the adjustment used.
    noise_px : dict
        Each used trial's detector noise, px (the residuals' scale).
    n_observations, n_points : int
    median_before_px, median_after_px : float
        In-sample median reprojection error (the length of the residual), px.
    info : AdjustInfo
    warnings : tuple of str
        Findings to tell the user (trials left out, cameras kept fixed, intrinsics not pinned).
    points : ndarray, shape (n_points, 3)
        The adjusted joints in the original gauge, mm.
    """

    cameras: CameraGroup
    original: CameraGroup
    alignment: Similarity
    rotation_change_deg: _F
    centre_change_mm: _F
    refined: tuple[str, ...]
    fixed: tuple[str, ...]
    trials: tuple[str, ...]
    noise_px: dict[str, float]
    n_observations: int
    n_points: int
    median_before_px: float
    median_after_px: float
    info: AdjustInfo
    warnings: tuple[str, ...] = field(default_factory=tuple)
    points: _F = field(default_factory=lambda: np.zeros((0, 3)))


@dataclass(frozen=True, eq=False)
class _Problem:
    """The observations, sorted by camera: camera c's are rows ``starts[c]:starts[c + 1]``."""

    observed: _F          # (n, 2) px
    obs_cam: _I           # (n,)
    obs_point: _I         # (n,)
    whiten: _F            # (n,) 1 / sigma of the observation's trial
    starts: _I            # (n_cams + 1,)
    n_points: int


def _cam_vectors(cameras: Sequence[Camera]) -> _F:
    """Per camera rvec, t (mm), fx, fy, cx, cy, k1, k2: shape (n_cams, 12)."""
    return np.array([np.concatenate([c.rotation, c.translation, c.focal, c.principal_point, c.distortion[:2]])
                     for c in cameras])


def _cameras_of(vectors: _F, cameras: Sequence[Camera]) -> list[Camera]:
    out = []
    for v, c in zip(vectors, cameras):
        K = c.matrix.copy()
        K[0, 0], K[1, 1], K[0, 2], K[1, 2] = v[6:10]
        dist = c.distortion.copy()
        dist[:2] = v[10:12]
        out.append(c.replace(rotation=v[:3], translation=v[3:6], matrix=K, distortion=dist))
    return out


def _project(v: _F, cam: Camera, X: _F, jacobian: bool) -> tuple[_F, _F, _F | None, _F | None]:
    """Pixels (n, 2), depth (n,), d pixel / d camera columns (n, 2, 12) and / d point (n, 2, 3) of one camera."""
    dist = cam.distortion.copy()
    dist[:2] = v[10:12]
    if not jacobian:
        R = rodrigues_to_matrix(v[:3])
        Xc = X @ R.T + v[3:6]
        return projection.project(Xc, v[6:8], v[8:10], dist, fisheye=cam.fisheye), Xc[:, 2], None, None
    R1, dR1 = rodrigues_with_jacobian(v[None, :3])
    R, dR = R1[0], dR1[0]                                                  # (3, 3), (3, 3, 3)
    Xc = X @ R.T + v[3:6]
    proj = projection.project_jacobian(Xc, v[6:8], v[8:10], dist, fisheye=cam.fisheye)
    A = proj.d_points                                                      # (n, 2, 3) d pixel / d Xc
    Jc = np.zeros((X.shape[0], 2, 12))
    dRX = (X @ dR.reshape(9, 3).T).reshape(-1, 3, 3)                       # (n, k, b): dR_k X
    Jc[:, :, 0:3] = A @ dRX.transpose(0, 2, 1)
    Jc[:, :, 3:6] = A
    Jc[:, 0, 6], Jc[:, 1, 7] = proj.d_focal[:, 0], proj.d_focal[:, 1]
    Jc[:, 0, 8] = Jc[:, 1, 9] = 1.0
    Jc[:, :, 10:12] = proj.d_coefficients[:, :, :2]
    return proj.pixels, Xc[:, 2], Jc, A @ R


def _residuals(vectors: _F, cameras: Sequence[Camera], points: _F, prob: _Problem) -> tuple[_F, _F]:
    """Whitened residuals (n, 2) and depths (n,)."""
    res, depth = np.empty_like(prob.observed), np.empty(prob.observed.shape[0])
    for c, cam in enumerate(cameras):
        rows = slice(prob.starts[c], prob.starts[c + 1])
        px, depth[rows], _, _ = _project(vectors[c], cam, points[prob.obs_point[rows]], False)
        res[rows] = px - prob.observed[rows]
    return res * prob.whiten[:, None], depth


def _cost(res: _F, depth: _F, loss: RobustLoss, f_scale: float) -> float:
    if not (np.all(depth > 0) and np.all(np.isfinite(res))):
        return np.inf
    s = np.sum(res * res, axis=1) / f_scale ** 2
    return float(0.5 * f_scale ** 2 * robust_loss(s, loss)[0].sum())


def _prior(vec: _F, vec0: _F, prior: tuple[float, float] | None, jacobian: bool) -> tuple[float, _F | None, _F | None]:
    """The pose prior: each camera's rotation (rad / sigma) and centre (mm / sigma) change against the original.

    Returns its cost and, with ``jacobian``, its residuals (n_cams, 6) and their derivatives by the
    pose columns (n_cams, 6, 6).
    """
    if prior is None:
        return 0.0, None, None
    s_rot, s_c = np.radians(prior[0]), prior[1]
    R, dR = rodrigues_with_jacobian(vec[:, :3])
    R0 = rodrigues_to_matrix(vec0[:, :3])
    C = -np.einsum("nji,nj->ni", R, vec[:, 3:6])
    C0 = -np.einsum("nji,nj->ni", R0, vec0[:, 3:6])
    r = np.concatenate([(vec[:, :3] - vec0[:, :3]) / s_rot, (C - C0) / s_c], axis=1)
    cost = 0.5 * float(np.sum(r * r))
    if not jacobian:
        return cost, None, None
    J = np.zeros((vec.shape[0], 6, 6))
    J[:, :3, :3] = np.eye(3) / s_rot
    J[:, 3:, :3] = -np.einsum("nkji,nj->nik", dR, vec[:, 3:6]) / s_c      # d(-R^T t)/d rvec_k
    J[:, 3:, 3:] = -np.transpose(R, (0, 2, 1)) / s_c
    return cost, r, J


def adjust(cameras: Sequence[Camera], points: ArrayLike, prob: _Problem, *, free: NDArray[np.bool_],
           loss: RobustLoss = "cauchy", f_scale: float = F_SCALE, max_iterations: int = MAX_ITERATIONS,
           ftol: float = 1e-6, prior: tuple[float, float] | None = None,
           anchor: Sequence[Camera] | None = None) -> tuple[list[Camera], _F, AdjustInfo, _F]:
    """Levenberg-Marquardt over cameras and points, points eliminated (Schur complement).

    Parameters
    ----------
    cameras : sequence of Camera
    points : ndarray, shape (n_points, 3)
        Initial joints, mm.
    prob : _Problem
    free : ndarray of bool, shape (n_cams, 12)
        Camera columns adjusted (rvec, t, fx, fy, cx, cy, k1, k2).
    loss, f_scale : str, float
        Robust loss of the whitened residual length and where it turns from quadratic.
    max_iterations : int
    ftol : float
        Stop when the cost falls by less than this fraction in one iteration (or 10 ftol over 5).
    prior : (float, float), optional
        SD of each camera's turn (deg) and centre move (mm) from ``anchor``: a Gaussian prior added
        to the cost (:func:`_prior`).
    anchor : sequence of Camera, optional
        The cameras the prior holds to (default ``cameras`` as given).

    Returns
    -------
    cameras : list of Camera
    points : ndarray, shape (n_points, 3)
    info : AdjustInfo
    covariance : ndarray, shape (n_cams, 12, 12)
        Each camera's block of the inverse reduced (Schur) system at the end, in
        whitened units (NaN-free; zero for held columns): the standard errors of
        its parameters.
    """
    vec = _cam_vectors(cameras)
    vec0 = vec if anchor is None else _cam_vectors(anchor)
    X = np.array(points, dtype=float)
    n_cams, P, n = len(cameras), prob.n_points, prob.observed.shape[0]
    cols = np.flatnonzero(free.any(axis=0))
    k = cols.size
    held = ~free[:, cols]                                                  # (C, k)
    by_point = csr_matrix((np.ones(n), (prob.obs_point, np.arange(n))), shape=(P, n))
    by_pair = csr_matrix((np.ones(n), (prob.obs_point * n_cams + prob.obs_cam, np.arange(n))), shape=(P * n_cams, n))
    res, depth = _residuals(vec, cameras, X, prob)
    cost = initial = _cost(res, depth, loss, f_scale) + _prior(vec, vec0, prior, False)[0]
    if not np.isfinite(cost):
        raise InputError("a joint of the initial reconstruction lies behind a camera that sees it, or a residual "
                         "is not finite: the calibration does not fit the trials enough to refine it")
    lam, it, success, message = 1e-3, 0, False, "maximum number of iterations reached"
    history = [cost]
    S = np.zeros((n_cams * k, n_cams * k))
    for it in range(1, max_iterations + 1):  # noqa: B007 (read after the loop)
        Jc, Jp = np.empty((n, 2, k)), np.empty((n, 2, 3))
        for c, cam in enumerate(cameras):
            rows = slice(prob.starts[c], prob.starts[c + 1])
            _, _, jc, jp = _project(vec[c], cam, X[prob.obs_point[rows]], True)
            assert jc is not None and jp is not None
            Jc[rows], Jp[rows] = jc[:, :, cols] * ~held[c], jp
        root_w = np.sqrt(robust_loss(np.sum(res * res, axis=1) / f_scale ** 2, loss)[1]) * prob.whiten
        Jc *= root_w[:, None, None]
        Jp *= root_w[:, None, None]
        rw = res * (root_w / prob.whiten)[:, None]                         # whitened and re-weighted
        Hpp = (by_point @ _outer(Jp, Jp).reshape(n, 9)).reshape(P, 3, 3)
        gp = by_point @ (Jp[:, 0] * rw[:, :1] + Jp[:, 1] * rw[:, 1:])
        Hcp = (by_pair @ _outer(Jc, Jp).reshape(n, 3 * k)).reshape(P, n_cams, k, 3)
        Hcc, gc = np.zeros((n_cams, k, k)), np.zeros((n_cams, k))
        for c in range(n_cams):  # cameras are few; each block sums that camera's observations
            rows = slice(prob.starts[c], prob.starts[c + 1])
            Jm = Jc[rows].reshape(-1, k)
            Hcc[c], gc[c] = Jm.T @ Jm, Jm.T @ rw[rows].ravel()
        _, r_prior, J_prior = _prior(vec, vec0, prior, True)
        if r_prior is not None and J_prior is not None:
            Jq = J_prior * ~held[:, None, :_N_POSE]
            Hcc[:, :_N_POSE, :_N_POSE] += np.transpose(Jq, (0, 2, 1)) @ Jq
            gc[:, :_N_POSE] += np.einsum("nri,nr->ni", Jq, r_prior)
        diag_c = np.einsum("cii->ci", Hcc).copy()
        diag_c[held] = 1.0
        diag_p = np.einsum("pii->pi", Hpp).copy()
        while True:
            Bi = np.linalg.inv(Hpp + lam * diag_p[:, :, None] * np.eye(3) + 1e-12 * np.eye(3))   # (P, 3, 3)
            HB = Hcp @ Bi[:, None]                                         # Hcp Hpp^-1, (P, C, k, 3)
            A = np.zeros((n_cams, k, n_cams, k))
            A[np.arange(n_cams), :, np.arange(n_cams), :] = Hcc + (lam * diag_c + held)[:, :, None] * np.eye(k)
            S = A.reshape(n_cams * k, -1) - HB.transpose(1, 2, 0, 3).reshape(n_cams * k, -1) @ \
                Hcp.transpose(1, 2, 0, 3).reshape(n_cams * k, -1).T
            rhs = -gc.ravel() + (HB.transpose(1, 2, 0, 3).reshape(n_cams * k, -1) @ gp.ravel())
            try:
                dc = np.linalg.solve(S, rhs).reshape(n_cams, k)
            except np.linalg.LinAlgError:
                dc = np.full((n_cams, k), np.nan)
            dc[held] = 0.0
            hd = (Hcp.transpose(0, 3, 1, 2).reshape(P, 3, -1) @ dc.ravel())    # Hpc dc, (P, 3)
            dp = -(Bi @ (gp + hd)[:, :, None])[:, :, 0]
            new_vec = vec.copy()
            new_vec[:, cols] += dc
            new_X = X + dp
            new_res, new_depth = _residuals(new_vec, cameras, new_X, prob) if np.isfinite(dc).all() \
                else (res, np.zeros_like(depth))
            new_cost = _cost(new_res, new_depth, loss, f_scale) + _prior(new_vec, vec0, prior, False)[0]
            if new_cost <= cost:
                break
            lam *= 10
            if lam > 1e10:
                break
        if lam > 1e10:
            message, success = "no step lowers the cost (converged)", True
            break
        drop = (cost - new_cost) / max(cost, 1e-300)
        vec, X, res, depth, cost = new_vec, new_X, new_res, new_depth, new_cost
        lam = max(lam / 10, 1e-9)
        history.append(cost)
        if drop < ftol:
            message, success = f"relative cost reduction {drop:.1e} below {ftol:g}", True
            break
        # The re-weighting crawls (a few detections at a time crossing the loss's knee): by less than
        # 10 ftol over 5 steps is converged too.
        if len(history) > 5 and (history[-6] - cost) / max(cost, 1e-300) < 10 * ftol:
            message, success = f"relative cost reduction below {10 * ftol:g} over 5 iterations", True
            break
    covariance = _camera_covariance(S, n_cams, k, cols, held)
    return _cameras_of(vec, cameras), X, AdjustInfo(success, message, it, float(initial), float(cost)), covariance


def _outer(a: _F, b: _F) -> _F:
    """Sum over the two residual rows of a^T b: (n, 2, i), (n, 2, j) -> (n, i, j)."""
    return a[:, 0, :, None] * b[:, 0, None, :] + a[:, 1, :, None] * b[:, 1, None, :]


def _camera_covariance(S: _F, n_cams: int, k: int, cols: _I, held: NDArray[np.bool_]) -> _F:
    """Each camera's block of pinv(S) in the 12 camera columns (the gauge's null directions take no share)."""
    keep = ~held.ravel()
    cov = np.zeros((n_cams * k, n_cams * k))
    if keep.any():
        sub = S[np.ix_(keep, keep)]
        cov[np.ix_(keep, keep)] = np.linalg.pinv(sub, rcond=1e-10, hermitian=True)
    blocks = cov.reshape(n_cams, k, n_cams, k)[np.arange(n_cams), :, np.arange(n_cams), :]
    out = np.zeros((n_cams, 12, 12))
    out[:, cols[:, None], cols[None, :]] = blocks
    return out


@dataclass(frozen=True, eq=False)
class _Observations:
    """The trials' detections as the adjustment takes them (over the rig's cameras)."""

    observed: _F
    obs_cam: _I
    obs_point: _I
    whiten: _F
    obs_trial: _I
    points: _F
    noise: dict[str, float]
    trials: tuple[str, ...]
    warnings: tuple[str, ...]


def gather(group: CameraGroup, trials: Sequence[RefineTrial], *, fps: float, min_confidence: float = 0.0,
           params: "ReconstructionParams | None" = None) -> _Observations:
    """Each trial reconstructed (the default method: its noise and the initial joints), its detections gathered.

    A joint-frame takes part when the reconstruction placed it (before
    smoothing) and at least two cameras saw it with confidence above
    ``min_confidence``; a trial with fewer than :data:`MIN_TRIAL_POINTS` such
    joint-frames is left out, and named.
    """
    from sportspose.pipeline.reconstruction.reconstruct import ReconstructionParams, reconstruct_trial

    observed, obs_cam, obs_point, whiten, pts, obs_trial = [], [], [], [], [], []
    noise: dict[str, float] = {}
    used: list[str] = []
    warnings: list[str] = []
    n_points = 0
    rparams = params or ReconstructionParams()
    for name, keypoints, names in trials:
        kp = np.asarray(keypoints, dtype=float)
        sub = group.subset(names, source=name)
        rec = reconstruct_trial(kp, sub, fps=fps, params=rparams, source=name)
        per = np.ascontiguousarray(kp.transpose(0, 2, 1, 3))              # (F, J, C, 3)
        with np.errstate(invalid="ignore"):
            seen = np.isfinite(per[..., :2]).all(axis=-1) & (per[..., 2] > min_confidence)
        placed = np.isfinite(rec.unsmoothed).all(axis=-1)
        good = placed & (seen.sum(axis=-1) >= 2)                           # (F, J)
        n_good = int(good.sum())
        if n_good < MIN_TRIAL_POINTS:
            warnings.append(f"trial {name}: {n_good} joint-frames seen by two cameras and reconstructed, but the "
                            f"refine needs at least {MIN_TRIAL_POINTS}: left out")
            continue
        sigma = rec.noise.sigma_px if rec.noise is not None and rec.noise.n_residuals else 2.0
        f_idx, j_idx = np.nonzero(good)
        point_id = np.full(good.shape, -1)
        point_id[f_idx, j_idx] = n_points + np.arange(n_good)
        obs = seen & good[..., None]
        f_o, j_o, c_o = np.nonzero(obs)
        cam_index = np.array([group.names.index(n) for n in names])
        observed.append(per[f_o, j_o, c_o, :2])
        obs_cam.append(cam_index[c_o])
        obs_point.append(point_id[f_o, j_o])
        whiten.append(np.full(f_o.size, 1.0 / sigma))
        obs_trial.append(np.full(f_o.size, len(used)))
        pts.append(rec.unsmoothed[f_idx, j_idx])
        noise[name] = float(sigma)
        used.append(name)
        n_points += n_good
    if not used:
        raise InputError("no trial has enough joints seen by two cameras to refine the calibration on"
                         + (f" ({'; '.join(warnings)})" if warnings else ""))
    return _Observations(np.concatenate(observed), np.concatenate(obs_cam).astype(np.intp),
                         np.concatenate(obs_point).astype(np.intp), np.concatenate(whiten),
                         np.concatenate(obs_trial).astype(np.intp), np.concatenate(pts),
                         noise, tuple(used), tuple(warnings))


def refine_extrinsics(group: CameraGroup, trials: Sequence[RefineTrial], *, fps: float,
                      intrinsics: Intrinsics = "held", loss: RobustLoss = "cauchy", f_scale: float = F_SCALE,
                      min_confidence: float = 0.0, max_iterations: int = MAX_ITERATIONS,
                      params: "ReconstructionParams | None" = None,
                      prior: tuple[float, float] | None = (PRIOR_DEG, PRIOR_MM),
                      noise_rounds: int = NOISE_ROUNDS) -> Refinement:
    """Refine a rig's extrinsics (and optionally intrinsics) from trials' 2D keypoints (module docstring).

    Parameters
    ----------
    group : CameraGroup
        The calibration to refine.
    trials : sequence of (str, ndarray, sequence of str)
        Name, keypoints (n_frames, n_cams, 17, 3) and their camera names (all in ``group``).
    fps : float
    intrinsics : {"held", "free"}
    loss : {"cauchy", "huber", "soft_l1", "linear"}
        Robust loss of the whitened residual length.
    f_scale : float
        Whitened residual (in the trial's sigma) where the loss turns from quadratic.
    min_confidence : float
        Detections used: confidence above this.
    max_iterations : int
    params : ReconstructionParams, optional
        Of the initial reconstructions.
    prior : (float, float) or None
        SD of each camera's turn (deg) and centre move (mm) from ``group`` (module docstring).
    noise_rounds : int
        Re-estimations of the trials' noise on the refined rig, each followed by the adjustment again.

    Returns
    -------
    Refinement

    Raises
    ------
    InputError
        No usable trial; fewer than three cameras to refine; an adjustment
        that diverges (a non-finite or worse result).
    """
    check_choice("intrinsics", intrinsics, INTRINSICS)
    check_choice("loss", loss, LOSSES)
    obs = gather(group, trials, fps=fps, min_confidence=min_confidence, params=params)
    warnings = list(obs.warnings)
    # Cameras seeing too little (or nothing) are kept as they are and left out of the adjustment.
    counts = np.bincount(obs.obs_cam, minlength=len(group))
    in_trials = {n for _, _, names in trials for n in names}
    fixed = []
    for c, name in enumerate(group.names):
        if name not in in_trials:
            warnings.append(f"camera {name} is in no trial: kept as it is")
            fixed.append(c)
        elif counts[c] < MIN_CAMERA_POINTS:
            warnings.append(f"camera {name} sees {counts[c]} joint-frames that another camera sees too, but a "
                            f"camera needs at least {MIN_CAMERA_POINTS} to be refined: kept as it is")
            fixed.append(c)
    active = [c for c in range(len(group)) if c not in fixed]
    if len(active) < 3:
        raise InputError(f"{len(active)} cameras ({', '.join(group.names[c] for c in active) or 'none'}) have "
                         "enough detections in the trials, but the refine needs at least three (to keep the "
                         "calibration's world frame and scale)")
    remap = np.full(len(group), -1)
    remap[active] = np.arange(len(active))
    keep_obs = remap[obs.obs_cam] >= 0
    cam_of = remap[obs.obs_cam[keep_obs]]
    pt_of = obs.obs_point[keep_obs]
    # points still seen by two refined cameras
    pair = np.zeros(obs.points.shape[0], int)
    np.add.at(pair, pt_of, 1)
    use_pt = pair >= 2
    new_id = np.cumsum(use_pt) - 1
    sel = use_pt[pt_of]
    order = np.argsort(cam_of[sel], kind="stable")
    observed = obs.observed[keep_obs][sel][order]
    cam_of, pt_of = cam_of[sel][order], new_id[pt_of[sel]][order]
    whiten = obs.whiten[keep_obs][sel][order]
    obs_trial = obs.obs_trial[keep_obs][sel][order]
    prob = _Problem(observed, cam_of.astype(np.intp), pt_of.astype(np.intp), whiten,
                    np.searchsorted(cam_of, np.arange(len(active) + 1)).astype(np.intp), int(use_pt.sum()))
    cams0 = [group[c] for c in active]
    free = np.zeros((len(active), 12), bool)
    free[:, :_N_POSE] = True
    if intrinsics == "free":
        free[:, _N_POSE:_N_POSE + _N_FREE_INTRINSICS] = True
    if prior is None:
        _hold_gauge(free, cams0, int(np.argmax(np.bincount(cam_of, minlength=len(active)))))
    before = _median_px(_cam_vectors(cams0), cams0, obs.points[use_pt], prob)
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):      # many small products: BLAS threads only contend
        cams1, X1, info, cov = adjust(cams0, obs.points[use_pt], prob, free=free, loss=loss, f_scale=f_scale,
                                      max_iterations=max_iterations, prior=prior)
        noise = dict(obs.noise)
        for _ in range(noise_rounds):
            # each trial's noise again, from its residuals to the refined rig (the first was inflated by
            # the calibration's own error), and the adjustment again on that scale
            res, _ = _residuals(_cam_vectors(cams1), cams1, X1, prob)
            # each point's residuals scaled by sqrt(2n / (2n - 3)) for the 3 coordinates its n views fitted
            n_views = np.bincount(prob.obs_point, minlength=prob.n_points)[prob.obs_point]
            comps = np.abs(res / prob.whiten[:, None]) * np.sqrt(2 * n_views / (2 * n_views - 3))[:, None]
            sigma = np.array([max(_MAD_TO_SD * float(np.median(comps[obs_trial == t])), 0.1)
                              for t in range(len(obs.trials))])
            noise = {name: float(v) for name, v in zip(obs.trials, sigma)}
            prob = dataclasses.replace(prob, whiten=1.0 / sigma[obs_trial])
            cams1, X1, again, cov = adjust(cams1, X1, prob, free=free, loss=loss, f_scale=f_scale,
                                           max_iterations=max_iterations, prior=prior, anchor=cams0)
            info = dataclasses.replace(again, initial_cost=info.initial_cost, cost=info.cost,
                                       n_iterations=info.n_iterations + again.n_iterations)
    after = _median_px(_cam_vectors(cams1), cams1, X1, prob)
    if not (np.isfinite(info.cost) and info.cost <= info.initial_cost and np.isfinite(after)):
        raise InputError(f"the refine diverged (robust cost {info.initial_cost:.4g} -> {info.cost:.4g}, "
                         f"{info.message}): nothing written")
    sim = umeyama(np.stack([c.center for c in cams1]), np.stack([c.center for c in cams0]))
    if not 0.5 < sim.scale < 2.0:
        raise InputError(f"the refine diverged: the refined rig is {sim.scale:.3g} times the original's size "
                         "(the trials cannot hold its shape)")
    aligned = [_transform(c, sim) for c in cams1]
    if intrinsics == "free":
        warnings += _intrinsics_warnings(cams1, cov, prob, info)
    refined = list(group.cameras)
    for c, cam in zip(active, aligned):
        refined[c] = cam
    rot = np.array([float(rotation_angle_deg(a.R @ b.R.T)) for a, b in zip(refined, group.cameras)])
    move = np.array([float(np.linalg.norm(a.center - b.center)) for a, b in zip(refined, group.cameras)])
    return Refinement(cameras=group.replace_cameras(refined), original=group, alignment=sim,
                      rotation_change_deg=rot, centre_change_mm=move,
                      refined=tuple(group.names[c] for c in active), fixed=tuple(group.names[c] for c in fixed),
                      trials=obs.trials, noise_px=noise, n_observations=int(observed.shape[0]),
                      n_points=prob.n_points, median_before_px=before, median_after_px=after, info=info,
                      warnings=tuple(warnings), points=sim.apply(X1))


def _hold_gauge(free: NDArray[np.bool_], cameras: Sequence[Camera], g: int) -> None:
    """Hold the gauge but for nothing the footage fixes: camera ``g``'s pose (the frame) and the
    translation coordinate of the camera farthest from it that most sets the baseline's length (the scale).

    With g's pose held, scaling the world about g's centre by s maps camera d's translation to
    s (t_d + R_d C_g) - R_d C_g: holding the component i of t_d where R_d (C_g - C_d) is largest holds s.
    """
    free[g, :_N_POSE] = False
    centres = np.stack([c.center for c in cameras])
    d = int(np.argmax(np.linalg.norm(centres - centres[g], axis=1)))
    baseline = cameras[d].R @ (centres[g] - centres[d])
    free[d, 3 + int(np.argmax(np.abs(baseline)))] = False


def _median_px(vectors: _F, cameras: Sequence[Camera], points: _F, prob: _Problem) -> float:
    res, _ = _residuals(vectors, cameras, points, prob)
    return float(np.median(np.linalg.norm(res / prob.whiten[:, None], axis=1)))


def _transform(cam: Camera, sim: Similarity) -> Camera:
    """The camera seen from the world mapped by ``sim`` (its pixels of mapped points unchanged)."""
    R = cam.R @ sim.rotation.T
    t = sim.scale * cam.translation - R @ sim.translation
    return cam.replace(rotation=matrix_to_rodrigues(R), translation=t)


def _intrinsics_warnings(cameras: Sequence[Camera], cov: _F, prob: _Problem, info: AdjustInfo) -> list[str]:
    """Cameras whose free intrinsics the detections cannot pin (module docstring)."""
    # Whitened residuals of unit variance would make cov the covariance; scale by the fit's own.
    n_obs = prob.observed.shape[0]
    var = max(2 * info.cost / max(2 * n_obs, 1), 1e-12)
    out = []
    for c, cam in enumerate(cameras):
        se = np.sqrt(np.clip(np.diag(cov[c]) * var, 0, None))
        w, h = cam.size
        rows = slice(prob.starts[c], prob.starts[c + 1])
        px = prob.observed[rows]
        cover = _coverage(px, w, h)
        reasons = []
        if se[6] > _FOCAL_SE * cam.focal[0] or se[7] > _FOCAL_SE * cam.focal[1]:
            reasons.append(f"focal length +- {max(se[6] / cam.focal[0], se[7] / cam.focal[1]) * 100:.1f} %")
        if se[8] > _CENTRE_SE * w or se[9] > _CENTRE_SE * h:
            reasons.append(f"principal point +- {max(se[8], se[9]):.0f} px")
        if cover < _MIN_COVERAGE:
            reasons.append(f"detections cover {cover * 100:.0f} % of the image")
        if reasons:
            out.append(f"camera {cam.name}: the keypoints cannot pin its intrinsics ({', '.join(reasons)}); "
                       "hold them (the default) or calibrate them with a board")
    return out


def _coverage(pixels: _F, width: float, height: float, cells: int = 8) -> float:
    """Share of an 8 x 8 grid over the image that holds a detection."""
    ix = np.clip((pixels[:, 0] / width * cells).astype(int), 0, cells - 1)
    iy = np.clip((pixels[:, 1] / height * cells).astype(int), 0, cells - 1)
    return float(np.unique(iy * cells + ix).size / cells ** 2)
