"""Qualisys QTM calibrations (``.qca.txt``, XML) as a :class:`CameraGroup`, and back.

The convention is Pose2Sim's (``Pose2Sim/Utilities/calib_qca_to_toml.py``),
the QTM reader Qualisys users already check against:

``<transform x y z r11 ... r33>``
    C = (x, y, z) is the camera centre in the world, mm. M = [[r11 r12 r13],
    [r21 r22 r23], [r31 r32 r33]] as written maps world to camera axes of a
    camera that looks along its -z with y up; OpenCV's world -> camera is then
    R = diag(1, -1, -1) M and t = -R C. (Reading M as the camera -> world
    matrix, R = M^T, puts each camera of Pose2Sim's demo about 166 deg the
    wrong way round, with the centres right.)
``<intrinsic focalLengthU/V centerPointU/V>``
    In QTM's sub-pixel units, ``subpixel`` (64) per pixel. The principal point
    is shifted by the ``<fov_video>`` window's left/top; the image size is that
    window's (right - left + 1, bottom - top + 1). Every camera needs a
    ``<fov_video>``: without it the image the detections live in is unknown.
``radialDistortion1..3``, ``tangentalDistortion1..2``
    k1, k2, k3 and p1, p2 of OpenCV's model in normalised coordinates, read
    as written (``distortion_divisor=1``); see the evidence below.
``viewrotation``
    Degrees the camera's video is turned clockwise (portrait mounts). With
    ``view_rotation="apply"`` (default) the cameras are those of the turned,
    upright video, as the SportsPose release turns its frames before detection
    (:mod:`.view_rotation`); ``"ignore"`` keeps the sensor's image.

Cameras are named by ``serial`` (which must not repeat). Numbers are checked
when read: finite, focal lengths and window positive, r11..r33 a rotation
(orthonormal, determinant +1; a reflection, det -1, is refused by name).

The distortion coefficients: as written, not divided by 64
------------------------------------------------------------
Pose2Sim divides the five coefficients by 64 (the sub-pixel factor) as well.
They are dimensionless factors of powers of the normalised radius (x = (u -
cu) / fu with u, cu, fu all in the same sub-pixel units), so no pixel unit
scales them; and the file's values (k1 -0.046..-0.048, k2 0.135..0.140 for all
four Miqus Video cameras of Pose2Sim's demo, 9.3 mm lenses) are those of a real
lens, while divided by 64 (k1 -0.0007) they describe a distortion-free one.

By reprojection against the real detections of that demo (4 cameras, OpenPose
BODY_25B; ``benchmarks/real_footage.py``): each trial's points triangulated by
all cameras and refined over them with the full lens model (RMS over the
joint-views), and each camera held out in turn (the all-camera DLT of the
other three, refined and smoothed, projected into it; mean over its
detections of confidence >= 0.5):

==========================  =======================  =======================
trial (joint-views)         all-camera RMS (px),     held-out mean (px),
                            as written / divided     as written / divided
==========================  =======================  =======================
static, 12 frames (624)     10.91 / 10.98            18.95 / 19.00
P1, 100 frames (5,200)      14.39 / 14.50            23.93 / 24.14
P2, 100 frames (6,353)      25.86 / 25.84            27.82 / 27.80
==========================  =======================  =======================

As written fits better on the two trials of clean detections (static, P1)
and ties on P2 (0.02 px the other way; its RMS is that of its gross
detection errors). The margin is small because the readings differ by only
0.7-1.7 px at these detections (the subjects stand near the image centres),
against per-camera offsets of 10-23 px between these cameras and their
detections that no lens term explains (a larger scale still fits the clean
trials a little better, by absorbing part of those offsets). So the
detections favour the written coefficients without pinning them, and the
dimensional argument above decides. ``distortion_divisor=64`` reproduces
Pose2Sim's conversion exactly.
"""
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Literal

import numpy as np

from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.camera.model import Camera
from sportspose.pipeline.camera.rotation import matrix_to_rodrigues
from sportspose.pipeline.camera.view_rotation import quarter_turns, rotate_view
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath, read_input_bytes

_MAX_QCA_BYTES = 16 * 2**20      # a 16-camera .qca.txt is about 20 kB

# OpenCV camera axes (x right, y down, z forward) from QTM's (x right, y up, z backward).
FLIP_YZ = np.diag([1.0, -1.0, -1.0])
VIEW_ROTATIONS = ("apply", "ignore")
ViewRotation = Literal["apply", "ignore"]


