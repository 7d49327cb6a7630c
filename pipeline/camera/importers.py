"""Importers from other calibration files into a :class:`CameraGroup` (then calibration.toml).

Formats and the conventions assumed (each importer states its own; the tests
check them on hand-computed cases and round trips):

Qualisys QTM ``.qca.txt``
    :mod:`sportspose.pipeline.camera.qualisys` (Pose2Sim's convention, with
    the evidence for reading the distortion coefficients as written).

SportsPose ``calib.pkl``
    The release's layout, as its loader (``ChristianIngwersen/SportsPose``,
    ``src/sportspose/dataset.py``) reads it: ``calib["calibration"][i]`` and
    ``calib["numtimesrot90clockwise"][i]`` per camera index i (a list, or a dict
    keyed by ints), cameras named ``CAM<i>`` as the release's videos
    ``CAM<i>.avi``. Each calibration is a dict with ``f`` (fu, fv), ``c``
    (cu, cv), ``k`` (8 OpenCV coefficients), ``R`` (3 x 3) and ``tpr`` (a
    Rodrigues vector, world -> camera; the loader sets ``R`` and then ``tpr``,
    which replaces it, so ``tpr`` governs and an ``R`` that disagrees with it by
    more than 0.01 deg is refused), and ``T``, world -> camera in METRES: the
    loader projects the release's 3D joints, which are in metres, with ``T``
    unchanged (``units=`` overrides; a |T| of 100 or more is refused as metres).
    Images are ``image_size=`` (1920 x 1200, the SportsPose rig) as recorded;
    ``numtimesrot90clockwise`` turns them upright, as the loader's
    ``np.rot90(frames, -n)`` does, and with ``view_rotation="apply"`` (default)
    the cameras are those of the upright frames (:mod:`.view_rotation`: pixel
    (u, v) -> (H - 1 - v, u) per turn; the release's own 2D projection uses
    H - v, half a pixel-centre convention apart, and for 2 turns (H - u, W - v),
    right only for square images). ``"ignore"`` keeps the recorded frames.

    Also read: a dict ``{camera name: {...}}`` (or a list of such dicts, or
    ``{"cameras": ...}``), each with ``K`` (3 x 3) or ``f`` (fx, fy or one
    value) and ``c``; ``k`` (or ``dist``): 4, 5 or 8 coefficients; ``R``: 3 x 3
    matrix or Rodrigues vector; ``T``, in metres when every camera's |T| is
    below 100, else mm (``units=`` overrides). Optional ``size`` /
    ``image_size`` (w, h), else ``image_size=``.

    Unpickling runs only numpy arrays and builtin containers: any other class
    is refused. Any pickle protocol is read, Python 2 ones included (their
    byte strings as latin-1). Every number must be finite.

caliscope ``camera_array.toml`` (and the camera sections of its ``config.toml``)
    ``[cameras.<id>]`` tables (or ``[cam_<id>]`` tables with ``cam_id``), each with
    ``size`` (w, h), ``matrix`` (K, px), ``distortions`` (OpenCV order),
    ``rotation`` (3 x 3 matrix, world -> camera) and ``translation`` (world ->
    camera, METRES); optional ``fisheye``. Cameras are named ``cam_<id>``, as
    caliscope names their videos. ``ignore = true`` cameras are left out and
    listed in the metadata (``ignored_cameras``); a camera without rotation and
    translation (intrinsics only) sits at the world origin and is listed in
    ``cameras_without_extrinsics``. ``rotation_count`` other than 0 (caliscope
    turns such frames by 90 deg steps before use) is refused: K would not fit
    the unturned video.

OpenCV YAML / XML (``cv2.FileStorage``)
    One camera per file (named by the file stem) or top-level maps, one per
    camera (named by the key). Keys accepted: ``camera_matrix`` | ``cameraMatrix``
    | ``K`` | ``M``; ``distortion_coefficients`` | ``dist_coeffs`` | ``distCoeffs``
    | ``D``; ``image_width`` + ``image_height`` or ``image_size`` | ``imageSize``
    (w, h); ``rvec`` | ``R`` | ``rotation`` (3 x 1 Rodrigues or 3 x 3) and ``tvec``
    | ``T`` | ``translation``, world -> camera, unit as ``calib.pkl`` (auto: m
    when |t| < 100). Without them the camera sits at the world origin.
"""
import io
import operator
import pickle
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.camera.filestorage_guard import check_filestorage
from sportspose.pipeline.camera.model import Camera
from sportspose.pipeline.camera.pickle_guard import check_pickle
from sportspose.pipeline.camera.qualisys import VIEW_ROTATIONS, ViewRotation, from_qca, qca_text
from sportspose.pipeline.camera.rotation import matrix_to_rodrigues, rodrigues_to_matrix, rotation_angle_deg
from sportspose.pipeline.camera.view_rotation import quarter_turns, rotate_view
from sportspose.protocols.errors import InputError, check_unique_names
from sportspose.protocols.files import StrPath, check_input_file, read_input_bytes
from sportspose.protocols.tomlfile import read_toml

