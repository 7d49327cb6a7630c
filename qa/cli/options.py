"""Option types for the command line: numbers checked as argparse parses them.

``type=number(lo=0, lo_open=True, unit="px")`` refuses NaN, infinities,
out-of-range values and non-numbers with one line that names the option and
the range (argparse adds the option's name). Every numeric option of every
subcommand uses one of these, so a bad value never reaches the maths.
"""
import argparse
import math
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Literal, NoReturn, TypeAlias, overload

if TYPE_CHECKING:
    # What ``add_subparsers()`` returns; a generic only in typeshed, so named for annotations only.
    Subparsers: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"


@overload
def number(*, lo: float | None = None, hi: float | None = None, lo_open: bool = False,
           integer: Literal[True], unit: str = "") -> Callable[[str], int]: ...


@overload
def number(*, lo: float | None = None, hi: float | None = None, lo_open: bool = False,
           integer: Literal[False] = False, unit: str = "") -> Callable[[str], float]: ...


def number(*, lo: float | None = None, hi: float | None = None, lo_open: bool = False, integer: bool = False,
           unit: str = "") -> Callable[[str], float]:
    """An argparse ``type``: a finite float (or an int) in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``)."""
    kind = "an integer" if integer else "a number"
    fmt: Callable[[float], str] = (lambda v: str(int(v))) if integer else (lambda v: f"{v:g}")  # noqa: E731
    bounds: list[str] = []
    if lo is not None:
        bounds.append(f"> {fmt(lo)}" if lo_open else f">= {fmt(lo)}")
    if hi is not None:
        bounds.append(f"<= {fmt(hi)}")
    want = kind + (f" {' and '.join(bounds)}" if bounds else "") + (f" {unit}" if unit else "")

    def parse(text: str) -> float:
        try:
            value: float = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {kind}") from None
        if not integer and not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
        if (lo is not None and (value <= lo if lo_open else value < lo)) or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"{text} is out of range; expected {want}")
        return value

    parse.__name__ = "integer" if integer else "number"   # argparse names the type in some messages
    return parse


class UsageError(SystemExit):
    """A bad command line, already printed; exits 2 (``main`` returns 2 instead)."""


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr (and exit 2), as every other bad input."""

    def error(self, message: str) -> NoReturn:
        self._print_message(f"{self.prog}: error: {message} (see {self.prog} --help)\n", sys.stderr)
        raise UsageError(2)
