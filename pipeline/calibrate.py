"""Rig calibration from ArUco board views (paper Section 3).

1. Intrinsics per camera by Zhang's method (``cv2.calibrateCamera`` on the
   planar board), then the board's pose in every view by PnP.
2. Extrinsics: relative poses of camera pairs from frames where both see the
   board (robust average over those frames), chained along the maximum
   spanning tree of the "shared views" graph from the reference camera.
3. Bundle adjustment of every camera (pose, fx, fy, cx, cy, distortion) and
   every board pose together: ``scipy.optimize.least_squares`` (TRF, sparse
   Jacobian, robust loss) on the reprojection residuals of all corners,
   computed in one vectorised pass.
4. World frame: the reference camera's frame (``world="camera"``), or the
   board lying on the floor in one frame (``world="floor"``): board x -> world
   X, board y -> world -Y, board z (into the board, i.e. into the floor) ->
   world -Z, so that world Z points up and the floor is z = 0.

Bad input (a camera that never shares a board view, too few views for
intrinsics) raises :class:`InputError`; an optimiser that does not converge is
a result with ``success=False`` and its reason.
"""
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
from scipy.spatial.transform import Rotation

from sportspose.protocols.errors import InputError

from .camera import Camera, CameraGroup
from .geometry import matrix_to_rodrigues, rodrigues_to_matrix

WORLD_FRAMES = ("camera", "floor")
INTRINSICS = ("refine", "fixed")
LOSSES = ("huber", "soft_l1", "cauchy", "arctan", "linear")
DISTORTION_MODELS = {"k1k2p1p2k3": 5, "k1k2p1p2": 4}
# Per-camera parameter vector in the bundle adjustment.
_CAM_PARAMS = ("rx", "ry", "rz", "tx", "ty", "tz", "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
_N_CAM = len(_CAM_PARAMS)
_FLOOR = np.diag([1.0, -1.0, -1.0])  # board axes (x right, y down, z into board) -> world (Z up)


@dataclass(frozen=True)
class CameraStats:
    """Reprojection error of one camera after bundle adjustment, px."""

    name: str
    n_views: int
    n_points: int
    mean_px: float
    median_px: float
    p95_px: float


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """A calibrated rig with its residuals.

    Attributes
    ----------
    cameras : CameraGroup
        Translations in mm; metadata holds the mean error and the world frame.
    board_rotations, board_translations : ndarray, shape (n_frames, 3)
        Board -> world pose per frame (Rodrigues vector, mm); NaN for frames not used.
    stats : tuple of CameraStats
        One per camera, in camera order.
    residuals : ndarray, shape (n_obs, 2)
        Reprojection residual of every observed corner, px.
    obs_camera, obs_frame, obs_point : ndarray of int, shape (n_obs,)
        Camera, frame and board corner of each residual.
    initial_error_px : float
        Mean reprojection error before bundle adjustment.
    spanning_tree : tuple of (str, str, int)
        (parent, child, shared views) edges used to chain the extrinsics.
    success : bool
    message : str
    """

    cameras: CameraGroup
    board_rotations: np.ndarray
    board_translations: np.ndarray
    stats: tuple
    residuals: np.ndarray
    obs_camera: np.ndarray
    obs_frame: np.ndarray
    obs_point: np.ndarray
    initial_error_px: float
    spanning_tree: tuple
    success: bool
    message: str

    @property
    def mean_error_px(self):
        """Mean reprojection error over all corners, px."""
        return float(np.linalg.norm(self.residuals, axis=1).mean())


# ---------------------------------------------------------------------------
# 1. intrinsics
def calibrate_intrinsics(points, board, size, *, name="camera", distortion_model="k1k2p1p2k3",
                         min_views=6, min_markers=2, max_views=60):
    """Zhang's method for one camera from its board views.

    Parameters
    ----------
    points : ndarray, shape (n_frames, n_points, 2)
        Detected corners, NaN where not seen.
    board : Board
    size : (width, height)
    min_views : int
        Views (with >= ``min_markers`` markers) needed.
    max_views : int
        At most this many views, spread over the recording, go into
        ``cv2.calibrateCamera`` (the bundle adjustment uses them all).

    Returns
    -------
    matrix : ndarray, shape (3, 3)
    distortion : ndarray, shape (5,)
        (k1, k2, p1, p2, k3); k3 = 0 for the 4-coefficient model.
    rms_px : float
    """
    n_dist = _check_choice("distortion_model", distortion_model, DISTORTION_MODELS)
    seen = np.isfinite(points).all(axis=-1)
    markers_seen = seen.reshape(seen.shape[0], -1, 4).all(axis=-1).sum(axis=1)
    frames = np.flatnonzero(markers_seen >= min_markers)
    if frames.size < min_views:
        raise InputError(f"camera {name}: too few detections for intrinsics: the board was seen with >= {min_markers} "
                         f"markers in {frames.size} frames but at least {min_views} are needed "
                         f"({int((markers_seen > 0).sum())} frames show any marker)")
    if frames.size > max_views:
        frames = frames[np.linspace(0, frames.size - 1, max_views).round().astype(int)]
    obj = [board.points_3d[seen[f]].astype(np.float32) for f in frames]
    img = [points[f][seen[f]].astype(np.float32) for f in frames]
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
    w, h = (int(v) for v in size)
    # Zhang's closed form with k1 only first, then every coefficient from there: a
    # board that covers part of the image cannot pin all five from the start.
    stages = (cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST,
              cv2.CALIB_USE_INTRINSIC_GUESS | (cv2.CALIB_FIX_K3 if n_dist == 4 else 0))
    K, D = None, None
    try:
        for flags in stages:
            rms, K, D, _, _ = cv2.calibrateCamera(obj, img, (w, h), K, D, flags=flags, criteria=crit)
    except cv2.error as exc:
        raise InputError(f"camera {name}: intrinsics failed on {frames.size} views ({exc.err})") from None
    dist = np.zeros(5)
    D = np.ravel(D)
    dist[:min(5, D.size)] = D[:5]
    return K, dist, float(rms)


def board_poses_in_camera(points, board, matrix, distortion, *, min_markers=1, max_rms_px=3.0):
    """Board -> camera pose in every frame by PnP (IPPE, refined by Levenberg-Marquardt).

    Parameters
    ----------
    points : ndarray, shape (n_frames, n_points, 2)

    Returns
    -------
    R : ndarray, shape (n_frames, 3, 3)
    t : ndarray, shape (n_frames, 3)
        NaN where the board was not seen or the pose fits worse than ``max_rms_px``.
    """
    n = points.shape[0]
    R = np.full((n, 3, 3), np.nan)
    t = np.full((n, 3), np.nan)
    seen = np.isfinite(points).all(axis=-1)
    markers_seen = seen.reshape(n, -1, 4).all(axis=-1).sum(axis=1)
    for f in np.flatnonzero(markers_seen >= min_markers):  # one OpenCV call per view
        obj = board.points_3d[seen[f]]
        img = points[f][seen[f]]
        ok, rvec, tvec = cv2.solvePnP(obj, img, matrix, distortion, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            continue
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, matrix, distortion, rvec, tvec)
        proj, _ = cv2.projectPoints(obj, rvec, tvec, matrix, distortion)
        if np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))) <= max_rms_px and tvec[2, 0] > 0:
            R[f] = cv2.Rodrigues(rvec)[0]
            t[f] = tvec.ravel()
    return R, t


