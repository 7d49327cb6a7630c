"""Marker trajectories from C3D files (Qualisys QTM, OptiTrack, Vicon exports).

The C3D is read with ezc3d, guarded: ezc3d can abort the interpreter on some
malformed files and silently returns fewer frames for a truncated one, so the
header and parameter section are checked here first, a file that fails the
check is probed by ezc3d in a child process, and the number of frames read is
compared to the header. Units are converted to mm once, here; invalid samples
(negative residual, or NaN coordinates) become NaN.
"""
import math
import struct
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np

from sportspose.protocols.errors import InputError, check_shape

_UNIT_TO_MM = {"mm": 1.0, "millimeter": 1.0, "millimeters": 1.0, "millimetre": 1.0,
               "cm": 10.0, "m": 1000.0, "meter": 1000.0, "meters": 1000.0, "metre": 1000.0}
# Processor type byte of the parameter section: Intel, DEC (both little-endian), MIPS (big-endian).
_PROCESSORS = {84: "<", 85: "<", 86: ">"}
_PROBE_TIMEOUT_S = 60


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

    positions: np.ndarray
    labels: tuple
    rate: float
    duplicates: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))
    first_frame: int = 0
    units: str = "mm"
    source: Path | None = None

    def __post_init__(self):
        check_shape("marker positions", self.positions, (None, len(self.labels), 3), source=self.source)

    @property
    def n_frames(self):
        return self.positions.shape[0]

    @property
    def n_markers(self):
        return self.positions.shape[1]

    @property
    def valid(self):
        """ndarray of bool, shape (n_frames, n_markers): the marker was seen."""
        return np.isfinite(self.positions).all(axis=-1)

    @property
    def gap_fraction(self):
        """Fraction of (frame, marker) samples that are gaps, in [0, 1]."""
        return float(1.0 - self.valid.mean()) if self.valid.size else 0.0

    @property
    def gap_fraction_per_marker(self):
        """ndarray, shape (n_markers,): fraction of frames each marker is missing."""
        if self.n_frames == 0:
            return np.zeros(self.n_markers)
        return 1.0 - self.valid.mean(axis=0)

    def index(self, label):
        """Column of ``label``; InputError names the file and the labels it has."""
        try:
            return self.labels.index(label)
        except ValueError:
            raise InputError(f"{self._where()}no marker {label!r}; the file has "
                             f"{', '.join(self.labels) or 'no markers'}") from None

    def get(self, labels):
        """Positions of the named markers.

        Returns
        -------
        ndarray, shape (n_frames, len(labels), 3), mm
        """
        return self.positions[:, [self.index(m) for m in labels]]

    def select(self, labels):
        """A copy holding only the named markers, in that order."""
        return Markers(self.get(labels), tuple(labels), self.rate,
                       MappingProxyType({}), self.first_frame, self.units, self.source)

    def with_positions(self, positions, *, rate=None):
        """The same labels with new positions (and optionally a new rate)."""
        return Markers(np.asarray(positions, dtype=float), self.labels,
                       self.rate if rate is None else float(rate), self.duplicates,
                       self.first_frame, self.units, self.source)

    def _where(self):
        return f"{self.source}: " if self.source is not None else ""

    @classmethod
    def from_c3d(cls, path, *, strip_prefix=True):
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
        if not path.is_file():
            raise InputError(f"marker file not found: {path}")
        problem = check_c3d_header(path)
        if problem is not None:
            if problem.startswith("truncated"):
                raise InputError(f"{path}: not a readable C3D file: {problem}")
            # The header looks unusual to us; ezc3d may still read it, but only
            # a child process may find out (a crash there cannot take us down).
            probe_error = _probe_in_subprocess(path)
            if probe_error is not None:
                raise InputError(f"{path}: not a C3D file that ezc3d can read ({problem}; ezc3d: {probe_error})")
        return _read_c3d(path, strip_prefix=strip_prefix)


