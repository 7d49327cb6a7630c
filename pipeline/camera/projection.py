"""The camera model's maths in one place: pinhole, OpenCV lens distortion, pixels, and their Jacobians.

Pure batched functions, used by :class:`~sportspose.pipeline.camera.model.Camera`,
the bundle adjustment (:mod:`sportspose.pipeline.calibration.bundle_adjust`)
and the point refinement (:mod:`sportspose.pipeline.reconstruction.refine`).
A point in camera coordinates ``(X, Y, Z)`` maps to normalised coordinates
``(x, y) = (X / Z, Y / Z)``, is distorted to ``(xd, yd)`` and scaled to pixels
``(fx xd + cx, fy yd + cy)`` (skew ignored, as ``cv2.projectPoints`` does).

Distortion coefficients follow OpenCV's order:

- standard model, 4, 5 or 8 values ``(k1, k2, p1, p2[, k3[, k4, k5, k6]])``:
  rational radial ``(1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + k5 r^4 + k6 r^6)``
  plus tangential ``p1, p2`` (``cv2.projectPoints``);
- fisheye, 4 values ``(k1, k2, k3, k4)``: ``theta_d = theta (1 + k1 theta^2 +
  ... + k4 theta^8)`` with ``theta = atan(r)`` (``cv2.fisheye.projectPoints``).

Every parameter array broadcasts against the points' leading shape: one
camera's ``(5,)`` coefficients for ``(n, 3)`` points, or ``(n, 5)`` of one
camera per row, as the bundle adjustment has them.
"""
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

# r (in normalised coordinates) below which the fisheye model uses its limit r -> 0.
_FISHEYE_SMALL_R = 1e-8


class ProjectionJacobian(NamedTuple):
    """Pixels and their derivatives (see :func:`project_jacobian`)."""

    pixels: NDArray[np.float64]          # (..., 2)
    d_points: NDArray[np.float64]        # (..., 2, 3) d pixel / d camera-frame point
    d_focal: NDArray[np.float64]         # (..., 2)    d u / d fx, d v / d fy (the distorted normalised coordinates)
    d_coefficients: NDArray[np.float64]  # (..., 2, n) d pixel / d distortion coefficient, in their order


def _check_coefficients(coefficients: ArrayLike, fisheye: bool) -> NDArray[np.float64]:
    c = np.asarray(coefficients, dtype=float)
    allowed = (4,) if fisheye else (4, 5, 8)
    if c.ndim == 0 or c.shape[-1] not in allowed:
        model = "fisheye" if fisheye else "standard"
        raise ValueError(f"{model} distortion takes {' or '.join(map(str, allowed))} coefficients, "
                         f"got shape {c.shape}")
    return c


def distort(xy: ArrayLike, coefficients: ArrayLike, *, fisheye: bool = False) -> NDArray[np.float64]:
    """Lens distortion of normalised image coordinates.

    Parameters
    ----------
    xy : ndarray, shape (..., 2)
        Undistorted normalised coordinates (x/z, y/z).
    coefficients : ndarray, shape (..., n)
        OpenCV order; n = 4, 5 or 8, fisheye 4 (module docstring).
    fisheye : bool

    Returns
    -------
    ndarray, shape (..., 2)
        Distorted normalised coordinates.
    """
    xy = np.asarray(xy, dtype=float)
    d = _distort(xy[..., 0], xy[..., 1], _check_coefficients(coefficients, fisheye), fisheye, False)
    return np.stack([d.xd, d.yd], axis=-1)


