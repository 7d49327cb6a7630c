"""Pose datasets for the statistics of paper Section 4.2, loaded from several layouts.

A :class:`Dataset` is a name and a tuple of :class:`Sequence` (joints
``(n_frames, 17, 3)`` in mm, COCO-17 order, NaN missing, and the frame rate of
that sequence). Every loader converts to that once, here, at the edge.

Accepted inputs (:func:`load_dataset` picks the layout from the path):

``poses3d.npz``
    FORMATS.md. Its ``fps`` key gives the rate; without one, ``fps=`` must.
session folder (has ``session.toml``)
    One sequence per trial, at the session's ``fps`` (a poses3d ``fps`` that
    disagrees is an error): its ``poses3d`` file where it gives one (it must
    exist), otherwise its ``keypoints2d`` reconstructed in memory with the
    pipeline's defaults (as ``sportspose qa`` does). Trials that only give
    videos are left out with a warning: run ``sportspose detect`` first.
folder of ``poses3d.npz`` files (e.g. the output of ``sportspose reconstruct``)
    Every ``**/poses3d.npz`` below it, sorted by path.
SportsPose release layout
    ``[data/]{indoors,outdoors}/Sxx/<activity>/<activity>NNNN.npy`` (``indoor``
    and ``outdoor`` are accepted too), each an array ``(n_frames, 17, >=3)`` in
    metres, COCO-17 order, 90 Hz; ``Sxx/calib.pkl`` (camera calibration) is
    not needed for statistics and is not read. Columns beyond the third are
    ignored.
CSV of joints (``.csv``)
    One row per frame. Columns ``<joint>_x, <joint>_y, <joint>_z`` for COCO-17
    joint names (``left_wrist_x`` ...); joints without columns are NaN, at
    least one joint must be given, other columns are ignored except optional
    ``frame`` (rows are sorted by it) and optional ``sequence`` (rows with the
    same value form one sequence, in order of first appearance). Empty cells
    are missing. Unit: ``unit=`` (default mm). No rate in the file: ``fps=``
    is required.
``.npy`` array
    ``(n_frames, 17, >=3)`` COCO-17, or a Human3.6M array ``(n_frames, 32, 3)``
    or ``(n_frames, 17, 3)`` with ``layout="h36m32"`` / ``"h36m17"`` (a 32-joint
    array is recognised by its shape). Unit: ``unit=`` (default m, as the
    SportsPose release and VideoPose3D arrays). ``fps=`` is required.
VideoPose3D ``data_3d_h36m.npz``, converted to plain arrays
    Keys ``positions_3d/<subject>/<action>``, each ``(n_frames, 32, 3)`` in
    metres at 50 Hz (Human3.6M's rate, used unless ``fps=`` says otherwise).
    VideoPose3D ships them as one pickled dict (key ``positions_3d``), which is
    refused: unpickling runs code from the file. :data:`VIDEOPOSE3D_CONVERSION`
    is the one-line conversion.

Human3.6M to COCO-17
    Human3.6M has no nose tip, eyes or ears: those five COCO joints are NaN.
    The others map as below (32-joint index / 17-joint index, the latter being
    the common VideoPose3D subset): shoulders L 17/11, R 25/14; elbows L 18/12,
    R 26/15; wrists L 19/13, R 27/16; hips L 6/4, R 1/1; knees L 7/5, R 2/2;
    ankles L 8/6, R 3/3. Human3.6M's "Neck/Nose" (14/9) lies at the neck, not
    the nose tip, so it is not used as the nose.
"""
import re
import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.io.arrays import MAX_ABS_MM, load_keypoints2d, load_poses3d
from sportspose.pipeline.reconstruction.time_offsets import apply_offsets, session_offsets
from sportspose.pipeline.io.npz import NpzReader, read_npy
from sportspose.pipeline.reconstruction.reconstruct import reconstruct_trial
from sportspose.protocols.errors import InputError, check_finite, check_number
from sportspose.protocols.files import StrPath
from sportspose.protocols.session import MAX_FPS, load_session
from sportspose.protocols.skeleton import JOINT_INDEX, JOINT_NAMES, N_JOINTS
from sportspose.qa.stats.options import LAYOUTS, UNITS