def check_c3d_header(path):
    """Check the C3D header and parameter section without ezc3d.

    The header's pointers and sizes against the file's length, then the chain
    of parameter records (:func:`check_parameter_section`).

    Returns
    -------
    str or None
        None if the file looks like a complete C3D; otherwise what is wrong.
        A message starting with ``truncated`` means the file is shorter than
        its own header says.
    """
    path = Path(path)
    size = path.stat().st_size
    with open(path, "rb") as f:
        header = f.read(512)
        if len(header) < 512:
            return f"{size} bytes, shorter than the 512-byte C3D header"
        if header[1] != 0x50:
            return f"byte 2 is 0x{header[1]:02x}, not the C3D key 0x50"
        param_block = header[0]
        if param_block < 2:
            return f"parameter section pointer is block {param_block}"
        f.seek((param_block - 1) * 512)
        pheader = f.read(4)
    if len(pheader) < 4:
        return f"truncated: the parameter section (block {param_block}) lies beyond the end of the file ({size} bytes)"
    n_param_blocks, processor = pheader[2], pheader[3]
    if processor not in _PROCESSORS:
        return f"parameter section gives processor type {processor}, not 84, 85 or 86"
    end = _PROCESSORS[processor]
    words = struct.unpack(f"{end}256H", header)
    n_points, n_analog, first, last, data_block = words[1], words[2], words[3], words[4], words[8]
    if (param_block - 1 + n_param_blocks) * 512 > size:
        return (f"truncated: the parameter section needs {n_param_blocks} blocks from block "
                f"{param_block} but the file has {size} bytes")
    with open(path, "rb") as f:
        f.seek((param_block - 1) * 512)
        section = f.read(n_param_blocks * 512)
    problem = check_parameter_section(section, end)
    if problem is not None:
        return problem
    # Scale factor (float): negative means float data. Only its sign bit matters,
    # which sits in byte 3 for IEEE little-endian, byte 0 for big-endian and
    # byte 1 for DEC (VAX) floats.
    sign_byte = {84: 15, 85: 13, 86: 12}[processor]
    is_float = bool(header[sign_byte] & 0x80)
    n_frames = last - first + 1 if last >= first else 0
    # A header frame count overflows 65535 frames; those files state the count in
    # parameters only (ezc3d handles them), so check only what the header can say.
    if n_frames and data_block >= 1 and last < 65535:
        bytes_per = 4 if is_float else 2
        need = (data_block - 1) * 512 + n_frames * (4 * n_points + n_analog) * bytes_per
        if need > size:
            return (f"truncated: the header announces {n_frames} frames of {n_points} points "
                    f"({need} bytes) but the file has {size} bytes")
    return None


