"""Reading ``.npz`` / ``.npy`` files that may be hostile: never unpickled, never larger than the file.

:class:`NpzReader` opens the zip itself rather than through ``np.load``: each
member's ``.npy`` header is read and checked (a numeric or string dtype of the
kind the caller wants, a shape whose bytes the member really holds) before any
data is decompressed, and every way a zip or a member can be corrupt becomes
one :class:`~sportspose.protocols.errors.InputError` that names the file and
the key. Object arrays are refused: loading them means unpickling, which runs
code from the file.

Memory is bounded by what the file could hold: an array may decompress to at
most ``MAX_EXPANSION`` times its compressed size, or ``EXPANSION_FLOOR`` bytes,
whichever is more. Detections and joints compress about 1.1-3:1, a trial with
many misses 10-20:1; a "zip bomb" (2.8 MB that claim a million frames of NaN,
1000:1) is refused before it is inflated.
"""
import io
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any, Self

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath, atomic_path, check_input_file

MAX_EXPANSION = 50
EXPANSION_FLOOR = 64 * 2**20
NUMERIC = "iuf"        # numpy dtype kinds: signed, unsigned integers and floats (bool "b" is not a number here)
TEXT = "U"
_NPY_MAGIC = b"\x93NUMPY"
_ZIP_DATE = (2020, 1, 1, 0, 0, 0)   # fixed member dates: the same arrays give the same bytes
_ZIP_ERRORS = (OSError, EOFError, ValueError, zipfile.BadZipFile, zlib.error, NotImplementedError, RuntimeError)

_HOW_TO_CONVERT = ("sportspose never unpickles (it would run code from the file); convert it once, in a "
                   "Python you trust, into plain arrays: np.savez(OUT, **{KEY: np.asarray(VALUE, dtype=float)})")


def _kind_name(kinds: str) -> str:
    names = {"i": "integer", "u": "integer", "f": "float", "U": "string", "b": "bool"}
    return " or ".join(dict.fromkeys(names[k] for k in kinds))


