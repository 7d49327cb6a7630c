"""The camera model: OpenCV pinhole + distortion, a group of cameras, calibration.toml.

A camera maps a world point X (mm in memory) to camera coordinates R X + t,
then to pixels by OpenCV's model (``cv2.projectPoints`` agrees, and
``cv2.fisheye.projectPoints`` for fisheye cameras). On disk, calibration.toml
holds translations in metres (Pose2Sim / anipose layout, FORMATS.md); the
conversion happens only in :meth:`CameraGroup.from_toml` / :meth:`CameraGroup.to_toml`.
"""
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import cv2
import numpy as np

from sportspose.protocols.errors import InputError
from sportspose.protocols.files import write_text_atomic
from sportspose.protocols.tomlfile import read_toml, toml_string

from .geometry import rodrigues_to_matrix

_N_DIST = (4, 5, 8)
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)


def _frozen_array(value, shape, what):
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
    size: tuple
    matrix: np.ndarray
    distortion: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    fisheye: bool = False

    def __post_init__(self):
        what = f"camera {self.name!r}"
        set_ = object.__setattr__
        set_(self, "size", tuple(float(v) for v in self.size))
        if len(self.size) != 2:
            raise InputError(f"{what}: size has {len(self.size)} values but expected (width, height)")
        set_(self, "matrix", _frozen_array(self.matrix, (3, 3), f"{what}: matrix"))
        dist = np.array(self.distortion, dtype=float).ravel()
        allowed = (4,) if self.fisheye else _N_DIST
        if dist.size not in allowed:
            raise InputError(f"{what}: distortions has {dist.size} values but expected {' or '.join(map(str, allowed))}")
        set_(self, "distortion", _frozen_array(dist, dist.shape, f"{what}: distortions"))
        set_(self, "rotation", _frozen_array(np.ravel(self.rotation), (3,), f"{what}: rotation"))
        set_(self, "translation", _frozen_array(np.ravel(self.translation), (3,), f"{what}: translation"))
        set_(self, "fisheye", bool(self.fisheye))

    # -- derived geometry -------------------------------------------------
    @property
    def R(self):
        """Rotation matrix world -> camera, shape (3, 3)."""
        return rodrigues_to_matrix(self.rotation)

    @property
    def center(self):
        """Camera centre in world coordinates, mm, shape (3,)."""
        return -self.R.T @ self.translation

    @property
    def extrinsics(self):
        """[R | t] with t in mm, shape (3, 4): world -> camera coordinates."""
        return np.hstack([self.R, self.translation[:, None]])

    @property
    def projection_matrix(self):
        """K [R | t], shape (3, 4): the ideal pinhole part of the model (no distortion)."""
        return self.matrix @ self.extrinsics

    def replace(self, **changes):
        """A copy with some attributes changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    # -- mapping ----------------------------------------------------------
    def world_to_camera(self, points):
        """Camera coordinates of world points, (..., 3) mm -> (..., 3) mm."""
        points = np.asarray(points, dtype=float)
        return points @ self.R.T + self.translation

    def project(self, points):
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
        cam = self.world_to_camera(points)
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = cam[..., :2] / cam[..., 2:3]
        return self.distort(xy)

    def depth(self, points):
        """Z in camera coordinates (mm), shape (...,) for points (..., 3)."""
        return self.world_to_camera(points)[..., 2]

    def distort(self, xy):
        """Pixels of normalised image coordinates, (..., 2) -> (..., 2)."""
        xy = np.asarray(xy, dtype=float)
        x, y = xy[..., 0], xy[..., 1]
        d = self.distortion
        r2 = x * x + y * y
        if self.fisheye:
            r = np.sqrt(r2)
            theta = np.arctan(r)
            t2 = theta * theta
            theta_d = theta * (1 + t2 * (d[0] + t2 * (d[1] + t2 * (d[2] + t2 * d[3]))))
            with np.errstate(divide="ignore", invalid="ignore"):
                scale = np.where(r > 1e-12, theta_d / r, 1.0)
            xd, yd = x * scale, y * scale
        else:
            k = np.zeros(8)
            k[: d.size] = d
            k1, k2, p1, p2, k3, k4, k5, k6 = k
            radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
            xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        K = self.matrix
        # Skew (K[0, 1]) is ignored, as cv2.projectPoints ignores it.
        u = K[0, 0] * xd + K[0, 2]
        v = K[1, 1] * yd + K[1, 2]
        return np.stack([u, v], axis=-1)

    def undistort(self, pixels):
        """Normalised image coordinates (x/z, y/z) of distorted pixels.

        Parameters
        ----------
        pixels : ndarray, shape (..., 2)
            NaN rows stay NaN.

        Returns
        -------
        ndarray, shape (..., 2)
            Inverse of :meth:`distort` (iterated to 1e-12), via OpenCV.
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
            res[ok] = und.reshape(-1, 2)
            out = res.reshape(pixels.shape)
        return out

    def in_image(self, pixels, *, margin=0.0):
        """True where pixels (..., 2) fall inside the image (minus ``margin`` px)."""
        pixels = np.asarray(pixels, dtype=float)
        w, h = self.size
        with np.errstate(invalid="ignore"):
            return ((pixels[..., 0] >= margin) & (pixels[..., 0] <= w - 1 - margin)
                    & (pixels[..., 1] >= margin) & (pixels[..., 1] <= h - 1 - margin))


