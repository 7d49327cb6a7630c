"""Non-linear refinement of triangulated points: reprojection error, full lens model.

Each point is moved to minimise the confidence-weighted squared distance, in
distorted image pixels, between its projection (:meth:`Camera.project`, the
full OpenCV model) and the detections of the cameras that a mask allows. All
points are solved together by Levenberg-Marquardt: a 3 x 3 system per point,
with the analytic Jacobian of the projection (:meth:`CameraGroup.project_jacobian`:
every point into every camera at once, :func:`.projection.project_cameras`).
"""
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.linalg import solve_symmetric3

if TYPE_CHECKING:
    from sportspose.pipeline.camera.group import CameraGroup

_LAMBDA0 = 1e-3        # initial LM damping, relative to the diagonal of J^T J
_SYM = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))   # the unique entries of a symmetric 3 x 3


def reprojection_error(cameras: "CameraGroup", points: NDArray[np.float64], pixels: NDArray[np.float64],
                       mask: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Root-mean-square reprojection error over the masked cameras.

    Parameters
    ----------
    cameras : CameraGroup
    points : ndarray, shape (n_points, 3)
    pixels : ndarray, shape (n_points, n_cams, 2)
        Detections, distorted pixels.
    mask : ndarray of bool, shape (n_points, n_cams)

    Returns
    -------
    ndarray, shape (n_points,)
        px; NaN where the point is NaN or no camera is masked in.
    """
    # (C, n) arrays on the projection's own layout; d2 back to (n, C) to sum over the cameras as before
    proj, pix = cameras.project(points).transpose(1, 2, 0), np.asarray(pixels, dtype=float).transpose(1, 2, 0)
    dx, dy = proj[:, 0] - pix[:, 0], proj[:, 1] - pix[:, 1]
    d2 = np.ascontiguousarray((dx * dx + dy * dy).T)
    n = mask.sum(axis=1)
    total = np.where(mask, d2, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.sqrt(total / n)
    return np.where((n > 0) & np.isfinite(out), out, np.nan)


def _cost(r: NDArray[np.float64], w2: NDArray[np.float64]) -> NDArray[np.float64]:
    """Weighted squared reprojection error per point, (n,), of residuals r (C, 2, n); w2 (C, n) (0: not used)."""
    return np.where(w2 > 0, w2 * (r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1]), 0.0).sum(axis=0)


def _normal_equations(r: NDArray[np.float64], J: NDArray[np.float64], w2: NDArray[np.float64]
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """J^T W J (its 6 unique entries, (6, n)) and J^T W r ((3, n)), summed over the cameras in order.

    r (C, 2, n) residuals, J (C, 2, 3, n) their derivative by the point, w2 (C, n) squared weights
    (0: not used); a camera whose residual or derivative is not finite is left out of the point.
    """
    if np.isfinite(r.sum() + J.sum()):
        # All finite (the usual case): weight 0 alone leaves a camera out.
        jw = J * w2[:, None, None]
    else:
        ok = (w2 > 0) & np.isfinite(J).all(axis=(1, 2)) & np.isfinite(r).all(axis=1)
        J = np.where(ok[:, None, None], J, 0.0)
        r = np.where(ok[:, None], r, 0.0)
        jw = J * np.where(ok, w2, 0.0)[:, None, None]                   # rows of J, weighted
    A = np.empty((6, r.shape[-1]))
    for k, (i, m) in enumerate(_SYM):
        np.sum(jw[:, 0, i] * J[:, 0, m] + jw[:, 1, i] * J[:, 1, m], axis=0, out=A[k])
    g = (jw[:, 0] * r[:, None, 0] + jw[:, 1] * r[:, None, 1]).sum(axis=0)
    return A, g


def refine_points(cameras: "CameraGroup", points: ArrayLike, pixels: ArrayLike, weights: ArrayLike, *,
                  iterations: int = 3) -> NDArray[np.float64]:
    """Minimise the weighted reprojection error of each point over its cameras.

    Parameters
    ----------
    cameras : CameraGroup
        n_cams cameras.
    points : ndarray, shape (n_points, 3)
        Starting points (the linear estimate), mm. NaN rows are left NaN.
    pixels : ndarray, shape (n_points, n_cams, 2)
        Detections, distorted pixels.
    weights : ndarray, shape (n_points, n_cams)
        Residual weights (confidence); 0 leaves a camera out of a point.
    iterations : int
        Levenberg-Marquardt iterations.

    Returns
    -------
    ndarray, shape (n_points, 3)
        Refined points. A point whose cost would rise keeps its previous value,
        so the result never reprojects worse than the start.
    """
    x = np.array(points, dtype=float)
    pixels = np.asarray(pixels, dtype=float)
    w = np.where(np.isfinite(pixels).all(axis=-1), np.asarray(weights, dtype=float), 0.0)
    w = np.where(np.isfinite(w), w, 0.0)
    pix = np.where(w[..., None] > 0, pixels, 0.0)
    live = np.isfinite(x).all(axis=1) & ((w > 0).sum(axis=1) >= 2)
    if not live.any() or iterations == 0:
        return x
    idx = np.flatnonzero(live)
    X = x[idx]
    # Cameras first, components contiguous (C, 2, n), as CameraGroup.project_jacobian lays its arrays out.
    P, W2 = np.ascontiguousarray(pix[idx].transpose(1, 2, 0)), np.ascontiguousarray((w[idx] ** 2).T)
    # Every point is projected into every camera at once (weight 0 where unused). The cost takes
    # CameraGroup.project (x / z, as Camera.project), the normal equations the pixels and Jacobian
    # of project_jacobian (x * (1 / z)): the accept / reject decisions stay those of the
    # per-camera code to the bit. The normal equations at a tried point are kept where it is taken.
    proj, J = cameras.project_jacobian(X)
    cost = _cost(cameras.project(X).transpose(1, 2, 0) - P, W2)
    A, g = _normal_equations(proj.transpose(1, 2, 0) - P, J.transpose(1, 2, 3, 0), W2)
    lam = np.full(X.shape[0], _LAMBDA0)
    for it in range(iterations):
        diag, eps = 1.0 + lam, lam * 1e-12                             # M + lam (diag(M) + 1e-12 I)
        step = -solve_symmetric3(A[0] * diag + eps, A[1], A[2], A[3] * diag + eps, A[4],
                                 A[5] * diag + eps, g[0], g[1], g[2])
        X_new = X + np.where(np.isfinite(step), step, 0.0)
        cost_new = _cost(cameras.project(X_new).transpose(1, 2, 0) - P, W2)
        better = np.isfinite(cost_new) & (cost_new < cost)
        X = np.where(better[:, None], X_new, X)
        cost = np.where(better, cost_new, cost)
        lam = np.where(better, lam * 0.3, lam * 10.0)
        if it < iterations - 1:                                        # the next iteration's system
            proj, J = cameras.project_jacobian(X_new)
            A_new, g_new = _normal_equations(proj.transpose(1, 2, 0) - P, J.transpose(1, 2, 3, 0), W2)
            A, g = np.where(better, A_new, A), np.where(better, g_new, g)
    x[idx] = X
    return x
