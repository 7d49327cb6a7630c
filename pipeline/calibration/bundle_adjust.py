"""Bundle adjustment of cameras and board poses: residuals, analytic Jacobian, robust losses, solvers."""
from dataclasses import dataclass
from typing import Literal, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix

from sportspose.pipeline.calibration.params import INTRINSICS, LOSSES, IntrinsicsMode, Loss, Solver
from sportspose.pipeline.camera import projection
from sportspose.pipeline.camera.rotation import rodrigues_to_matrix, rodrigues_with_jacobian
from sportspose.protocols.errors import check_choice


# Per-camera parameter vector in the bundle adjustment: pose, pinhole, then up to 8
# distortion coefficients: OpenCV's (k1, k2, p1, p2, k3, k4, k5, k6) for a pinhole
# camera (the 4- and 5-coefficient models keep the rest at 0), (k1, k2, k3, k4) of
# ``cv2.fisheye`` for a fisheye camera (the last four unused).
_CAM_PARAMS = ("rx", "ry", "rz", "tx", "ty", "tz", "fx", "fy", "cx", "cy",
               "d0", "d1", "d2", "d3", "d4", "d5", "d6", "d7")


N_CAM_PARAMS = len(_CAM_PARAMS)         # parameters per camera, the columns of ``cam_params``
N_DIST_PARAMS = N_CAM_PARAMS - 10       # distortion coefficients a camera may have

_F = NDArray[np.float64]
_I = NDArray[np.intp]
# The observations as the solvers pass them on: board_points, obs_cam, obs_view, obs_point, observed,
# and the per-camera fisheye flags.
_Observations = tuple[_F, _I, _I, _I, _F, NDArray[np.bool_]]


def _fit_residuals(cams: _F, boards: _F, args: _Observations, scale: _F | None) -> _F:
    """The residuals the solvers fit (n_obs, 2): px, times sqrt(weight) per observation where weighted."""
    res = reprojection_residuals(cams, boards, *args)
    return res if scale is None else res * scale[:, None]


def _fit_residuals_and_jacobian(cams: _F, boards: _F, args: _Observations, scale: _F | None) -> tuple[_F, _F]:
    """:func:`_residuals_and_jacobian`, rows times sqrt(weight) where weighted."""
    res, J = _residuals_and_jacobian(cams, boards, *args)
    if scale is None:
        return res, J
    return res * scale[:, None], J * scale[:, None, None]


# ---------------------------------------------------------------------------
# 3. bundle adjustment
@overload
def _project_rows(Xc: _F, intr: _F, fisheye: NDArray[np.bool_], *,
                  jacobian: Literal[True]) -> tuple[_F, _F, _F, _F]: ...
@overload
def _project_rows(Xc: _F, intr: _F, fisheye: NDArray[np.bool_], *,
                  jacobian: Literal[False]) -> tuple[_F, None, None, None]: ...
def _project_rows(Xc: _F, intr: _F, fisheye: NDArray[np.bool_], *,
                  jacobian: bool) -> tuple[_F, _F | None, _F | None, _F | None]:
    """Pixels of camera-frame points with per-row intrinsics, on the camera model of
    :mod:`sportspose.pipeline.camera.projection` (pinhole rows with their 8 coefficients,
    fisheye rows with the first 4).

    Parameters
    ----------
    Xc : ndarray, shape (n, 3)
    intr : ndarray, shape (n, 12)
        fx, fy, cx, cy, d0..d7.
    fisheye : ndarray of bool, shape (n,)
    jacobian : bool

    Returns
    -------
    pixels : ndarray, shape (n, 2)
    d_points, d_focal, d_dist : ndarray, shapes (n, 2, 3), (n, 2), (n, 2, 8), or None without ``jacobian``
    """
    n = Xc.shape[0]
    pixels = np.empty((n, 2))
    d_points, d_focal, d_dist = (np.empty((n, 2, 3)), np.empty((n, 2)), np.zeros((n, 2, N_DIST_PARAMS))) if jacobian \
        else (None, None, None)
    for fish, width in ((False, N_DIST_PARAMS), (True, 4)):
        rows = np.flatnonzero(fisheye == fish)
        if rows.size == 0:
            continue
        f, c, k = intr[rows, 0:2], intr[rows, 2:4], intr[rows, 4:4 + width]
        if not jacobian:
            pixels[rows] = projection.project(Xc[rows], f, c, k, fisheye=fish)
            continue
        proj = projection.project_jacobian(Xc[rows], f, c, k, fisheye=fish)
        assert d_points is not None and d_focal is not None and d_dist is not None  # made with jacobian
        pixels[rows] = proj.pixels
        d_points[rows], d_focal[rows] = proj.d_points, proj.d_focal
        d_dist[rows, :, :width] = proj.d_coefficients
    return pixels, d_points, d_focal, d_dist


