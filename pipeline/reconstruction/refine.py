"""Non-linear refinement of triangulated points: reprojection error, full lens model.

Each point is moved to minimise the confidence-weighted squared distance, in
distorted image pixels, between its projection (:meth:`Camera.project`, the
full OpenCV model) and the detections of the cameras that a mask allows. All
points are solved together by Levenberg-Marquardt: a 3 x 3 system per point,
with the analytic Jacobian of the projection (:func:`Camera.project_jacobian`,
from :mod:`sportspose.pipeline.camera.projection`).
"""
import numpy as np

from sportspose.pipeline.linalg import solve_symmetric3

_LAMBDA0 = 1e-3        # initial LM damping, relative to the diagonal of J^T J


def reprojection_error(cameras, points, pixels, mask):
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


def _cost(cameras, points, pixels, weights, members):
    total = np.zeros(points.shape[0])
    for c, camera in enumerate(cameras):
        m = members[c]
        r = camera.project(points[m]) - pixels[m, c]
        total[m] += weights[m, c] ** 2 * (r * r).sum(axis=1)
    return total


def refine_points(cameras, points, pixels, weights, *, iterations=3):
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
    X, P, W = x[idx], pix[idx], w[idx]
    members = [np.flatnonzero(W[:, c] > 0) for c in range(len(cameras))]  # points each camera sees
    cost = _cost(cameras, X, P, W, members)
    lam = np.full(X.shape[0], _LAMBDA0)
    eye = np.eye(3)
    for _ in range(iterations):
        JtJ = np.zeros((X.shape[0], 3, 3))
        Jtr = np.zeros((X.shape[0], 3))
        for c, camera in enumerate(cameras):  # a loop over cameras; points are batched
            m = members[c]
            proj, J = camera.project_jacobian(X[m])
            r = proj - P[m, c]
            ok = np.isfinite(J).all(axis=(1, 2)) & np.isfinite(r).all(axis=1)
            wc = np.where(ok, W[m, c] ** 2, 0.0)
            J = np.where(ok[:, None, None], J, 0.0)
            r = np.where(ok[:, None], r, 0.0)
            Jw = J * wc[:, None, None]
            JtJ[m] += np.einsum("nki,nkj->nij", Jw, J)
            Jtr[m] += np.einsum("nki,nk->ni", Jw, r)
        damped = JtJ + lam[:, None, None] * (np.diagonal(JtJ, axis1=1, axis2=2)[:, :, None] * eye + 1e-12 * eye)
        step = -solve_symmetric3(damped[:, 0, 0], damped[:, 0, 1], damped[:, 0, 2], damped[:, 1, 1],
                                 damped[:, 1, 2], damped[:, 2, 2], Jtr[:, 0], Jtr[:, 1], Jtr[:, 2])
        X_new = X + np.where(np.isfinite(step), step, 0.0)
        cost_new = _cost(cameras, X_new, P, W, members)
        better = np.isfinite(cost_new) & (cost_new < cost)
        X = np.where(better[:, None], X_new, X)
        cost = np.where(better, cost_new, cost)
        lam = np.where(better, lam * 0.3, lam * 10.0)
    x[idx] = X
    return x