_VP3D_PREFIX = "positions_3d/"
VIDEOPOSE3D_CONVERSION = (
    "Convert it once, in a Python you trust: python -c \"import numpy as np; "
    "d = np.load('data_3d_h36m.npz', allow_pickle=True)['positions_3d'].item(); "
    "np.savez('data_3d_h36m_arrays.npz', **{f'positions_3d/{s}/{a}': np.asarray(v, float) "
    "for s in d for a, v in d[s].items()})\" and give data_3d_h36m_arrays.npz")
SPORTSPOSE_FPS = 90.0
H36M_FPS = 50.0
Layout = Literal["auto", "coco17", "h36m17", "h36m32"]
Unit = Literal["mm", "m"]

# COCO-17 joint name -> index in the Human3.6M 32-joint and 17-joint arrays.
_H36M_TO_COCO = {
    "left_shoulder": (17, 11), "right_shoulder": (25, 14),
    "left_elbow": (18, 12), "right_elbow": (26, 15),
    "left_wrist": (19, 13), "right_wrist": (27, 16),
    "left_hip": (6, 4), "right_hip": (1, 1),
    "left_knee": (7, 5), "right_knee": (2, 2),
    "left_ankle": (8, 6), "right_ankle": (3, 3),
}
_RELEASE_GROUP = re.compile(r"^(in|out)doors?$")
_RELEASE_SUBJECT = re.compile(r"^S\d{2}$")
_RELEASE_FILE = re.compile(r"^([a-z_]+)\d{4}\.npy$")


@dataclass(frozen=True, eq=False)
class Sequence:
    """One continuous recording.

    name : str
        Where it came from (trial name, file stem, CSV ``sequence`` value).
    joints : ndarray, shape (n_frames, 17, 3)
        COCO-17, mm, NaN where missing.
    fps : float
        Frame rate, Hz.
    """

    name: str
    joints: NDArray[np.float64]
    fps: float


@dataclass(frozen=True, eq=False)
class Dataset:
    """A named set of sequences (the unit the statistics compare)."""

    name: str
    sequences: tuple[Sequence, ...]

    @property
    def n_frames(self) -> int:
        return sum(s.joints.shape[0] for s in self.sequences)


def make_sequence(name: str, joints: ArrayLike, fps: float | None, *, source: StrPath | None = None) -> Sequence:
    """Validate one sequence: joints ``(n_frames, 17, 3)`` mm and a positive rate."""
    joints = np.asarray(joints, dtype=float)
    where = f"{source}: " if source is not None else ""
    if joints.ndim != 3 or joints.shape[1] != N_JOINTS or joints.shape[2] != 3:
        raise InputError(f"{where}joints has shape {joints.shape} but expected (n_frames, 17, 3)")
    check_finite("joints (mm)", joints, limit=MAX_ABS_MM, source=source)
    if fps is None:
        raise InputError(f"{where}no frame rate: the input does not give one; pass fps (--fps HZ)")
    fps = check_number("frame rate (Hz)", fps, lo=0.0, lo_open=True, hi=MAX_FPS, source=source)
    return Sequence(str(name), joints, fps)


def h36m_to_coco(joints: ArrayLike, *, source: StrPath | None = None) -> NDArray[np.float64]:
    """Map Human3.6M joints to COCO-17 where the joint exists (NaN elsewhere).

    Parameters
    ----------
    joints : ndarray, shape (n_frames, 32, 3) or (n_frames, 17, 3)
        The full Human3.6M skeleton, or its common 17-joint subset.

    Returns
    -------
    ndarray, shape (n_frames, 17, 3)
        COCO-17; nose, eyes and ears are NaN.
    """
    joints = np.asarray(joints, dtype=float)
    if joints.ndim != 3 or joints.shape[1] not in (32, 17) or joints.shape[2] < 3:
        where = f"{source}: " if source is not None else ""
        raise InputError(f"{where}Human3.6M joints have shape {joints.shape} but expected "
                         "(n_frames, 32, 3) or (n_frames, 17, 3)")
    column = 0 if joints.shape[1] == 32 else 1
    coco_idx = [JOINT_INDEX[name] for name in _H36M_TO_COCO]
    h36m_idx = [pair[column] for pair in _H36M_TO_COCO.values()]
    out = np.full((joints.shape[0], N_JOINTS, 3), np.nan)
    out[:, coco_idx] = joints[:, h36m_idx, :3]
    return out


def _to_mm(joints: NDArray[np.float64], scale: float, source: StrPath) -> NDArray[np.float64]:
    """``joints * scale``, bounded first in the file's unit (1e308 m must not overflow on the way to mm)."""
    check_finite("joints", joints, limit=MAX_ABS_MM / scale, source=source)
    return joints * scale


