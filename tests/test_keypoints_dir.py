"""``--keypoints DIR``: reconstruct, check-cameras and qa read detect's output layout (DIR/<trial>/keypoints2d.npz)."""
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from sportspose.protocols.errors import InputError
from sportspose.protocols.keypoints_dir import with_keypoints_dir
from sportspose.protocols.session import load_session
from sportspose.qa import cli

DATA_SAMPLES = Path(__file__).resolve().parents[1] / "data_samples"


def run_cli(argv, capsys):
    code = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    return code, captured.out, captured.err


@pytest.fixture(scope="module")
def two_step(tmp_path_factory):
    """A session whose trials give only videos, and a folder in detect's layout holding their keypoints2d.

    Also the original session (keypoints2d in session.toml), to compare against.
    """
    root = tmp_path_factory.mktemp("two_step")
    original = root / "original"
    shutil.copytree(DATA_SAMPLES, original, ignore=shutil.ignore_patterns("ground_truth.npz"))
    videos_only = root / "session"
    shutil.copytree(original, videos_only)
    toml = videos_only / "session.toml"
    text, n = re.subn(r'keypoints2d = "trials/(\w+)/keypoints2d.npz"', r'videos = "trials/\1/videos"', toml.read_text())
    assert n == 7
    toml.write_text(text)
    det = root / "det2d"
    for npz in sorted((videos_only / "trials").glob("*/keypoints2d.npz")):
        (det / npz.parent.name).mkdir(parents=True)
        npz.rename(det / npz.parent.name / "keypoints2d.npz")
    return original, videos_only, det


def test_reconstruct_reads_detect_output(two_step, tmp_path, capsys):
    original, session, det = two_step
    code, _, err = run_cli(["reconstruct", session, "--trial", "tennis_01", "--out", tmp_path / "a"], capsys)
    assert code == 2 and "tennis_01 have no keypoints2d" in err                # what the user met before
    code, out, _ = run_cli(["reconstruct", session, "--trial", "tennis_01", "--keypoints", det,
                            "--out", tmp_path / "b", "--no-progress"], capsys)
    assert code == 0 and str(tmp_path / "b" / "tennis_01" / "poses3d.npz") in out
    code, _, _ = run_cli(["reconstruct", original, "--trial", "tennis_01", "--out", tmp_path / "c",
                          "--no-progress"], capsys)
    assert code == 0
    with np.load(tmp_path / "b" / "tennis_01" / "poses3d.npz", allow_pickle=False) as b, \
            np.load(tmp_path / "c" / "tennis_01" / "poses3d.npz", allow_pickle=False) as c:
        assert np.isfinite(b["joints"]).mean() > 0.9
        np.testing.assert_array_equal(b["joints"], c["joints"])


def test_trials_not_in_the_folder_are_named(two_step, tmp_path):
    original, session, det = two_step
    partial = tmp_path / "det"
    (partial / "tennis_01").mkdir(parents=True)
    shutil.copy(det / "tennis_01" / "keypoints2d.npz", partial / "tennis_01")
    s, notes = with_keypoints_dir(load_session(session), partial)
    assert s.trial("tennis_01").keypoints2d == (partial / "tennis_01" / "keypoints2d.npz").resolve()
    assert s.trial("static_01").keypoints2d is None
    assert len(notes) == 6 and all(n.endswith("; left out") for n in notes)
    assert any(n.startswith("static_01: ") for n in notes)
    s, notes = with_keypoints_dir(load_session(original), partial)        # the session's own keypoints2d stay
    assert s.trial("static_01").keypoints2d == load_session(original).trial("static_01").keypoints2d
    assert len(notes) == 6 and all("the session's keypoints2d" in n for n in notes)


def test_a_folder_without_any_trial_is_refused(two_step, tmp_path, capsys):
    _, session, _ = two_step
    (tmp_path / "empty" / "other_trial").mkdir(parents=True)
    (tmp_path / "empty" / "other_trial" / "keypoints2d.npz").write_bytes(b"")
    code, _, err = run_cli(["reconstruct", session, "--keypoints", tmp_path / "empty", "--out", tmp_path / "o"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert f"--keypoints {tmp_path / 'empty'}: holds no <trial>/keypoints2d.npz" in err and "tennis_01" in err
    with pytest.raises(InputError, match="not a folder"):
        with_keypoints_dir(load_session(session), tmp_path / "nowhere")


def test_output_may_not_be_the_keypoints_folder(two_step, capsys):
    _, session, det = two_step
    code, _, err = run_cli(["reconstruct", session, "--keypoints", det, "--out", det], capsys)
    assert code == 2 and str(det) in err


def test_check_cameras_reads_detect_output(two_step, tmp_path, capsys):
    _, session, det = two_step
    code, out, _ = run_cli(["check-cameras", session, "--trial", "tennis_01", "--keypoints", det, "--no-ablation",
                            "--no-progress", "--out", tmp_path / "rig"], capsys)
    assert code == 0 and "flagged: " in out
    lines = (tmp_path / "rig" / "camera_check.csv").read_text().splitlines()
    assert {line.split(",")[0] for line in lines[1:]} == {f"cam_{c:02d}" for c in range(1, 8)}


def test_qa_reads_detect_output(two_step, tmp_path, capsys):
    _, session, det = two_step
    code, out, _ = run_cli(["qa", session, "--keypoints", det, "--no-camera-check", "--out", tmp_path / "qa"], capsys)
    assert code == 0 and "Total" in out
    rows = (tmp_path / "qa" / "per_activity.csv").read_text().splitlines()
    total = rows[-1].split(",")
    assert total[0] == "Total" and 0 < float(total[3]) < 100           # mean error, mm
    assert sorted(p.name for p in (tmp_path / "qa" / "poses3d").iterdir()) == sorted(p.name for p in det.iterdir())