# ---------------------------------------------------------------------------
# 2. pose graph
def relative_poses(R, t, *, inlier_deg=5.0):
    """Robust relative pose of every camera pair from their shared board views.

    Parameters
    ----------
    R : ndarray, shape (n_cams, n_frames, 3, 3)
    t : ndarray, shape (n_cams, n_frames, 3)
        Board -> camera poses, NaN where unseen.

    Returns
    -------
    counts : ndarray of int, shape (n_cams, n_cams)
        Shared views per pair (inliers of the average).
    R_rel : ndarray, shape (n_cams, n_cams, 3, 3)
    t_rel : ndarray, shape (n_cams, n_cams, 3)
        Maps camera b's coordinates to camera a's: x_a = R_rel[a, b] x_b + t_rel[a, b].
    """
    n_cams = R.shape[0]
    have = np.isfinite(t).all(axis=-1)
    counts = np.zeros((n_cams, n_cams), int)
    R_rel = np.tile(np.eye(3), (n_cams, n_cams, 1, 1))
    t_rel = np.zeros((n_cams, n_cams, 3))
    for a in range(n_cams):
        for b in range(a + 1, n_cams):
            both = np.flatnonzero(have[a] & have[b])
            if both.size == 0:
                continue
            Rab = R[a, both] @ np.swapaxes(R[b, both], -1, -2)          # P_a P_b^-1, all shared views
            tab = t[a, both] - np.einsum("nij,nj->ni", Rab, t[b, both])
            rots = Rotation.from_matrix(Rab)
            # Medoid by geodesic angle (trace(A B^T) = 1 + 2 cos angle), then its inliers.
            cos = np.clip((np.einsum("aij,bij->ab", Rab, Rab) - 1.0) / 2.0, -1.0, 1.0)
            ang = np.arccos(cos)
            ang_med = ang[np.argmin(ang.sum(axis=1))]
            inl = np.rad2deg(ang_med) <= inlier_deg
            inl_t = inl & (np.linalg.norm(tab - np.median(tab[inl], axis=0), axis=1)
                           <= max(50.0, 3 * np.median(np.linalg.norm(tab[inl] - np.median(tab[inl], axis=0), axis=1))))
            if inl_t.sum() == 0:
                continue
            Rm = rots[inl_t].mean().as_matrix()
            tm = np.median(tab[inl_t], axis=0)
            counts[a, b] = counts[b, a] = int(inl_t.sum())
            R_rel[a, b], t_rel[a, b] = Rm, tm
            R_rel[b, a], t_rel[b, a] = Rm.T, -Rm.T @ tm
    return counts, R_rel, t_rel