def _scale(unit: Unit, source: StrPath) -> float:
    if unit not in UNITS:
        raise InputError(f"{source}: unit {unit!r} is not one of {', '.join(UNITS)}")
    return UNITS[unit]


def _array_to_coco(array: ArrayLike, layout: Layout, source: StrPath) -> NDArray[np.float64]:
    """A (frames, joints, >=3) array in the file's unit -> COCO-17 (frames, 17, 3)."""
    if layout not in LAYOUTS:
        raise InputError(f"{source}: layout {layout!r} is not one of {', '.join(LAYOUTS)}")
    array = np.asarray(array)
    if array.ndim != 3 or array.shape[2] < 3 or not np.issubdtype(array.dtype, np.number):
        raise InputError(f"{source}: array has shape {array.shape} (dtype {array.dtype}) but expected "
                         "numbers of shape (n_frames, 17, >=3) or (n_frames, 32, 3)")
    if layout == "auto":
        layout = "h36m32" if array.shape[1] == 32 else "coco17"
    if layout == "coco17":
        if array.shape[1] != N_JOINTS:
            raise InputError(f"{source}: array has shape {array.shape} but a COCO-17 array is "
                             "(n_frames, 17, >=3)")
        return np.asarray(array[..., :3], dtype=float)
    want = 32 if layout == "h36m32" else 17
    if array.shape[1] != want:
        raise InputError(f"{source}: array has shape {array.shape} but layout {layout} is (n_frames, {want}, 3)")
    return h36m_to_coco(array, source=source)


def load_npy(path: StrPath, *, fps: float | None = None, unit: Unit = "m", layout: Layout = "auto",
             name: str | None = None) -> Dataset:
    """One ``.npy`` array as a one-sequence :class:`Dataset` (see module docstring)."""
    path = Path(path)
    seq = _npy_sequence(path, fps=fps, unit=unit, layout=layout)
    return Dataset(name or path.stem, (seq,))


def _npy_sequence(path: Path, *, fps: float | None, unit: Unit, layout: Layout) -> Sequence:
    array = read_npy(path, "array file")
    joints = _to_mm(_array_to_coco(array, layout, path), _scale(unit, path), path)
    return make_sequence(path.stem, joints, fps, source=path)


def load_poses3d_file(path: StrPath, *, fps: float | None = None, name: str | None = None) -> Dataset:
    """A ``poses3d.npz`` (FORMATS.md) as a one-sequence :class:`Dataset`.

    The file's ``fps`` is used; ``fps=`` only fills in where the file has none.
    VideoPose3D's Human3.6M arrays are recognised in their unpickled form
    (keys ``positions_3d/<subject>/<action>``, see :func:`load_videopose3d_h36m`).
    """
    path = Path(path)
    with NpzReader(path, "poses file") as npz:
        keys = npz.files
    if "positions_3d" in keys:
        raise InputError(f"{path}: key 'positions_3d' is VideoPose3D's pickled dict (subject -> action -> array); "
                         f"sportspose never unpickles, as that runs code from the file. {VIDEOPOSE3D_CONVERSION}")
    if any(k.startswith(_VP3D_PREFIX) for k in keys):
        return load_videopose3d_h36m(path, fps=fps, name=name)
    poses = load_poses3d(path)
    rate = poses.fps if poses.fps is not None else fps
    seq_name = path.parent.name if path.name == "poses3d.npz" else path.stem
    return Dataset(name or path.stem, (make_sequence(seq_name, poses.joints, rate, source=path),))


def poses3d_dataset(name: str, files: "Iterable[tuple[str, StrPath]]", *, fps: float | None = None) -> Dataset:
    """A :class:`Dataset` of named ``poses3d.npz`` files, one sequence each, in the order given.

    Parameters
    ----------
    name : str
    files : sequence of (str, path)
        Sequence name and its poses3d.npz (``sportspose batch`` passes the
        trials it reconstructed).
    fps : float, optional
        Rate where a file carries none.
    """
    sequences = []
    for seq_name, f in files:
        seq = load_poses3d_file(f, fps=fps).sequences[0]
        sequences.append(Sequence(str(seq_name), seq.joints, seq.fps))
    return Dataset(name, tuple(sequences))