def distort_jacobian(xy: ArrayLike, coefficients: ArrayLike, *, fisheye: bool = False
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Distorted coordinates and their derivatives.

    Parameters
    ----------
    xy, coefficients, fisheye
        As :func:`distort`.

    Returns
    -------
    xd : ndarray, shape (..., 2)
    d_xy : ndarray, shape (..., 2, 2)
        ``d_xy[..., i, j] = d xd_i / d xy_j``.
    d_coefficients : ndarray, shape (..., 2, n)
        Derivative by each coefficient, in the coefficients' order.
    """
    xy = np.asarray(xy, dtype=float)
    d = _distort(xy[..., 0], xy[..., 1], _check_coefficients(coefficients, fisheye), fisheye, True)
    assert d.dxx is not None and d.dxy is not None and d.dyx is not None and d.dyy is not None  # jacobian=True
    d_xy = np.stack([np.stack([d.dxx, d.dxy], -1), np.stack([d.dyx, d.dyy], -1)], -2)
    return np.stack([d.xd, d.yd], axis=-1), d_xy, _coefficient_columns(d, 1.0, 1.0)


class _Distorted(NamedTuple):
    """Distorted coordinates by component and, when asked for, their derivatives."""

    xd: NDArray[np.float64]
    yd: NDArray[np.float64]
    dxx: NDArray[np.float64] | None = None      # d xd / d x
    dxy: NDArray[np.float64] | None = None      # d xd / d y
    dyx: NDArray[np.float64] | None = None
    dyy: NDArray[np.float64] | None = None
    # (d xd / d c_k, d yd / d c_k) per coefficient
    by_coefficient: tuple[tuple[NDArray[np.float64], NDArray[np.float64]], ...] = ()


def _coefficient_columns(d: _Distorted, fx: float | NDArray[np.float64],
                         fy: float | NDArray[np.float64]) -> NDArray[np.float64]:
    """(..., 2, n) derivatives by the coefficients, rows scaled by fx and fy."""
    shape = np.broadcast(d.xd, d.yd).shape
    out = np.empty(shape + (2, len(d.by_coefficient)))
    for k, (a, b) in enumerate(d.by_coefficient):
        out[..., 0, k] = fx * a
        out[..., 1, k] = fy * b
    return out


def _distort(x: NDArray[np.float64], y: NDArray[np.float64], c: NDArray[np.float64], fisheye: bool,
             jacobian: bool, by_coefficient: bool = True) -> _Distorted:
    """The lens model; with ``jacobian``, d xd / d xy and (unless not ``by_coefficient``) by each coefficient."""
    if fisheye:
        return _distort_fisheye(x, y, c, jacobian, by_coefficient)
    n = c.shape[-1]
    k1, k2, p1, p2 = c[..., 0], c[..., 1], c[..., 2], c[..., 3]
    k3 = c[..., 4] if n > 4 else 0.0
    r2 = x * x + y * y
    num = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    if n == 8:
        k4, k5, k6 = c[..., 5], c[..., 6], c[..., 7]
        den = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
        radial = num / den
    else:
        radial = num
    xy2 = 2 * x * y
    xd = x * radial + p1 * xy2 + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + p2 * xy2
    if not jacobian:
        return _Distorted(xd, yd)
    # d radial / d r2
    g = k1 + r2 * (2 * k2 + 3 * k3 * r2)
    if n == 8:
        g = (g - radial * (k4 + r2 * (2 * k5 + 3 * k6 * r2))) / den
    cross = xy2 * g + 2 * p1 * x + 2 * p2 * y
    dxx = radial + 2 * x * x * g + 2 * p1 * y + 6 * p2 * x
    dyy = radial + 2 * y * y * g + 6 * p1 * y + 2 * p2 * x
    if not by_coefficient:
        return _Distorted(xd, yd, dxx, cross, cross, dyy)
    r4 = r2 * r2
    inv_den = 1.0 / den if n == 8 else 1.0
    rk = [r2 * inv_den, r4 * inv_den]                                       # d radial / d k1, k2
    cols = [(x * rk[0], y * rk[0]), (x * rk[1], y * rk[1]), (xy2, r2 + 2 * y * y), (r2 + 2 * x * x, xy2)]
    if n > 4:
        cols.append((x * r4 * r2 * inv_den, y * r4 * r2 * inv_den))
    if n == 8:
        for rn in (r2, r4, r4 * r2):                                        # d radial / d k4, k5, k6
            d = -radial * rn * inv_den
            cols.append((x * d, y * d))
    return _Distorted(xd, yd, dxx, cross, cross, dyy, tuple(cols))


def _distort_fisheye(x: NDArray[np.float64], y: NDArray[np.float64], c: NDArray[np.float64],
                     jacobian: bool, by_coefficient: bool = True) -> _Distorted:
    k1, k2, k3, k4 = c[..., 0], c[..., 1], c[..., 2], c[..., 3]
    r2 = x * x + y * y
    r = np.sqrt(r2)
    small = r < _FISHEYE_SMALL_R
    safe_r = np.where(small, 1.0, r)
    theta = np.arctan(r)
    t2 = theta * theta
    poly = 1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))
    theta_over_r = np.where(small, 1.0, theta / safe_r)
    s = theta_over_r * poly                                                 # theta_d / r, 1 at r = 0
    if not jacobian:
        return _Distorted(x * s, y * s)
    # q = (d s / d r) / r, with its limit 2 (k1 - 1/3) as r -> 0 (s = 1 + (k1 - 1/3) r^2 + O(r^4)).
    dtheta_d = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + 9 * k4 * t2)))
    q = np.where(small, 2 * (k1 - 1.0 / 3.0),
                 (dtheta_d * safe_r / (1 + r2) - theta * poly) / (safe_r * safe_r * safe_r))
    cross = x * y * q
    if not by_coefficient:
        return _Distorted(x * s, y * s, s + x * x * q, cross, cross, s + y * y * q)
    powers = [theta_over_r * t2, theta_over_r * t2 * t2, theta_over_r * t2 ** 3, theta_over_r * t2 ** 4]
    return _Distorted(x * s, y * s, s + x * x * q, cross, cross, s + y * y * q, tuple((x * p, y * p) for p in powers))


def to_pixels(xd: ArrayLike, focal: NDArray[np.float64], principal_point: NDArray[np.float64]) -> NDArray[np.float64]:
    """Pixels of distorted normalised coordinates: ``(fx xd + cx, fy yd + cy)``.

    Parameters
    ----------
    xd : ndarray, shape (..., 2)
    focal : ndarray, shape (..., 2)
        (fx, fy), px.
    principal_point : ndarray, shape (..., 2)
        (cx, cy), px.

    Returns
    -------
    ndarray, shape (..., 2)
    """
    return np.asarray(xd, dtype=float) * focal + principal_point


def project(points: ArrayLike, focal: ArrayLike, principal_point: ArrayLike, coefficients: ArrayLike, *,
            fisheye: bool = False) -> NDArray[np.float64]:
    """Pixels of camera-frame points (the whole model).

    Parameters
    ----------
    points : ndarray, shape (..., 3)
        Camera coordinates (any unit). NaN propagates.
    focal, principal_point : ndarray, shape (..., 2)
        (fx, fy) and (cx, cy), px.
    coefficients : ndarray, shape (..., n)
        Distortion, OpenCV order (module docstring).
    fisheye : bool

    Returns
    -------
    ndarray, shape (..., 2)
        As ``cv2.projectPoints`` (``cv2.fisheye.projectPoints`` when fisheye)
        with zero rotation and translation.
    """
    points = np.asarray(points, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = points[..., 0] / points[..., 2], points[..., 1] / points[..., 2]
    d = _distort(x, y, _check_coefficients(coefficients, fisheye), fisheye, False)
    f, pp = np.asarray(focal, dtype=float), np.asarray(principal_point, dtype=float)
    return np.stack([f[..., 0] * d.xd + pp[..., 0], f[..., 1] * d.yd + pp[..., 1]], axis=-1)


def project_jacobian(points: ArrayLike, focal: ArrayLike, principal_point: ArrayLike, coefficients: ArrayLike, *,
                     fisheye: bool = False) -> ProjectionJacobian:
    """Pixels of camera-frame points and their analytic derivatives.

    Parameters
    ----------
    points, focal, principal_point, coefficients, fisheye
        As :func:`project`.

    Returns
    -------
    ProjectionJacobian
        ``pixels`` (..., 2); ``d_points`` (..., 2, 3) by the camera-frame
        point; ``d_focal`` (..., 2), the derivative of u by fx and of v by fy
        (the other two are 0); ``d_coefficients`` (..., 2, n). The derivative by
        the principal point is the identity.
    """
    points = np.asarray(points, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        iz = 1.0 / points[..., 2]
        x, y = points[..., 0] * iz, points[..., 1] * iz
        d = _distort(x, y, _check_coefficients(coefficients, fisheye), fisheye, True)
    assert d.dxx is not None and d.dxy is not None and d.dyx is not None and d.dyy is not None  # jacobian=True
    f, pp = np.asarray(focal, dtype=float), np.asarray(principal_point, dtype=float)
    fx, fy = f[..., 0], f[..., 1]
    pixels = np.stack([fx * d.xd + pp[..., 0], fy * d.yd + pp[..., 1]], axis=-1)
    # d pixel / d point = diag(f) (d xd / d xy) (d xy / d point), d xy / d point = [[iz, 0, -x iz], [0, iz, -y iz]].
    d_points = np.empty(pixels.shape[:-1] + (2, 3))
    for row, (fr, a, b) in enumerate(((fx, d.dxx, d.dxy), (fy, d.dyx, d.dyy))):
        s = fr * iz
        d_points[..., row, 0] = s * a
        d_points[..., row, 1] = s * b
        d_points[..., row, 2] = -s * (a * x + b * y)
    return ProjectionJacobian(pixels=pixels, d_points=d_points, d_focal=np.stack([d.xd, d.yd], axis=-1),
                              d_coefficients=_coefficient_columns(d, fx, fy))


def project_cameras(points: ArrayLike, rotation: ArrayLike, translation: ArrayLike, focal: ArrayLike,
                    principal_point: ArrayLike, coefficients: ArrayLike, *, fisheye: bool = False,
                    jacobian: bool = False) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Pixels of world points in several cameras of one lens model at once (and d pixel / d point).

    The same arithmetic as :func:`project` (:func:`project_jacobian` when
    ``jacobian``) of ``points @ R.T + t`` per camera, on (n_cams, n) arrays:
    a few large numpy operations instead of a few per camera.

    Parameters
    ----------
    points : ndarray, shape (n, 3)
        World coordinates (any unit). NaN propagates.
    rotation : ndarray, shape (n_cams, 3, 3)
        World -> camera rotation matrices.
    translation : ndarray, shape (n_cams, 3)
    focal, principal_point : ndarray, shape (n_cams, 2)
        (fx, fy) and (cx, cy), px.
    coefficients : ndarray, shape (n_cams, k)
        Distortion, OpenCV order (module docstring), one model (k, fisheye) for all.
    fisheye, jacobian : bool

    Returns
    -------
    pixels : ndarray, shape (n_cams, n, 2)
    d_points : ndarray, shape (n_cams, n, 2, 3), or None unless ``jacobian``
        d pixel / d world point. Both are views of component-major arrays
        (n_cams, 2, n) and (n_cams, 2, 3, n): ``pixels[..., i]`` and
        ``d_points[..., i, j]`` are contiguous per camera.
    """
    points = np.asarray(points, dtype=float)
    R, t = np.asarray(rotation, dtype=float), np.asarray(translation, dtype=float)
    c = _check_coefficients(coefficients, fisheye)[:, None, :]            # (C, 1, k): over the points
    f, pp = np.asarray(focal, dtype=float)[:, :, None], np.asarray(principal_point, dtype=float)[:, :, None]
    # (C, 3, n), rows contiguous: the products of Camera.world_to_camera, in one matrix product
    cam = (R.reshape(-1, 3) @ points.T).reshape(R.shape[0], 3, points.shape[0])
    cam += t[:, :, None]
    pixels = np.empty((R.shape[0], 2, points.shape[0]))
    if not jacobian:
        with np.errstate(divide="ignore", invalid="ignore"):
            x, y = cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2]
        d = _distort(x, y, c, fisheye, False)
        np.add(f[:, 0] * d.xd, pp[:, 0], out=pixels[:, 0])
        np.add(f[:, 1] * d.yd, pp[:, 1], out=pixels[:, 1])
        return pixels.transpose(0, 2, 1), None
    with np.errstate(divide="ignore", invalid="ignore"):
        iz = 1.0 / cam[:, 2]
        x, y = cam[:, 0] * iz, cam[:, 1] * iz
        d = _distort(x, y, c, fisheye, True, by_coefficient=False)
    assert d.dxx is not None and d.dxy is not None and d.dyx is not None and d.dyy is not None  # jacobian=True
    np.add(f[:, 0] * d.xd, pp[:, 0], out=pixels[:, 0])
    np.add(f[:, 1] * d.yd, pp[:, 1], out=pixels[:, 1])
    # By the camera-frame point as project_jacobian, then by the world point: R^T (3 x 3) per row.
    d_cam = np.empty((R.shape[0], 2, 3, points.shape[0]))
    for row, (fr, a, b) in enumerate(((f[:, 0], d.dxx, d.dxy), (f[:, 1], d.dyx, d.dyy))):
        s = fr * iz
        np.multiply(s, a, out=d_cam[:, row, 0])
        np.multiply(s, b, out=d_cam[:, row, 1])
        np.multiply(-s, a * x + b * y, out=d_cam[:, row, 2])
    d_points = np.swapaxes(R, 1, 2)[:, None] @ d_cam                     # (C, 2, 3, n)
    return pixels.transpose(0, 2, 1), d_points.transpose(0, 3, 1, 2)