def spanning_tree(counts, names, *, root, views):
    """Maximum spanning tree of the shared-view graph, as BFS order from ``root``.

    Returns
    -------
    order : ndarray of int
        Cameras in breadth-first order from ``root``.
    parent : ndarray of int, shape (n_cams,)
        Parent of each camera in the tree (-9999 for the root).
    """
    n = counts.shape[0]
    lonely = [i for i in range(n) if counts[i].sum() == 0]
    if lonely:
        raise InputError("; ".join(f"camera {names[i]} never shares a board view with another camera "
                                   f"(it had {views[i]} board views)" for i in lonely)
                         + ": record frames where it sees the board together with a calibrated neighbour")
    n_comp, labels = connected_components(counts > 0, directed=False)
    if n_comp > 1:
        groups = " and ".join("{" + ", ".join(names[i] for i in np.flatnonzero(labels == g)) + "}" for g in range(n_comp))
        raise InputError(f"cameras form {n_comp} groups that never share a board view: {groups}")
    cost = np.where(counts > 0, 1.0 / np.maximum(counts, 1), 0.0)  # most shared views = cheapest
    tree = minimum_spanning_tree(cost)
    order, parent = breadth_first_order(tree, root, directed=False)
    return order, parent


# ---------------------------------------------------------------------------
# 3. bundle adjustment
def _distort_project(Xc, intr):
    """Pixels of camera-frame points with per-row intrinsics.

    Xc : (n, 3); intr : (n, 9) = fx, fy, cx, cy, k1, k2, p1, p2, k3.
    """
    x = Xc[:, 0] / Xc[:, 2]
    y = Xc[:, 1] / Xc[:, 2]
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = intr.T
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([fx * xd + cx, fy * yd + cy], axis=-1)


def _rodrigues_derivatives(rvec):
    """Rotation matrices and their derivatives by the Rodrigues vector.

    Parameters
    ----------
    rvec : ndarray, shape (n, 3)

    Returns
    -------
    R : ndarray, shape (n, 3, 3)
    dR : ndarray, shape (n, 3, 3, 3)
        dR[:, k] = d R / d rvec[k] (Gallego & Yezzi 2015, eq. 9; [e_k]x at 0).
    """
    R = rodrigues_to_matrix(rvec)
    eye = np.eye(3)
    th2 = np.sum(rvec * rvec, axis=1)
    small = th2 < 1e-16
    safe = np.where(small, 1.0, th2)
    skew_r = _skew(rvec)                                                    # (n, 3, 3)
    ImR = eye - R                                                           # (n, 3, 3)
    v = np.cross(rvec[:, None, :], np.swapaxes(ImR, -1, -2))                # r x ((I - R) e_k), (n, k, 3)
    dR = (rvec[:, :, None, None] * skew_r[:, None] + _skew(v)) / safe[:, None, None, None]
    dR = dR @ R[:, None]
    dR = np.where(small[:, None, None, None], _skew(np.broadcast_to(eye, rvec.shape[:1] + (3, 3))), dR)
    return R, dR


def _skew(v):
    """Cross-product matrices of vectors, (..., 3) -> (..., 3, 3)."""
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2)


