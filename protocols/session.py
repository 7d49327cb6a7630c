"""session.toml (FORMATS.md) parsed once into frozen dataclasses.

Paths in the file are relative to session.toml and are resolved here; nothing
downstream sees a config dict.
"""
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import EllipsisType
from typing import Any, overload

from sportspose.protocols.activities import TRIAL_KINDS
from sportspose.protocols.errors import InputError, check_plain_name, check_text, check_unique_names
from sportspose.protocols.files import StrPath
from sportspose.protocols.frame_offsets import frame_offset_table
from sportspose.protocols.tomlfile import get_key, get_number, read_toml


@dataclass(frozen=True)
class Trial:
    """One recording of a session.

    Paths are absolute; None where the trial does not give that input.
    ``marker_frame_offset`` is the marker frame index that matches markerless
    frame 0 (marker frame ``i + offset`` belongs to markerless frame ``i``).
    ``camera_frame_offsets`` is None where the trial gives none (the
    calibration's ``frame_offsets`` then hold), else (camera, k) pairs in file
    order: camera frame ``i + k`` shows the others' frame ``i`` (k may be
    fractional; cameras not listed: 0).
    """

    name: str
    kind: str
    activity: str
    keypoints2d: Path | None = None
    poses3d: Path | None = None
    markers: Path | None = None
    videos: Path | None = None
    marker_frame_offset: int = 0
    camera_frame_offsets: tuple[tuple[str, float], ...] | None = None


@dataclass(frozen=True)
class Session:
    """A session folder: one subject, one calibration, several trials.

    ``calibration`` is None where session.toml gives none, which it may only
    when every trial gives poses3d (reconstructed elsewhere): then whatever
    needs the cameras (reconstruction, detection, the rig check) is refused or
    skipped by name (:meth:`require_calibration`).
    """

    root: Path
    subject: str
    fps: float
    calibration: Path | None
    markerset: Path | None = None
    trials: tuple[Trial, ...] = field(default_factory=tuple)
    source: Path | None = None

    def require_calibration(self, what: str) -> Path:
        """The calibration file, or InputError saying that ``what`` needs one and the session gives none."""
        if self.calibration is None:
            raise InputError(f"{self.source}: {what} needs the cameras' calibration, but session.toml gives no "
                             "'calibration' (its trials give poses3d, reconstructed elsewhere)")
        return self.calibration

    def trial(self, name: str) -> Trial:
        for t in self.trials:
            if t.name == name:
                return t
        raise InputError(f"{self.source}: no trial named {name!r}; trials are {', '.join(t.name for t in self.trials)}")

    @property
    def inputs(self) -> tuple[Path, ...]:
        """Every path the session declares: session.toml, calibration, marker set, trial files and folders.

        An output folder may not be, hold, or lie inside any of them
        (:func:`sportspose.protocols.files.check_output_dir`).
        """
        paths = [self.source, self.calibration, self.markerset]
        for t in self.trials:
            paths += [t.keypoints2d, t.poses3d, t.markers, t.videos]
        return tuple(dict.fromkeys(p for p in paths if p is not None))

    @property
    def protected(self) -> tuple[Path, ...]:
        """The session folder, then :attr:`inputs`: no output folder may be, hold or lie inside any of them."""
        return tuple(dict.fromkeys((self.root, *self.inputs)))

    def with_trial_files(self, **files: Mapping[str, "str | Path"]) -> "Session":
        """A copy whose trials read other files, e.g. ``with_trial_files(poses3d={"tennis_01": path})``.

        Keys are the path fields of :class:`Trial` (``keypoints2d``, ``poses3d``,
        ``markers``, ``videos``), each mapping trial names to paths; used to run a
        step on the outputs of an earlier one (``sportspose batch``). The
        session folder and session.toml are unchanged.
        """
        unknown = sorted(set(files) - set(_PATH_KEYS))
        if unknown:
            raise ValueError(f"not trial file fields: {', '.join(unknown)}; expected some of {', '.join(_PATH_KEYS)}")
        names = {t.name for t in self.trials}
        for key, by_trial in files.items():
            missing = sorted(set(by_trial) - names)
            if missing:
                raise InputError(f"{self.source}: no trial named {missing[0]!r} ({key})")
        def pick(key: str, trial: Trial, current: Path | None) -> Path | None:
            by_trial = files.get(key, {})
            return Path(by_trial[trial.name]) if trial.name in by_trial else current

        trials = tuple(replace(t, keypoints2d=pick("keypoints2d", t, t.keypoints2d),
                               poses3d=pick("poses3d", t, t.poses3d), markers=pick("markers", t, t.markers),
                               videos=pick("videos", t, t.videos)) for t in self.trials)
        return replace(self, trials=trials)

    def trials_of_kind(self, kind: str) -> tuple[Trial, ...]:
        if kind not in TRIAL_KINDS:
            raise ValueError(f"unknown trial kind {kind!r}; expected one of {', '.join(TRIAL_KINDS)}")
        return tuple(t for t in self.trials if t.kind == kind)


