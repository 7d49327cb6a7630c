"""The options of every command come from one place: the settings' metadata (range, unit, help)."""
import argparse
import math
import re
from dataclasses import fields
from pathlib import Path

import pytest

from sportspose.pipeline.calibration.params import CalibrationParams
from sportspose.pipeline.reconstruction.params import ReconstructionParams
from sportspose.protocols.errors import InputError
from sportspose.protocols.settings import Setting, settings_of
from sportspose.qa import cli
from sportspose.qa.cli.options import SETTING_OF, SettingType
from sportspose.qa.cli.options_doc import commands, options_markdown, options_of
from sportspose.qa.stats.options import StatsParams
from sportspose.qa.validation.thresholds import RigCheckSettings, Thresholds

PARAMS = (ReconstructionParams, CalibrationParams, Thresholds, RigCheckSettings, StatsParams)
DOCS = Path(__file__).resolve().parents[1] / "docs" / "options.md"
COLUMNS = 100


def _all_options():
    """``(argv prefix, action)`` of every option of every command."""
    for prog, parser in commands(cli.build_parser()):
        for action in options_of(parser):
            yield prog.split()[1:], action


def _bad_values(action):
    """Values out of range for a numeric or choice option (NaN and inf for numbers)."""
    if isinstance(action.type, SettingType):
        meta = action.type.setting
        bad = ["nan", "inf", "-inf", "x"]
        if meta.lo is not None and math.isfinite(meta.lo):
            bad.append(repr(meta.lo) if meta.lo_open else repr(meta.lo - 1))
        if meta.hi is not None and math.isfinite(meta.hi):
            bad.append(repr(meta.hi + 1))
        if meta.integer:
            bad.append("1.5")
            bad = [b.removesuffix(".0") if b not in ("1.5",) else b for b in bad]
        if meta.even:
            bad.append(str(int(meta.lo or 0) + 1))
        return bad
    if action.choices is not None:
        return ["no-such-choice"]
    return []


BAD = [pytest.param(prefix, action.option_strings[0], bad, action.nargs,
                    id=f"{' '.join(prefix)} {action.option_strings[0]}={bad}")
       for prefix, action in _all_options() if action.option_strings for bad in _bad_values(action)]


def test_every_command_has_numeric_options_checked():
    # no option parses numbers with a bare int or float (which would let NaN, inf or any range through)
    loose = [(p, a.option_strings) for p, a in _all_options() if a.type in (int, float)]
    assert loose == []
    assert len(BAD) > 100        # the drive below reaches the options of every command


@pytest.mark.parametrize("prefix, flag, bad, nargs", BAD)
def test_a_bad_value_exits_2_with_one_line_naming_the_option(prefix, flag, bad, nargs, capsys):
    values = [bad] * (nargs if isinstance(nargs, int) else 1)
    assert cli.main([*prefix, flag, *values]) == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert flag in lines[0] and "Traceback" not in captured.err
    assert captured.out == ""


def test_help_of_every_option_is_one_line_at_100_columns(monkeypatch):
    monkeypatch.setenv("COLUMNS", str(COLUMNS))
    for prog, parser in commands(cli.build_parser()):
        text = parser.format_help()
        lines = text.splitlines()
        formatter = parser._get_formatter()
        for action in options_of(parser):
            if not action.help:
                continue
            expanded = " ".join(formatter._expand_help(action).split())
            assert any(expanded in line for line in lines), f"{prog} {action.option_strings}: {expanded!r}"
            assert not re.search(r"\bEq\.|\bEq \(|[Ee]quation|sportspose\.\w|\w\.py\b", expanded), (prog, expanded)


@pytest.mark.parametrize("command", ["reconstruct", "calibrate"])
def test_help_is_short(command, monkeypatch, capsys):
    monkeypatch.setenv("COLUMNS", str(COLUMNS))
    with pytest.raises(SystemExit):
        cli.main([command, "--help"])
    out = capsys.readouterr().out
    options = [a for a in options_of(dict(commands(cli.build_parser()))[f"sportspose {command}"])]
    # one line per option, plus the usage and the description (was 98 and 91 lines)
    assert len(out.splitlines()) <= 2 * len(options) + 20
    assert not re.search(r"\bEq\.|sportspose\.\w+\.", out)


def test_docs_options_md_is_generated_from_the_options():
    text = DOCS.read_text(encoding="utf-8")
    assert text == options_markdown(), "regenerate: python -m sportspose.qa.cli.options_doc > docs/options.md"
    sections = re.split(r"^## ", text, flags=re.M)[1:]
    by_command = {s.splitlines()[0].strip("`"): s for s in sections}
    for prog, parser in commands(cli.build_parser()):
        assert prog in by_command, prog
        for action in options_of(parser):
            name = action.option_strings[0] if action.option_strings else str(action.metavar or action.dest)
            assert f"### `{name}" in by_command[prog], (prog, name)