FORMATS = ("auto", "toml", "caliscope", "qca", "pkl", "yaml")
CalibrationFormat = Literal["auto", "toml", "caliscope", "qca", "pkl", "yaml"]
Units = Literal["auto", "m", "mm"]
__all__ = ["FORMATS", "calibration_format", "from_caliscope", "from_calib_pkl", "from_opencv_yaml", "from_qca", "load_calibration", "qca_text"]


def load_calibration(path: StrPath, *, format: CalibrationFormat = "auto", **options: Any) -> CameraGroup:
    """Any supported calibration file as a :class:`CameraGroup` (mm).

    Parameters
    ----------
    format : {"auto", "toml", "caliscope", "qca", "pkl", "yaml"}
        "auto" goes by the name: ``.toml`` (caliscope's when it holds
        ``[cameras.<id>]`` or ``cam_id`` tables, else calibration.toml),
        ``.qca.txt`` / ``.qca`` / ``.xml`` with a ``<calibration>`` root,
        ``.pkl`` / ``.pickle``, ``.yml`` / ``.yaml``.
    **options
        Passed to the importer (QTM: ``subpixel``, ``distortion_divisor``, ``view_rotation``;
        calib.pkl: ``units``, ``image_size``, ``view_rotation``; YAML: ``units``).
    """
    path = Path(path)
    if format not in FORMATS:
        raise InputError(f"format is {format!r} but expected one of {', '.join(FORMATS)}")
    if not path.exists():
        raise FileNotFoundError(2, "No such file or directory", str(path))
    check_input_file(path, "calibration file")        # a FIFO or a device is named, never read
    if format == "auto":
        format = calibration_format(path)
    if format == "toml":
        return CameraGroup.from_toml(path)
    reader = {"caliscope": from_caliscope, "qca": from_qca, "pkl": from_calib_pkl, "yaml": from_opencv_yaml}[format]
    return reader(path, **options)


def calibration_format(path: StrPath) -> CalibrationFormat:
    """The format ``"auto"`` reads ``path`` as (see :func:`load_calibration`); InputError if the name does not tell."""
    path = Path(path)
    name = path.name.lower()
    if name.endswith(".toml"):
        return "caliscope" if _is_caliscope(read_toml(path, "calibration file")) else "toml"
    if name.endswith((".qca.txt", ".qca")):
        return "qca"
    if name.endswith((".pkl", ".pickle")):
        return "pkl"
    if name.endswith((".yml", ".yaml")):
        return "yaml"
    if name.endswith(".xml"):
        with open(check_input_file(path, "calibration file"), "rb") as f:
            return "qca" if b"<calibration" in f.read(4096) else "yaml"
    raise InputError(f"{path}: cannot tell the calibration format from the name; "
                     f"expected .toml, .qca.txt, .pkl or .yml (or give --from)")


