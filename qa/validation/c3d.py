"""Marker trajectories from C3D files (Qualisys QTM, OptiTrack, Vicon exports).

The C3D is read with ezc3d, guarded: ezc3d can abort the interpreter on some
malformed files and silently returns fewer frames for a truncated one, so the
header and parameter section are checked here first, a file that fails the
check is probed by ezc3d in a child process, and the number of frames read is
compared to the header. Units are converted to mm once, here; invalid samples
(negative residual, or NaN coordinates) become NaN.
"""
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.protocols.errors import InputError, check_shape
from sportspose.protocols.files import StrPath, check_input_file
from sportspose.qa.validation.c3d_guard import check_c3d_header, probe_in_subprocess

# Sanity bounds on what a C3D gives: marker systems record up to about 10 kHz, inside a lab.
MAX_RATE_HZ = 100_000.0
MAX_ABS_MM = 1e7
_UNIT_TO_MM = {"mm": 1.0, "millimeter": 1.0, "millimeters": 1.0, "millimetre": 1.0,
               "cm": 10.0, "m": 1000.0, "meter": 1000.0, "meters": 1000.0, "metre": 1000.0}


@dataclass(frozen=True, eq=False)
class Markers:
    """Labelled marker trajectories of one recording.

    Attributes
    ----------
    positions : ndarray, shape (n_frames, n_markers, 3)
        Millimetres; NaN where the marker was not seen (a gap).
    labels : tuple of str, length n_markers
        Unique labels (subject prefix stripped unless asked otherwise; a label
        that occurs more than once gets ``_2``, ``_3`` ... after the first).
    rate : float
        Frame rate, Hz (``POINT:RATE``).
    duplicates : mapping of str to tuple of str
        For each label that occurred more than once in the file, the unique
        labels its occurrences were given, in file order.
    first_frame : int
        The file's first frame number (0-based), for messages.
    units : str
        The unit the file stated (``POINT:UNITS``), before conversion.
    source : Path or None
    """

    positions: NDArray[np.float64]
    labels: tuple[str, ...]
    rate: float
    duplicates: MappingProxyType[str, tuple[str, ...]] = field(default_factory=lambda: MappingProxyType({}))
    first_frame: int = 0
    units: str = "mm"
    source: Path | None = None

    def __post_init__(self) -> None:
        check_shape("marker positions", self.positions, (None, len(self.labels), 3), source=self.source)

    @property
    def n_frames(self) -> int:
        return self.positions.shape[0]

    @property
    def n_markers(self) -> int:
        return self.positions.shape[1]

    @property
    def valid(self) -> NDArray[np.bool_]:
        """ndarray of bool, shape (n_frames, n_markers): the marker was seen."""
        return np.all(np.isfinite(self.positions), axis=-1)

    @property
    def gap_fraction(self) -> float:
        """Fraction of (frame, marker) samples that are gaps, in [0, 1]."""
        return float(1.0 - self.valid.mean()) if self.valid.size else 0.0

    @property
    def gap_fraction_per_marker(self) -> NDArray[np.float64]:
        """ndarray, shape (n_markers,): fraction of frames each marker is missing."""
        if self.n_frames == 0:
            return np.zeros(self.n_markers)
        return 1.0 - self.valid.mean(axis=0)

    def index(self, label: str) -> int:
        """Column of ``label``; InputError names the file and the labels it has."""
        try:
            return self.labels.index(label)
        except ValueError:
            raise InputError(f"{self._where()}no marker {label!r}; the file has "
                             f"{', '.join(self.labels) or 'no markers'}") from None

    def get(self, labels: Sequence[str]) -> NDArray[np.float64]:
        """Positions of the named markers.

        Returns
        -------
        ndarray, shape (n_frames, len(labels), 3), mm
        """
        return self.positions[:, [self.index(m) for m in labels]]

    def select(self, labels: Sequence[str]) -> "Markers":
        """A copy holding only the named markers, in that order."""
        return Markers(self.get(labels), tuple(labels), self.rate,
                       MappingProxyType({}), self.first_frame, self.units, self.source)

    def with_positions(self, positions: ArrayLike, *, rate: float | None = None) -> "Markers":
        """The same labels with new positions (and optionally a new rate)."""
        return Markers(np.asarray(positions, dtype=float), self.labels,
                       self.rate if rate is None else float(rate), self.duplicates,
                       self.first_frame, self.units, self.source)

    def _where(self) -> str:
        return f"{self.source}: " if self.source is not None else ""

    @classmethod
    def from_c3d(cls, path: StrPath, *, strip_prefix: bool = True) -> "Markers":
        """Read a C3D file.

        Parameters
        ----------
        path : str or Path
        strip_prefix : bool, keyword-only
            Remove a subject prefix ``Name:`` from every label (``Derrick:LASI``
            -> ``LASI``), as QTM and Nexus write them.

        Raises
        ------
        InputError
            The file is missing, not a C3D that ezc3d can read, truncated, or
            states an unknown unit; the message names the file.
        """
        path = Path(path)
        check_input_file(path, "marker file")          # missing, or a FIFO / device named as such
        problem = check_c3d_header(path)
        if problem is not None:
            if problem.startswith("truncated"):
                raise InputError(f"{path}: not a readable C3D file: {problem}")
            # The header looks unusual to us; ezc3d may still read it, but only
            # a child process may find out (a crash there cannot take us down).
            probe_error = probe_in_subprocess(path)
            if probe_error is not None:
                raise InputError(f"{path}: not a C3D file that ezc3d can read ({problem}; ezc3d: {probe_error})")
        return _read_c3d(path, strip_prefix=strip_prefix)