@pytest.mark.parametrize("cls", PARAMS)
def test_every_setting_has_help_and_an_explanation(cls):
    metas = settings_of(cls)
    assert set(metas) == {f.name for f in fields(cls)}      # every field is described
    for name, meta in metas.items():
        assert meta.help and "\n" not in meta.help and len(meta.help) < 75, name
        assert meta.doc and len(meta.doc) >= len(meta.help), name


@pytest.mark.parametrize("cls", PARAMS)
def test_out_of_range_fields_raise_input_error_naming_the_field(cls):
    default = cls()
    checked = 0
    for name, meta in settings_of(cls).items():
        for bad in _field_bad_values(meta):
            with pytest.raises(InputError, match=rf"^{name}\b"):
                cls(**{**_asdict(default), name: bad})
            checked += 1
    assert checked >= len(settings_of(cls))


def _asdict(obj):
    return {f.name: getattr(obj, f.name) for f in fields(obj)}


def _field_bad_values(meta: Setting):
    if meta.choices is not None:
        return ["no-such-choice", 1]
    if meta.negate is not None:
        return ["yes", 1]
    if not meta.numeric:                # a name
        return [5, "cam\n01"]
    bad: list[object] = [float("nan"), float("inf"), "1", True]
    if meta.lo is not None:
        bad.append(meta.lo if meta.lo_open else meta.lo - 1)
    if meta.hi is not None:
        bad.append(meta.hi + 1)
    if meta.integer:
        bad = [int(b) if isinstance(b, float) and math.isfinite(b) else b for b in bad] + [1.5]
    if not meta.optional:
        bad.append(None)
    return bad


@pytest.mark.parametrize("cls", PARAMS)
def test_the_range_at_its_edges(cls):
    # the bounds themselves: accepted when closed, refused when open (the same check as the CLI's)
    for name, meta in settings_of(cls).items():
        for edge, is_open in ((meta.lo, meta.lo_open), (meta.hi, False)):
            if edge is None or not meta.numeric:
                continue
            value = int(edge) if meta.integer else float(edge)
            if meta.even and value % 2:
                continue
            if is_open:
                with pytest.raises(InputError):
                    meta.check(name, value)
            else:
                assert meta.check(name, value) == value


def test_defaults_of_the_options_are_the_dataclass_defaults():
    parser = cli.build_parser()
    args = parser.parse_args(["reconstruct", "S", "--out", "O"])
    from sportspose.qa.cli.options import settings_from_args
    assert settings_from_args(ReconstructionParams, args) == ReconstructionParams()
    args = parser.parse_args(["batch", "D", "--out", "O"])
    assert settings_from_args(ReconstructionParams, args) == ReconstructionParams()
    args = parser.parse_args(["qa", "S", "--out", "O"])
    assert settings_from_args(Thresholds, args) == Thresholds()
    args = parser.parse_args(["check-cameras", "S", "--out", "O"])
    assert settings_from_args(RigCheckSettings, args) == RigCheckSettings()
    args = parser.parse_args(["stats", "I", "--out", "O"])
    assert settings_from_args(StatsParams, args) == StatsParams()


def test_the_cli_check_is_the_dataclass_check():
    # each generated option refuses exactly what its field refuses, at a grid of values
    seen = 0
    for _, action in _all_options():
        meta = SETTING_OF.get(action)
        if meta is None or not isinstance(action.type, SettingType):
            continue
        for value in (-1e9, -1, 0, 0.25, 0.5, 1, 1.5, 2, 3, 7, 100, 1e4, 2e4, 1e9):
            if meta.integer and not float(value).is_integer():
                continue
            text = str(int(value)) if meta.integer else repr(float(value))
            try:
                meta.check("x", int(value) if meta.integer else float(value))
                ok = True
            except InputError:
                ok = False
            try:
                action.type(text)
                cli_ok = True
            except argparse.ArgumentTypeError:
                cli_ok = False
            assert ok == cli_ok, (action.option_strings, value)
            seen += 1
    assert seen > 100


def test_thresholds_raise_input_error():
    # a bad threshold is bad input (batch records it as failed, not a crash to retry)
    with pytest.raises(InputError, match="max_mpjpe_mm is -1 mm but expected >= 0 mm"):
        Thresholds(max_mpjpe_mm=-1.0)
    with pytest.raises(InputError, match="max_sync_lag_frames is 1.5"):
        Thresholds(max_sync_lag_frames=1.5)
