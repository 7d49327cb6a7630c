import importlib

import pytest

from sportspose.qa import cli


@pytest.mark.parametrize("command", cli.COMMANDS)
def test_every_command_has_help(command, capsys):
    # every listed command exists as a module and explains itself
    importlib.import_module(f"sportspose.qa.cli.{command.replace('-', '_')}_cmd")
    with pytest.raises(SystemExit) as info:
        cli.main([command, "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: sportspose " + command)
    assert len(out.splitlines()) > 3


def test_top_level_help_lists_commands(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    out = capsys.readouterr().out
    for command in cli.COMMANDS:
        assert command in out


def test_version_is_the_installed_distributions(capsys):
    from importlib.metadata import version
    with pytest.raises(SystemExit) as info:
        cli.main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"sportspose {version('sportspose')}"


def test_no_command_prints_help_and_fails(capsys):
    assert cli.main([]) == 2
    assert "usage: sportspose" in capsys.readouterr().out


# -- bad input through the whole CLI: one line on stderr, exit 2, no traceback --

import shutil
from pathlib import Path

import numpy as np

DATA_SAMPLES = Path(__file__).resolve().parents[1] / "data_samples"


@pytest.fixture
def session_copy(tmp_path):
    dst = tmp_path / "session"
    shutil.copytree(DATA_SAMPLES, dst, ignore=shutil.ignore_patterns("ground_truth.npz"))
    return dst


def run_cli(argv, capsys):
    code = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    return code, captured.err


@pytest.mark.parametrize("command", ["reconstruct", "qa"])
def test_missing_session_file(command, tmp_path, capsys):
    code, err = run_cli([command, tmp_path / "nowhere", "--out", tmp_path / "out"], capsys)
    assert code == 2
    assert f"sportspose {command}: error: session file not found: {tmp_path / 'nowhere'}" in err


def test_unknown_trial_kind(session_copy, tmp_path, capsys):
    toml = session_copy / "session.toml"
    toml.write_text(toml.read_text().replace('kind = "evaluation"', 'kind = "evalutaion"', 1))
    code, err = run_cli(["reconstruct", session_copy, "--out", tmp_path / "out"], capsys)
    assert code == 2 and "kind is 'evalutaion' but expected one of calibration, evaluation, capture" in err


def test_camera_absent_from_calibration(session_copy, tmp_path, capsys):
    path = session_copy / "trials" / "tennis_01" / "keypoints2d.npz"
    with np.load(path, allow_pickle=False) as z:
        arrays = dict(z)
    arrays["cameras"] = np.array(["cam_01", "cam_02", "cam_03", "cam_04", "cam_05", "cam_06", "cam_99"])
    np.savez(path, **arrays)
    code, err = run_cli(["reconstruct", session_copy, "--trial", "tennis_01", "--out", tmp_path / "out"], capsys)
    assert code == 2 and "cam_99" in err and "not in the calibration" in err


def test_wrong_keypoint_shape(session_copy, tmp_path, capsys):
    path = session_copy / "trials" / "tennis_01" / "keypoints2d.npz"
    with np.load(path, allow_pickle=False) as z:
        arrays = dict(z)
    arrays["keypoints"] = arrays["keypoints"][..., :2]
    np.savez(path, **arrays)
    code, err = run_cli(["reconstruct", session_copy, "--trial", "tennis_01", "--out", tmp_path / "out"], capsys)
    assert code == 2
    assert "keypoints has shape (150, 7, 17, 2) but expected (n, n, 17, 3)" in err and "tennis_01" in err


def test_unwritable_output_is_one_line(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, err = run_cli(["board", "--out", blocker / "board.png"], capsys)
    assert code == 2 and err.startswith("sportspose board: error: ") and str(blocker) in err
    assert len(err.strip().splitlines()) == 1


# -- the demo after a plain install: no data_samples/ beside the sources --

def test_demo_sample_lookup(tmp_path, monkeypatch):
    from sportspose.qa.cli.demo_cmd import SAMPLES_ENV, default_session

    monkeypatch.delenv(SAMPLES_ENV, raising=False)
    if (DATA_SAMPLES / "session.toml").is_file():              # a clone: the sources' data_samples/
        assert default_session() == DATA_SAMPLES
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "session.toml").write_text("")
    monkeypatch.setenv(SAMPLES_ENV, str(tmp_path / "mine"))
    assert default_session() == tmp_path / "mine"
    monkeypatch.setenv(SAMPLES_ENV, str(tmp_path / "nowhere"))  # named, absent: nothing else is tried
    assert default_session() is None


def test_demo_without_sample_session_writes_and_runs_a_synthetic_one(tmp_path):
    import os
    import re
    import subprocess
    import sys

    import pandas as pd

    from sportspose.protocols.activities import ACTIVITIES
    from sportspose.qa.cli.demo_cmd import SAMPLES_ENV

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = dict(os.environ, **{SAMPLES_ENV: str(tmp_path / "no_samples_here")})
    entry = "import sys; from sportspose.qa.cli import main; sys.exit(main(sys.argv[1:]))"   # the console script
    proc = subprocess.run([sys.executable, "-c", entry, "demo", "--frames", "30", "--out", "out"],
                          cwd=elsewhere, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    said = re.search(r"no sample session .*; writing a synthetic session into (\S+) \('sportspose synth \S+ "
                     r"--seed 0 --frames 30'\), removed after the run", proc.stderr)
    assert said, proc.stderr[-3000:]
    assert not Path(said.group(1)).exists()                      # the temporary session is gone
    assert f"demo: session {said.group(1)}" in proc.stderr
    assert "Total" in proc.stdout and re.search(r"^(PASS|FAIL|INCOMPLETE): ", proc.stdout, re.M)
    out = elsewhere / "out"
    table = pd.read_csv(out / "qa" / "per_activity.csv")
    assert list(table["activity"]) == [*ACTIVITIES, "Total"] and (table["n_frames"].iloc[:-1] == 30).all()
    assert sorted(p.name for p in (out / "poses3d").iterdir()) == sorted(
        ["static_01", "rom_01"] + [f"{a}_01" for a in ACTIVITIES])
    report = (out / "qa" / "report.html").read_text()
    assert report.count("data:image/png;base64,") >= 6
    # the report names the synthetic session, not the folder deleted after the run
    assert said.group(1) not in report and "Session synthetic, written for this demo" in report