# ---------------------------------------------------------------------------
# caliscope
def _caliscope_tables(data: Mapping[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """(cam_id, table) of every camera table in a caliscope TOML."""
    out = []
    cams = data.get("cameras")
    if isinstance(cams, dict) and cams and all(isinstance(v, dict) for v in cams.values()):
        out = [(str(k), v) for k, v in cams.items()]
    else:
        out = [(str(v["cam_id"]), v) for k, v in data.items() if isinstance(v, dict) and "cam_id" in v]
    return out


def _is_caliscope(data: Mapping[str, Any]) -> bool:
    return bool(_caliscope_tables(data))


def from_caliscope(path: StrPath) -> CameraGroup:
    """Cameras of caliscope's ``camera_array.toml`` (see the module docstring for the conventions)."""
    path = Path(path)
    tables = _caliscope_tables(read_toml(path, "calibration file"))
    if not tables:
        raise InputError(f"{path}: no caliscope camera tables ([cameras.<id>] or [cam_<id>] with cam_id)")
    cams, ignored, no_pose = [], [], []
    for cam_id, t in tables:
        name = f"cam_{cam_id}"
        where = f"{path}: camera {cam_id}"
        if t.get("ignore", False) is True:
            ignored.append(name)
            continue
        count = t.get("rotation_count", 0)
        if count not in (0, None):
            raise InputError(f"{where}: rotation_count is {count!r}: caliscope turns this camera's frames by "
                             f"{count} x 90 deg before use, so its K does not fit the video as recorded; "
                             "calibrate it with rotation_count = 0")
        for key in ("size", "matrix", "distortions"):
            if key not in t:
                raise InputError(f"{where} lacks key '{key}'")
        has_r, has_t = "rotation" in t, "translation" in t
        if has_r != has_t:
            raise InputError(f"{where} has {'rotation' if has_r else 'translation'} but not "
                             f"{'translation' if has_r else 'rotation'}")
        R = _arr(t["rotation"], None, where, "rotation") if has_r else np.eye(3)
        if R.shape != (3, 3):
            raise InputError(f"{where}: key 'rotation' has shape {R.shape} but caliscope writes a (3, 3) matrix")
        if not np.isfinite(R).all() or abs(np.linalg.det(R) - 1) > 1e-3 or np.abs(R.T @ R - np.eye(3)).max() > 1e-3:
            raise InputError(f"{where}: key 'rotation' is not a rotation matrix (det {np.linalg.det(R):.4f})")
        T = np.ravel(_arr(t["translation"], None, where, "translation")) if has_t else np.zeros(3)
        if T.size != 3:
            raise InputError(f"{where}: key 'translation' has shape {T.shape} but expected (3,)")
        if not has_r:
            no_pose.append(name)
        fisheye = t.get("fisheye", False)
        if not isinstance(fisheye, bool):
            raise InputError(f"{where}: key 'fisheye' is {fisheye!r} but expected true or false")
        size = np.ravel(_arr(t["size"], (2,), where, "size"))
        K = _arr(t["matrix"], (3, 3), where, "matrix")
        dist = np.ravel(_arr(t["distortions"], None, where, "distortions"))
        if not (size > 0).all() or not (K[0, 0] > 0 and K[1, 1] > 0):
            raise InputError(f"{where}: size {size.tolist()} and focal lengths ({K[0, 0]:g}, {K[1, 1]:g}) must be positive")
        try:
            cams.append(Camera(name=name, size=(size[0], size[1]), matrix=K, distortion=dist,
                               rotation=matrix_to_rodrigues(R), translation=T * 1000.0, fisheye=fisheye))
        except InputError as exc:
            raise InputError(f"{where}: {exc}") from None
    if not cams:
        raise InputError(f"{path}: every camera is marked ignore = true")
    meta = {"adjusted": False, "source": f"caliscope {path.name}"}
    if ignored:
        meta["ignored_cameras"] = ignored
    if no_pose:
        meta["cameras_without_extrinsics"] = no_pose
    return CameraGroup(tuple(cams), meta)


# ---------------------------------------------------------------------------
# SportsPose calib.pkl
_SAFE_GLOBALS = {
    ("numpy", "ndarray"), ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"), ("numpy._core.numeric", "_frombuffer"),
    ("collections", "OrderedDict"),
    # Protocols 0-2 store bytes (an array's buffer) as _codecs.encode(text, "latin1"): a pure function.
    ("_codecs", "encode"),
}


_MAX_PKL_BYTES = 2**20            # a 7-camera calib.pkl is 4 kB; the opcode walk reads ~1 MiB/s (Python)


class _NumpyOnlyUnpickler(pickle.Unpickler):
    """Unpickles numpy arrays and builtin containers; refuses every other global."""

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _SAFE_GLOBALS:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refusing to load {module}.{name}")


def from_calib_pkl(path: StrPath, *, units: Units = "auto", image_size: tuple[float, float] = (1920.0, 1200.0),
                   view_rotation: ViewRotation = "apply") -> CameraGroup:
    """Cameras of a SportsPose ``calib.pkl`` (layouts in the module docstring).

    Parameters
    ----------
    path : path
    units : {"auto", "m", "mm"}
        Unit of ``T``.
    image_size : (float, float)
        (width, height) of the recorded frames where the file gives none, px.
    view_rotation : {"apply", "ignore"}
        The release layout: cameras of the upright frames, or of the recorded ones.

    Returns
    -------
    CameraGroup
        Translations in mm.
    """
    path = Path(path)
    _check_units(units)
    if view_rotation not in VIEW_ROTATIONS:
        raise InputError(f"view_rotation is {view_rotation!r} but expected one of {', '.join(VIEW_ROTATIONS)}")
    raw = read_input_bytes(path, "calib.pkl", max_bytes=_MAX_PKL_BYTES)
    check_pickle(raw, path)        # depth, elements and memo bounded before anything is built
    try:
        data = _NumpyOnlyUnpickler(io.BytesIO(raw), encoding="latin1").load()   # latin1: Python 2 pickles of arrays
    except pickle.UnpicklingError as exc:
        raise InputError(f"{path}: not loaded ({exc}); calib.pkl may hold only numpy arrays, numbers and containers") from None
    except (EOFError, ValueError, TypeError, AttributeError, KeyError, IndexError, RecursionError) as exc:
        raise InputError(f"{path}: not a readable pickle ({exc})") from None
    try:
        return _calib_pkl_group(data, path, units=units, image_size=image_size, view_rotation=view_rotation)
    except RecursionError:
        raise InputError(f"{path}: a container of the pickle holds itself") from None


def _calib_pkl_group(data: Any, path: Path, *, units: Units, image_size: tuple[float, float],
                     view_rotation: ViewRotation) -> CameraGroup:
    if isinstance(data, dict) and "calibration" in data:
        return _release_group(data, path, units=units, image_size=image_size, view_rotation=view_rotation)
    if isinstance(data, dict) and "cameras" in data:
        data = data["cameras"]
    if isinstance(data, (list, tuple)):
        names = [str(c.get("name", f"cam_{i + 1:02d}")) if isinstance(c, dict) else f"cam_{i + 1:02d}"
                 for i, c in enumerate(data)]
        check_unique_names("camera name", names, source=path)      # a dict would keep only the last of two
        data = dict(zip(names, data))
    if not isinstance(data, dict) or not data:
        raise InputError(f"{path}: expected the release layout ({{'calibration': [...], "
                         f"'numtimesrot90clockwise': [...]}}) or a dict of cameras (name -> dict with f/c/k/R/T), "
                         f"got {type(data).__name__}")
    tables = []
    for name, cam in data.items():
        if not isinstance(cam, dict):
            raise InputError(f"{path}: camera {name!r} is {type(cam).__name__}, expected a dict with f, c, k, R, T")
        tables.append((str(name), cam))
    return _group_from_tables(tables, path, units=units, image_size=image_size, source="SportsPose calib.pkl")


def _indexed(value: object, path: Path, key: str) -> list[tuple[int, Any]]:
    """(index, item) pairs of a list or an int-keyed dict, in index order."""
    if isinstance(value, (list, tuple)):
        return list(enumerate(value))
    if isinstance(value, dict):
        try:
            pairs = [(operator.index(k), v) for k, v in value.items()]
        except TypeError:
            raise InputError(f"{path}: key {key!r} is a dict whose keys are not all camera indices (ints): "
                             f"{', '.join(map(repr, list(value)[:5]))}") from None
        return sorted(pairs, key=lambda kv: kv[0])
    raise InputError(f"{path}: key {key!r} is {type(value).__name__} but expected a list or a dict keyed by "
                     "camera index")


def _release_group(data: Mapping[str, Any], path: Path, *, units: Units, image_size: tuple[float, float],
                   view_rotation: ViewRotation) -> CameraGroup:
    """The release layout: calibration[i] and numtimesrot90clockwise[i] per camera index."""
    calibs = _indexed(data["calibration"], path, "calibration")
    if not calibs:
        raise InputError(f"{path}: key 'calibration' holds no cameras")
    turns_by_index = dict(_indexed(data.get("numtimesrot90clockwise", {}), path, "numtimesrot90clockwise"))
    if "numtimesrot90clockwise" in data:
        missing = [i for i, _ in calibs if i not in turns_by_index]
        if missing:
            raise InputError(f"{path}: numtimesrot90clockwise has no entry for camera index "
                             f"{', '.join(map(str, missing))}")
    tables, turns = [], []
    for i, cam in calibs:
        name = f"CAM{i}"
        where = f"{path}: camera {name} (calibration[{i}])"
        if not isinstance(cam, dict):
            raise InputError(f"{where} is {type(cam).__name__}, expected a dict with f, c, k, R, T, tpr")
        table = {k: cam[k] for k in ("f", "c", "k", "T") if k in cam}
        tpr = cam.get("tpr")
        if tpr is not None:
            rvec = _arr(tpr, (3,), where, "tpr")
            if cam.get("R") is not None:
                R = _rotation_matrix(cam["R"], where)
                off = float(rotation_angle_deg(R.T @ rodrigues_to_matrix(rvec)))
                if off > 0.01:
                    raise InputError(f"{where}: R and tpr disagree by {off:.3f} deg; the release's loader "
                                     "uses tpr, so a file whose R says otherwise is ambiguous")
            table["R"] = rvec
        elif cam.get("R") is not None:
            table["R"] = _rotation_matrix(cam["R"], where)
        tables.append((name, table))
        turns.append(quarter_turns(turns_by_index.get(i, 0), what=f"{path}: numtimesrot90clockwise[{i}]"))
    if units == "auto":
        longest = max(float(np.linalg.norm(_arr(_need(t, ("T",), f"{path}: camera {n}"), None, n, "T")))
                      for n, t in tables)
        if longest >= 100.0:
            raise InputError(f"{path}: a camera's T is {longest:g} long; the release gives T in metres, which "
                             "would put it that many metres away: give units='mm' (--units mm) if the file is in mm")
        units = "m"
    group = _group_from_tables(tables, path, units=units, image_size=image_size, source="SportsPose calib.pkl")
    if view_rotation == "apply":
        group = group.replace_cameras(rotate_view(c, k) for c, k in zip(group, turns))
    meta = dict(group.metadata, numtimesrot90clockwise=turns, view_rotation=view_rotation)
    return CameraGroup(group.cameras, meta)


def _rotation_matrix(value: object, where: str) -> NDArray[np.float64]:
    R = _arr(value, (3, 3), where, "R")
    if abs(np.linalg.det(R) - 1.0) > 1e-3 or np.abs(R @ R.T - np.eye(3)).max() > 1e-3:
        raise InputError(f"{where}: key 'R' is not a rotation matrix (determinant {np.linalg.det(R):.4f}, "
                         "expected 1, rows orthonormal to 1e-3)")
    return R


def _group_from_tables(tables: Sequence[tuple[str, Mapping[str, Any]]], path: Path, *, units: Units,
                       image_size: ArrayLike | None, source: str) -> CameraGroup:
    """Cameras from dicts with K or f/c, k/dist, R, T (mm or m), size."""
    parsed = []
    for name, cam in tables:
        where = f"{path}: camera {name}"
        if "K" in cam:
            K = _arr(cam["K"], (3, 3), where, "K")
        else:
            f = np.ravel(_arr(_need(cam, ("f",), where), None, where, "f"))
            c = _arr(_need(cam, ("c",), where), (2,), where, "c")
            if f.size not in (1, 2):
                raise InputError(f"{where}: key 'f' has {f.size} values but expected 1 or 2")
            K = np.array([[f[0], 0, c[0]], [0, f[-1], c[1]], [0, 0, 1]])
        dist = next((cam[k] for k in ("k", "dist", "D", "d", "distortion") if k in cam), np.zeros(5))
        dist = np.ravel(_arr(dist, None, where, "k"))
        R = _arr(_need(cam, ("R", "r"), where), None, where, "R")
        if R.shape == (3, 3):
            rvec = matrix_to_rodrigues(R)
        elif R.size == 3:
            rvec = R.ravel()
        else:
            raise InputError(f"{where}: key 'R' has shape {R.shape} but expected (3, 3) or (3,)")
        T = np.ravel(_arr(_need(cam, ("T", "t"), where), None, where, "T"))
        if T.size != 3:
            raise InputError(f"{where}: key 'T' has shape {T.shape} but expected (3,)")
        size = next((cam[k] for k in ("size", "image_size", "resolution") if k in cam), image_size)
        size = np.ravel(_arr(size, None, where, "size"))
        if size.size != 2 or not (size > 0).all():
            raise InputError(f"{where}: image size is {size.tolist()} but expected (width, height) > 0")
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            raise InputError(f"{where}: focal lengths are {K[0, 0]:g}, {K[1, 1]:g} px but must be positive")
        parsed.append((name, K, dist, rvec, T, size))
    check_unique_names("camera name", [p[0] for p in parsed], source=path)
    scale = _translation_scale(units, [p[4] for p in parsed])
    try:
        cams = [Camera(name=n, size=tuple(s), matrix=K, distortion=d, rotation=r, translation=T * scale)
                for n, K, d, r, T, s in parsed]
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None
    return CameraGroup(tuple(cams), {"adjusted": False, "source": f"{source} {Path(path).name}",
                                     "translation_units_read": "m" if scale == 1000.0 else "mm"})


def _translation_scale(units: Units, translations: Sequence[NDArray[np.float64]]) -> float:
    """1000 for metres, 1 for mm; "auto": metres when every |T| < 100."""
    if units == "m":
        return 1000.0
    if units == "mm":
        return 1.0
    return 1000.0 if max(float(np.linalg.norm(t)) for t in translations) < 100.0 else 1.0


def _check_units(units: str) -> None:
    if units not in ("auto", "m", "mm"):
        raise InputError(f"units is {units!r} but expected 'auto', 'm' or 'mm'")


def _need(table: Mapping[str, Any], keys: Sequence[str], where: str) -> Any:
    for k in keys:
        if k in table:
            return table[k]
    raise InputError(f"{where} lacks key '{keys[0]}' (keys: {', '.join(map(str, table))})")


def _arr(value: object, shape: tuple[int, ...] | None, where: str, key: str) -> NDArray[np.float64]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{where}: key '{key}' is not numeric") from None
    if not np.isfinite(arr).all():
        raise InputError(f"{where}: key '{key}' holds a value that is not finite ({arr.ravel().tolist()})")
    if shape is not None and arr.shape != shape and arr.size != int(np.prod(shape)):
        raise InputError(f"{where}: key '{key}' has shape {arr.shape} but expected {shape}")
    return arr.reshape(shape) if shape is not None else arr


# ---------------------------------------------------------------------------
# OpenCV YAML
_YAML_KEYS = {
    "K": ("camera_matrix", "cameraMatrix", "K", "M"),
    "dist": ("distortion_coefficients", "dist_coeffs", "distCoeffs", "D"),
    "R": ("rvec", "R", "rotation"),
    "T": ("tvec", "T", "translation"),
    "size": ("image_size", "imageSize"),
}


def from_opencv_yaml(path: StrPath, *, units: Units = "auto") -> CameraGroup:
    """Cameras of an OpenCV ``FileStorage`` YAML/XML file (see the module docstring for the keys)."""
    path = Path(path)
    _check_units(units)
    check_filestorage(path)        # size, depth and matrix claims bounded before OpenCV allocates them
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:
        raise InputError(f"{path}: not an OpenCV YAML/XML file ({getattr(exc, 'err', exc)})") from None
    if not fs.isOpened():
        raise InputError(f"{path}: not an OpenCV YAML/XML file")
    try:
        root = fs.root()
        nodes = []
        if _find(root, _YAML_KEYS["K"]) is not None:
            nodes = [(path.name.split(".")[0], root)]
        else:
            for key in root.keys():
                node = root.getNode(key)
                if node.isMap() and _find(node, _YAML_KEYS["K"]) is not None:
                    nodes.append((key, node))
        if not nodes:
            raise InputError(f"{path}: no camera matrix (keys {', '.join(_YAML_KEYS['K'])}) at the top level "
                             f"or in a top-level map")
        tables = []
        for name, node in nodes:
            cam = {"K": _find(node, _YAML_KEYS["K"])}
            for key in ("dist", "R", "T"):
                val = _find(node, _YAML_KEYS[key])
                if val is not None:
                    cam[key if key != "dist" else "dist"] = val
            size = _find(node, _YAML_KEYS["size"])
            w, h = node.getNode("image_width"), node.getNode("image_height")
            if size is None and not w.empty() and not h.empty():
                size = np.array([w.real(), h.real()])
            if size is not None:
                cam["size"] = np.ravel(size)
            cam.setdefault("R", np.zeros(3))
            cam.setdefault("T", np.zeros(3))
            tables.append((name, cam))
    finally:
        fs.release()
    for name, cam in tables:
        if "size" not in cam:
            raise InputError(f"{path}: camera {name} has no image size (image_width/image_height or image_size)")
    return _group_from_tables(tables, path, units=units, image_size=None, source="OpenCV YAML")


def _find(node: cv2.FileNode, keys: Sequence[str]) -> NDArray[np.float64] | None:
    for k in keys:
        sub = node.getNode(k)
        if not sub.empty():
            if sub.isSeq():
                return np.array([sub.at(i).real() for i in range(sub.size())])
            mat = sub.mat()
            if mat is not None:
                return np.asarray(mat, float)
            return np.array([sub.real()])
    return None