def _residuals_and_jacobian(cam_params: _F, board_params: _F, board_points: _F, obs_cam: _I, obs_view: _I,
                            obs_point: _I, observed: _F, fisheye: ArrayLike | None = None) -> tuple[_F, _F]:
    """Residuals (n_obs, 2) and their derivatives (n_obs, 2, 24): 18 camera then 6 board parameters."""
    fish = _fisheye_rows(fisheye, cam_params.shape[0])[obs_cam]
    Rc, dRc = rodrigues_with_jacobian(cam_params[:, :3])
    Rb, dRb = rodrigues_with_jacobian(board_params[:, :3])
    P = board_points[obs_point]
    W = np.einsum("nij,nj->ni", Rb[obs_view], P) + board_params[obs_view, 3:]    # world points
    Rco = Rc[obs_cam]
    Xc = np.einsum("nij,nj->ni", Rco, W) + cam_params[obs_cam, 3:6]
    pixels, A, d_focal, d_dist = _project_rows(Xc, cam_params[obs_cam, 6:], fish, jacobian=True)
    J = np.zeros((obs_cam.size, 2, N_CAM_PARAMS + 6))                              # A: (n, 2, 3) d(u,v)/dXc
    J[:, :, 0:3] = np.einsum("nab,nkbc,nc->nak", A, dRc[obs_cam], W)
    J[:, :, 3:6] = A
    J[:, 0, 6], J[:, 1, 7] = d_focal[:, 0], d_focal[:, 1]
    J[:, 0, 8] = J[:, 1, 9] = 1.0
    J[:, :, 10:N_CAM_PARAMS] = d_dist
    AR = A @ Rco                                                            # d(u,v)/dW
    J[:, :, N_CAM_PARAMS:N_CAM_PARAMS + 3] = np.einsum("nab,nkbc,nc->nak", AR, dRb[obs_view], P)
    J[:, :, N_CAM_PARAMS + 3:] = AR
    return pixels - observed, J


def _fisheye_rows(fisheye: ArrayLike | None, n_cams: int) -> NDArray[np.bool_]:
    """Per-camera fisheye flags as a bool array of shape (n_cams,); None means no fisheye camera."""
    if fisheye is None:
        return np.zeros(n_cams, bool)
    fish = np.asarray(fisheye, bool).reshape(-1)
    if fish.size != n_cams:
        raise ValueError(f"fisheye has {fish.size} flags but there are {n_cams} cameras")
    return fish


