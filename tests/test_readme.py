"""The README and the docs stay true: their size, links, commands and options, the session.toml and API examples."""
import argparse
import re
import shlex
from pathlib import Path

import numpy as np
import pytest

from sportspose.qa.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
PAGES = {"README.md": README} | {f"docs/{p.name}": p.read_text(encoding="utf-8") for p in (ROOT / "docs").glob("*.md")}


def blocks(text, lang):
    return re.findall(rf"^```{lang}\n(.*?)^```", text, flags=re.S | re.M)


def test_the_readme_is_short():
    assert len(README.encode("utf-8")) <= 12 * 1024


@pytest.mark.parametrize("page", sorted(PAGES))
def test_relative_links_lead_to_files(page):
    base = (ROOT / page).parent
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", PAGES[page]):
        if re.match(r"[a-z]+://", target):
            continue
        path = (base / target).resolve()
        assert path.exists(), f"{page} links {target}"


def _subparser(parser, name):
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices[name]


def _commands(text):
    """Every ``sportspose ...`` command line of the shell blocks, continuation lines joined."""
    for block in blocks(text, "bash"):
        for line in block.replace("\\\n", " ").splitlines():
            line = re.sub(r"^(\w+=\S+\s+)+", "", line.split(" #")[0].strip())      # VAR=value sportspose ...
            if line.startswith("sportspose "):
                yield line


@pytest.mark.parametrize("page", sorted(PAGES))
def test_every_command_and_option_shown_exists(page):
    parser = build_parser()
    seen = 0
    for line in _commands(PAGES[page]):
        words = shlex.split(line.replace("...", ""))[1:]
        words = [w for w in words if not w.startswith(">")]
        sub = _subparser(parser, words[0])
        if words[0] in ("keypoints", "calibration"):
            sub = _subparser(sub, words[1])
        for word in words:
            if word.startswith("--"):
                assert word.split("=")[0] in sub._option_string_actions, f"{page}: {line}: no option {word}"
        seen += 1
    assert seen >= {"README.md": 10, "docs/tutorial.md": 6, "docs/batch.md": 1}.get(page, 0), page


def test_the_minimal_session_toml_loads(tmp_path):
    from sportspose.protocols.session import load_session
    minimal = next(b for b in blocks(README, "toml") if 'kind = "capture"' in b)
    (tmp_path / "session.toml").write_text(minimal)
    session = load_session(tmp_path)
    (trial,) = session.trials
    assert trial.kind == "capture" and trial.videos == tmp_path / "trials" / "serve_01" / "videos"
    assert session.fps == 90.0 and session.calibration == tmp_path / "calibration.toml"


def test_the_python_api_example_runs(monkeypatch):
    # The reconstruction part of the README's example, on data_samples/ (run_qa and calibrate_files are
    # the commands' own functions, tested with them).
    code = blocks(README, "python")[0]
    code = code[:code.index("result = run_qa")]
    monkeypatch.chdir(ROOT)
    space = {}
    exec(compile(code, "README.md", "exec"), space)
    rec = space["rec"]
    assert rec.joints.shape == (150, 17, 3) and rec.subsets.shape == (150, 17)
    assert np.isfinite(rec.joints).mean() > 0.9
