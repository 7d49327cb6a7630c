"""One calibrated camera: OpenCV pinhole + distortion.

A camera maps a world point X (mm in memory) to camera coordinates R X + t,
then to pixels by OpenCV's model (:mod:`.projection`, the one implementation:
``cv2.projectPoints`` agrees, and ``cv2.fisheye.projectPoints`` for fisheye
cameras). On disk, calibration.toml holds translations in metres (Pose2Sim /
anipose layout, FORMATS.md); the conversion happens only in
:meth:`CameraGroup.from_toml` / :meth:`CameraGroup.to_toml`.
"""
import dataclasses
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.camera import projection
from sportspose.pipeline.camera.rotation import rodrigues_to_matrix
from sportspose.protocols.errors import InputError, check_finite, check_plain_name

_N_DIST = (4, 5, 8)


# Bounds of a real camera, well beyond any lens or rig: values past them are corrupt or in the wrong unit.
MAX_IMAGE_PX = 100_000.0
MAX_FOCAL_PX = 1e6
MAX_ABS_DISTORTION = 1e4
MAX_ROTATION_ANGLE = 2 * np.pi + 1e-9
MAX_TRANSLATION_MM = 1e6          # 1 km from the world origin

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
# OpenCV's result is finished by Newton's method where it misses its pixel by more than this.
_NEWTON_FROM_PX = 1e-6
_NEWTON_STEPS = 8