def _residuals_and_jacobian(cam_params, board_params, board_points, obs_cam, obs_view, obs_point, observed):
    """Residuals (n_obs, 2) and their derivatives (n_obs, 2, 21): 15 camera then 6 board parameters."""
    Rc, dRc = _rodrigues_derivatives(cam_params[:, :3])
    Rb, dRb = _rodrigues_derivatives(board_params[:, :3])
    P = board_points[obs_point]
    W = np.einsum("nij,nj->ni", Rb[obs_view], P) + board_params[obs_view, 3:]    # world points
    Rco = Rc[obs_cam]
    Xc = np.einsum("nij,nj->ni", Rco, W) + cam_params[obs_cam, 3:6]
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = cam_params[obs_cam, 6:].T
    iz = 1.0 / Xc[:, 2]
    x, y = Xc[:, 0] * iz, Xc[:, 1] * iz
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    drad = k1 + r2 * (2 * k2 + 3 * k3 * r2)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    res = np.stack([fx * xd + cx, fy * yd + cy], axis=-1) - observed
    n = obs_cam.size
    J = np.zeros((n, 2, 21))
    # d(u, v) / d(x, y): distortion Jacobian scaled by the focal lengths.
    dxx = radial + 2 * x * x * drad + 2 * p1 * y + 6 * p2 * x
    dxy = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y
    dyy = radial + 2 * y * y * drad + 6 * p1 * y + 2 * p2 * x
    D = np.stack([np.stack([fx * dxx, fx * dxy], -1), np.stack([fy * dxy, fy * dyy], -1)], -2)   # (n, 2, 2)
    # d(x, y) / d Xc
    Pz = np.zeros((n, 2, 3))
    Pz[:, 0, 0] = Pz[:, 1, 1] = iz
    Pz[:, 0, 2] = -x * iz
    Pz[:, 1, 2] = -y * iz
    A = D @ Pz                                                              # (n, 2, 3) d(u,v)/dXc
    J[:, :, 0:3] = np.einsum("nab,nkbc,nc->nak", A, dRc[obs_cam], W)
    J[:, :, 3:6] = A
    J[:, 0, 6], J[:, 1, 7] = xd, yd
    J[:, 0, 8] = J[:, 1, 9] = 1.0
    r4 = r2 * r2
    for col, gx, gy in ((10, x * r2, y * r2), (11, x * r4, y * r4), (12, 2 * x * y, r2 + 2 * y * y),
                        (13, r2 + 2 * x * x, 2 * x * y), (14, x * r4 * r2, y * r4 * r2)):
        J[:, 0, col], J[:, 1, col] = fx * gx, fy * gy
    AR = A @ Rco                                                            # d(u,v)/dW
    J[:, :, 15:18] = np.einsum("nab,nkbc,nc->nak", AR, dRb[obs_view], P)
    J[:, :, 18:21] = AR
    return res, J


def reprojection_residuals(cam_params, board_params, board_points, obs_cam, obs_view, obs_point, observed):
    """Residuals of every observation in one vectorised pass.

    Parameters
    ----------
    cam_params : ndarray, shape (n_cams, 15)
        rvec, tvec (mm, world -> camera), fx, fy, cx, cy, k1, k2, p1, p2, k3.
    board_params : ndarray, shape (n_views, 6)
        rvec, tvec (mm) board -> world.
    board_points : ndarray, shape (n_points, 3)
    obs_cam, obs_view, obs_point : ndarray of int, shape (n_obs,)
    observed : ndarray, shape (n_obs, 2)

    Returns
    -------
    ndarray, shape (n_obs, 2)
        Projected minus observed, px.
    """
    Rc = rodrigues_to_matrix(cam_params[:, :3])
    Rb = rodrigues_to_matrix(board_params[:, :3])
    # Compose board -> camera once per (camera, view) pair actually used.
    Rcb = Rc[obs_cam] @ Rb[obs_view]
    tcb = np.einsum("nij,nj->ni", Rc[obs_cam], board_params[obs_view, 3:]) + cam_params[obs_cam, 3:6]
    Xc = np.einsum("nij,nj->ni", Rcb, board_points[obs_point]) + tcb
    return _distort_project(Xc, cam_params[obs_cam, 6:]) - observed


@dataclass(frozen=True)
class AdjustmentInfo:
    """How a bundle adjustment ended: ``success``, ``message``, iterations, final robust cost."""

    success: bool
    message: str
    n_iterations: int
    cost: float


def bundle_adjust(cam_params, board_params, board_points, obs_cam, obs_view, obs_point, observed, *,
                  fixed_camera=0, intrinsics="refine", n_dist=5, loss="huber", f_scale_px=1.0,
                  solver="schur", max_iterations=100, ftol=1e-9):
    """Refine all cameras and board poses together (robust least squares on reprojection).

    Parameters
    ----------
    cam_params : ndarray, shape (n_cams, 15)
        Initial values (see :func:`reprojection_residuals`).
    board_params : ndarray, shape (n_views, 6)
    board_points : ndarray, shape (n_points, 3)
    obs_cam, obs_view, obs_point : ndarray of int, shape (n_obs,)
    observed : ndarray, shape (n_obs, 2)
    fixed_camera : int
        Camera whose pose stays put (the gauge; the board fixes the scale).
    intrinsics : {"refine", "fixed"}
    n_dist : {4, 5}
        Distortion coefficients refined (k3 stays as given with 4).
    loss : {"huber", "soft_l1", "cauchy", "arctan", "linear"}
        As ``scipy.optimize.least_squares``; "schur" applies it per corner (on
        the residual's length), "scipy" per coordinate.
    f_scale_px : float
        Residual (px) at which the robust loss turns from quadratic.
    solver : {"schur", "scipy"}
        "schur": Levenberg-Marquardt on the normal equations with the board
        poses eliminated (Schur complement: 6 x 6 blocks per view, so a step
        costs one small dense solve in the camera parameters), the robust loss
        by iterative re-weighting. "scipy": ``least_squares`` (TRF) with the
        same analytic sparse Jacobian and LSMR steps: slower, kept as a check.
    max_iterations : int
    ftol : float
        Stop when the robust cost falls by less than this fraction.

    Returns
    -------
    cam_params, board_params : ndarray
        Refined copies.
    info : AdjustmentInfo
    """
    _check_choice("intrinsics", intrinsics, INTRINSICS)
    _check_choice("loss", loss, LOSSES)
    _check_choice("solver", solver, ("schur", "scipy"))
    n_cams = cam_params.shape[0]
    free = np.zeros((n_cams, _N_CAM), bool)
    free[:, :6] = True
    if intrinsics == "refine":
        free[:, 6:10 + n_dist] = True
    free[fixed_camera, :6] = False
    args = (board_points, obs_cam, obs_view, obs_point, observed)
    if solver == "scipy":
        return _adjust_scipy(cam_params, board_params, free, args, loss=loss, f_scale=f_scale_px,
                             max_nfev=2 * max_iterations, ftol=ftol)
    return _adjust_schur(cam_params, board_params, free, args, loss=loss, f_scale=f_scale_px,
                         max_iterations=max_iterations, ftol=ftol)


