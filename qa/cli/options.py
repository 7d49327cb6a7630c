"""Option types and option groups for the command line, built from the settings' metadata.

A params dataclass describes each tunable value once, in its fields'
:class:`~sportspose.protocols.settings.Setting` (range, unit, one-line help,
full explanation); :func:`add_settings` turns those fields into argparse
options and :func:`settings_from_args` back into the dataclass, so a command
checks a value with the same rule as the dataclass does. The few numeric
options that are no dataclass field use :func:`number`, the same check.
A bad value is refused by argparse as one line naming the option and the range.
"""
import argparse
import dataclasses
import sys
import weakref
from collections.abc import Collection, Mapping
from typing import TYPE_CHECKING, Any, NoReturn, TypeAlias, TypeVar

from sportspose.protocols.errors import InputError
from sportspose.protocols.settings import Setting, settings_of

if TYPE_CHECKING:
    # What ``add_subparsers()`` returns; a generic only in typeshed, so named for annotations only.
    Subparsers: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"

_P = TypeVar("_P")

#: The full explanation of an option that is no dataclass field (``docs/options.md``), by argparse action.
EXPLANATIONS: "weakref.WeakKeyDictionary[argparse.Action, str]" = weakref.WeakKeyDictionary()
#: The :class:`Setting` each option of :func:`add_settings` was built from, by argparse action.
SETTING_OF: "weakref.WeakKeyDictionary[argparse.Action, Setting]" = weakref.WeakKeyDictionary()


class SettingType:
    """An argparse ``type``: the text as an int or a float, checked by a :class:`Setting`."""

    def __init__(self, meta: Setting) -> None:
        self.setting = meta
        self.__name__ = "integer" if meta.integer else "number"     # argparse names the type in some messages

    def __call__(self, text: str) -> int | float:
        kind = "an integer" if self.setting.integer else "a number"
        try:
            value: float = int(text) if self.setting.integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {kind}") from None
        try:
            return self.setting.check("value", value)    # type: ignore[no-any-return]
        except InputError:
            unit = f" {self.setting.unit}" if self.setting.unit else ""
            raise argparse.ArgumentTypeError(f"{text} is out of range; expected {self.setting.range_text()}{unit}") \
                from None


def number(*, lo: float | None = None, hi: float | None = None, lo_open: bool = False, integer: bool = False,
           unit: str = "") -> SettingType:
    """An argparse ``type``: a finite float (or an int) in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``)."""
    return SettingType(Setting(help="", lo=lo, hi=hi, lo_open=lo_open, integer=integer, unit=unit, number=True))


def option(parser: "argparse._ActionsContainer", *flags: str, doc: str, **kw: Any) -> argparse.Action:
    """``parser.add_argument(*flags, **kw)`` for an option that is no dataclass field, with its full explanation.

    ``help`` stays one line for ``--help``; ``doc`` is the explanation ``docs/options.md`` gives.
    """
    action = parser.add_argument(*flags, **kw)
    EXPLANATIONS[action] = doc
    return action


def flag_of(name: str, meta: Setting) -> str:
    """The option of a setting: its ``flag``, its ``negate`` flag, or ``--`` + the field name with dashes."""
    return meta.negate or meta.flag or "--" + name.replace("_", "-")


def default_text(value: Any, meta: Setting) -> str:
    """A default as ``--help`` and the docs show it: ``"6 Hz"``, ``"0.001"``, ``"robust"``."""
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    return f"{value}{' ' + meta.unit if meta.unit else ''}"


def add_settings(parser: "argparse._ActionsContainer", cls: type, *, skip: Collection[str] = (),
                 defaults: Mapping[str, Any] | None = None) -> dict[str, argparse.Action]:
    """One option per field of dataclass ``cls`` that has a :class:`Setting` (and ``cli``); the actions by field.

    The option's destination is the field name; its default the field's (or
    ``defaults[name]``), its check the setting's, its help the setting's one line.
    """
    actions: dict[str, argparse.Action] = {}
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for name, meta in settings_of(cls).items():
        if not meta.cli or name in skip:
            continue
        default = (defaults or {}).get(name, fields[name].default)
        if meta.negate is not None:
            actions[name] = parser.add_argument(meta.negate, dest=name, action="store_false", default=default,
                                                help=meta.help)
            SETTING_OF[actions[name]] = meta
            continue
        kw: dict[str, Any] = {"dest": name, "default": default, "metavar": meta.metavar}
        if meta.choices is not None:
            kw["choices"] = meta.choices
            kw.pop("metavar")
        elif meta.numeric:
            kw["type"] = SettingType(meta)
        shown = "" if default is None else f" (default {default_text(default, meta)})"
        actions[name] = parser.add_argument(flag_of(name, meta), help=meta.help + shown, **kw)
        SETTING_OF[actions[name]] = meta
    return actions


def settings_from_args(cls: type[_P], args: argparse.Namespace, **overrides: Any) -> _P:
    """``cls`` from the options :func:`add_settings` added (InputError on a bad combination)."""
    values = {name: getattr(args, name) for name, meta in settings_of(cls).items()
              if meta.cli and hasattr(args, name)}
    values.update(overrides)
    return cls(**values)


class UsageError(SystemExit):
    """A bad command line, already printed; exits 2 (``main`` returns 2 instead)."""


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr (and exit 2), as every other bad input."""

    def error(self, message: str) -> NoReturn:
        self._print_message(f"{self.prog}: error: {message} (see {self.prog} --help)\n", sys.stderr)
        raise UsageError(2)
