"""Errors for bad input, and the checks that raise them: the CLI prints the message and exits 2."""
import unicodedata
from collections.abc import Collection, Mapping
from os import PathLike
from typing import Any, Literal, TypeVar, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

_T = TypeVar("_T")
_V = TypeVar("_V")
# The file a value came from, named in messages (files.StrPath, which imports this module, or None).
_Source = str | PathLike[str] | None

# Unicode categories refused in names and text: controls, format characters (bidi overrides),
# lone surrogates (not encodable as UTF-8), line and paragraph separators.
_CONTROL = ("Cc", "Cf", "Cs", "Zl", "Zp")


class InputError(ValueError):
    """Input that cannot be used: a file, a key, an array shape, an option.

    The message names the file, the key, the camera or the marker, and what was
    received against what was expected. The CLI shows it without a traceback.
    """


def check_shape(name: str, array: Any, expected: tuple[int | None, ...], *, source: _Source = None) -> None:
    """Raise InputError unless ``array.shape`` matches ``expected``.

    Parameters
    ----------
    name : str
        What the array is, as the user knows it ("keypoints").
    array : ndarray
    expected : tuple of int or None
        None matches any length on that axis.
    source : str or path, optional
        The file the array came from, named in the message.
    """
    shape = tuple(getattr(array, "shape", ()))
    ok = len(shape) == len(expected) and all(e is None or e == s for s, e in zip(shape, expected))
    if not ok:
        want = "(" + ", ".join("n" if e is None else str(e) for e in expected) + ("," if len(expected) == 1 else "") + ")"
        where = f"{source}: " if source is not None else ""
        raise InputError(f"{where}{name} has shape {shape} but expected {want}")


@overload
def check_choice(what: str, value: Any, choices: Mapping[Any, _V]) -> _V: ...
@overload
def check_choice(what: str, value: _T, choices: Collection[_T]) -> _T: ...
def check_choice(what: str, value: Any, choices: Collection[Any]) -> Any:
    """``value`` if it is one of ``choices`` (for a dict, the value it maps to); else InputError naming both."""
    if value not in choices:
        raise InputError(f"{what} is {value!r} but expected one of {', '.join(map(repr, choices))}")
    return choices[value] if isinstance(choices, dict) else value


def _where(source: _Source) -> str:
    return f"{source}: " if source is not None else ""


@overload
def check_number(what: str, value: object, *, lo: float | None = None, hi: float | None = None,
                 integer: Literal[False] = False, lo_open: bool = False, source: _Source = None,
                 unit: str = "") -> float: ...
@overload
def check_number(what: str, value: object, *, lo: float | None = None, hi: float | None = None,
                 integer: Literal[True], lo_open: bool = False, source: _Source = None, unit: str = "") -> int: ...
@overload
def check_number(what: str, value: object, *, lo: float | None = None, hi: float | None = None,
                 integer: bool, lo_open: bool = False, source: _Source = None, unit: str = "") -> int | float: ...
def check_number(what: str, value: object, *, lo: float | None = None, hi: float | None = None,
                 integer: bool = False, lo_open: bool = False, source: _Source = None, unit: str = "") -> float:
    """``value`` as a float (or int) if it is a finite number in ``[lo, hi]``; else InputError.

    Booleans and strings are refused (TOML ``"1.0"`` or ``true`` is not a number),
    as are NaN and infinities. ``lo_open`` makes the lower bound strict (``> lo``).
    ``unit`` follows the value and the range in the message. The one number check of
    the project: the settings of :mod:`.settings` use it too.
    """
    if (isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating))
            or (integer and isinstance(value, (float, np.floating)))):
        want = "an integer" if integer else "a number"
        raise InputError(f"{_where(source)}{what} is {value!r} ({type(value).__name__}) but expected {want}")
    if not integer and not np.isfinite(value):
        raise InputError(f"{_where(source)}{what} is {value} but expected a finite number")
    low_bad = lo is not None and (value <= lo if lo_open else value < lo)
    if low_bad or (hi is not None and value > hi):
        lo_txt = "" if lo is None else (f"> {lo:g}" if lo_open else f">= {lo:g}")
        hi_txt = "" if hi is None else f"<= {hi:g}"
        unit = f" {unit}" if unit else ""
        raise InputError(f"{_where(source)}{what} is {value:g}{unit} but expected "
                         f"{' and '.join(t for t in (lo_txt, hi_txt) if t)}{unit}")
    return int(value) if integer else float(value)


def check_finite(what: str, array: ArrayLike, *, limit: float | None = None, source: _Source = None,
                 allow_nan: bool = True) -> NDArray[np.float64]:
    """Raise InputError for ±inf (and NaN unless ``allow_nan``) or ``|value| > limit`` in ``array``.

    NaN is "missing" in every array of the project; infinities and absurd
    magnitudes are not data and would overflow the maths downstream.
    """
    arr = np.asarray(array, dtype=float)
    bad = np.isinf(arr) if allow_nan else ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InputError(f"{_where(source)}{what} holds {int(bad.sum())} {'infinite' if allow_nan else 'non-finite'} "
                         f"values (first {arr[idx]} at index {idx})")
    if limit is not None:
        with np.errstate(invalid="ignore"):
            big = np.abs(arr) > limit
        if big.any():
            idx = tuple(int(i) for i in np.argwhere(big)[0])
            raise InputError(f"{_where(source)}{what} holds {int(big.sum())} values beyond ±{limit:g} "
                             f"(first {arr[idx]:g} at index {idx})")
    return arr