def _rho(s, loss):
    """Robust loss rho(s) of squared scaled residuals s, and its derivative (the IRLS weight)."""
    if loss == "linear":
        return s, np.ones_like(s)
    if loss == "huber":
        big = s > 1
        root = np.sqrt(np.where(big, s, 1.0))
        return np.where(big, 2 * root - 1, s), np.where(big, 1 / root, 1.0)
    if loss == "soft_l1":
        t = np.sqrt(1 + s)
        return 2 * (t - 1), 1 / t
    if loss == "cauchy":
        return np.log1p(s), 1 / (1 + s)
    return np.arctan(s), 1 / (1 + s * s)  # arctan


def _adjust_schur(cams0, boards0, free, args, *, loss, f_scale, max_iterations, ftol):
    board_points, obs_cam, obs_view, obs_point, observed = args
    n_cams, n_views, n_obs = cams0.shape[0], boards0.shape[0], obs_cam.size
    # Indicator matrices that sum per-observation blocks per view and per (camera, view) pair.
    ones = np.ones(n_obs)
    by_view = csr_matrix((ones, (obs_view, np.arange(n_obs))), shape=(n_views, n_obs))
    by_pair = csr_matrix((ones, (obs_cam * n_views + obs_view, np.arange(n_obs))), shape=(n_cams * n_views, n_obs))
    fixed_cols = ~free                                                     # (n_cams, 15)
    fixed_obs = fixed_cols[obs_cam]                                        # (n_obs, 15)

    def cost_of(res):
        s = np.sum(res * res, axis=1) / f_scale ** 2
        return 0.5 * f_scale ** 2 * _rho(s, loss)[0].sum()

    cams, boards = cams0.copy(), boards0.copy()
    res, J = _residuals_and_jacobian(cams, boards, *args)
    cost = cost_of(res)
    lam, message, success, it = 1e-3, "maximum number of iterations reached", False, 0
    for it in range(1, max_iterations + 1):
        w = _rho(np.sum(res * res, axis=1) / f_scale ** 2, loss)[1]
        Jc = np.where(fixed_obs[:, None, :], 0.0, J[:, :, :15]) * np.sqrt(w)[:, None, None]
        Jv = J[:, :, 15:] * np.sqrt(w)[:, None, None]
        rw = res * np.sqrt(w)[:, None]
        Hcc = np.zeros((n_cams, 15, 15))
        gc = np.zeros((n_cams, 15))
        for c in range(n_cams):  # cameras are few; each block sums that camera's corners
            m = obs_cam == c
            Jm = Jc[m].reshape(-1, 15)
            Hcc[c] = Jm.T @ Jm
            gc[c] = Jm.T @ rw[m].ravel()
        Hvv = (by_view @ np.einsum("nai,naj->nij", Jv, Jv).reshape(n_obs, 36)).reshape(n_views, 6, 6)
        gv = (by_view @ np.einsum("nai,na->ni", Jv, rw)).reshape(n_views, 6)
        Hcv = (by_pair @ np.einsum("nai,naj->nij", Jc, Jv).reshape(n_obs, 90)).reshape(n_cams, n_views, 15, 6)
        diag_c = np.einsum("cii->ci", Hcc).copy()
        diag_c[fixed_cols] = 1.0
        diag_v = np.einsum("vii->vi", Hvv).copy()
        while True:
            A = Hcc + _diag_blocks(lam * diag_c + fixed_cols * 1.0)
            B = Hvv + _diag_blocks(lam * diag_v)
            Binv = np.linalg.inv(B)                                           # (n_views, 6, 6)
            HcvB = np.einsum("cvij,vjk->cvik", Hcv, Binv)                    # Hcv Hvv^-1
            S = _block_diag(A) - np.einsum("cvik,dvjk->cidj", HcvB, Hcv).reshape(15 * n_cams, 15 * n_cams)
            rhs = -gc.ravel() + np.einsum("cvik,vk->ci", HcvB, gv).ravel()
            try:  # S is symmetric positive definite once damped
                dc = cho_solve(cho_factor(S), rhs).reshape(n_cams, 15)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            dv = -np.einsum("vij,vj->vi", Binv, gv + np.einsum("cvij,ci->vj", Hcv, dc))
            dc[fixed_cols] = 0.0
            new_c, new_b = cams + dc, boards + dv
            new_res = reprojection_residuals(new_c, new_b, *args)
            new_cost = cost_of(new_res)
            if np.isfinite(new_cost) and new_cost <= cost:
                break
            lam *= 10
            if lam > 1e12:
                break
        if lam > 1e12:
            message, success = "no step lowers the cost (converged to machine precision)", True
            break
        drop = (cost - new_cost) / max(cost, 1e-300)
        cams, boards, cost = new_c, new_b, new_cost
        lam = max(lam / 10, 1e-9)
        if drop < ftol:
            message, success = f"relative cost reduction {drop:.1e} below ftol {ftol:g}", True
            break
        res, J = _residuals_and_jacobian(cams, boards, *args)
    return cams, boards, AdjustmentInfo(success=success, message=message, n_iterations=it, cost=float(cost))