@dataclass(frozen=True, eq=False)
class CameraGroup:
    """Cameras of one rig, keyed by name, in calibration-file order."""

    cameras: tuple
    metadata: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))

    def __post_init__(self):
        object.__setattr__(self, "cameras", tuple(self.cameras))
        object.__setattr__(self, "metadata", MappingProxyType(dict(self.metadata)))
        names = [c.name for c in self.cameras]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise InputError(f"camera names must be unique; {', '.join(dup)} appear more than once")

    @property
    def names(self):
        return tuple(c.name for c in self.cameras)

    def __len__(self):
        return len(self.cameras)

    def __iter__(self):
        return iter(self.cameras)

    def __getitem__(self, key):
        if isinstance(key, str):
            for c in self.cameras:
                if c.name == key:
                    return c
            raise KeyError(f"no camera named {key!r}; cameras are {', '.join(self.names)}")
        return self.cameras[key]

    def subset(self, names, *, source=None):
        """The cameras named, in that order; InputError names any not in the group."""
        missing = [n for n in names if n not in self.names]
        if missing:
            where = f"{source}: " if source else ""
            raise InputError(f"{where}cameras {', '.join(map(str, missing))} are not in the calibration "
                             f"(which has {', '.join(self.names)})")
        return CameraGroup(tuple(self[n] for n in names), self.metadata)

    @property
    def projection_matrices(self):
        """[R | t] per camera, shape (n_cams, 3, 4): maps world mm to normalised coordinates."""
        return np.stack([c.extrinsics for c in self.cameras])

    @property
    def centers(self):
        """Camera centres, mm, shape (n_cams, 3)."""
        return np.stack([c.center for c in self.cameras])

    def project(self, points):
        """Pixels in every camera: points (..., 3) mm -> (n_cams, ..., 2)."""
        return np.stack([c.project(points) for c in self.cameras])

    def undistort(self, pixels):
        """Normalised coordinates of pixels per camera: (n_cams, ..., 2) -> (n_cams, ..., 2)."""
        pixels = np.asarray(pixels, dtype=float)
        if pixels.shape[0] != len(self):
            raise InputError(f"pixels has {pixels.shape[0]} cameras on axis 0 but the group has {len(self)}")
        return np.stack([c.undistort(p) for c, p in zip(self.cameras, pixels)])

    def triangulate(self, pixels, *, confidence=None):
        """Confidence-weighted linear DLT over all cameras (:mod:`.triangulation`).

        Parameters
        ----------
        pixels : ndarray, shape (n_cams, ..., 2)
            Distorted pixels per camera; NaN where unseen.
        confidence : ndarray, shape (n_cams, ...), optional
            Row weights; default 1 for every seen point.

        Returns
        -------
        ndarray, shape (..., 3)
            mm; NaN where fewer than two cameras saw the point.
        """
        from .triangulation import triangulate_weighted  # imported here: triangulation builds on cameras
        xy = self.undistort(pixels)
        weights = np.ones(xy.shape[:-1]) if confidence is None else np.asarray(confidence, dtype=float)
        if weights.shape != xy.shape[:-1]:
            raise InputError(f"confidence has shape {weights.shape} but pixels need {xy.shape[:-1]}")
        return triangulate_weighted(np.moveaxis(xy, 0, -2), np.moveaxis(weights, 0, -1), self.projection_matrices)

    def replace_cameras(self, cameras):
        return CameraGroup(tuple(cameras), self.metadata)

    # -- calibration.toml ---------------------------------------------------
    @classmethod
    def from_toml(cls, path):
        """Read calibration.toml (Pose2Sim / anipose layout, translations in metres)."""
        path = Path(path)
        data = read_toml(path, "calibration file")
        cameras = []
        for section, table in data.items():
            if section == "metadata":
                continue
            if not isinstance(table, dict):
                raise InputError(f"{path}: key '{section}' is not a camera table")
            cameras.append(_camera_from_table(table, section, path))
        if not cameras:
            raise InputError(f"{path}: no camera sections")
        meta = data.get("metadata", {})
        return cls(tuple(cameras), meta if isinstance(meta, dict) else {})

    def to_toml_string(self):
        """calibration.toml text: translations in metres, one section per camera."""
        lines = ["# sportspose calibration (Pose2Sim / anipose layout).",
                 "# size: width, height in px; matrix: K in px; distortions: OpenCV order;",
                 "# rotation: Rodrigues vector world -> camera; translation: world -> camera in METRES.", ""]
        for cam in self.cameras:
            lines += [f"[{_toml_key(cam.name)}]",
                      f"name = {toml_string(cam.name)}",
                      f"size = {_toml_list(cam.size)}",
                      f"matrix = [{', '.join(_toml_list(row) for row in cam.matrix)}]",
                      f"distortions = {_toml_list(cam.distortion)}",
                      f"rotation = {_toml_list(cam.rotation)}",
                      f"translation = {_toml_list(np.asarray(cam.translation) / 1000.0)}",
                      f"fisheye = {'true' if cam.fisheye else 'false'}", ""]
        meta = dict(self.metadata) or {"adjusted": False}
        lines.append("[metadata]")
        for key, value in meta.items():
            lines.append(f"{_toml_key(key)} = {_toml_value(value)}")
        return "\n".join(lines) + "\n"

    def to_toml(self, path):
        """Write calibration.toml atomically."""
        write_text_atomic(path, self.to_toml_string())