def load_videopose3d_h36m(path: StrPath, *, fps: float | None = None, name: str | None = None) -> Dataset:
    """VideoPose3D's Human3.6M positions as plain arrays: ``positions_3d/<subject>/<action>`` -> (n, 32, 3) m, 50 Hz.

    VideoPose3D ships them as one pickled dict (``data_3d_h36m.npz``), which is
    never loaded here; :data:`VIDEOPOSE3D_CONVERSION` says how to convert it.
    """
    path = Path(path)
    rate = H36M_FPS if fps is None else fps
    sequences = []
    with NpzReader(path, "poses file") as npz:
        keys = sorted(k for k in npz.files if k.startswith(_VP3D_PREFIX))
        for key in keys:
            parts = key[len(_VP3D_PREFIX):].split("/")
            if len(parts) != 2 or not all(parts):
                raise InputError(f"{path}: key {key!r} is not positions_3d/<subject>/<action>")
            where = f"{path} {key}"
            joints = _to_mm(h36m_to_coco(npz.read(key), source=where), UNITS["m"], where)
            sequences.append(make_sequence("/".join(parts), joints, rate, source=where))
    if not sequences:
        raise InputError(f"{path}: no positions_3d/<subject>/<action> arrays")
    return Dataset(name or path.stem, tuple(sequences))


def load_csv(path: StrPath, *, fps: float | None = None, unit: Unit = "mm", name: str | None = None) -> Dataset:
    """A CSV of joints (layout in the module docstring) as a :class:`Dataset`."""
    path = Path(path)
    if fps is None:
        raise InputError(f"{path}: a CSV of joints carries no frame rate; pass fps (--fps HZ)")
    scale = _scale(unit, path)
    try:
        table = pd.read_csv(path)
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        raise InputError(f"{path}: not a readable CSV ({exc})") from None
    given = [j for j in JOINT_NAMES if all(f"{j}_{a}" in table.columns for a in "xyz")]
    partial = [j for j in JOINT_NAMES if j not in given and any(f"{j}_{a}" in table.columns for a in "xyz")]
    if partial:
        raise InputError(f"{path}: joint {partial[0]!r} needs all of {partial[0]}_x, {partial[0]}_y, {partial[0]}_z")
    if not given:
        raise InputError(f"{path}: no joint columns; expected <joint>_x, <joint>_y, <joint>_z for COCO-17 "
                         f"joints (e.g. left_wrist_x), got columns {', '.join(map(str, table.columns))}")
    if "frame" in table.columns:
        table = table.sort_values("frame", kind="stable")
    groups = [("all", table)] if "sequence" not in table.columns else \
        [(str(k), g) for k, g in table.groupby("sequence", sort=False)]
    sequences = []
    for key, group in groups:
        joints = np.full((len(group), N_JOINTS, 3), np.nan)
        for j in given:
            cols = [f"{j}_{a}" for a in "xyz"]
            try:
                joints[:, JOINT_INDEX[j]] = group[cols].to_numpy(dtype=float)
            except ValueError:
                raise InputError(f"{path}: columns {', '.join(cols)} hold non-numbers") from None
        seq_name = path.stem if key == "all" else key
        sequences.append(make_sequence(seq_name, _to_mm(joints, scale, path), fps, source=path))
    return Dataset(name or path.stem, tuple(sequences))


def load_session_folder(path: StrPath, *, name: str | None = None, progress: bool = False) -> Dataset:
    """A session folder: each trial's poses3d, or its keypoints2d reconstructed, at the session's rate."""
    session = load_session(path)
    sequences = []
    calibration = None
    for trial in session.trials:
        if trial.poses3d is not None:   # as ``sportspose qa``: a declared poses3d must be there
            poses = load_poses3d(trial.poses3d)
            if poses.fps is not None and not np.isclose(poses.fps, session.fps):
                raise InputError(f"{trial.poses3d}: fps {poses.fps} Hz but {session.source} says fps = {session.fps}")
            sequences.append(make_sequence(trial.name, poses.joints, session.fps, source=trial.poses3d))
        elif trial.keypoints2d is not None:
            calibration = calibration or CameraGroup.from_toml(
                session.require_calibration(f"reconstructing trial {trial.name}"))
            kp = load_keypoints2d(trial.keypoints2d)
            cams = calibration.subset(kp.cameras, source=trial.keypoints2d)
            offsets, origin = session_offsets(trial, calibration, cams.names)    # cameras out of time
            synced, _ = apply_offsets(kp.keypoints, cams.names, offsets, origin, source=f"trial {trial.name}")
            rec = reconstruct_trial(synced, cams, fps=session.fps, progress=progress, source=trial.keypoints2d,
                                    desc=trial.name)
            sequences.append(make_sequence(trial.name, rec.joints, session.fps, source=trial.keypoints2d))
        else:
            warnings.warn(f"{session.source}: trial {trial.name} gives only videos; run `sportspose detect` "
                          "first: it is not in the statistics", UserWarning, stacklevel=2)
    if not sequences:
        raise InputError(f"{session.source}: no trial gives poses3d or keypoints2d; "
                         "run `sportspose detect` on its videos first")
    return Dataset(name or Path(session.root).name, tuple(sequences))