def _diag_blocks(d):
    """Diagonal matrices from rows of ``d``, (n, k) -> (n, k, k)."""
    return d[:, :, None] * np.eye(d.shape[1])


def _block_diag(blocks):
    """A block-diagonal matrix from (n, k, k) blocks, shape (n k, n k)."""
    n, k, _ = blocks.shape
    out = np.zeros((n, k, n, k))
    out[np.arange(n), :, np.arange(n), :] = blocks
    return out.reshape(n * k, n * k)


def _adjust_scipy(cams0, boards0, free, args, *, loss, f_scale, max_nfev, ftol):
    board_points, obs_cam, obs_view, obs_point, observed = args
    n_views, n_obs = boards0.shape[0], obs_cam.size
    col = np.full(free.shape, -1)
    col[free] = np.arange(free.sum())
    n_cam_free = int(free.sum())
    # Jacobian layout: each residual pair depends on its camera's free parameters and its view's 6.
    cols = np.concatenate([col[obs_cam], n_cam_free + 6 * obs_view[:, None] + np.arange(6)], axis=1)
    cols = np.broadcast_to(cols[:, None, :], (n_obs, 2, 21))
    rows = np.broadcast_to(2 * np.arange(n_obs)[:, None, None] + np.arange(2)[None, :, None], cols.shape)
    keep = cols >= 0
    rows, cols = rows[keep], cols[keep]
    shape = (2 * n_obs, n_cam_free + 6 * n_views)

    def unpack(x):
        cams = cams0.copy()
        cams[free] = x[:n_cam_free]
        return cams, x[n_cam_free:].reshape(n_views, 6)

    def fun(x):
        return reprojection_residuals(*unpack(x), *args).ravel()

    def jac(x):
        _, J = _residuals_and_jacobian(*unpack(x), *args)
        return csr_matrix((J[keep], (rows, cols)), shape=shape)

    x0 = np.concatenate([cams0[free], boards0.ravel()])
    res = least_squares(fun, x0, jac=jac, method="trf", loss=loss, f_scale=f_scale, tr_solver="lsmr",
                        tr_options={"atol": 1e-10, "btol": 1e-10}, x_scale="jac", max_nfev=max_nfev,
                        ftol=ftol, xtol=1e-12, gtol=1e-12)
    cams, boards = unpack(res.x)
    return cams, boards.copy(), AdjustmentInfo(success=bool(res.success), message=str(res.message),
                                               n_iterations=int(res.nfev), cost=float(res.cost))