def _read_header(f: IO[bytes], source: StrPath, key: str) -> tuple[tuple[int, ...], np.dtype[Any]]:
    """(shape, dtype) of the ``.npy`` stream ``f``; InputError if it is not one."""
    try:
        major, minor = np.lib.format.read_magic(f)
        if (major, minor) == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
        elif (major, minor) == (2, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            raise ValueError(f".npy format version {major}.{minor} (structured names are not arrays of numbers)")
    except _ZIP_ERRORS as exc:
        raise InputError(f"{source}: key '{key}' is not a readable array ({exc})") from None
    return shape, dtype


def _check_dtype(dtype: np.dtype[Any], kinds: str, source: StrPath, key: str) -> None:
    if dtype.hasobject:
        raise InputError(f"{source}: key '{key}' holds Python objects (a pickled object array); "
                         f"{_HOW_TO_CONVERT}")
    if dtype.kind not in kinds or dtype.fields is not None or dtype.subdtype is not None:
        raise InputError(f"{source}: key '{key}' has dtype {dtype} but expected {_kind_name(kinds)} values")


class NpzReader:
    """The arrays of one ``.npz``, checked member by member as they are read.

    Use as a context manager: ``with NpzReader(path, "keypoints file") as npz:``
    then ``npz.files`` (keys), ``key in npz``, ``npz.read(key, kinds)``.
    """

    def __init__(self, path: StrPath, what: str) -> None:
        self.path = Path(path)
        self.what = what
        check_input_file(self.path, what)              # a FIFO or a device is named, never read
        with open(self.path, "rb") as f:
            head = f.read(len(_NPY_MAGIC))
        if head == _NPY_MAGIC:
            raise InputError(f"{self.path}: a single .npy array, not an .npz archive of named arrays; "
                             f"save it with np.savez (the {what} needs its keys)")
        try:
            self._zip = zipfile.ZipFile(self.path)
            members = self._zip.infolist()
        except _ZIP_ERRORS as exc:
            raise InputError(f"{self.path}: not a readable .npz file ({exc or type(exc).__name__})") from None
        arrays = [m.filename[:-4] for m in members if m.filename.endswith(".npy")]
        twice = sorted({k for k in arrays if arrays.count(k) > 1})
        if twice:        # numpy would read one, another reader the other: the file says two things
            self._zip.close()
            raise InputError(f"{self.path}: the zip holds {arrays.count(twice[0])} members named '{twice[0]}.npy'; "
                             "an .npz has one array per key")
        self._members = {m.filename[:-4]: m for m in members if m.filename.endswith(".npy")}
        if not self._members:
            self._zip.close()
            raise InputError(f"{self.path}: not an .npz file: the zip holds no .npy arrays")

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._zip.close()

    @property
    def files(self) -> list[str]:
        return list(self._members)

    def __contains__(self, key: object) -> bool:
        return key in self._members

    def require(self, key: str) -> zipfile.ZipInfo:
        if key not in self._members:
            raise InputError(f"{self.path}: missing key '{key}' (has {', '.join(self._members) or 'nothing'})")
        return self._members[key]

    def header(self, key: str, kinds: str = NUMERIC) -> tuple[tuple[int, ...], np.dtype[Any]]:
        """(shape, dtype) of ``key`` without reading its data; InputError for a dtype not of ``kinds``."""
        member = self.require(key)
        try:
            with self._zip.open(member) as f:
                shape, dtype = _read_header(f, self.path, key)
                offset = f.tell()
        except InputError:
            raise
        except _ZIP_ERRORS as exc:
            raise InputError(f"{self.path}: key '{key}' is a corrupt zip member ({exc})") from None
        _check_dtype(dtype, kinds, self.path, key)
        n_bytes = int(np.prod(shape, dtype=object)) * dtype.itemsize
        if n_bytes > member.file_size - offset:
            raise InputError(f"{self.path}: key '{key}' declares shape {shape} ({n_bytes} bytes) but its member "
                             f"holds {max(member.file_size - offset, 0)} bytes (a truncated or corrupt file)")
        limit = max(EXPANSION_FLOOR, MAX_EXPANSION * member.compress_size)
        if n_bytes > limit:
            raise InputError(f"{self.path}: key '{key}' declares shape {shape} = {n_bytes / 1e6:.0f} MB stored in "
                             f"{member.compress_size / 1e6:.2f} MB ({n_bytes / max(member.compress_size, 1):.0f}:1), "
                             f"more than this file could hold as data (at most {MAX_EXPANSION}:1 above "
                             f"{EXPANSION_FLOOR // 2**20} MiB): a zip bomb, or an array of nothing")
        return shape, dtype

    def read(self, key: str, kinds: str = NUMERIC) -> NDArray[Any]:
        """The array ``key`` after :meth:`header` accepted it."""
        self.header(key, kinds)
        try:
            with self._zip.open(self._members[key]) as f:
                return np.lib.format.read_array(f, allow_pickle=False)
        except _ZIP_ERRORS as exc:
            raise InputError(f"{self.path}: key '{key}' cannot be read: corrupt data ({exc})") from None


def read_npy(path: StrPath, what: str, kinds: str = NUMERIC) -> NDArray[Any]:
    """One ``.npy`` array, header checked first (see :class:`NpzReader`); never unpickled."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} not found: {path}")
    size = path.stat().st_size
    with open(path, "rb") as f:
        shape, dtype = _read_header(f, path, "array")
        offset = f.tell()
        _check_dtype(dtype, kinds, path, "array")
        n_bytes = int(np.prod(shape, dtype=object)) * dtype.itemsize
        if n_bytes > size - offset:
            raise InputError(f"{path}: the array declares shape {shape} ({n_bytes} bytes) but the file holds "
                             f"{size - offset} bytes after its header (a truncated file)")
        f.seek(0)
        try:
            return np.lib.format.read_array(f, allow_pickle=False)
        except _ZIP_ERRORS as exc:
            raise InputError(f"{path}: not a readable .npy array ({exc})") from None


def save_npz(path: StrPath, arrays: Mapping[str, ArrayLike], *, within: StrPath | None = None) -> None:
    """Write arrays as a deflated ``.npz`` atomically; the same arrays give the same bytes.

    As ``np.savez_compressed`` reads it, but with fixed member dates (numpy
    stamps the time of writing) and never pickled (object arrays raise). The
    zip is written into the temporary file itself, whatever ``path`` is called
    (numpy appends ``.npz`` to a name without it).
    """
    with atomic_path(path, within=within) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for key, value in arrays.items():
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.asanyarray(value), allow_pickle=False)
                info = zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_DATE)
                info.compress_type = zipfile.ZIP_DEFLATED
                zf.writestr(info, buf.getvalue())
