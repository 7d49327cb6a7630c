"""keypoints2d.npz and poses3d.npz (FORMATS.md), validated where they are read.

Reads go through :class:`~sportspose.pipeline.io.npz.NpzReader` (never unpickled,
bounded by the file's size); every number is checked. Writes are atomic. Millimetres for poses3d; pixels and confidence for keypoints.
"""
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.io.npz import NUMERIC, TEXT, NpzReader, save_npz
from sportspose.protocols.errors import InputError, check_finite, check_number, check_plain_name, check_shape, check_unique_names
from sportspose.protocols.files import StrPath
from sportspose.protocols.session import MAX_FPS
from sportspose.protocols.skeleton import JOINT_NAMES, N_JOINTS

if TYPE_CHECKING:  # the camera model (and OpenCV) is not needed to read and write arrays
    from sportspose.pipeline.camera.model import Camera


@dataclass(frozen=True, eq=False)
class Keypoints2D:
    """2D detections of one trial.

    keypoints : ndarray, shape (n_frames, n_cams, 17, 3)
        x, y in distorted pixels, confidence in [0, 1]; NaN x/y where missed.
    cameras : tuple of str, length n_cams
    fps : float or None
    people : ndarray, shape (n_frames, n_cams, max_people, 17, 3), optional
        Every person detected in each view, NaN-padded, in no particular
        order; None where the file has no ``people`` key.
    """

    keypoints: NDArray[np.float64]
    cameras: tuple[str, ...]
    fps: float | None = None
    people: NDArray[np.float64] | None = None


@dataclass(frozen=True, eq=False)
class Poses3D:
    """3D joints of one trial.

    joints : ndarray, shape (n_frames, 17, 3)
        World coordinates, mm; NaN where missing.
    fps : float or None
        None where the file has no ``fps`` key.
    extras : dict
        Optional provenance arrays stored beside them.
    """

    joints: NDArray[np.float64]
    fps: float | None
    extras: dict[str, NDArray[np.generic]] = field(default_factory=dict)


# Sanity bounds on numbers read from files: nothing of a lab comes near them, and
# within them no square or product overflows. Pixels: a sensor of 10^5 px per side
# is far beyond any; joints: 1 km from the world origin.
MAX_ABS_PIXEL = 1e6
MAX_ABS_MM = 1e6
# Pixel coordinates may fall outside the image (a detector extrapolating a joint),
# but not by more than one image size on any side.
IMAGE_MARGIN = 1.0


def _read_fps(npz: NpzReader, path: Path) -> float | None:
    """The optional ``fps`` key: a finite rate in (0, MAX_FPS] Hz, or None."""
    if "fps" not in npz:
        return None
    value = npz.read("fps")
    if value.size != 1:
        raise InputError(f"{path}: key 'fps' has shape {value.shape} but expected one number (Hz)")
    return check_number("key 'fps'", value.reshape(()).item(), lo=0.0, lo_open=True, hi=MAX_FPS, source=path)


def _read_names(npz: NpzReader, key: str, path: Path, *, plain: bool = False) -> tuple[str, ...]:
    raw = npz.read(key, TEXT)
    if raw.ndim > 1:
        raise InputError(f"{path}: key '{key}' has shape {raw.shape} but expected (n,) names")
    names = tuple(str(n) for n in np.atleast_1d(raw))
    if plain:
        for n in names:
            check_plain_name(f"{key} entry", n, source=path)
    return names


def check_camera_names(names: Sequence[str], *, source: StrPath | None = None) -> tuple[str, ...]:
    """Camera names: plain (they name video files, ``videos/<camera>.mp4``) and unique."""
    for n in names:
        check_plain_name("camera name", n, source=source)
    check_unique_names("camera name", names, source=source)
    return tuple(names)


