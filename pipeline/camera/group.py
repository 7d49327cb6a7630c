"""A rig: cameras keyed by name in file order, and calibration.toml I/O (metres on disk, mm in memory)."""
import datetime
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, NamedTuple, Self, overload

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.camera import projection
from sportspose.pipeline.camera.model import MAX_TRANSLATION_MM, Camera
from sportspose.protocols.errors import InputError, check_finite, check_unique_names
from sportspose.protocols.files import StrPath, write_text_atomic
from sportspose.protocols.frame_offsets import frame_offset_table
from sportspose.protocols.tomlfile import read_toml, toml_key, toml_string


class _Lenses(NamedTuple):
    """The cameras of a group that share one lens model, their parameters stacked (k of them)."""

    positions: tuple[int, ...]              # their positions in the group
    rotation: NDArray[np.float64]           # (k, 3, 3)
    translation: NDArray[np.float64]        # (k, 3)
    focal: NDArray[np.float64]              # (k, 2)
    principal_point: NDArray[np.float64]    # (k, 2)
    coefficients: NDArray[np.float64]       # (k, n_coefficients)
    fisheye: bool


def _lenses(cameras: tuple[Camera, ...]) -> tuple[_Lenses, ...]:
    """The cameras grouped by lens model (fisheye, number of coefficients), in order of first appearance."""
    models: dict[tuple[bool, int], list[int]] = {}
    for i, c in enumerate(cameras):
        models.setdefault((c.fisheye, c.distortion.size), []).append(i)
    out = []
    for (fisheye, _), positions in models.items():
        cams = [cameras[i] for i in positions]

        def stacked(values: list[NDArray[np.float64]]) -> NDArray[np.float64]:
            arr = np.stack(values)
            arr.setflags(write=False)
            return arr
        out.append(_Lenses(tuple(positions), stacked([c.R for c in cams]), stacked([c.translation for c in cams]),
                           stacked([c.focal for c in cams]), stacked([c.principal_point for c in cams]),
                           stacked([c.distortion for c in cams]), fisheye))
    return tuple(out)