def check_parameter_section(section, byteorder="<"):
    """Walk the records of a C3D parameter section; None if they chain up, else what is wrong.

    Each group or parameter record gives the offset of the next one; a
    parameter's type, dimensions and data, and every record's description, must
    fit before it; group ids are unique, every parameter's group exists, every
    group has parameters, and POINT has USED and LABELS.
    ezc3d trusts these numbers: a corrupt dimension count makes it loop for
    minutes, a parameter turned into a group makes it crash, so a file that
    fails here is only read in a child process.

    Parameters
    ----------
    section : bytes
        The parameter section, from its 4-byte header to the end of its blocks.
    byteorder : {"<", ">"}
        Of the 16-bit offsets (the processor type).
    """
    size, i = len(section), 4
    groups, used = {}, {}
    while i + 2 <= size:
        nchar, gid = struct.unpack_from("bb", section, i)
        if nchar == 0:  # end of the parameter section
            break
        name_end = i + 2 + abs(nchar)
        if name_end + 2 > size:
            return f"parameter record at byte {i} runs past the parameter section"
        name = section[i + 2:name_end].decode("latin-1")
        (offset,) = struct.unpack_from(f"{byteorder}h", section, name_end)
        nxt = name_end + offset if offset else size
        if offset < 0 or nxt > size:
            return f"{name}: the next record would be at byte {nxt}, outside the parameter section"
        j = name_end + 2  # after the offset: the record's contents, then its description
        if gid < 0:
            if -gid in groups:
                return f"group {name}: group id {-gid} is given twice"
            groups[-gid] = name.upper()
        elif gid > 0:  # a parameter: type, dimensions, data must fit before the next record
            used.setdefault(gid, set()).add(name.upper())
            if j + 2 > nxt:
                return f"parameter {name} is shorter than its type and dimension count"
            kind, n_dims = struct.unpack_from("bB", section, j)
            if kind not in (-1, 1, 2, 4):
                return f"parameter {name} has type {kind}, not -1, 1, 2 or 4"
            if j + 2 + n_dims > nxt:
                return f"parameter {name}: {n_dims} dimensions do not fit in its record"
            dims = section[j + 2:j + 2 + n_dims]
            n_bytes = abs(kind) * math.prod(dims)  # Python ints: 255 dimensions cannot overflow
            j += 2 + n_dims + n_bytes
            if j > nxt:
                return (f"parameter {name}: dimensions {list(dims)} give {n_bytes} bytes of data, "
                        f"more than its record holds")
        if j + 1 > nxt or j + 1 + section[j] > nxt:
            return f"{name}: its description runs past the next record"
        if not offset:
            break
        i = nxt
    orphans = sorted(set(used) - set(groups))
    if orphans:
        return (f"parameter {sorted(used[orphans[0]])[0]} belongs to group {orphans[0]}, "
                f"which the file does not define")
    # A parameter whose group-id byte is corrupt turns into an empty "group" and
    # leaves its own group short of it; both have made ezc3d crash.
    empty = [groups[g] for g in groups if g not in used]
    if empty:
        return f"group {empty[0]} has no parameters"
    point = next((g for g, n in groups.items() if n == "POINT"), None)
    if point is None:
        return "no POINT group"
    if "USED" not in used[point]:
        return "no POINT:USED parameter"
    if not any(n.startswith("LABELS") for n in used[point]):
        return "no POINT:LABELS parameter"
    return None


def _probe_in_subprocess(path):
    """Let ezc3d read ``path`` in a child process; None if it could, else why not."""
    code = "import sys, ezc3d; ezc3d.c3d(sys.argv[1])"
    try:
        proc = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True,
                              text=True, timeout=_PROBE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return f"no result after {_PROBE_TIMEOUT_S} s"
    if proc.returncode == 0:
        return None
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    if proc.returncode < 0:
        return f"the reader crashed (signal {-proc.returncode})"
    return lines[-1] if lines else f"exit status {proc.returncode}"


def _read_c3d(path, *, strip_prefix):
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

    labels = []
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

    rate = float(np.asarray(point["RATE"]["value"]).ravel()[0]) if "RATE" in point else float(header["frame_rate"])
    if not rate > 0:
        raise InputError(f"{path}: POINT:RATE is {rate}; expected a positive rate in Hz")

    xyz = np.moveaxis(points[:3], 0, -1).transpose(1, 0, 2) * scale  # (F, M, 3)
    residuals = np.asarray(c3d["data"]["meta_points"]["residuals"], dtype=float)
    invalid = residuals[0].T < 0 if residuals.size else np.zeros(xyz.shape[:2], bool)
    invalid |= ~np.isfinite(xyz).all(axis=-1)
    xyz[invalid] = np.nan
    return Markers(np.ascontiguousarray(xyz), tuple(labels), rate, MappingProxyType(duplicates),
                   int(header["first_frame"]), units, path)


def _make_unique(labels):
    """Give repeated labels the suffixes _2, _3, ...; report what was renamed."""
    seen, out, duplicates = {}, [], {}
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