def release_files(root: StrPath) -> list[Path]:
    """The ``.npy`` files of the SportsPose release layout under ``root`` (or ``root/data``), sorted."""
    root = Path(root)
    base = root / "data" if (root / "data").is_dir() else root
    files = []
    for group in sorted(p for p in base.iterdir() if p.is_dir() and _RELEASE_GROUP.match(p.name)):
        for subject in sorted(p for p in group.iterdir() if p.is_dir() and _RELEASE_SUBJECT.match(p.name)):
            for activity in sorted(p for p in subject.iterdir() if p.is_dir()):
                for f in sorted(activity.iterdir()):
                    m = _RELEASE_FILE.match(f.name)
                    if m and m.group(1) == activity.name:
                        files.append(f)
    return files


def load_release(path: StrPath, *, fps: float | None = None, name: str | None = None) -> Dataset:
    """The SportsPose release layout (metres, COCO-17, 90 Hz unless ``fps=`` says otherwise)."""
    path = Path(path)
    files = release_files(path)
    if not files:
        raise InputError(f"{path}: no files {{indoors,outdoors}}/Sxx/<activity>/<activity>NNNN.npy found")
    rate = SPORTSPOSE_FPS if fps is None else fps
    base = path / "data" if (path / "data").is_dir() else path
    sequences = []
    for f in files:
        seq = _npy_sequence(f, fps=rate, unit="m", layout="coco17")
        sequences.append(Sequence(f.relative_to(base).with_suffix("").as_posix(), seq.joints, seq.fps))
    return Dataset(name or path.name, tuple(sequences))


def _is_release(path: Path) -> bool:
    base = path / "data" if (path / "data").is_dir() else path
    return any(p.is_dir() and _RELEASE_GROUP.match(p.name) for p in base.iterdir())


def load_dataset(path: StrPath, *, name: str | None = None, fps: float | None = None, unit: Unit | None = None,
                 layout: Layout = "auto") -> Dataset:
    """Load one statistics INPUT (any layout of the module docstring) as a :class:`Dataset`.

    Parameters
    ----------
    path : str or Path
    name : str, optional
        Default: the file or folder name without extension.
    fps : float, optional
        Rate for inputs that carry none (CSV, .npy); ignored where the input
        gives its own (poses3d.npz with ``fps``, session folders).
    unit : {"mm", "m"}, optional
        Unit of CSV and .npy inputs (default mm for CSV, m for .npy).
    layout : {"auto", "coco17", "h36m17", "h36m32"}
        Joint layout of a .npy array.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"input not found: {path}")
    if layout not in LAYOUTS:
        raise InputError(f"layout {layout!r} is not one of {', '.join(LAYOUTS)}")
    if path.is_dir():
        if (path / "session.toml").is_file():
            return load_session_folder(path, name=name)
        if _is_release(path):
            return load_release(path, fps=fps, name=name)
        found = sorted(path.rglob("poses3d.npz"))
        if not found:
            raise InputError(f"{path}: neither a session folder (session.toml), the SportsPose release "
                             "layout ({indoors,outdoors}/Sxx/...), nor a folder holding poses3d.npz files")
        return poses3d_dataset(name or path.name, [(f.parent.relative_to(path).as_posix(), f) for f in found],
                               fps=fps)
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return load_poses3d_file(path, fps=fps, name=name)
    if suffix == ".csv":
        return load_csv(path, fps=fps, unit=unit or "mm", name=name)
    if suffix == ".npy":
        return load_npy(path, fps=fps, unit=unit or "m", layout=layout, name=name)
    raise InputError(f"{path}: unknown input type {suffix!r}; expected a poses3d .npz, .csv, .npy, "
                     "a session folder or the SportsPose release layout")