def validate_keypoints(keypoints: ArrayLike, *, source: StrPath | None = None) -> NDArray[np.float64]:
    """Check a keypoints array: numbers of shape (n_frames, n_cams, 17, 3), confidence in [0, 1].

    x, y may be NaN (missing) but never infinite or beyond ``MAX_ABS_PIXEL``;
    confidence is NaN (read as 0) or in [0, 1].
    """
    arr = np.asarray(keypoints)
    if arr.dtype.kind not in NUMERIC:
        where = f"{source}: " if source else ""
        raise InputError(f"{where}keypoints has dtype {arr.dtype} but expected float or integer values")
    keypoints = arr.astype(float, copy=False)
    check_shape("keypoints", keypoints, (None, None, N_JOINTS, 3), source=source)
    check_finite("keypoints x, y (px)", keypoints[..., :2], limit=MAX_ABS_PIXEL, source=source)
    conf = keypoints[..., 2]
    with np.errstate(invalid="ignore"):
        bad = (conf < 0) | (conf > 1)  # NaN compares False (missing); infinities are out of range
    if bad.any():
        where = f"{source}: " if source else ""
        given = conf[~np.isnan(conf)]
        raise InputError(f"{where}confidence must lie in [0, 1] but ranges over [{given.min():.3g}, {given.max():.3g}]")
    return keypoints


# More candidates per view than this is not a lab's scene but a broken (or hostile) file.
MAX_PEOPLE = 64


def validate_people(people: ArrayLike, keypoints_shape: tuple[int, ...], *,
                    source: StrPath | None = None) -> NDArray[np.float64]:
    """Check the optional ``people`` array against ``keypoints``' shape.

    Parameters
    ----------
    people : array_like, shape (n_frames, n_cams, max_people, 17, 3)
        Values as :func:`validate_keypoints` checks them.
    keypoints_shape : tuple of int
        ``(n_frames, n_cams, 17, 3)`` of the file's ``keypoints``.
    """
    arr = np.asarray(people)
    where = f"{source}: " if source else ""
    n_frames, n_cams = keypoints_shape[:2]
    if arr.ndim != 5 or arr.shape[:2] != (n_frames, n_cams) or arr.shape[3:] != (N_JOINTS, 3):
        raise InputError(f"{where}people has shape {arr.shape} but expected "
                         f"({n_frames}, {n_cams}, max_people, {N_JOINTS}, 3) to match keypoints {tuple(keypoints_shape)}")
    if arr.shape[2] > MAX_PEOPLE:
        raise InputError(f"{where}people holds {arr.shape[2]} candidates per view but at most {MAX_PEOPLE} are read")
    if arr.dtype.kind not in NUMERIC:
        raise InputError(f"{where}people has dtype {arr.dtype} but expected float or integer values")
    flat = arr.reshape(n_frames, n_cams * arr.shape[2], N_JOINTS, 3)
    return validate_keypoints(flat, source=f"{source} (people)" if source else "people").reshape(arr.shape)


def check_pixels_in_images(keypoints: NDArray[np.float64], cameras: "Sequence[Camera]", *,
                           source: StrPath | None = None) -> None:
    """Refuse detections farther than one image size outside their camera's image.

    Parameters
    ----------
    keypoints : ndarray, shape (n_frames, n_cams, 17, 3)
    cameras : sequence of Camera, length n_cams
        Their ``size`` (width, height) in px.
    """
    size = np.array([c.size for c in cameras], dtype=float)           # (C, 2)
    xy = keypoints[..., :2]
    lo, hi = -IMAGE_MARGIN * size, (1.0 + IMAGE_MARGIN) * size
    with np.errstate(invalid="ignore"):
        out = ((xy < lo[None, :, None]) | (xy > hi[None, :, None])).any(axis=-1)
    if out.any():
        f, c, j = (int(i) for i in np.argwhere(out)[0])
        where = f"{source}: " if source else ""
        raise InputError(f"{where}{int(out.sum())} detections lie more than one image size outside their image; "
                         f"first: frame {f}, camera {cameras[c].name} ({size[c, 0]:g} x {size[c, 1]:g} px), "
                         f"{JOINT_NAMES[j]} at ({xy[f, c, j, 0]:.6g}, {xy[f, c, j, 1]:.6g}) px")


