"""Reading TOML with errors that name the file and the key; writing TOML strings and keys."""
import re
import tomllib
from collections.abc import Mapping
from types import EllipsisType
from typing import Any, Literal, overload

from sportspose.protocols.errors import InputError, check_number
from sportspose.protocols.files import StrPath, read_utf8

# What get_key checks a value against: one type or a tuple of them, as isinstance takes.
Types = type | tuple[type, ...]

# No configuration file of sportspose comes near this; a bigger "TOML" is not one.
MAX_TOML_BYTES = 16 * 1024 * 1024


def read_toml(path: StrPath, what: str) -> dict[str, Any]:
    """Parse a TOML file; InputError names the file when it is missing, too big, not UTF-8 or malformed."""
    text = read_utf8(path, what, max_bytes=MAX_TOML_BYTES, kind="TOML")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise InputError(f"{path}: not a {what}: arrays or tables nested too deeply") from None


def get_key(table: Mapping[str, Any], key: str, types: Types, *, source: StrPath | None, where: str = "",
            default: Any = ...) -> Any:
    """``table[key]`` checked against ``types``; InputError names file and key."""
    label = f"{where}.{key}" if where else key
    if key not in table:
        if default is not ...:
            return default
        raise InputError(f"{source}: missing key '{label}'")
    value = table[key]
    if isinstance(value, bool) and bool not in (types if isinstance(types, tuple) else (types,)):
        raise InputError(f"{source}: key '{label}' is {value!r} but expected {_type_names(types)}")
    if not isinstance(value, types):
        raise InputError(f"{source}: key '{label}' is {_short(value)} ({type(value).__name__}) "
                         f"but expected {_type_names(types)}")
    return value


@overload
def get_number(table: Mapping[str, Any], key: str, *, source: StrPath | None, where: str = "", default: float = ...,
               lo: float | None = None, hi: float | None = None, lo_open: bool = False,
               integer: Literal[False] = False) -> float: ...
@overload
def get_number(table: Mapping[str, Any], key: str, *, source: StrPath | None, where: str = "", default: int = ...,
               lo: float | None = None, hi: float | None = None, lo_open: bool = False,
               integer: Literal[True]) -> int: ...
def get_number(table: Mapping[str, Any], key: str, *, source: StrPath | None, where: str = "",
               default: float | EllipsisType = ...,
               lo: float | None = None, hi: float | None = None, lo_open: bool = False,
               integer: bool = False) -> float:
    """``table[key]`` as a finite number in ``[lo, hi]`` (see :func:`~sportspose.protocols.errors.check_number`)."""
    label = f"{where}.{key}" if where else key
    if key not in table:
        if default is not ...:
            return default
        raise InputError(f"{source}: missing key '{label}'")
    return check_number(f"key '{label}'", table[key], lo=lo, hi=hi, lo_open=lo_open, integer=integer,
                        source=source)


def _short(value: object, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "..."


def _type_names(types: Types) -> str:
    types = types if isinstance(types, tuple) else (types,)
    names = {int: "an integer", float: "a number", str: "a string", list: "an array", dict: "a table", bool: "true or false"}
    return " or ".join(names.get(t, t.__name__) for t in types)


_ESCAPES = {"\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r", '"': '\\"', "\\": "\\\\"}
_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def toml_string(s: object) -> str:
    """``s`` as a TOML basic string: quoted, with backslash, quote and every control character escaped.

    Any str round-trips through ``tomllib`` (non-ASCII letters stay as they are).
    """
    out: list[str] = []
    for ch in str(s):
        if ch in _ESCAPES:
            out.append(_ESCAPES[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def toml_key(key: object) -> str:
    """``key`` bare where TOML allows it (ASCII letters, digits, ``_``, ``-``), else quoted."""
    key = str(key)
    return key if _BARE_KEY.match(key) else toml_string(key)