def _camera_from_table(table, section, path):
    where = f"{path}: [{section}]"
    for key in ("size", "matrix", "distortions", "rotation", "translation"):
        if key not in table:
            raise InputError(f"{where} lacks key '{key}'")
    try:
        matrix = np.array(table["matrix"], dtype=float)
        size = np.array(table["size"], dtype=float).ravel()
        dist = np.array(table["distortions"], dtype=float).ravel()
        rot = np.array(table["rotation"], dtype=float)
        trans = np.array(table["translation"], dtype=float).ravel()
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: values must be numbers ({exc})") from None
    if rot.shape == (3, 3):  # some tools write the matrix; keep the Rodrigues vector
        rot = cv2.Rodrigues(rot)[0].ravel()
    for key, arr, shape in (("matrix", matrix, (3, 3)), ("size", size, (2,)),
                            ("rotation", rot.ravel(), (3,)), ("translation", trans, (3,))):
        if arr.shape != shape:
            raise InputError(f"{where}: key '{key}' has shape {arr.shape} but expected {shape}")
    name = table.get("name", section)
    try:
        return Camera(name=str(name), size=tuple(size), matrix=matrix, distortion=dist,
                      rotation=rot.ravel(), translation=trans * 1000.0, fisheye=bool(table.get("fisheye", False)))
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None


def _toml_key(k):
    k = str(k)
    return k if k.replace("_", "").replace("-", "").isalnum() else toml_string(k)


def _toml_float(v):
    return repr(float(v))


def _toml_list(values):
    return "[" + ", ".join(_toml_float(v) for v in np.ravel(values)) + "]"


def _toml_value(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float, np.floating, np.integer)):
        return _toml_float(value) if isinstance(value, (float, np.floating)) else str(int(value))
    if isinstance(value, str):
        return toml_string(value)
    if isinstance(value, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")