def check_every_camera_detected(keypoints: NDArray[np.float64], cameras: Sequence[str], *,
                                sources: Sequence[object], why: str) -> None:
    """InputError naming the first camera without one finite detection in any frame (silently all-missing otherwise).

    Parameters
    ----------
    keypoints : ndarray, shape (n_frames, n_cams, 17, 3)
    cameras : sequence of str
    sources : sequence
        Per camera, the file or folder its detections came from.
    why : str
        What such a camera most likely means, for the message.
    """
    seen = np.asarray(np.isfinite(keypoints[..., :2]).all(axis=-1)).any(axis=(0, 2))      # (C,)
    for c in np.flatnonzero(~seen).tolist():
        raise InputError(f"{sources[c]}: camera {cameras[c]} has no detection in any of its {keypoints.shape[0]} "
                         f"frames ({why}); it would be an all-missing camera")


def load_keypoints2d(path: StrPath) -> Keypoints2D:
    """Read keypoints2d.npz into :class:`Keypoints2D`, validating dtype, shape, values and names."""
    path = Path(path)
    with NpzReader(path, "keypoints file") as npz:
        keypoints = validate_keypoints(npz.read("keypoints"), source=path)
        cameras = check_camera_names(_read_names(npz, "cameras", path), source=path)
        fps = _read_fps(npz, path)
        people = validate_people(npz.read("people"), keypoints.shape, source=path) if "people" in npz else None
    if len(cameras) != keypoints.shape[1]:
        raise InputError(f"{path}: keypoints has {keypoints.shape[1]} cameras on axis 1 "
                         f"but 'cameras' names {len(cameras)}")
    return Keypoints2D(keypoints, cameras, fps, people)


def save_keypoints2d(path: StrPath, keypoints: ArrayLike, cameras: Iterable[str], *, fps: float | None = None,
                     within: StrPath | None = None, people: ArrayLike | None = None) -> None:
    """Write keypoints2d.npz atomically; see :class:`Keypoints2D` for the arrays (``people`` optional)."""
    keypoints = validate_keypoints(keypoints)
    names = np.array([str(c) for c in cameras])
    if names.shape != (keypoints.shape[1],):
        raise InputError(f"cameras has {names.size} names but keypoints has {keypoints.shape[1]} cameras")
    arrays: dict[str, ArrayLike] = {"keypoints": keypoints, "cameras": names}
    if fps is not None:
        arrays["fps"] = np.float64(check_number("fps", fps, lo=0.0, lo_open=True, hi=MAX_FPS))
    if people is not None:
        arrays["people"] = validate_people(people, keypoints.shape)
    save_npz(path, arrays, within=within)


def load_poses3d(path: StrPath) -> Poses3D:
    """Read poses3d.npz into :class:`Poses3D` (joints in mm, shape (n_frames, 17, 3))."""
    path = Path(path)
    with NpzReader(path, "poses file") as npz:
        joints = npz.read("joints").astype(float, copy=False)
        check_shape("joints", joints, (None, N_JOINTS, 3), source=path)
        check_finite("joints (mm)", joints, limit=MAX_ABS_MM, source=path)
        if "joint_names" in npz:
            names = _read_names(npz, "joint_names", path)
            if names != JOINT_NAMES:
                raise InputError(f"{path}: joint_names {names} are not COCO-17 in order")
        fps = _read_fps(npz, path)
        extras = {k: npz.read(k, NUMERIC + "b" + TEXT) for k in npz.files if k not in ("joints", "joint_names", "fps")}
    return Poses3D(joints, fps, extras)


def save_poses3d(path: StrPath, joints: ArrayLike, *, fps: float, within: StrPath | None = None,
                 **extras: ArrayLike) -> None:
    """Write poses3d.npz atomically: joints (n_frames, 17, 3) mm, names, fps, extras."""
    joints = np.asarray(joints, dtype=float)
    check_shape("joints", joints, (None, N_JOINTS, 3))
    fps = check_number("fps", fps, lo=0.0, lo_open=True, hi=MAX_FPS)
    save_npz(path, {"joints": joints, "joint_names": np.array(JOINT_NAMES), "fps": np.float64(fps), **extras},
             within=within)