def from_qca(path: StrPath, *, subpixel: float = 64.0, distortion_divisor: float = 1.0,
             view_rotation: ViewRotation = "apply") -> CameraGroup:
    """Cameras of a Qualisys QTM ``.qca.txt`` (conventions in the module docstring).

    Parameters
    ----------
    path : path
    subpixel : float
        QTM sub-pixel units per pixel of ``focalLength*``, ``centerPoint*``, ``sensor*``.
    distortion_divisor : float
        The coefficients are divided by this (1: as written; 64: as Pose2Sim).
    view_rotation : {"apply", "ignore"}
        Turn the cameras with ``viewrotation`` to their upright video, or keep the sensor's image.

    Returns
    -------
    CameraGroup
        In file order, named by serial; translations in mm.
    """
    path = Path(path)
    for name, value in (("subpixel", subpixel), ("distortion_divisor", distortion_divisor)):
        if not (np.isfinite(value) and value > 0):
            raise InputError(f"{name} is {value!r} but expected a positive number")
    if view_rotation not in VIEW_ROTATIONS:
        raise InputError(f"view_rotation is {view_rotation!r} but expected one of {', '.join(VIEW_ROTATIONS)}")
    raw = read_input_bytes(path, "QTM calibration file", max_bytes=_MAX_QCA_BYTES)
    if b"<!ENTITY" in raw or b"<!DOCTYPE" in raw:
        # QTM writes neither; entities are how a 1 kB XML expands to gigabytes.
        raise InputError(f"{path}: holds a <!DOCTYPE> or <!ENTITY> declaration, which QTM never writes; refused")
    try:
        root = ET.fromstring(raw)
    except ET.ParseError as exc:
        raise InputError(f"{path}: not valid QTM XML ({exc})") from None
    elements = root.findall("./cameras/camera") if root.tag == "calibration" else root.findall(".//cameras/camera")
    if not elements:
        raise InputError(f"{path}: no <cameras><camera> elements")
    serials = [el.get("serial") or f"{i + 1:02d}" for i, el in enumerate(elements)]
    repeated = sorted({s for s in serials if serials.count(s) > 1})
    if repeated:
        raise InputError(f"{path}: camera serial {', '.join(repeated)} appears more than once; "
                         "cameras are named by serial, which must be unique")
    cams = [_camera(el, serial, f"{path}: camera {serial}", subpixel=subpixel,
                    distortion_divisor=distortion_divisor, view_rotation=view_rotation)
            for el, serial in zip(elements, serials)]
    meta: dict[str, bool | str | float] = {"adjusted": False, "source": f"Qualisys QTM {path.name}"}
    if distortion_divisor != 1.0:
        meta["distortion_divisor"] = float(distortion_divisor)
    return CameraGroup(tuple(cams), meta)