def reprojection_residuals(cam_params: NDArray[np.float64], board_params: NDArray[np.float64],
                           board_points: NDArray[np.float64], obs_cam: NDArray[np.intp], obs_view: NDArray[np.intp],
                           obs_point: NDArray[np.intp], observed: NDArray[np.float64],
                           fisheye: ArrayLike | None = None) -> NDArray[np.float64]:
    """Residuals of every observation in one vectorised pass.

    Parameters
    ----------
    cam_params : ndarray, shape (n_cams, 18)
        rvec, tvec (mm, world -> camera), fx, fy, cx, cy, then 8 distortion
        coefficients: OpenCV's k1, k2, p1, p2, k3, k4, k5, k6 (zeros beyond the
        model's), or for a fisheye camera ``cv2.fisheye``'s k1..k4 and 4 zeros.
    board_params : ndarray, shape (n_views, 6)
        rvec, tvec (mm) board -> world.
    board_points : ndarray, shape (n_points, 3)
    obs_cam, obs_view, obs_point : ndarray of int, shape (n_obs,)
    observed : ndarray, shape (n_obs, 2)
    fisheye : ndarray of bool, shape (n_cams,), optional
        Cameras with the fisheye model (default none).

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
    fish = _fisheye_rows(fisheye, cam_params.shape[0])[obs_cam]
    return _project_rows(Xc, cam_params[obs_cam, 6:], fish, jacobian=False)[0] - observed


@dataclass(frozen=True)
class AdjustmentInfo:
    """How a bundle adjustment ended: ``success``, ``message``, iterations, final robust cost."""

    success: bool
    message: str
    n_iterations: int
    cost: float


def bundle_adjust(cam_params: NDArray[np.float64], board_params: NDArray[np.float64],
                  board_points: NDArray[np.float64], obs_cam: NDArray[np.intp], obs_view: NDArray[np.intp],
                  obs_point: NDArray[np.intp], observed: NDArray[np.float64], *,
                  fixed_camera: int = 0, intrinsics: IntrinsicsMode = "refine", n_dist: ArrayLike = 5,
                  fisheye: ArrayLike | None = None, fixed_intrinsics: ArrayLike | None = None,
                  loss: Loss = "huber", f_scale_px: float = 1.0, solver: Solver = "schur",
                  max_iterations: int = 100, ftol: float = 1e-9, weights: ArrayLike | None = None,
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64], "AdjustmentInfo"]:
    """Refine all cameras and board poses together (robust least squares on reprojection).

    Parameters
    ----------
    cam_params : ndarray, shape (n_cams, 18)
        Initial values (see :func:`reprojection_residuals`).
    board_params : ndarray, shape (n_views, 6)
    board_points : ndarray, shape (n_points, 3)
    obs_cam, obs_view, obs_point : ndarray of int, shape (n_obs,)
    observed : ndarray, shape (n_obs, 2)
    fixed_camera : int
        Camera whose pose stays put (the gauge; the board fixes the scale).
    intrinsics : {"refine", "fixed"}
        Refine every camera's fx, fy, cx, cy and distortion, or none.
    n_dist : int or sequence of int, one per camera
        Distortion coefficients refined: 4 (k1, k2, p1, p2; k3 stays as given),
        5, 8 (rational), or 4 for a fisheye camera (its k1..k4).
    fisheye : sequence of bool, one per camera, optional
        Cameras with ``cv2.fisheye``'s model.
    fixed_intrinsics : sequence of bool, one per camera, optional
        Cameras whose intrinsics stay as given even with ``intrinsics="refine"``
        (those taken from an existing calibration).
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
        Stop when the robust cost falls by less than this fraction in one
        iteration ("schur" also stops when it falls by less than 1e-6 over ten).
    weights : ndarray, shape (n_obs,), optional
        Relative weight of each observation (an inverse variance, >= 0): its
        residual is multiplied by sqrt(weight) before the loss (so
        ``f_scale_px`` applies to the weighted residual). Default: all alike.

    Returns
    -------
    cam_params, board_params : ndarray
        Refined copies.
    info : AdjustmentInfo
    """
    check_choice("intrinsics", intrinsics, INTRINSICS)
    check_choice("loss", loss, LOSSES)
    check_choice("solver", solver, ("schur", "scipy"))
    n_cams = cam_params.shape[0]
    if cam_params.shape != (n_cams, N_CAM_PARAMS):
        raise ValueError(f"cam_params has shape {cam_params.shape} but expected (n_cams, {N_CAM_PARAMS})")
    n_dist = np.broadcast_to(np.asarray(n_dist, int), (n_cams,))
    if not np.isin(n_dist, (4, 5, 8)).all():
        raise ValueError(f"n_dist is {n_dist.tolist()} but each camera refines 4, 5 or 8 coefficients")
    keep = np.zeros(n_cams, bool) if fixed_intrinsics is None else np.asarray(fixed_intrinsics, bool)
    free = np.zeros((n_cams, N_CAM_PARAMS), bool)
    free[:, :6] = True
    if intrinsics == "refine":
        free[:, 6:10] = ~keep[:, None]
        free[:, 10:] = (np.arange(N_DIST_PARAMS) < n_dist[:, None]) & ~keep[:, None]
    free[fixed_camera, :6] = False
    args = (board_points, obs_cam, obs_view, obs_point, observed, _fisheye_rows(fisheye, n_cams))
    scale = None
    if weights is not None:
        w = np.asarray(weights, dtype=float)
        if w.shape != (obs_cam.size,) or not (np.isfinite(w).all() and (w >= 0).all()):
            raise ValueError(f"weights has shape {w.shape} but expected ({obs_cam.size},) finite values >= 0")
        scale = np.sqrt(w)
    if solver == "scipy":
        return _adjust_scipy(cam_params, board_params, free, args, loss=loss, f_scale=f_scale_px,
                             max_nfev=2 * max_iterations, ftol=ftol, scale=scale)
    return _adjust_schur(cam_params, board_params, free, args, loss=loss, f_scale=f_scale_px,
                         max_iterations=max_iterations, ftol=ftol, scale=scale)


def robust_loss(s: _F, loss: Loss) -> tuple[_F, _F]:
    """Robust loss rho(s) of squared scaled residuals s, and its derivative (the IRLS weight), as scipy's
    ``least_squares`` defines them (checked against it in the tests)."""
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


def _adjust_schur(cams0: _F, boards0: _F, free: NDArray[np.bool_], args: _Observations, *, loss: Loss,
                  f_scale: float, max_iterations: int, ftol: float, scale: _F | None = None,
                  ) -> tuple[_F, _F, AdjustmentInfo]:
    obs_cam, obs_view = args[1], args[2]
    n_cams, n_views, n_obs = cams0.shape[0], boards0.shape[0], obs_cam.size
    # Camera columns up to the last one any camera frees (15 for the 5-coefficient model): the
    # normal equations need no rows for coefficients every camera holds.
    k = int(np.flatnonzero(free.any(axis=0)).max()) + 1 if free.any() else 6
    free = free[:, :k]
    # Indicator matrices that sum per-observation blocks per view and per (camera, view) pair.
    ones = np.ones(n_obs)
    by_view = csr_matrix((ones, (obs_view, np.arange(n_obs))), shape=(n_views, n_obs))
    by_pair = csr_matrix((ones, (obs_cam * n_views + obs_view, np.arange(n_obs))), shape=(n_cams * n_views, n_obs))
    fixed_cols = ~free                                                     # (n_cams, k)
    fixed_obs = fixed_cols[obs_cam]                                        # (n_obs, k)

    def cost_of(res: _F) -> float:
        s = np.sum(res * res, axis=1) / f_scale ** 2
        return 0.5 * f_scale ** 2 * robust_loss(s, loss)[0].sum()

    cams, boards = cams0.copy(), boards0.copy()
    res, J = _fit_residuals_and_jacobian(cams, boards, args, scale)
    cost = cost_of(res)
    history = [cost]
    lam, message, success, it = 1e-3, "maximum number of iterations reached", False, 0
    for it in range(1, max_iterations + 1):  # noqa: B007 (read after the loop)
        w = robust_loss(np.sum(res * res, axis=1) / f_scale ** 2, loss)[1]
        Jc = np.where(fixed_obs[:, None, :], 0.0, J[:, :, :k]) * np.sqrt(w)[:, None, None]
        Jv = J[:, :, N_CAM_PARAMS:] * np.sqrt(w)[:, None, None]
        rw = res * np.sqrt(w)[:, None]
        Hcc = np.zeros((n_cams, k, k))
        gc = np.zeros((n_cams, k))
        for c in range(n_cams):  # cameras are few; each block sums that camera's corners
            m = obs_cam == c
            Jm = Jc[m].reshape(-1, k)
            Hcc[c] = Jm.T @ Jm
            gc[c] = Jm.T @ rw[m].ravel()
        Hvv = (by_view @ np.einsum("nai,naj->nij", Jv, Jv).reshape(n_obs, 36)).reshape(n_views, 6, 6)
        gv = (by_view @ np.einsum("nai,na->ni", Jv, rw)).reshape(n_views, 6)
        Hcv = (by_pair @ np.einsum("nai,naj->nij", Jc, Jv).reshape(n_obs, 6 * k)).reshape(n_cams, n_views, k, 6)
        diag_c = np.einsum("cii->ci", Hcc).copy()
        diag_c[fixed_cols] = 1.0
        diag_v = np.einsum("vii->vi", Hvv).copy()
        while True:
            A = Hcc + _diag_blocks(lam * diag_c + fixed_cols * 1.0)
            B = Hvv + _diag_blocks(lam * diag_v)
            Binv = np.linalg.inv(B)                                           # (n_views, 6, 6)
            HcvB = np.einsum("cvij,vjk->cvik", Hcv, Binv)                    # Hcv Hvv^-1
            S = _block_diag(A) - np.einsum("cvik,dvjk->cidj", HcvB, Hcv).reshape(k * n_cams, k * n_cams)
            rhs = -gc.ravel() + np.einsum("cvik,vk->ci", HcvB, gv).ravel()
            try:  # S is symmetric positive definite once damped
                dc = cho_solve(cho_factor(S), rhs).reshape(n_cams, k)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            dv = -np.einsum("vij,vj->vi", Binv, gv + np.einsum("cvij,ci->vj", Hcv, dc))
            dc[fixed_cols] = 0.0
            new_c, new_b = cams.copy(), boards + dv
            new_c[:, :k] += dc
            new_res = _fit_residuals(new_c, new_b, args, scale)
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
        history.append(new_cost)
        cams, boards, cost = new_c, new_b, new_cost
        lam = max(lam / 10, 1e-9)
        if drop < ftol:
            message, success = f"relative cost reduction {drop:.1e} below ftol {ftol:g}", True
            break
        # A crawl along a nearly flat direction (the rational model's numerator and denominator
        # scaling together) that moves the cost by < 1e-6 over 10 steps is converged too.
        if len(history) > 10 and (history[-11] - cost) / max(cost, 1e-300) < 1e-6:
            stalled = (history[-11] - cost) / max(cost, 1e-300)
            message, success = f"relative cost reduction {stalled:.1e} over the last 10 iterations", True
            break
        res, J = _fit_residuals_and_jacobian(cams, boards, args, scale)
    return cams, boards, AdjustmentInfo(success=success, message=message, n_iterations=it, cost=float(cost))


def _diag_blocks(d: _F) -> _F:
    """Diagonal matrices from rows of ``d``, (n, k) -> (n, k, k)."""
    return d[:, :, None] * np.eye(d.shape[1])


def _block_diag(blocks: _F) -> _F:
    """A block-diagonal matrix from (n, k, k) blocks, shape (n k, n k)."""
    n, k, _ = blocks.shape
    out = np.zeros((n, k, n, k))
    out[np.arange(n), :, np.arange(n), :] = blocks
    return out.reshape(n * k, n * k)


def _adjust_scipy(cams0: _F, boards0: _F, free: NDArray[np.bool_], args: _Observations, *, loss: Loss,
                  f_scale: float, max_nfev: int, ftol: float, scale: _F | None = None,
                  ) -> tuple[_F, _F, AdjustmentInfo]:
    obs_cam, obs_view = args[1], args[2]
    n_views, n_obs = boards0.shape[0], obs_cam.size
    col = np.full(free.shape, -1)
    col[free] = np.arange(free.sum())
    n_cam_free = int(free.sum())
    # Jacobian layout: each residual pair depends on its camera's free parameters and its view's 6.
    cols = np.concatenate([col[obs_cam], n_cam_free + 6 * obs_view[:, None] + np.arange(6)], axis=1)
    cols = np.broadcast_to(cols[:, None, :], (n_obs, 2, N_CAM_PARAMS + 6))
    rows = np.broadcast_to(2 * np.arange(n_obs)[:, None, None] + np.arange(2)[None, :, None], cols.shape)
    keep = cols >= 0
    rows, cols = rows[keep], cols[keep]
    shape = (2 * n_obs, n_cam_free + 6 * n_views)

    def unpack(x: _F) -> tuple[_F, _F]:
        cams = cams0.copy()
        cams[free] = x[:n_cam_free]
        return cams, x[n_cam_free:].reshape(n_views, 6)

    def fun(x: _F) -> _F:
        cams, boards = unpack(x)
        return _fit_residuals(cams, boards, args, scale).ravel()

    def jac(x: _F) -> csr_matrix:
        cams, boards = unpack(x)
        _, J = _fit_residuals_and_jacobian(cams, boards, args, scale)
        return csr_matrix((J[keep], (rows, cols)), shape=shape)

    x0 = np.concatenate([cams0[free], boards0.ravel()])
    res = least_squares(fun, x0, jac=jac, method="trf", loss=loss, f_scale=f_scale, tr_solver="lsmr",
                        tr_options={"atol": 1e-10, "btol": 1e-10}, x_scale="jac", max_nfev=max_nfev,
                        ftol=ftol, xtol=1e-12, gtol=1e-12)
    cams, boards = unpack(res.x)
    return cams, boards.copy(), AdjustmentInfo(success=bool(res.success), message=str(res.message),
                                               n_iterations=int(res.nfev), cost=float(res.cost))
