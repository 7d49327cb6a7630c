"""Exports of 3D joints: C3D (ezc3d), TRC (OpenSim) and CSV. All writes are atomic.

Joints are COCO-17 in mm, world frame Z up. C3D and CSV keep the world frame;
TRC is for OpenSim, whose frame is Y up. By default it follows Pose2Sim
(``zup2yup`` in its triangulation: TRC (X, Y, Z) = world (y, z, x), a cyclic
permutation and so a proper rotation), so that a TRC of ours and one of
Pose2Sim's from the same Z-up world agree; ``axes="rotate-x"`` is the former
mapping, a rotation about X (TRC (X, Y, Z) = world (x, z, -y)), and
``axes="world"`` keeps the world frame. The mapping is named in the header's
first line.
Missing samples: C3D marks them invalid (residual -1); TRC writes ``NaN``
(OpenSim's TRCFileAdapter parses each field with ``std::stod``, which reads
NaN, and its marker tracking skips NaN markers; empty fields are not safe
there: its tokenizer drops a trailing empty field, so a row whose last marker is
missing comes up short and the file is refused, and older versions collapse
every run of tabs); CSV leaves the fields empty (pandas and spreadsheets read
them as missing).
"""
from collections.abc import Sequence
from pathlib import Path
from typing import Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.protocols.csvfile import write_csv
from sportspose.protocols.errors import check_shape
from sportspose.protocols.files import StrPath, atomic_path
from sportspose.protocols.skeleton import JOINT_NAMES, N_JOINTS

# World Z-up -> TRC axes, each a proper rotation (det +1): TRC (X, Y, Z) = world (...).
_TRC_ROTATIONS = {
    "pose2sim": np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]),     # (y, z, x), Y up
    "rotate-x": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),    # (x, z, -y), Y up
    "world": np.eye(3),                                                            # (x, y, z), Z up
}
TRC_AXES = ("pose2sim", "rotate-x", "world")
TrcAxes = Literal["pose2sim", "rotate-x", "world"]
# Each mapping as the TRC header names it.
TRC_AXES_LABELS = {"pose2sim": "TRC (X, Y, Z) = world (y, z, x), Y up (Pose2Sim)",
                   "rotate-x": "TRC (X, Y, Z) = world (x, z, -y), Y up",
                   "world": "TRC (X, Y, Z) = world (x, y, z), Z up"}


def _check(joints: ArrayLike, fps: float) -> NDArray[np.float64]:
    joints = np.asarray(joints, dtype=float)
    check_shape("joints", joints, (None, N_JOINTS, 3))
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    return joints


def write_c3d(path: StrPath, points: ArrayLike, labels: Sequence[str], *, fps: float,
              subject_prefix: str | None = None) -> None:
    """Write 3D points to a C3D file as a marker system exports them (ezc3d).

    Parameters
    ----------
    path : path
    points : ndarray, shape (n_frames, n_points, 3)
        mm; a NaN sample is a gap, written with residual -1 (C3D's "invalid").
    labels : sequence of str
        ``POINT:LABELS``, one per point.
    fps : float
        ``POINT:RATE``, Hz.
    subject_prefix : str, optional
        Labels become ``PREFIX:LABEL`` (as Qualisys and Vicon write them).
    """
    import ezc3d

    points = np.asarray(points, dtype=float)
    labels = [f"{subject_prefix}:{m}" if subject_prefix else str(m) for m in labels]
    check_shape("points", points, (None, len(labels), 3))
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    n_frames, n_points = points.shape[:2]
    valid = np.isfinite(points).all(axis=-1)                       # (F, M)
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [float(fps)]
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = labels
    c3d["parameters"]["POINT"]["DESCRIPTIONS"]["value"] = [""] * n_points
    data = np.ones((4, n_points, n_frames))
    data[:3] = np.where(valid[..., None], points, np.nan).transpose(2, 1, 0)
    # Residual 1 (C3D stores it in units of |POINT:SCALE|) for valid samples, -1 for gaps.
    residuals = np.where(valid, 1.0, -1.0).T[None]
    # ezc3d stores a 7-bit camera mask per sample; all set where the sample is valid
    masks = np.repeat(valid.T[None], 7, axis=0)
    c3d["data"]["points"] = data
    c3d["data"]["meta_points"] = {"residuals": residuals, "camera_masks": masks}
    with atomic_path(path) as tmp:
        c3d.write(str(tmp))