def _read_c3d(path: Path, *, strip_prefix: bool) -> Markers:
    import ezc3d

    try:
        c3d = ezc3d.c3d(str(path), extract_forceplat_data=False)
    except Exception as exc:  # ezc3d raises OSError / RuntimeError with its own text
        raise InputError(f"{path}: not a C3D file that ezc3d can read ({exc})") from None
    params = c3d["parameters"]
    if "POINT" not in params:
        raise InputError(f"{path}: C3D has no POINT parameter group")
    point = params["POINT"]
    points = np.asarray(c3d["data"]["points"], dtype=float)  # (4, M, F)
    n_markers, n_frames = points.shape[1], points.shape[2]

    header = c3d["header"]["points"]
    expected = int(header["last_frame"]) - int(header["first_frame"]) + 1
    if n_frames < expected:
        raise InputError(f"{path}: truncated C3D: the header announces {expected} frames but "
                         f"the file holds {n_frames}")

    labels: list[str] = []
    for key in ["LABELS"] + [f"LABELS{i}" for i in range(2, 100)]:
        if key not in point:
            break
        labels.extend(str(v).strip() for v in point[key]["value"])
    if len(labels) < n_markers:
        raise InputError(f"{path}: POINT:LABELS (and LABELS2...) name {len(labels)} markers "
                         f"but the file has {n_markers}")
    labels = labels[:n_markers]
    if strip_prefix:
        labels = [lab.split(":")[-1].strip() for lab in labels]
    labels, duplicates = _make_unique(labels)

    units = "mm"
    if "UNITS" in point and len(point["UNITS"]["value"]):
        units = str(point["UNITS"]["value"][0]).strip()
    scale = _UNIT_TO_MM.get(units.lower())
    if scale is None:
        raise InputError(f"{path}: POINT:UNITS is {units!r}; expected one of mm, cm, m")

    rate_value = np.asarray(point["RATE"]["value"]).ravel() if "RATE" in point else np.array([header["frame_rate"]])
    if rate_value.size == 0 or rate_value.dtype.kind not in "iuf":
        raise InputError(f"{path}: POINT:RATE is {rate_value.tolist()!r}; expected a rate in Hz")
    rate = float(rate_value[0])
    if not 0 < rate <= MAX_RATE_HZ:
        raise InputError(f"{path}: POINT:RATE is {rate}; expected a positive rate in Hz (at most {MAX_RATE_HZ:g})")

    xyz = np.moveaxis(points[:3], 0, -1).transpose(1, 0, 2) * scale  # (F, M, 3)
    residuals = np.asarray(c3d["data"]["meta_points"]["residuals"], dtype=float)
    invalid = residuals[0].T < 0 if residuals.size else np.zeros(xyz.shape[:2], bool)
    invalid |= ~np.isfinite(xyz).all(axis=-1)
    xyz[invalid] = np.nan
    with np.errstate(invalid="ignore"):
        far = np.abs(xyz) > MAX_ABS_MM
    if far.any():
        f, m, _ = (int(i) for i in np.argwhere(far)[0])
        raise InputError(f"{path}: marker {labels[m]} in frame {f} is at {xyz[f, m].tolist()} mm, more than "
                         f"{MAX_ABS_MM:g} mm from the origin ({int(far.any(axis=-1).sum())} samples so): "
                         "not a position in a lab")
    return Markers(np.ascontiguousarray(xyz), tuple(labels), rate, MappingProxyType(duplicates),
                   int(header["first_frame"]), units, path)


def _make_unique(labels: Sequence[str]) -> tuple[list[str], dict[str, tuple[str, ...]]]:
    """Give repeated labels the suffixes _2, _3, ...; report what was renamed."""
    seen: dict[str, int] = {}
    out: list[str] = []
    duplicates: dict[str, tuple[str, ...]] = {}
    taken = set(labels)
    for lab in labels:
        count = seen.get(lab, 0) + 1
        seen[lab] = count
        if count == 1:
            out.append(lab)
            continue
        new, k = f"{lab}_{count}", count
        while new in taken:
            k += 1
            new = f"{lab}_{k}"
        taken.add(new)
        out.append(new)
    for lab, count in seen.items():
        if count > 1:
            duplicates[lab] = tuple(u for u, o in zip(out, labels) if o == lab)
    return out, duplicates