def _camera(el: ET.Element, serial: str, where: str, *, subpixel: float, distortion_divisor: float,
            view_rotation: ViewRotation) -> Camera:
    tr, intr, fov = el.find("transform"), el.find("intrinsic"), el.find("fov_video")
    for tag, node in (("transform", tr), ("intrinsic", intr), ("fov_video", fov)):
        if node is None:
            extra = " (the video image window: its size and offset)" if tag == "fov_video" else ""
            raise InputError(f"{where} lacks <{tag}>{extra}")
    assert tr is not None and intr is not None and fov is not None  # each was checked above
    C = np.array([_attr(tr, k, where) for k in "xyz"])
    M = np.array([[_attr(tr, f"r{a}{b}", where) for b in "123"] for a in "123"])
    det = float(np.linalg.det(M))
    if abs(det + 1.0) < 1e-3:
        raise InputError(f"{where}: r11..r33 is a reflection, not a rotation (determinant {det:.4f}, expected 1)")
    if abs(det - 1.0) > 1e-3 or np.abs(M @ M.T - np.eye(3)).max() > 1e-3:
        raise InputError(f"{where}: r11..r33 is not a rotation matrix (determinant {det:.4f}, expected 1, "
                         f"rows orthonormal to 1e-3)")
    R = FLIP_YZ @ M
    fx, fy, cu, cv = (_attr(intr, k, where) / subpixel
                      for k in ("focalLengthU", "focalLengthV", "centerPointU", "centerPointV"))
    if not (fx > 0 and fy > 0):
        raise InputError(f"{where}: focalLengthU/V are {fx * subpixel:g}, {fy * subpixel:g} but must be positive")
    skew = _attr(intr, "skew", where, 0.0)
    if abs(skew) > 1e-9 * fx * subpixel:
        raise InputError(f"{where}: skew is {skew:g} but OpenCV's camera model has none")
    left, top, right, bottom = (_attr(fov, k, where) for k in ("left", "top", "right", "bottom"))
    size = (right - left + 1.0, bottom - top + 1.0)
    if min(size) < 1 or left < 0 or top < 0:
        raise InputError(f"{where}: <fov_video left={left:g} top={top:g} right={right:g} bottom={bottom:g}> "
                         "is not an image window")
    dist = np.array([_attr(intr, "radialDistortion1", where, 0.0), _attr(intr, "radialDistortion2", where, 0.0),
                     _attr(intr, "tangentalDistortion1", where, 0.0), _attr(intr, "tangentalDistortion2", where, 0.0),
                     _attr(intr, "radialDistortion3", where, 0.0)]) / distortion_divisor
    cam = Camera(name=str(serial), size=size, matrix=np.array([[fx, 0, cu - left], [0, fy, cv - top], [0, 0, 1]]),
                 distortion=dist, rotation=matrix_to_rodrigues(R), translation=-R @ C)
    degrees = _attr(el, "viewrotation", where, 0.0)
    if degrees % 90:
        raise InputError(f"{where}: viewrotation is {degrees:g} but expected a multiple of 90 degrees")
    turns = quarter_turns(degrees // 90 % 4, what=f"{where}: viewrotation")
    return rotate_view(cam, turns) if view_rotation == "apply" else cam


def qca_text(group: CameraGroup, *, subpixel: float = 64.0) -> str:
    """A minimal QTM ``.qca.txt`` for ``group``, in the convention :func:`from_qca` reads.

    Cameras are written as seen (``viewrotation="0"``); distortion as
    written (:func:`from_qca` with the default ``distortion_divisor=1`` reads it
    back); up to 5 coefficients (k1, k2, p1, p2, k3), the rest must be 0.
    """
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', '<calibration source="sportspose" type="regular">', "  <cameras>"]
    for cam in group:
        if cam.fisheye or np.any(np.asarray(cam.distortion[5:]) != 0):
            raise InputError(f"camera {cam.name!r}: QTM's lens model has k1, k2, k3, p1, p2 only; "
                             "a fisheye or rational model cannot be written")
        M, C = FLIP_YZ @ cam.R, cam.center
        w, h = cam.size
        K, d = cam.matrix, np.zeros(5)
        d[:min(5, cam.distortion.size)] = cam.distortion[:5]
        r = " ".join(f'r{a + 1}{b + 1}="{M[a, b]:.17g}"' for a in range(3) for b in range(3))
        lines += [f'    <camera active="1" serial="{_xml_attr(cam.name)}" model="sportspose" viewrotation="0">',
                  f'      <fov_video left="0" top="0" right="{int(w) - 1}" bottom="{int(h) - 1}"/>',
                  f'      <transform x="{C[0]:.17g}" y="{C[1]:.17g}" z="{C[2]:.17g}" {r}/>',
                  f'      <intrinsic sensorMinU="0" sensorMaxU="{w * subpixel:.17g}" sensorMinV="0" sensorMaxV="{h * subpixel:.17g}" '
                  f'focalLengthU="{K[0, 0] * subpixel:.17g}" focalLengthV="{K[1, 1] * subpixel:.17g}" '
                  f'centerPointU="{K[0, 2] * subpixel:.17g}" centerPointV="{K[1, 2] * subpixel:.17g}" skew="0" '
                  f'radialDistortion1="{d[0]:.17g}" radialDistortion2="{d[1]:.17g}" radialDistortion3="{d[4]:.17g}" '
                  f'tangentalDistortion1="{d[2]:.17g}" tangentalDistortion2="{d[3]:.17g}"/>',
                  "    </camera>"]
    lines += ["  </cameras>", "</calibration>"]
    return "\n".join(lines) + "\n"


def _xml_attr(text: str) -> str:
    return str(text).replace("&", "&amp;").replace('"', "&quot;").replace("<", "&lt;").replace(">", "&gt;")


def _attr(el: ET.Element, key: str, where: str, default: float | None = None) -> float:
    """A finite number from attribute ``key`` of ``el``; ``default`` where it is absent."""
    value = el.get(key)
    if value is None:
        if default is not None:
            return default
        raise InputError(f"{where}: <{el.tag}> lacks attribute '{key}'")
    try:
        number = float(value)
    except ValueError:
        raise InputError(f"{where}: <{el.tag}> attribute {key}={value!r} is not a number") from None
    if not np.isfinite(number):
        raise InputError(f"{where}: <{el.tag}> attribute {key}={value!r} is not a finite number")
    return number