def export_c3d(path: StrPath, joints: ArrayLike, *, fps: float, labels: Sequence[str] = JOINT_NAMES) -> None:
    """Write joints (n_frames, 17, 3) mm to a C3D file: POINT:LABELS, UNITS mm, RATE fps."""
    write_c3d(path, _check(joints, fps), labels, fps=fps)


def _fmt(v: float, missing: str = "") -> str:
    return missing if not np.isfinite(v) else f"{v:.4f}"


def export_trc(path: StrPath, joints: ArrayLike, *, fps: float, axes: TrcAxes = "pose2sim",
               labels: Sequence[str] = JOINT_NAMES) -> None:
    """Write joints (n_frames, 17, 3) mm to an OpenSim TRC file (tab separated, Units mm).

    Header: ``PathFileType 4 (X/Y/Z) <name> <axes label>``; ``DataRate CameraRate NumFrames
    NumMarkers Units OrigDataRate OrigDataStartFrame OrigNumFrames``; then
    ``Frame# Time <marker>...`` and ``X1 Y1 Z1 ...``; a blank line; then one
    row per frame, frames counting from 1. Missing values are written ``NaN``
    (see the module docstring for why not empty fields). ``axes``: one of
    :data:`TRC_AXES` (module docstring); the header's first line names it as
    :data:`TRC_AXES_LABELS` does (OpenSim keeps that line as free text).
    """
    joints = _check(joints, fps)
    if axes not in TRC_AXES:
        raise ValueError(f"axes is {axes!r} but expected one of {', '.join(TRC_AXES)}")
    data = joints @ _TRC_ROTATIONS[axes].T
    n_frames = joints.shape[0]
    lines = [f"PathFileType\t4\t(X/Y/Z)\t{Path(path).name}\t{TRC_AXES_LABELS[axes]}",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             f"{fps:.2f}\t{fps:.2f}\t{n_frames}\t{N_JOINTS}\tmm\t{fps:.2f}\t1\t{n_frames}",
             "Frame#\tTime\t" + "\t".join(f"{name}\t\t" for name in labels).rstrip("\t"),
             "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, N_JOINTS + 1)),
             ""]
    for f in range(n_frames):
        values = "\t".join(_fmt(v, "NaN") for v in data[f].ravel())
        lines.append(f"{f + 1}\t{f / fps:.5f}\t{values}")
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")


def export_csv(path: StrPath, joints: ArrayLike, *, fps: float, labels: Sequence[str] = JOINT_NAMES) -> None:
    """Write joints (n_frames, 17, 3) mm to CSV: ``frame, time_s, <joint>_x_mm, <joint>_y_mm, <joint>_z_mm, ...``."""
    joints = _check(joints, fps)
    header = ["frame", "time_s"] + [f"{name}_{axis}_mm" for name in labels for axis in "xyz"]
    rows = ([f, f"{f / fps:.6f}", *joints[f].ravel().tolist()] for f in range(joints.shape[0]))
    write_csv(path, header, rows)


class _Exporter(Protocol):
    def __call__(self, path: StrPath, joints: ArrayLike, *, fps: float) -> None: ...


EXPORTERS: dict[str, _Exporter] = {"c3d": export_c3d, "trc": export_trc, "csv": export_csv}


def export_poses(path: StrPath, joints: ArrayLike, *, fps: float, format: str | None = None,
                 trc_axes: TrcAxes = "pose2sim") -> None:
    """Write joints in the format given (or named by the suffix): c3d, trc (in ``trc_axes``) or csv."""
    fmt = (format or Path(path).suffix.lstrip(".")).lower()
    if fmt not in EXPORTERS:
        raise ValueError(f"export format {fmt!r} is not one of {', '.join(EXPORTERS)}")
    if fmt == "trc":
        export_trc(path, joints, fps=fps, axes=trc_axes)
    else:
        EXPORTERS[fmt](path, joints, fps=fps)