_PATH_KEYS = ("keypoints2d", "poses3d", "markers", "videos")
# Rates of camera and marker systems in use are 25 Hz to 10 kHz; above this a value is a typo.
MAX_FPS = 100_000.0
# Marker frames between the two streams' starts; beyond this the offset cannot be meant.
MAX_FRAME_OFFSET = 10**9


def load_session(path: StrPath) -> Session:
    """Load a session folder (or its session.toml) into a :class:`Session`.

    Raises InputError naming the file and key for a missing file, a missing or
    mistyped key, an fps that is not a finite rate in (0, 100 kHz], an unknown
    trial kind, a duplicate trial name, a ``camera_frame_offsets`` that is not a
    table of plain camera names to finite frames within ±10,000, a trial name that is not a plain name
    (it names the output folder ``--out/<trial>``), a trial without any input,
    or no ``calibration`` while a trial gives no poses3d (FORMATS.md: it is
    optional only when every trial gives poses3d).
    """
    path = Path(path)
    source = path / "session.toml" if path.is_dir() else path
    data = read_toml(source, "session file")
    root = source.parent.resolve()

    subject = get_key(data, "subject", (str, int), source=source, default="unknown")
    subject = check_text("key 'subject'", str(subject), source=source, max_length=200)
    fps = get_number(data, "fps", source=source, lo=0.0, lo_open=True, hi=MAX_FPS)
    calibration_rel = _path(data, "calibration", source, "", default=None)
    calibration = root / calibration_rel if calibration_rel is not None else None
    markerset_rel = _path(data, "markerset", source, "", default=None)
    markerset = root / markerset_rel if markerset_rel is not None else None

    raw_trials = get_key(data, "trial", list, source=source, default=[])
    if not raw_trials:
        raise InputError(f"{source}: no [[trial]] tables; a session needs at least one trial")
    trials: list[Trial] = []
    seen: set[str] = set()
    for i, t in enumerate(raw_trials):
        where = f"trial[{i}]"
        if not isinstance(t, dict):
            raise InputError(f"{source}: '{where}' is not a table")
        name = check_plain_name(f"{where}.name", get_key(t, "name", str, source=source, where=where), source=source)
        where = f"trial[{i}] ({name})"
        check_unique_names("trial name", [*seen, name], source=source)     # ignoring case: one folder on macOS
        seen.add(name)
        kind = get_key(t, "kind", str, source=source, where=where)
        if kind not in TRIAL_KINDS:
            raise InputError(f"{source}: {where}.kind is {kind!r} but expected one of {', '.join(TRIAL_KINDS)}")
        activity = check_text(f"{where}.activity", get_key(t, "activity", str, source=source, where=where,
                                                               default=name), source=source, max_length=200)
        paths = {k: root / _path(t, k, source, where) if k in t else None for k in _PATH_KEYS}
        if not any(paths.values()):
            raise InputError(f"{source}: {where} gives none of {', '.join(_PATH_KEYS)}")
        offset = get_number(t, "marker_frame_offset", source=source, where=where, default=0, integer=True,
                            lo=-MAX_FRAME_OFFSET, hi=MAX_FRAME_OFFSET)
        camera_offsets = None
        if "camera_frame_offsets" in t:
            camera_offsets = tuple(frame_offset_table(t["camera_frame_offsets"], f"{where}.camera_frame_offsets",
                                                      source=source).items())
        trials.append(Trial(name=name, kind=kind, activity=activity, marker_frame_offset=offset,
                            camera_frame_offsets=camera_offsets, **paths))
    if calibration is None:
        lacking = [t.name for t in trials if t.poses3d is None]
        if lacking:
            raise InputError(f"{source}: missing key 'calibration': it may be left out only when every trial "
                             f"gives poses3d, and {', '.join(lacking)} give none (to be reconstructed, they need "
                             "the cameras)")
    return Session(root=root, subject=subject, fps=fps, calibration=calibration,
                   markerset=markerset, trials=tuple(trials), source=source)


@overload
def _path(table: Mapping[str, Any], key: str, source: Path, where: str) -> str: ...
@overload
def _path(table: Mapping[str, Any], key: str, source: Path, where: str, default: None) -> str | None: ...
def _path(table: Mapping[str, Any], key: str, source: Path, where: str,
          default: EllipsisType | None = ...) -> str | None:
    """A path key: a non-empty string without control characters (relative to session.toml)."""
    value = get_key(table, key, str, source=source, where=where, default=default)
    if value is None:
        return None
    label = f"{where}.{key}" if where else key
    if not value.strip():
        raise InputError(f"{source}: key '{label}' is an empty path")
    return check_text(f"key '{label}'", value, source=source, max_length=4096)
