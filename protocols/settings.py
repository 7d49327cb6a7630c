"""Tunable values described once: range, unit and help in a dataclass field's metadata.

A params dataclass declares each setting with :func:`setting`; its
``__post_init__`` calls :func:`check_settings`, and the command line builds
its options from the same metadata (``sportspose.qa.cli.options``), so the
range a value is checked against, the unit it is shown in and the help that
explains it live in one place::

    @dataclass(frozen=True)
    class Params:
        cutoff_hz: float = setting(6.0, help="low-pass cutoff", unit="Hz", lo=0, lo_open=True)

        def __post_init__(self) -> None:
            check_settings(self)
"""
import dataclasses
from collections.abc import Collection
from dataclasses import dataclass
from typing import Any

import numpy as np

from sportspose.protocols.errors import InputError, check_number, check_text

__all__ = ["Setting", "check_settings", "setting", "settings_of"]

_KEY = "sportspose.setting"


@dataclass(frozen=True)
class Setting:
    """How one tunable value is checked, shown and explained.

    Attributes
    ----------
    help : str
        One line for ``--help`` (no equation numbers, no module paths).
    doc : str
        The full explanation, for ``docs/options.md``.
    unit : str
        "px", "mm", "Hz", "frames", "" (a count or a ratio).
    lo, hi : float or None
        Bounds; None: unbounded on that side.
    lo_open : bool
        The lower bound itself is refused (``> lo``).
    integer : bool
        A whole number (floats and booleans refused).
    even : bool
        An even whole number.
    choices : tuple of str or None
        The strings the value may take.
    optional : bool
        None is accepted (meaning: estimated, the default of another setting, off).
    flag : str or None
        The command-line option, when it is not ``--`` + the field name with dashes.
    metavar : str or None
        The option's placeholder in ``--help``.
    number : bool
        A number even without bounds (NaN and infinities are still refused).
    negate : str or None
        A boolean setting shown as this ``store_true`` flag that sets it False (``--no-smooth``).
    cli : bool
        False: the setting has no command-line option (set from Python only).
    """

    help: str
    doc: str = ""
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    integer: bool = False
    even: bool = False
    choices: tuple[str, ...] | None = None
    optional: bool = False
    flag: str | None = None
    metavar: str | None = None
    number: bool = False
    negate: str | None = None
    cli: bool = True

    @property
    def numeric(self) -> bool:
        """True for a number setting (not a choice, a flag or a name)."""
        return self.choices is None and self.negate is None and (
            self.number or self.integer or self.lo is not None or self.hi is not None)

    def range_text(self) -> str:
        """The accepted values in words: ``"> 0 and <= 0.5"``, ``"one of 'a', 'b'"``, ``"an even integer >= 2"``."""
        if self.choices is not None:
            return "one of " + ", ".join(self.choices)
        if self.negate is not None:
            return "on or off"
        kind = ("an even integer" if self.even else "an integer") if self.integer else "a number"
        bounds = []
        if self.lo is not None:
            bounds.append(f"{'>' if self.lo_open else '>='} {_fmt(self.lo)}")
        if self.hi is not None:
            bounds.append(f"<= {_fmt(self.hi)}")
        return kind + (" " + " and ".join(bounds) if bounds else "")

    def check(self, what: str, value: Any, *, source: str | None = None) -> Any:
        """``value`` if it is acceptable (ints as int, numbers as float); else InputError naming ``what``.

        ``what`` names the value as the user gave it: the field, or ``--option``.
        """
        where = f"{source}: " if source is not None else ""
        if value is None:
            if self.optional:
                return None
            raise InputError(f"{where}{what} is None but expected {self.range_text()}")
        if self.choices is not None:
            if value not in self.choices:
                raise InputError(f"{where}{what} is {value!r} but expected one of {', '.join(map(repr, self.choices))}")
            return value
        if self.negate is not None:
            if not isinstance(value, (bool, np.bool_)):
                raise InputError(f"{where}{what} is {value!r} ({type(value).__name__}) but expected True or False")
            return bool(value)
        if not self.numeric:        # a name (a camera's): text without control characters
            return check_text(what, value, source=source, max_length=128)
        number = check_number(what, value, lo=self.lo, hi=self.hi, lo_open=self.lo_open, integer=self.integer,
                              source=source, unit=self.unit)
        if self.even and number % 2:
            raise InputError(f"{where}{what} is {number} but expected an even integer")
        return number


def _fmt(value: float) -> str:
    return str(int(value)) if float(value).is_integer() and abs(value) < 1e15 else f"{value:g}"


def setting(default: Any, *, help: str, **spec: Any) -> Any:
    """A dataclass field with ``default`` and its :class:`Setting` (keywords as its attributes)."""
    meta = Setting(help=help, **spec)
    if meta.choices is not None and default is not None and default not in meta.choices:
        raise ValueError(f"default {default!r} is not one of the choices {meta.choices}")
    return dataclasses.field(default=default, metadata={_KEY: meta})


def settings_of(cls_or_obj: Any) -> dict[str, Setting]:
    """The :class:`Setting` of each field of a dataclass (type or instance) that has one, in field order."""
    return {f.name: f.metadata[_KEY] for f in dataclasses.fields(cls_or_obj) if _KEY in f.metadata}


def check_settings(obj: Any, *, skip: Collection[str] = ()) -> None:
    """Check every field of dataclass ``obj`` that has a :class:`Setting`; InputError naming the first bad one."""
    for name, meta in settings_of(obj).items():
        if name not in skip:
            meta.check(name, getattr(obj, name))