def _check_intrinsics(K: NDArray[np.float64], size: tuple[float, float], what: str) -> None:
    """K must be a pinhole matrix: finite, fx, fy > 0, [0, fy, cy] and [0, 0, 1] rows, centre near the image."""
    check_finite(f"{what}: matrix", K, allow_nan=False)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if not (0 < fx <= MAX_FOCAL_PX and 0 < fy <= MAX_FOCAL_PX):
        raise InputError(f"{what}: matrix has focal lengths fx = {fx:g}, fy = {fy:g} px but expected both "
                         f"positive (at most {MAX_FOCAL_PX:g})")
    if abs(K[1, 0]) > 1e-9 * fy or not np.allclose(K[2], [0.0, 0.0, 1.0], rtol=0, atol=1e-9):
        raise InputError(f"{what}: matrix {K.tolist()} is not an intrinsic matrix "
                         "[[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    w, h = size
    if not (abs(cx - w / 2) <= 2 * w and abs(cy - h / 2) <= 2 * h):
        raise InputError(f"{what}: principal point ({cx:g}, {cy:g}) px lies far outside the {w:g} x {h:g} px image")


def _frozen_array(value: ArrayLike, shape: tuple[int, ...], what: str) -> NDArray[np.float64]:
    arr = np.array(value, dtype=float)
    if arr.shape != shape:
        raise InputError(f"{what} has shape {arr.shape} but expected {shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated camera.

    Attributes
    ----------
    name : str
    size : tuple of float
        (width, height) in pixels.
    matrix : ndarray, shape (3, 3)
        Intrinsic matrix K; its skew entry is ignored, as by OpenCV.
    distortion : ndarray, shape (4,), (5,) or (8,)
        OpenCV order (k1, k2, p1, p2[, k3[, k4, k5, k6]]); fisheye: (k1, k2, k3, k4).
    rotation : ndarray, shape (3,)
        Rodrigues vector, world -> camera.
    translation : ndarray, shape (3,)
        World -> camera, millimetres.
    fisheye : bool
    """

    name: str
    size: tuple[float, float]
    matrix: NDArray[np.float64]
    distortion: NDArray[np.float64]
    rotation: NDArray[np.float64]
    translation: NDArray[np.float64]
    fisheye: bool = False
    # The rotation matrix, set once by __post_init__ (every projection needs it).
    _R: NDArray[np.float64] = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        check_plain_name("camera name", self.name)
        what = f"camera {self.name!r}"
        set_ = object.__setattr__
        if not isinstance(self.fisheye, (bool, np.bool_)):
            raise InputError(f"{what}: fisheye is {self.fisheye!r} ({type(self.fisheye).__name__}) "
                             "but expected true or false")
        set_(self, "fisheye", bool(self.fisheye))
        set_(self, "size", tuple(float(v) for v in np.ravel(self.size)))
        if len(self.size) != 2:
            raise InputError(f"{what}: size has {len(self.size)} values but expected (width, height)")
        if not all(1 <= v <= MAX_IMAGE_PX for v in self.size):
            raise InputError(f"{what}: size is {list(self.size)} but expected width and height in "
                             f"[1, {MAX_IMAGE_PX:g}] px")
        set_(self, "matrix", _frozen_array(self.matrix, (3, 3), f"{what}: matrix"))
        _check_intrinsics(self.matrix, self.size, what)
        dist = np.array(self.distortion, dtype=float).ravel()
        allowed = (4,) if self.fisheye else _N_DIST
        if dist.size not in allowed:
            raise InputError(f"{what}: distortions has {dist.size} values but expected {' or '.join(map(str, allowed))}")
        set_(self, "distortion", _frozen_array(dist, dist.shape, f"{what}: distortions"))
        check_finite(f"{what}: distortions", dist, limit=MAX_ABS_DISTORTION, allow_nan=False)
        set_(self, "rotation", _frozen_array(np.ravel(self.rotation), (3,), f"{what}: rotation"))
        check_finite(f"{what}: rotation", self.rotation, allow_nan=False)
        # max |component| bounds the norm and cannot overflow as the norm of 1e308 does
        angle = float(np.linalg.norm(self.rotation)) if np.abs(self.rotation).max() <= MAX_ROTATION_ANGLE else np.inf
        if angle > MAX_ROTATION_ANGLE:
            raise InputError(f"{what}: rotation {self.rotation.tolist()} is a Rodrigues vector of norm "
                             f"{angle if np.isfinite(angle) else '> 2 pi'}, "
                             f"but its norm is the rotation angle in radians (at most 2 pi)")
        set_(self, "translation", _frozen_array(np.ravel(self.translation), (3,), f"{what}: translation"))
        check_finite(f"{what}: translation (mm)", self.translation, limit=MAX_TRANSLATION_MM, allow_nan=False)
        set_(self, "_R", _frozen_array(rodrigues_to_matrix(self.rotation), (3, 3), f"{what}: rotation matrix"))

    # -- derived geometry -------------------------------------------------
    @property
    def R(self) -> NDArray[np.float64]:
        """Rotation matrix world -> camera, shape (3, 3) (read-only, computed once)."""
        return self._R

    @property
    def center(self) -> NDArray[np.float64]:
        """Camera centre in world coordinates, mm, shape (3,)."""
        return -self.R.T @ self.translation

    @property
    def extrinsics(self) -> NDArray[np.float64]:
        """[R | t] with t in mm, shape (3, 4): world -> camera coordinates."""
        return np.hstack([self.R, self.translation[:, None]])

    @property
    def projection_matrix(self) -> NDArray[np.float64]:
        """K [R | t], shape (3, 4): the ideal pinhole part of the model (no distortion).

        A homogeneous world point (mm) maps to homogeneous ideal pixels; the
        group's :attr:`CameraGroup.extrinsics` are the [R | t] alone.
        """
        return self.matrix @ self.extrinsics

    @property
    def focal(self) -> NDArray[np.float64]:
        """(fx, fy), px, shape (2,)."""
        return np.array([self.matrix[0, 0], self.matrix[1, 1]])

    @property
    def principal_point(self) -> NDArray[np.float64]:
        """(cx, cy), px, shape (2,). The skew entry K[0, 1] is ignored, as by ``cv2.projectPoints``."""
        return np.array([self.matrix[0, 2], self.matrix[1, 2]])

    def replace(self, **changes: Any) -> "Camera":
        """A copy with some attributes changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    # -- mapping ----------------------------------------------------------
    def world_to_camera(self, points: ArrayLike) -> NDArray[np.float64]:
        """Camera coordinates of world points, (..., 3) mm -> (..., 3) mm."""
        points = np.asarray(points, dtype=float)
        return points @ self.R.T + self.translation

    def project(self, points: ArrayLike) -> NDArray[np.float64]:
        """Pixels of world points.

        Parameters
        ----------
        points : ndarray, shape (..., 3)
            World coordinates, mm. NaN propagates.

        Returns
        -------
        ndarray, shape (..., 2)
            Distorted pixel coordinates, as ``cv2.projectPoints``. Points
            behind the camera are projected too (as OpenCV does); use
            :meth:`depth` to tell them apart.
        """
        return projection.project(self.world_to_camera(points), self.focal, self.principal_point,
                                  self.distortion, fisheye=self.fisheye)

    def project_jacobian(self, points: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Pixels of world points and their derivative by the point.

        Parameters
        ----------
        points : ndarray, shape (..., 3)
            World coordinates, mm.

        Returns
        -------
        pixels : ndarray, shape (..., 2)
            As :meth:`project`.
        jacobian : ndarray, shape (..., 2, 3)
            d pixel / d world point, px per mm (analytic, full lens model).
        """
        R = self.R
        jac = projection.project_jacobian(self.world_to_camera(points), self.focal, self.principal_point,
                                          self.distortion, fisheye=self.fisheye)
        return jac.pixels, jac.d_points @ R

    def depth(self, points: ArrayLike) -> NDArray[np.float64]:
        """Z in camera coordinates (mm), shape (...,) for points (..., 3)."""
        return self.world_to_camera(points)[..., 2]

    def distort(self, xy: ArrayLike) -> NDArray[np.float64]:
        """Pixels of normalised image coordinates, (..., 2) -> (..., 2)."""
        xd = projection.distort(xy, self.distortion, fisheye=self.fisheye)
        return projection.to_pixels(xd, self.focal, self.principal_point)

    def undistort(self, pixels: ArrayLike) -> NDArray[np.float64]:
        """Normalised image coordinates (x/z, y/z) of distorted pixels.

        Parameters
        ----------
        pixels : ndarray, shape (..., 2)
            NaN rows stay NaN.

        Returns
        -------
        ndarray, shape (..., 2)
            Inverse of :meth:`distort` (iterated to 1e-12), via OpenCV; where
            OpenCV's fixed-point iteration stops short (strong distortion near
            the image's edges, up to a pixel or two off), finished by Newton's
            method on the forward model. See :meth:`undistortable` for pixels
            that have no inverse.
        """
        pixels = np.asarray(pixels, dtype=float)
        out = np.full(pixels.shape, np.nan)
        flat = pixels.reshape(-1, 2)
        ok = np.isfinite(flat).all(axis=1)
        if ok.any():
            src = np.ascontiguousarray(flat[ok]).reshape(-1, 1, 2)
            K, D = np.asarray(self.matrix), np.asarray(self.distortion)
            if self.fisheye:
                und = cv2.fisheye.undistortPoints(src, K, D, criteria=_UNDISTORT_CRITERIA)
            else:
                und = cv2.undistortPoints(src, K, D, None, None, None, _UNDISTORT_CRITERIA)
            res = np.full(flat.shape, np.nan)
            res[ok] = self._finish_undistort(flat[ok], np.asarray(und, dtype=float).reshape(-1, 2))
            out = res.reshape(pixels.shape)
        return out

    def _finish_undistort(self, pixels: NDArray[np.float64], xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """``xy`` (n, 2) with Newton steps where it does not distort back to ``pixels`` (n, 2) within 1e-6 px.

        A step is kept only where it lowers the error, so converged points stay
        as OpenCV gave them, bit for bit.
        """
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            err = np.linalg.norm(self.distort(xy) - pixels, axis=-1)
            rows = np.flatnonzero(~(err <= _NEWTON_FROM_PX))
            if rows.size == 0:
                return xy
            q = (pixels[rows] - self.principal_point) / self.focal
            x, best, best_err = xy[rows].copy(), xy[rows].copy(), err[rows]
            for _ in range(_NEWTON_STEPS):
                xd, d_xy, _ = projection.distort_jacobian(x, self.distortion, fisheye=self.fisheye)
                r = xd - q                                       # the 2 x 2 solve by hand: a singular one steps 0
                a, b, c, d = d_xy[:, 0, 0], d_xy[:, 0, 1], d_xy[:, 1, 0], d_xy[:, 1, 1]
                det = a * d - b * c
                step = np.stack([d * r[:, 0] - b * r[:, 1], a * r[:, 1] - c * r[:, 0]], axis=-1) / det[:, None]
                x = x - np.where(np.isfinite(step), step, 0.0)
                e = np.linalg.norm(self.distort(x) - pixels[rows], axis=-1)
                better = e < best_err
                best[better], best_err[better] = x[better], e[better]
        out = xy.copy()
        out[rows] = best
        return out

    def undistortable(self, pixels: ArrayLike, *, tol_px: float = 0.01) -> NDArray[np.bool_]:
        """True where :meth:`undistort` inverts :meth:`distort`, shape (...,) for pixels (..., 2).

        A lens model fitted to views that never reached the image's edges can
        fold back there (a high-order term turns the periphery inwards). Past
        the fold a pixel has no undistorted position on the lens's first sheet:
        the iteration returns one that does not distort back to it, or one
        beyond the fold (a large k3 turns the model outwards again). A point is
        taken as undistorted when it distorts back to the pixel within
        ``tol_px`` and the model's Jacobian stays positive on the way out to it
        from the optical axis (checked at 16 points), i.e. when the model is
        one-to-one there. Elsewhere the ray through that pixel would be wrong.
        """
        pixels = np.asarray(pixels, dtype=float)
        xy = self.undistort(pixels)
        with np.errstate(invalid="ignore", over="ignore"):
            ok = np.linalg.norm(self.distort(xy) - pixels, axis=-1) <= tol_px
            for t in np.linspace(1 / 16, 1.0, 16):
                _, d_xy, _ = projection.distort_jacobian(t * xy, self.distortion, fisheye=self.fisheye)
                ok &= np.linalg.det(d_xy) > 0
        return ok

    def in_image(self, pixels: ArrayLike, *, margin: float = 0.0) -> NDArray[np.bool_]:
        """True where pixels (..., 2) fall inside the image (minus ``margin`` px)."""
        pixels = np.asarray(pixels, dtype=float)
        w, h = self.size
        with np.errstate(invalid="ignore"):
            return ((pixels[..., 0] >= margin) & (pixels[..., 0] <= w - 1 - margin)
                    & (pixels[..., 1] >= margin) & (pixels[..., 1] <= h - 1 - margin))
