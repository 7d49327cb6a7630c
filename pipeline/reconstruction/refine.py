"""Non-linear refinement of triangulated points: reprojection error, full lens model.

Each point is moved to minimise the confidence-weighted squared distance, in
distorted image pixels, between its projection (:meth:`Camera.project`, the
full OpenCV model) and the detections of the cameras that a mask allows. All
points are solved together by Levenberg-Marquardt: a 3 x 3 system per point,
with the analytic Jacobian of the projection (:func:`Camera.project_jacobian`,
from :mod:`sportspose.pipeline.camera.projection`).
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
    proj = cameras.project(points)
    d2 = ((proj - pixels) ** 2).sum(axis=-1)
    n = mask.sum(axis=1)
    total = np.where(mask, d2, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.sqrt(total / n)
    return np.where((n > 0) & np.isfinite(out), out, np.nan)


def _cost(cameras: "CameraGroup", points: NDArray[np.float64], pixels: NDArray[np.float64],
          w2: NDArray[np.float64]) -> NDArray[np.float64]:
    """Weighted squared reprojection error per point, (n,): w2 (n, C) squared weights (0: not used)."""
    total = np.zeros(points.shape[0])
    for c, camera in enumerate(cameras):
        r = camera.project(points) - pixels[:, c]
        total += np.where(w2[:, c] > 0, w2[:, c] * (r * r).sum(axis=1), 0.0)
    return total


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
    X, P, W2 = x[idx], pix[idx], w[idx] ** 2
    cost = _cost(cameras, X, P, W2)
    lam = np.full(X.shape[0], _LAMBDA0)
    for _ in range(iterations):
        # J^T W J (its 6 unique entries) and J^T W r, summed over the cameras; every point is
        # projected into every camera (a loop over cameras, points batched), weight 0 where unused.
        A = np.zeros((6, X.shape[0]))
        g = np.zeros((3, X.shape[0]))
        for c, camera in enumerate(cameras):
            proj, J = camera.project_jacobian(X)
            r = proj - P[:, c]
            wc = np.where((W2[:, c] > 0) & np.isfinite(J).all(axis=(1, 2)) & np.isfinite(r).all(axis=1),
                          W2[:, c], 0.0)
            J = np.where(wc[:, None, None] > 0, J, 0.0)
            r = np.where(wc[:, None] > 0, r, 0.0)
            j0, j1 = J[:, 0].T * wc, J[:, 1].T * wc                     # (3, n): rows of J, weighted
            for k, (i, m) in enumerate(_SYM):
                A[k] += j0[i] * J[:, 0, m] + j1[i] * J[:, 1, m]
            g += j0 * r[:, 0] + j1 * r[:, 1]
        diag, eps = 1.0 + lam, lam * 1e-12                             # M + lam (diag(M) + 1e-12 I)
        step = -solve_symmetric3(A[0] * diag + eps, A[1], A[2], A[3] * diag + eps, A[4],
                                 A[5] * diag + eps, g[0], g[1], g[2])
        X_new = X + np.where(np.isfinite(step), step, 0.0)
        cost_new = _cost(cameras, X_new, P, W2)
        better = np.isfinite(cost_new) & (cost_new < cost)
        X = np.where(better[:, None], X_new, X)
        cost = np.where(better, cost_new, cost)
        lam = np.where(better, lam * 0.3, lam * 10.0)
    x[idx] = X
    return x
