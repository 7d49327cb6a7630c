"""``docs/options.md`` from the parsers: every option of every command, with unit, range, default and explanation.

``python -m sportspose.qa.cli.options_doc > docs/options.md`` writes it; a
test checks that the file is what this writes, so the page cannot drift from
the options (whose ranges, units and explanations are the settings' metadata).
"""
import argparse
from collections.abc import Iterator

from sportspose.qa.cli.options import EXPLANATIONS, SettingType, default_text

HEADER = """# Command-line options

Every option of every `sportspose` command: its unit, the values it accepts, its default and what it
does. `sportspose COMMAND --help` gives the same options one line each. The ranges, units and
explanations of the tunable values are written once, in the settings of the parameter dataclasses
(`ReconstructionParams`, `CalibrationParams`, `Thresholds`, `RigCheckSettings`, `StatsParams`); the options, their
checks and this page are built from them. A value outside its range is refused with one line naming
the option (exit status 2). This page is generated: `python -m sportspose.qa.cli.options_doc >
docs/options.md`.

A tunable value is added in one place: a field of its dataclass declared with
`sportspose.protocols.settings.setting(default, help=..., doc=..., unit=..., lo=..., hi=...)`. Its
`__post_init__` (`check_settings(self)`), the command's option (`add_settings(parser, Params)`), the
option's check and this page follow; the tests drive the new option out of range and look for it here.
Options that are no field of a dataclass (files, folders, switches of one command) are added with
`option(parser, ..., help=..., doc=...)`: `help` one line for `--help`, `doc` the explanation here.
"""


def commands(parser: argparse.ArgumentParser) -> Iterator[tuple[str, argparse.ArgumentParser]]:
    """``(prog, parser)`` of every command and subcommand under ``parser``, in ``--help`` order."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in dict.fromkeys(action.choices.values()):      # aliases map to the same parser
                has_options = any(a.option_strings or a.dest not in ("command", "action") for a in sub._actions
                                  if not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)))
                if has_options:
                    yield sub.prog, sub
                yield from commands(sub)


def options_of(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    """The options and positionals of one command, without -h and subcommand lists."""
    return [a for a in parser._actions
            if not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction, argparse._VersionAction))]


def _name(action: argparse.Action) -> str:
    if not action.option_strings:
        return str(action.metavar or action.dest)
    flags = ", ".join(action.option_strings)
    if action.nargs == 0:
        return flags
    metavar = action.metavar
    if metavar is None:
        metavar = "{" + ",".join(map(str, action.choices)) + "}" if action.choices else action.dest.upper()
    return f"{flags} {' '.join(metavar) if isinstance(metavar, tuple) else metavar}"


def _values(action: argparse.Action) -> tuple[str, str]:
    """Unit and accepted values of an option."""
    if isinstance(action.type, SettingType):
        meta = action.type.setting
        return meta.unit or "-", meta.range_text()
    if action.choices is not None:
        return "-", "one of " + ", ".join(map(str, action.choices))
    if action.nargs == 0:
        return "-", "a flag"
    return "-", "a path" if "path" in str(action.type).lower() else "text"


def _default(action: argparse.Action) -> str:
    if action.nargs == 0 or action.default in (None, [], argparse.SUPPRESS):
        return "none" if action.nargs != 0 else "off" if not isinstance(action, argparse._StoreFalseAction) else "on"
    meta = action.type.setting if isinstance(action.type, SettingType) else None
    value = action.default
    if isinstance(value, (list, tuple)):
        return " ".join(default_text(v, meta) if meta else str(v) for v in value)
    return default_text(value, meta) if meta else str(value)


def _explanation(action: argparse.Action) -> str:
    text = EXPLANATIONS.get(action)
    if text is None:
        from sportspose.qa.cli.options import SETTING_OF
        meta = SETTING_OF.get(action)
        text = (meta.doc or meta.help) if meta is not None else (action.help or "")
    text = text.strip()
    return text[0].upper() + text[1:] + ("" if text.endswith(".") else ".") if text else ""


def options_markdown(parser: argparse.ArgumentParser | None = None) -> str:
    """The text of ``docs/options.md``: one section per command, one entry per option."""
    if parser is None:
        from sportspose.qa.cli import build_parser
        parser = build_parser()
    parts = [HEADER]
    for prog, sub in commands(parser):
        parts.append(f"## `{prog}`\n")
        if sub.description:
            parts.append(" ".join(sub.description.split()) + "\n")
        for action in options_of(sub):
            unit, values = _values(action)
            parts.append(f"### `{_name(action)}`\n")
            parts.append(f"{_explanation(action)}\n")
            parts.append(f"Unit: {unit}. Values: {values}. Default: {_default(action)}.\n")
    return "\n".join(parts)


if __name__ == "__main__":
    print(options_markdown(), end="")
