"""The reprojection residual of the reconstruction: project with the pose, divide by depth, subtract the observation.

Every residual the reconstruction takes of a 3D point against an undistorted
detection (normalised image coordinates, :meth:`CameraGroup.undistort`) is
this one: the candidates' consensus sets and mean errors
(:mod:`.triangulation`), the path's node cost, the noise estimate and the
chosen points' consensus (:mod:`.path_cost`), and so the camera ablation's.
Each caller computes the camera coordinates ``[R | t] X`` in the layout its
hot loop needs (one (3C, 3) product, float32 or float64) and hands them to
:func:`residual_in_place`, which does the rest.

Behind-camera rule: a point on or behind a camera's image plane (depth
``z <= 0`` in that camera) has no residual in that camera. Its depth is
clamped to 0 before the division, so both components come out not finite
(+-inf, or NaN where the camera coordinate is 0); a missing detection (NaN)
gives NaN likewise. So such a camera is never within any threshold (a
comparison with NaN or inf is False: never an inlier, never in a consensus),
costs the cap of the robust node cost (``fmin`` keeps the cap), and is left
out wherever residuals are pooled (callers keep the finite ones). A point in
front of the camera gets ``x / z - x_obs`` (the float32 node cost
``x * (1 / z) - x_obs``, one division fewer in its hot loop).

The full lens model's pixel error of a refined point
(:func:`.refine.reprojection_error`, :meth:`Camera.project`) is not this
residual: it is measured in distorted pixels, after the choice.
"""
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["reprojection_residuals", "residual_in_place"]


def residual_in_place(x: NDArray[np.floating], y: NDArray[np.floating], z: NDArray[np.floating],
                      obs_x: ArrayLike, obs_y: ArrayLike, *, zeros: NDArray[np.floating] | None = None,
                      reciprocal: bool = False) -> None:
    """The residual from camera coordinates, in place (module docstring, with its behind-camera rule).

    ``x <- x / max(z, 0) - obs_x``, ``y <- y / max(z, 0) - obs_y``, ``z <- max(z, 0)``; with
    ``reciprocal``, ``z <- 1 / max(z, 0)`` and x, y multiplied by it instead of divided (one division
    instead of two: the float32 node cost's hot loop; the same rule, results within one rounding).

    Parameters
    ----------
    x, y, z : ndarray, shape (...)
        The point's coordinates in the camera (``[R | t] X``), one array per axis, same shape and
        dtype (float32 or float64); overwritten.
    obs_x, obs_y : array_like, broadcastable to (...)
        The detection, normalised coordinates; NaN where missing.
    zeros : ndarray, shape (...), optional
        A zero array of ``z``'s shape and dtype to clamp against (numpy's maximum against an array
        is vectorised, against a scalar not: the hot loops pass one they keep).
    """
    np.maximum(z, np.zeros_like(z) if zeros is None else zeros, out=z)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if reciprocal:
            np.divide(1.0, z, out=z)
            np.multiply(x, z, out=x)
            np.multiply(y, z, out=y)
        else:
            np.divide(x, z, out=x)
            np.divide(y, z, out=y)
        np.subtract(x, obs_x, out=x)
        np.subtract(y, obs_y, out=y)


def reprojection_residuals(points: ArrayLike, xy: ArrayLike, extrinsics: ArrayLike
                           ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Residual vectors of points in every camera and their depths (module docstring).

    Parameters
    ----------
    points : array_like, shape (..., 3)
        World coordinates, mm; NaN where none.
    xy : array_like, shape (..., n_cams, 2)
        The detections, undistorted normalised coordinates; NaN where missing (leading axes
        broadcast against the points').
    extrinsics : array_like, shape (n_cams, 3, 4)
        [R | t] per camera, t in mm.

    Returns
    -------
    residuals : ndarray, shape (..., n_cams, 2)
        Normalised coordinates (multiply by the focal length for ideal-image px); not finite where
        the point is on or behind the camera, or the detection missing.
    depth : ndarray, shape (..., n_cams)
        The depth in each camera, mm, clamped at 0 (0: on or behind it).
    """
    X = np.asarray(points, dtype=float)
    P = np.asarray(extrinsics, dtype=float)
    obs = np.asarray(xy, dtype=float)
    cam = (X.reshape(-1, 3) @ P[:, :, :3].reshape(-1, 3).T + P[:, :, 3].reshape(-1)).reshape(
        X.shape[:-1] + P.shape[:1] + (3,))                                               # (..., C, 3)
    residual_in_place(cam[..., 0], cam[..., 1], cam[..., 2], obs[..., 0], obs[..., 1])
    return cam[..., :2], cam[..., 2]