# ---------------------------------------------------------------------------
# whole pipeline
def calibrate_rig(observations, board, *, world="camera", reference_camera=None, floor_frame=None,
                  intrinsics="refine", distortion_model="k1k2p1p2k3", loss="huber", f_scale_px=1.0,
                  solver="schur", min_views=6, min_markers=2, outlier_px=None, max_iterations=100):
    """Calibrate a rig from board detections (paper Section 3).

    Parameters
    ----------
    observations : BoardObservations
        Corners per camera and frame, frames simultaneous by index.
    board : Board
    world : {"camera", "floor"}
        "camera": world = ``reference_camera``'s frame (default the first).
        "floor": the board lies on the floor in ``floor_frame``; world Z up.
    reference_camera : str, optional
        Camera fixed in the bundle adjustment and world for ``world="camera"``.
    floor_frame : int, optional
        Row of ``observations`` (not the source frame number) where the board
        lies on the floor; required for ``world="floor"``.
    intrinsics : {"refine", "fixed"}
        Refine the intrinsics in the bundle adjustment or keep Zhang's.
    distortion_model : {"k1k2p1p2k3", "k1k2p1p2"}
    loss : {"huber", "soft_l1", "cauchy", "arctan", "linear"}
    f_scale_px : float
        Robust loss scale, px.
    min_views, min_markers : int
        Views with at least ``min_markers`` markers needed per camera for intrinsics.
    solver : {"schur", "scipy"}
        See :func:`bundle_adjust`.
    outlier_px : float, optional
        After a first adjustment, drop corners with residuals above this and
        adjust again; None keeps them all (the robust loss down-weights them).

    Returns
    -------
    CalibrationResult
    """
    _check_choice("world", world, WORLD_FRAMES)
    _check_choice("intrinsics", intrinsics, INTRINSICS)
    _check_choice("loss", loss, LOSSES)
    n_dist = _check_choice("distortion_model", distortion_model, DISTORTION_MODELS)
    pts = np.asarray(observations.points, float)
    names = list(observations.names)
    n_cams, n_frames = pts.shape[:2]
    if pts.ndim != 4 or pts.shape[2:] != (board.n_points, 2):
        raise InputError(f"observations have shape {pts.shape} but the board has {board.n_points} corners: "
                         f"expected (n_cams, n_frames, {board.n_points}, 2)")
    if n_cams < 2:
        raise InputError(f"calibration needs at least 2 cameras, got {n_cams}")
    ref = 0 if reference_camera is None else _camera_index(names, reference_camera)
    if world == "floor":
        if floor_frame is None:
            raise InputError("world='floor' needs floor_frame: the frame in which the board lies on the floor")
        if not 0 <= int(floor_frame) < n_frames:
            raise InputError(f"floor_frame is {floor_frame} but there are {n_frames} frames")

    # 1. intrinsics and per-view board poses
    Ks, Ds = [], []
    R = np.full((n_cams, n_frames, 3, 3), np.nan)
    t = np.full((n_cams, n_frames, 3), np.nan)
    for c in range(n_cams):
        K, D, _ = calibrate_intrinsics(pts[c], board, observations.sizes[c], name=names[c],
                                       distortion_model=distortion_model, min_views=min_views, min_markers=min_markers)
        Ks.append(K)
        Ds.append(D)
        R[c], t[c] = board_poses_in_camera(pts[c], board, K, D)
    views = np.isfinite(t).all(axis=-1).sum(axis=1)

    # 2. extrinsics along the best-connected spanning tree
    counts, R_rel, t_rel = relative_poses(R, t)
    order, parent = spanning_tree(counts, names, root=ref, views=views)
    E_R = np.tile(np.eye(3), (n_cams, 1, 1))  # world (= reference camera) -> camera
    E_t = np.zeros((n_cams, 3))
    for c in order[1:]:
        p = parent[c]
        E_R[c] = R_rel[c, p] @ E_R[p]
        E_t[c] = R_rel[c, p] @ E_t[p] + t_rel[c, p]
    tree = tuple((names[parent[c]], names[c], int(counts[c, parent[c]])) for c in order[1:])

    # Board -> world per frame, from the camera that sees most corners in it.
    have = np.isfinite(t).all(axis=-1)
    n_seen = np.where(have, np.isfinite(pts).all(axis=-1).sum(axis=-1), -1)
    used = np.flatnonzero(have.any(axis=0))
    best = n_seen[:, used].argmax(axis=0)
    Rw = np.swapaxes(E_R[best], -1, -2) @ R[best, used]
    tw = np.einsum("nji,nj->ni", E_R[best], t[best, used] - E_t[best])
    if world == "floor" and floor_frame not in set(used.tolist()):
        raise InputError(f"floor_frame {floor_frame}: no camera sees the board well enough in that frame")

    # Observations of used views by cameras with a pose there.
    ok = np.isfinite(pts).all(axis=-1) & have[..., None]
    cam_i, frame_i, point_i = np.nonzero(ok[:, used])
    view_of = np.arange(used.size)
    obs_view = view_of[frame_i]
    observed = pts[:, used][cam_i, frame_i, point_i]

    cam0 = np.zeros((n_cams, _N_CAM))
    cam0[:, :3] = matrix_to_rodrigues(E_R)
    cam0[:, 3:6] = E_t
    cam0[:, 6:10] = [[K[0, 0], K[1, 1], K[0, 2], K[1, 2]] for K in Ks]
    cam0[:, 10:15] = Ds
    board0 = np.concatenate([matrix_to_rodrigues(Rw), tw], axis=1)
    res0 = reprojection_residuals(cam0, board0, board.points_3d, cam_i, obs_view, point_i, observed)
    initial = float(np.linalg.norm(res0, axis=1).mean())

    # 3. bundle adjustment (optionally twice, without outliers)
    kw = dict(fixed_camera=ref, intrinsics=intrinsics, n_dist=n_dist, loss=loss, f_scale_px=f_scale_px,
              solver=solver, max_iterations=max_iterations)
    cams, boards, opt = bundle_adjust(cam0, board0, board.points_3d, cam_i, obs_view, point_i, observed, **kw)
    if outlier_px is not None:
        r = np.linalg.norm(reprojection_residuals(cams, boards, board.points_3d, cam_i, obs_view, point_i, observed), axis=1)
        keep = r <= outlier_px
        cam_i, obs_view, point_i, observed, frame_i = cam_i[keep], obs_view[keep], point_i[keep], observed[keep], frame_i[keep]
        cams, boards, opt = bundle_adjust(cams, boards, board.points_3d, cam_i, obs_view, point_i, observed, **kw)
    resid = reprojection_residuals(cams, boards, board.points_3d, cam_i, obs_view, point_i, observed)

    # 4. world frame
    Rc, tc = rodrigues_to_matrix(cams[:, :3]), cams[:, 3:6]
    Rb, tb = rodrigues_to_matrix(boards[:, :3]), boards[:, 3:]
    if world == "floor":
        v = int(np.flatnonzero(used == floor_frame)[0])
        # New world: X_new = F Rb_v^T (X_old - tb_v). Then X_old = Rb_v F X_new + tb_v.
        A, a = Rb[v] @ _FLOOR, tb[v]
        tc = np.einsum("nij,j->ni", Rc, a) + tc
        Rc = Rc @ A
        tb = np.einsum("ij,nj->ni", A.T, tb - a)
        Rb = A.T @ Rb
        where = f"floor, board in frame {int(floor_frame)}"
    else:
        where = f"camera {names[ref]}"
    size = observations.sizes
    cameras = [Camera(name=names[c], size=size[c],
                      matrix=[[cams[c, 6], 0.0, cams[c, 8]], [0.0, cams[c, 7], cams[c, 9]], [0.0, 0.0, 1.0]],
                      distortion=cams[c, 10:10 + n_dist], rotation=matrix_to_rodrigues(Rc[c]), translation=tc[c])
               for c in range(n_cams)]
    norms = np.linalg.norm(resid, axis=1)
    stats = []
    for c in range(n_cams):
        e = norms[cam_i == c]
        stats.append(CameraStats(name=names[c], n_views=int(np.unique(obs_view[cam_i == c]).size), n_points=int(e.size),
                                 mean_px=float(e.mean()) if e.size else float("nan"),
                                 median_px=float(np.median(e)) if e.size else float("nan"),
                                 p95_px=float(np.percentile(e, 95)) if e.size else float("nan")))
    mean = float(norms.mean())
    group = CameraGroup(tuple(cameras), {"adjusted": True, "error": mean, "world": where,
                                         "source": "sportspose calibrate (ArUco board, Zhang + bundle adjustment)"})
    board_R = np.full((n_frames, 3), np.nan)
    board_t = np.full((n_frames, 3), np.nan)
    board_R[used] = matrix_to_rodrigues(Rb)
    board_t[used] = tb
    return CalibrationResult(cameras=group, board_rotations=board_R, board_translations=board_t, stats=tuple(stats),
                             residuals=resid, obs_camera=cam_i, obs_frame=used[obs_view], obs_point=point_i,
                             initial_error_px=initial, spanning_tree=tree, success=bool(opt.success),
                             message=str(opt.message))


def calibrate_files(paths, board, *, every=1, refine="edges", progress=True, **options):
    """Detect the board in each camera input and calibrate (the Python side of ``sportspose calibrate``).

    Parameters
    ----------
    paths : sequence of path
        One video file or image folder per camera (FORMATS.md, "Calibration inputs").
    board : Board
    every : int
        Use every k-th frame.
    **options
        Passed to :func:`calibrate_rig`.

    Returns
    -------
    observations : BoardObservations
    result : CalibrationResult
    """
    from .aruco_detect import detect_inputs

    obs = detect_inputs([Path(p) for p in paths], board, every=every, refine=refine, progress=progress)
    return obs, calibrate_rig(obs, board, **options)


def _camera_index(names, name):
    if name not in names:
        raise InputError(f"reference camera {name!r} is not among the inputs ({', '.join(names)})")
    return names.index(name)


def _check_choice(what, value, choices):
    if value not in choices:
        raise InputError(f"{what} is {value!r} but expected one of {', '.join(map(repr, choices))}")
    return choices[value] if isinstance(choices, dict) else value
