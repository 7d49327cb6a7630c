"""QA of a session reconstructed elsewhere: poses3d for every trial and no calibration.toml (FORMATS.md:
``calibration`` is optional then). The camera-dependent parts say they were skipped; the scores are those
of the same session with its calibration."""
import re

import pytest
from test_qa import make_scene_session, synth_session_with_poses

from sportspose.protocols.errors import InputError
from sportspose.protocols.session import load_session
from sportspose.qa.cli import main


def _drop_calibration(root):
    text = (root / "session.toml").read_text()
    assert 'calibration = "calibration.toml"\n' in text
    (root / "session.toml").write_text(text.replace('calibration = "calibration.toml"\n', ""))
    (root / "calibration.toml").unlink()


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    base = tmp_path_factory.mktemp("nocal")
    with_cal, _ = make_scene_session(base / "with", n_frames=120)
    without, _ = make_scene_session(base / "without", n_frames=120)
    _drop_calibration(without)
    return with_cal, without


def test_session_without_calibration_loads_when_every_trial_gives_poses3d(sessions):
    session = load_session(sessions[1])
    assert session.calibration is None and all(t.poses3d is not None for t in session.trials)
    with pytest.raises(InputError, match=r"the rig check needs the cameras' calibration, but session.toml gives "
                                         r"no 'calibration'"):
        session.require_calibration("the rig check")


def test_session_without_calibration_and_a_trial_to_reconstruct_is_refused(tmp_path):
    root, _ = make_scene_session(tmp_path / "s", n_frames=60)
    _drop_calibration(root)
    text = (root / "session.toml").read_text()
    # jump_01 now has keypoints2d instead of poses3d: it would need the cameras.
    text = text.replace('poses3d = "trials/jump_01/poses3d.npz"', 'keypoints2d = "trials/jump_01/keypoints2d.npz"')
    (root / "session.toml").write_text(text)
    with pytest.raises(InputError, match=r"session.toml: missing key 'calibration': it may be left out only when "
                                         r"every trial gives poses3d, and jump_01 give none"):
        load_session(root)


def test_qa_without_calibration_scores_the_same_and_says_what_was_skipped(sessions, tmp_path, capsys):
    with_cal, without = sessions
    assert main(["qa", str(with_cal), "--out", str(tmp_path / "a")]) == 0
    out_a = capsys.readouterr().out
    assert main(["qa", str(without), "--out", str(tmp_path / "b")]) == 0
    out_b = capsys.readouterr().out
    for name in ("per_activity.csv", "per_joint.csv", "protocol_fit.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    assert "skipped" not in out_a
    lines = [line for line in out_b.splitlines() if line.startswith("note: skipped: ")]
    assert len(lines) == 2
    assert lines[0].startswith("note: skipped: reconstruction: session.toml gives no calibration")
    assert lines[1].startswith("note: skipped: camera check: session.toml gives no calibration")
    assert "camera check not run" not in out_b          # said once, as skipped
    assert not (tmp_path / "b" / "camera_check.csv").exists()
    html = (tmp_path / "b" / "report.html").read_text()
    assert len(re.findall(r"<li>skipped: (reconstruction|camera check): session.toml gives no calibration", html)) == 2
    assert "skipped:" not in (tmp_path / "a" / "report.html").read_text()


@pytest.fixture(scope="module")
def with_keypoints(tmp_path_factory):
    """The synthetic lab with poses3d and keypoints2d for every trial, and no calibration."""
    root, _ = synth_session_with_poses(tmp_path_factory.mktemp("nocal_kp") / "s", n_frames=40)
    _drop_calibration(root)
    return root


@pytest.mark.parametrize("command, what", [("reconstruct", "reconstructing trials from keypoints2d"),
                                           ("check-cameras", "the rig check")])
def test_camera_commands_without_calibration_exit_2(command, what, with_keypoints, tmp_path, capsys):
    assert main([command, str(with_keypoints), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"{what} needs the cameras' calibration, but session.toml gives no 'calibration'" in err


def test_qa_without_calibration_skips_the_camera_check_even_with_keypoints(with_keypoints, tmp_path, capsys):
    assert main(["qa", str(with_keypoints), "--out", str(tmp_path / "q")]) == 0
    out = capsys.readouterr().out
    assert "note: skipped: camera check: session.toml gives no calibration" in out
    assert not (tmp_path / "q" / "camera_check.csv").exists()
