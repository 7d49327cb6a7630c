"""Checks of a C3D file before ezc3d reads it in-process: header, parameter records, a child-process probe.

ezc3d can loop or abort the interpreter on some malformed files, so anything unusual is probed in a child process with a timeout.
"""
import math
import struct
import subprocess
import sys
from pathlib import Path

from sportspose.protocols.files import StrPath

# Processor type byte of the parameter section: Intel, DEC (both little-endian), MIPS (big-endian).
_PROCESSORS = {84: "<", 85: "<", 86: ">"}


_PROBE_TIMEOUT_S = 60


def check_c3d_header(path: StrPath) -> str | None:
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


def check_parameter_section(section: bytes, byteorder: str = "<") -> str | None:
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
    groups: dict[int, str] = {}
    used: dict[int, set[str]] = {}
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


def probe_in_subprocess(path: StrPath) -> str | None:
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