@dataclass(frozen=True, eq=False)
class CameraGroup:
    """Cameras of one rig, keyed by name, in calibration-file order."""

    cameras: tuple[Camera, ...]
    # free-form [metadata] of calibration.toml; a read-only MappingProxyType after construction
    metadata: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    # The cameras' parameters stacked per lens model, set once by __post_init__ (for the batched projection).
    _lenses: tuple[_Lenses, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "cameras", tuple(self.cameras))
        object.__setattr__(self, "metadata", MappingProxyType(dict(self.metadata)))
        check_unique_names("camera name", [c.name for c in self.cameras])
        object.__setattr__(self, "_lenses", _lenses(self.cameras))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def __len__(self) -> int:
        return len(self.cameras)

    def __iter__(self) -> Iterator[Camera]:
        return iter(self.cameras)

    @overload
    def __getitem__(self, key: str | int) -> Camera: ...
    @overload
    def __getitem__(self, key: slice) -> tuple[Camera, ...]: ...
    def __getitem__(self, key: str | int | slice) -> Camera | tuple[Camera, ...]:
        if isinstance(key, str):
            for c in self.cameras:
                if c.name == key:
                    return c
            raise KeyError(f"no camera named {key!r}; cameras are {', '.join(self.names)}")
        return self.cameras[key]

    def subset(self, names: Iterable[str], *, source: StrPath | None = None) -> "CameraGroup":
        """The cameras named, in that order; InputError names any not in the group."""
        names = list(names)
        missing = [n for n in names if n not in self.names]
        if missing:
            where = f"{source}: " if source else ""
            raise InputError(f"{where}cameras {', '.join(map(str, missing))} are not in the calibration "
                             f"(which has {', '.join(self.names)})")
        meta = dict(self.metadata)
        if isinstance(meta.get("frame_offsets"), Mapping):
            # offsets of the cameras kept only: the group written out must read back
            kept = {n: k for n, k in meta["frame_offsets"].items() if n in names}
            if kept:
                meta["frame_offsets"] = kept
            else:
                del meta["frame_offsets"]
        return CameraGroup(tuple(self[n] for n in names), meta)

    @property
    def extrinsics(self) -> NDArray[np.float64]:
        """[R | t] per camera, shape (n_cams, 3, 4): world mm -> camera coordinates (mm).

        Divided by their z, camera coordinates are the normalised coordinates
        of :meth:`undistort`; K [R | t] of one camera is :attr:`Camera.projection_matrix`.
        """
        return np.stack([c.extrinsics for c in self.cameras])

    @property
    def centers(self) -> NDArray[np.float64]:
        """Camera centres, mm, shape (n_cams, 3)."""
        return np.stack([c.center for c in self.cameras])

    def project(self, points: ArrayLike) -> NDArray[np.float64]:
        """Pixels in every camera, camera axis last but one.

        Parameters
        ----------
        points : ndarray, shape (..., 3)
            World coordinates, mm.

        Returns
        -------
        ndarray, shape (..., n_cams, 2)
            Distorted pixels, the same as :meth:`Camera.project` of each camera
            (all cameras of one lens model at once, :func:`.projection.project_cameras`).
        """
        return self._project(points, jacobian=False)[0]

    def project_jacobian(self, points: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Pixels in every camera and their derivative by the point.

        Parameters
        ----------
        points : ndarray, shape (..., 3)
            World coordinates, mm.

        Returns
        -------
        pixels : ndarray, shape (..., n_cams, 2)
            As :meth:`Camera.project_jacobian` of each camera.
        jacobian : ndarray, shape (..., n_cams, 2, 3)
            d pixel / d world point, px per mm.

        Both are views of component-major arrays, (n_cams, 2, n) and
        (n_cams, 2, 3, n) for the n points: ``pixels.transpose(1, 2, 0)`` of
        (n, 3) points is contiguous per camera, as is ``jacobian.transpose(1, 2, 3, 0)``.
        """
        pixels, jac = self._project(points, jacobian=True)
        assert jac is not None
        return pixels, jac

    def _project(self, points: ArrayLike, *, jacobian: bool) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        points = np.asarray(points, dtype=float)
        lead, flat = points.shape[:-1], points.reshape(-1, 3)
        if len(self._lenses) == 1:          # the usual rig: one model, no copy
            m = self._lenses[0]
            px, jac = projection.project_cameras(flat, m.rotation, m.translation, m.focal, m.principal_point,
                                                 m.coefficients, fisheye=m.fisheye, jacobian=jacobian)
        else:
            n, C = flat.shape[0], len(self)
            px = np.empty((C, 2, n)).transpose(0, 2, 1)
            jac = np.empty((C, 2, 3, n)).transpose(0, 3, 1, 2) if jacobian else None
            for m in self._lenses:
                p, j = projection.project_cameras(flat, m.rotation, m.translation, m.focal, m.principal_point,
                                                  m.coefficients, fisheye=m.fisheye, jacobian=jacobian)
                px[list(m.positions)] = p
                if jac is not None:
                    jac[list(m.positions)] = j
        # camera axis after the points', as the rest of the package has it
        pixels = np.moveaxis(px, 0, 1).reshape(lead + (len(self), 2))
        return pixels, None if jac is None else np.moveaxis(jac, 0, 1).reshape(lead + (len(self), 2, 3))

    def undistort(self, pixels: ArrayLike) -> NDArray[np.float64]:
        """Normalised coordinates of each camera's pixels.

        Parameters
        ----------
        pixels : ndarray, shape (..., n_cams, 2)
            Distorted pixels; NaN rows stay NaN.

        Returns
        -------
        ndarray, shape (..., n_cams, 2)
            (x/z, y/z) per camera (:meth:`Camera.undistort`).
        """
        pixels = self._check_camera_axis(pixels, "pixels")
        return np.stack([c.undistort(pixels[..., i, :]) for i, c in enumerate(self.cameras)], axis=-2)

    def triangulate(self, pixels: ArrayLike, *, confidence: ArrayLike | None = None) -> NDArray[np.float64]:
        """Confidence-weighted linear DLT over all cameras (:mod:`sportspose.pipeline.reconstruction.triangulation`).

        Parameters
        ----------
        pixels : ndarray, shape (..., n_cams, 2)
            Distorted pixels per camera; NaN where unseen.
        confidence : ndarray, shape (..., n_cams), optional
            Row weights; default 1 for every seen point.

        Returns
        -------
        ndarray, shape (..., 3)
            mm; NaN where fewer than two cameras saw the point.
        """
        from sportspose.pipeline.reconstruction.triangulation import (
            triangulate_weighted,  # imported here: triangulation builds on cameras
        )
        xy = self.undistort(pixels)
        weights = np.ones(xy.shape[:-1]) if confidence is None else np.asarray(confidence, dtype=float)
        if weights.shape != xy.shape[:-1]:
            raise InputError(f"confidence has shape {weights.shape} but pixels need {xy.shape[:-1]}")
        return triangulate_weighted(xy, weights, self.extrinsics)

    def _check_camera_axis(self, arr: ArrayLike, what: str) -> NDArray[np.float64]:
        arr = np.asarray(arr, dtype=float)
        if arr.ndim < 2 or arr.shape[-1] != 2 or arr.shape[-2] != len(self):
            raise InputError(f"{what} has shape {arr.shape} but expected (..., {len(self)}, 2): "
                             f"one row per camera of the group ({', '.join(self.names)})")
        return arr

    def replace_cameras(self, cameras: Iterable[Camera]) -> "CameraGroup":
        return CameraGroup(tuple(cameras), self.metadata)

    # -- calibration.toml ---------------------------------------------------
    @classmethod
    def from_toml(cls, path: StrPath) -> Self:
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
        if not isinstance(meta, dict):
            raise InputError(f"{path}: key 'metadata' is {meta!r} but expected a table")
        check_unique_names("camera name", [c.name for c in cameras], source=path)
        if "frame_offsets" in meta:
            offsets = frame_offset_table(meta["frame_offsets"], "metadata.frame_offsets", source=path)
            names = [c.name for c in cameras]
            unknown = [n for n in offsets if n not in names]
            if unknown:
                raise InputError(f"{path}: key 'metadata.frame_offsets' names cameras {', '.join(unknown)}, which "
                                 f"the calibration lacks (it has {', '.join(names)})")
        return cls(tuple(cameras), meta)

    @property
    def frame_offsets(self) -> dict[str, float]:
        """``[metadata] frame_offsets`` of this group's cameras: camera frame ``i + k`` shows the others' frame ``i``.

        Cameras not listed (and all of them where the file gives none) are off by 0.
        """
        table = self.metadata.get("frame_offsets") or {}
        return {n: float(table[n]) for n in self.names if n in table}

    def to_toml_string(self) -> str:
        """calibration.toml text: translations in metres, one section per camera."""
        lines = ["# sportspose calibration (Pose2Sim / anipose layout).",
                 "# size: width, height in px; matrix: K in px; distortions: OpenCV order;",
                 "# rotation: Rodrigues vector world -> camera; translation: world -> camera in METRES.", ""]
        for i, cam in enumerate(self.cameras):
            # Sections are only labels (cameras are matched by name); [metadata] is taken.
            section = cam.name if cam.name != "metadata" else f"camera_{i + 1}"
            lines += [f"[{toml_key(section)}]",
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
            lines.append(f"{toml_key(key)} = {_toml_value(value, f'metadata.{key}')}")
        return "\n".join(lines) + "\n"

    def to_toml(self, path: StrPath) -> None:
        """Write calibration.toml atomically."""
        write_text_atomic(path, self.to_toml_string())


def _numbers(table: Mapping[str, Any], key: str, where: str) -> NDArray[np.float64]:
    """``table[key]`` as a float array, refusing anything but (nested arrays of) TOML numbers."""
    value, stack = table[key], [table[key]]
    while stack:
        v = stack.pop()
        if isinstance(v, list):
            stack.extend(v)
        elif isinstance(v, bool) or not isinstance(v, (int, float)):
            raise InputError(f"{where}: key '{key}' holds {v!r} ({type(v).__name__}) but expected numbers")
    try:
        return np.array(value, dtype=float)
    except ValueError:
        raise InputError(f"{where}: key '{key}' is a ragged array, not a matrix or vector of numbers") from None


def _camera_from_table(table: Mapping[str, Any], section: str, path: Path) -> Camera:
    where = f"{path}: [{section}]"
    for key in ("size", "matrix", "distortions", "rotation", "translation"):
        if key not in table:
            raise InputError(f"{where} lacks key '{key}'")
    matrix = _numbers(table, "matrix", where)
    size = _numbers(table, "size", where).ravel()
    dist = _numbers(table, "distortions", where).ravel()
    rot = _numbers(table, "rotation", where)
    trans = _numbers(table, "translation", where).ravel()
    if rot.shape == (3, 3):  # some tools write the matrix; keep the Rodrigues vector
        check_finite(f"{where}: key 'rotation'", rot, allow_nan=False)
        if not (np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) and np.linalg.det(rot) > 0):
            raise InputError(f"{where}: key 'rotation' is a 3 x 3 matrix but not a rotation (orthonormal, det +1)")
        rot = np.asarray(cv2.Rodrigues(rot)[0], dtype=np.float64).ravel()
    for key, arr, shape in (("matrix", matrix, (3, 3)), ("size", size, (2,)),
                            ("rotation", rot.ravel(), (3,)), ("translation", trans, (3,))):
        if arr.shape != shape:
            raise InputError(f"{where}: key '{key}' has shape {arr.shape} but expected {shape}")
    name = table.get("name", section)
    if not isinstance(name, str):
        raise InputError(f"{where}: key 'name' is {name!r} ({type(name).__name__}) but expected a string")
    fisheye = table.get("fisheye", False)
    if not isinstance(fisheye, bool):
        raise InputError(f"{where}: key 'fisheye' is {fisheye!r} ({type(fisheye).__name__}) but expected true or false")
    # bounded in metres before it becomes mm: 1e308 m would overflow on the way
    check_finite(f"{where}: key 'translation' (m)", trans, allow_nan=False, limit=MAX_TRANSLATION_MM / 1000.0)
    try:
        return Camera(name=name, size=(size[0], size[1]), matrix=matrix, distortion=dist,
                      rotation=rot.ravel(), translation=trans * 1000.0, fisheye=fisheye)
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None


def _toml_float(v: float | np.floating | np.integer) -> str:
    return repr(float(v))


def _toml_list(values: ArrayLike) -> str:
    return "[" + ", ".join(_toml_float(v) for v in np.ravel(values)) + "]"


def _toml_value(value: object, key: str = "metadata") -> str:
    """A metadata value as TOML: booleans, numbers, strings, dates, arrays and (inline) tables."""
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (int, float, np.floating, np.integer)):
        return _toml_float(value) if isinstance(value, (float, np.floating)) else str(int(value))
    if isinstance(value, str):
        return toml_string(value)
    if isinstance(value, (datetime.date, datetime.time)):  # datetime is a date: TOML's own literals
        return value.isoformat()
    if isinstance(value, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(v, f"{key}[{i}]") for i, v in enumerate(value)) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{toml_key(k)} = {_toml_value(v, f'{key}.{k}')}" for k, v in value.items()) + "}"
    raise InputError(f"calibration {key} is {type(value).__name__}, which TOML cannot hold")