# Names Windows reserves for devices, with or without an extension ("NUL.txt" is NUL too).
RESERVED_NAMES = frozenset({"CON", "PRN", "AUX", "NUL", *(f"COM{i}" for i in range(1, 10)),
                            *(f"LPT{i}" for i in range(1, 10)), "COM¹", "COM²", "COM³", "LPT¹", "LPT²", "LPT³"})
MAX_NAME_BYTES = 255        # one path component on ext4, APFS, NTFS (UTF-16 units there; 255 bytes is stricter)


def name_key(name: str) -> str:
    """What two names share if they would be one file on macOS or Windows: NFKC, ignoring case."""
    return unicodedata.normalize("NFKC", name).casefold()


def check_unique_names(what: str, names: Collection[str], *, source: _Source = None) -> None:
    """Raise InputError naming both if two of ``names`` are equal, or equal ignoring case and Unicode form.

    ``Jump_01`` and ``jump_01`` are two folders on Linux and one on macOS and
    Windows: the second trial would overwrite the first's outputs there.
    """
    seen: dict[str, str] = {}
    for name in names:
        key = name_key(name)
        if key in seen:
            other = seen[key]
            how = "appears more than once" if other == name else \
                f"and {other!r} differ only in case or Unicode form (one file on macOS and Windows)"
            raise InputError(f"{_where(source)}{what} {name!r} {how}; {what}s must be unique")
        seen[key] = name


def check_plain_name(what: str, name: object, *, source: _Source = None, max_length: int = 128) -> str:
    """``name`` if it can name a file or folder of its own on every system: one path component, printable.

    Refused: anything but a string, an empty name, ``.`` and ``..`` or a leading
    dot (hidden files, parent folders), a path separator (``/``, ``\\``), a drive
    colon, control characters (NUL included), surrounding whitespace, a
    trailing dot (Windows drops it), spaces that print like a space but are not
    one (no-break, thin, ideographic ...), Windows' device names (``CON``,
    ``NUL``, ``COM1`` ..., also with an extension) and more than 255 bytes of
    UTF-8. Names from files go into output paths (``--out/<trial>/poses3d.npz``);
    these rules keep such a path inside ``--out`` and writable anywhere.
    """
    if not isinstance(name, str):
        raise InputError(f"{_where(source)}{what} is {name!r} ({type(name).__name__}) but expected a string")
    problem = None
    if not name:
        problem = "is empty"
    elif name.startswith("."):
        problem = "starts with '.' (a hidden file or a parent folder)"
    elif any(ch in name for ch in "/\\:"):
        problem = "holds a path separator ('/', '\\' or ':')"
    elif any(unicodedata.category(ch) in _CONTROL for ch in name):
        problem = "holds a control character"
    elif name != name.strip():
        problem = "starts or ends with whitespace"
    elif name.endswith("."):
        problem = "ends with '.' (Windows drops it: another name there)"
    elif any(unicodedata.category(ch) == "Zs" and ch != " " for ch in name):
        ch = next(ch for ch in name if unicodedata.category(ch) == "Zs" and ch != " ")
        problem = (f"holds U+{ord(ch):04X} {unicodedata.name(ch, 'SPACE')}, which prints like a space but is "
                   "another character")
    elif name.split(".")[0].rstrip(" ").upper() in RESERVED_NAMES:
        problem = f"is the device name {name.split('.')[0].rstrip(' ').upper()} on Windows (reserved, with any extension)"
    elif len(name) > max_length:
        problem = f"is {len(name)} characters long (at most {max_length})"
    elif len(name.encode("utf-8")) > MAX_NAME_BYTES:
        problem = f"is {len(name.encode('utf-8'))} bytes in UTF-8 (a file name holds at most {MAX_NAME_BYTES})"
    if problem is not None:
        raise InputError(f"{_where(source)}{what} {name!r} {problem}; it must be a plain name "
                         "(letters, digits, '_', '-', '.', spaces inside)")
    return name


def check_text(what: str, value: object, *, source: _Source = None, max_length: int = 1000) -> str:
    """``value`` if it is a string without control characters (tabs allowed); else InputError."""
    if not isinstance(value, str):
        raise InputError(f"{_where(source)}{what} is {value!r} ({type(value).__name__}) but expected a string")
    bad = [ch for ch in value if ch != "\t" and unicodedata.category(ch) in _CONTROL]
    if bad:
        raise InputError(f"{_where(source)}{what} {value!r} holds control character {bad[0]!r}")
    if len(value) > max_length:
        raise InputError(f"{_where(source)}{what} is {len(value)} characters long (at most {max_length})")
    return value
