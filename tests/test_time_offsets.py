"""Cameras out of time: offsets recorded (calibration.toml, session.toml), applied to the 2D tracks by every
reader, and estimated per trial from the 2D (synthetic trials with known clocks, the real caliscope rig)."""
import json
from pathlib import Path

import numpy as np
import pytest

from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.io.arrays import load_poses3d, save_keypoints2d
from sportspose.pipeline.reconstruction.reconstruct import reconstruct_session, reconstruct_trial
from sportspose.pipeline.reconstruction.sync_estimate import estimate_trial_offsets, heldout_offsets
from sportspose.pipeline.reconstruction.time_offsets import (
    apply_offsets,
    estimate_time_offset,
    shift_tracks,
    trial_offsets,
)
from sportspose.protocols.errors import InputError
from sportspose.protocols.session import load_session
from sportspose.qa.cli import main
from sportspose.qa.synth import make_rig, synth_trial
from sportspose.qa.synth.camera_clock import camera_clock_keypoints
from sportspose.qa.synth.detector import DetectorErrors

RIG = make_rig()


# -- shift_tracks ----------------------------------------------------------
def test_whole_offsets_are_slices_and_count_the_frames_that_leave():
    rng = np.random.default_rng(0)
    kp = rng.normal(size=(20, 3, 17, 3))
    kp[4, 2, 5] = np.nan
    out, lost = shift_tracks(kp, [0, 2, -3])
    np.testing.assert_array_equal(out[:, 0], kp[:, 0])
    np.testing.assert_array_equal(out[:18, 1], kp[2:, 1])          # camera frame i + 2 is frame i
    assert np.isnan(out[18:, 1]).all()
    np.testing.assert_array_equal(out[3:, 2], kp[:17, 2])
    assert np.isnan(out[:3, 2]).all()
    assert np.isnan(out[7, 2, 5]).all() and np.isfinite(out[7, 2, 4]).all()   # a missing point stays missing
    assert lost.tolist() == [0, 2, 3]


def test_fractional_offsets_interpolate_each_track_in_time():
    rng = np.random.default_rng(1)
    kp = rng.normal(size=(30, 2, 4, 2)).cumsum(axis=0)
    out, lost = shift_tracks(kp, [0.25, -1.5])
    t = np.arange(30.0)
    for c, k in enumerate((0.25, -1.5)):
        for j in range(4):
            for a in range(2):
                expect = np.interp(t + k, t, kp[:, c, j, a], left=np.nan, right=np.nan)
                np.testing.assert_allclose(out[:, c, j, a], expect, atol=1e-12)
    assert lost.tolist() == [1, 2]
    kp[10, 0, 1] = np.nan                                   # a gap spoils both frames interpolated from it
    out, _ = shift_tracks(kp, [0.25, 0.0])
    assert np.isnan(out[9, 0, 1]).all() and np.isnan(out[10, 0, 1]).all() and np.isfinite(out[11, 0, 1]).all()


def test_bad_offsets_are_refused():
    kp = np.zeros((10, 3, 17, 3))
    with pytest.raises(InputError, match="offsets has 2 values but keypoints of shape"):
        shift_tracks(kp, [0, 1])
    with pytest.raises(InputError, match="non-finite"):
        shift_tracks(kp, [0, np.nan, 0])
    with pytest.raises(InputError, match=r"cam_b \(\+12 frames\) leave no frame of the recording of 10 frames"):
        apply_offsets(kp, ["cam_a", "cam_b", "cam_c"], [0, 12, 0], "session.toml")


def test_the_trial_table_wins_as_a_whole_and_must_name_calibration_cameras():
    names = ["a", "b", "c"]
    k, origin = trial_offsets(names, None, {"b": 1})
    assert k.tolist() == [0, 1, 0] and origin == "calibration.toml"
    k, origin = trial_offsets(names, {"c": 2.5}, {"b": 1})
    assert k.tolist() == [0, 0, 2.5] and origin == "session.toml"
    assert trial_offsets(names, {}, {"b": 1})[1] == "none"
    with pytest.raises(InputError, match="camera_frame_offsets names cameras zz, which the calibration lacks"):
        trial_offsets(names, {"zz": 1}, {})


# -- the files -------------------------------------------------------------
def test_calibration_toml_frame_offsets_round_trip_and_refusals(tmp_path):
    meta = {"adjusted": True, "frame_offsets": {"cam_02": 1, "cam_05": -2}}
    path = tmp_path / "calibration.toml"
    CameraGroup(RIG.cameras, meta).to_toml(path)
    assert "frame_offsets = {cam_02 = 1, cam_05 = -2}" in path.read_text()
    back = CameraGroup.from_toml(path)
    assert back.frame_offsets == {"cam_02": 1.0, "cam_05": -2.0}
    assert back.subset(["cam_05", "cam_01"]).frame_offsets == {"cam_05": -2.0}
    sub = tmp_path / "sub.toml"
    back.subset(["cam_05", "cam_01"]).to_toml(sub)                  # a subset writes only its own cameras' offsets
    assert CameraGroup.from_toml(sub).frame_offsets == {"cam_05": -2.0}
    back.subset(["cam_01"]).to_toml(sub)
    assert "frame_offsets" not in CameraGroup.from_toml(sub).metadata
    text = path.read_text()
    for bad, message in (("{cam_99 = 1}", "names cameras cam_99, which the calibration lacks"),
                         ("{cam_02 = nan}", "metadata.frame_offsets.cam_02' is nan but expected a finite number"),
                         ("{cam_02 = 1e9}", "metadata.frame_offsets.cam_02' is 1e\\+09 but expected"),
                         ('{cam_02 = "1"}', "expected a number"), ("3", "expected a table")):
        p = tmp_path / "bad.toml"
        p.write_text(text.replace("{cam_02 = 1, cam_05 = -2}", bad))
        with pytest.raises(InputError, match=message):
            CameraGroup.from_toml(p)


def _session(tmp_path, kp, rig, offsets_line="", calibration_meta=None, fps=90.0):
    CameraGroup(rig.cameras, calibration_meta or {"adjusted": False}).to_toml(tmp_path / "calibration.toml")
    (tmp_path / "trials").mkdir(exist_ok=True)
    save_keypoints2d(tmp_path / "trials" / "t.npz", kp, rig.names, fps=fps)
    (tmp_path / "session.toml").write_text(
        f'subject = "S"\nfps = {fps}\ncalibration = "calibration.toml"\n[[trial]]\nname = "tennis_01"\n'
        f'kind = "capture"\nkeypoints2d = "trials/t.npz"\n{offsets_line}\n')
    return tmp_path


def test_session_toml_offsets_are_read_and_checked(tmp_path):
    kp = np.full((12, len(RIG), 17, 3), np.nan)
    s = load_session(_session(tmp_path, kp, RIG, "camera_frame_offsets = { cam_05 = 2.0, cam_02 = -0.5 }"))
    assert s.trials[0].camera_frame_offsets == (("cam_05", 2.0), ("cam_02", -0.5))
    for line, message in (("camera_frame_offsets = { cam_05 = inf }", "cam_05' is inf but expected a finite"),
                          ("camera_frame_offsets = 2", "expected a table"),
                          ('camera_frame_offsets = { "../x" = 1 }', "plain name")):
        _session(tmp_path, kp, RIG, line)
        with pytest.raises(InputError, match=message):
            load_session(tmp_path)


def test_cli_refuses_offsets_for_a_camera_the_calibration_lacks(tmp_path, capsys):
    trial = synth_trial("tennis", seed=3, rig=RIG, n_frames=40)
    root = _session(tmp_path / "s", trial.keypoints2d, RIG, "camera_frame_offsets = { cam_42 = 1 }") \
        if (tmp_path / "s").mkdir() is None else None
    assert main(["reconstruct", str(root), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "camera_frame_offsets names cameras cam_42, which the calibration lacks" in err
    assert "Traceback" not in err


# -- applied by reconstruct ------------------------------------------------
@pytest.fixture(scope="module")
def late_trial():
    """A tennis serve in which cam_03 runs 2 frames and cam_05 half a frame ahead (known truth)."""
    trial = synth_trial("tennis", seed=1, rig=RIG, n_frames=150)
    return trial, camera_clock_keypoints(trial, {"cam_03": 2.0, "cam_05": 0.5})


def _error_mm(joints, truth):
    e = np.linalg.norm(joints - truth, axis=-1)
    return float(np.nanmean(e))


def test_applied_offsets_recover_the_truth_better(tmp_path):
    # 2 px jitter without per-joint offsets: what the clocks cost stands out of the detector's own error
    trial = synth_trial("tennis", seed=1, rig=RIG, n_frames=150, errors=DetectorErrors.harsh())
    kp = camera_clock_keypoints(trial, {"cam_03": 2.0, "cam_05": 0.5})
    root = _session(tmp_path, kp, RIG, "camera_frame_offsets = { cam_03 = 2, cam_05 = 0.5 }")
    findings = []
    synced = reconstruct_session(root, tmp_path.with_name(tmp_path.name + "-on"), progress=False, log=findings.append)["tennis_01"]
    plain = reconstruct_session(root, tmp_path.with_name(tmp_path.name + "-off"), progress=False, sync="off")["tennis_01"]
    on, off = load_poses3d(synced), load_poses3d(plain)
    # the frames every camera still sees (cam_03 loses its last 2, cam_05 its last one)
    inner = slice(2, -3)
    e_on = _error_mm(on.joints[inner], trial.keypoints3d[inner])
    e_off = _error_mm(off.joints[inner], trial.keypoints3d[inner])
    assert e_on < 0.9 * e_off, (e_on, e_off)
    assert on.extras["frame_offsets"].tolist() == [0, 0, 2, 0, 0.5, 0, 0]
    assert str(on.extras["frame_offsets_source"]) == "session.toml"
    assert json.loads(str(on.extras["params"]))["frame_offsets"]["cam_03"] == 2.0
    assert off.extras["frame_offsets"].tolist() == [0.0] * 7
    line = next(f for f in findings if "time offsets" in f)
    assert "cam_03 +2, cam_05 +0.5" in line and "cam_03 2, cam_05 1" in line     # frames that left, counted


def test_the_calibrations_offsets_apply_when_the_trial_gives_none(tmp_path, late_trial):
    trial, _ = late_trial
    kp = camera_clock_keypoints(trial, {"cam_03": 2.0})
    root = _session(tmp_path, kp, RIG, calibration_meta={"adjusted": True, "frame_offsets": {"cam_03": 2}})
    rec = load_poses3d(reconstruct_session(root, tmp_path.with_name(tmp_path.name + "-o"), progress=False)["tennis_01"])
    assert rec.extras["frame_offsets"].tolist() == [0, 0, 2, 0, 0, 0, 0]
    assert str(rec.extras["frame_offsets_source"]) == "calibration.toml"


# -- estimated -------------------------------------------------------------
@pytest.mark.parametrize("k", [2.0, -1.0, 0.5, -0.3])
def test_one_cameras_offset_is_estimated_sub_frame(k):
    trial = synth_trial("jump", seed=2, rig=RIG, n_frames=120)
    kp = camera_clock_keypoints(trial, {"cam_04": k})
    others = [i for i in range(len(RIG)) if i != 3]
    rec = reconstruct_trial(kp[:, others], RIG.subset([RIG.names[i] for i in others]), fps=90.0)
    cam = RIG[3]
    det = np.where((kp[:, 3, :, 2] >= 0.5)[..., None], kp[:, 3, :, :2], np.nan)
    est = estimate_time_offset(cam.project(rec.joints), det)
    assert abs(est.offset - k) < max(0.1, 4 * est.se), (est.offset, est.se)
    assert est.se < 0.1
    assert est.significant() == (abs(k) >= 0.5)


def test_a_still_subject_cannot_tell_the_offset():
    trial = synth_trial("static", seed=2, rig=RIG, n_frames=60)
    est = heldout_offsets(trial.keypoints2d, RIG, fps=90.0)
    assert all(not e.known for e in est)
    assert all(np.isnan(e.offset) for e in est)


def test_auto_sync_finds_and_applies_both_cameras(tmp_path, late_trial):
    trial, kp = late_trial
    offsets, estimates = estimate_trial_offsets(kp, RIG, np.zeros(len(RIG)), fps=90.0)
    np.testing.assert_allclose(offsets[[2, 4]], [2.0, 0.5], atol=0.15)
    assert np.abs(np.delete(offsets, [2, 4])).max() == 0
    root = _session(tmp_path, kp, RIG)
    rec = load_poses3d(reconstruct_session(root, tmp_path.with_name(tmp_path.name + "-o"), progress=False, sync="auto")["tennis_01"])
    assert str(rec.extras["frame_offsets_source"]) == "estimated"
    np.testing.assert_allclose(rec.extras["frame_offsets"][[2, 4]], [2.0, 0.5], atol=0.15)
    assert json.loads(str(rec.extras["params"]))["sync"] == "auto"


# -- the real caliscope rig: cam_1 runs one frame ahead ----------------------
CALISCOPE = Path(__file__).parent / "data" / "caliscope_charuco"


@pytest.fixture(scope="module")
def caliscope_rig():
    from sportspose.pipeline.calibration.board_detection import BoardObservations
    from sportspose.pipeline.calibration.rig import calibrate_rig
    from sportspose.protocols.board import load_board

    board = load_board(CALISCOPE / "BOARD.toml")
    with np.load(CALISCOPE / "corners_sportspose.npz", allow_pickle=False) as z:
        points, names = z["points"], tuple(str(n) for n in z["names"])
    obs = BoardObservations(names, ((1280.0, 720.0),) * len(names), points, np.arange(points.shape[1]))
    return calibrate_rig(obs, board), board, points


def _board_scores(cams, board, corners):
    """Median |corner-pair distance - the board's| (mm) and median held-out-camera error (px, OpenCV projection).

    corners : (n_frames, n_cams, n_points, 2), on the common clock.
    """
    import cv2

    X = cams.triangulate(np.swapaxes(corners, 1, 2))                      # (frames, points, 3)
    truth = np.linalg.norm(board.points_3d[:, None] - board.points_3d[None], axis=-1)
    i, j = np.triu_indices(board.n_points, 1)
    d = np.linalg.norm(X[:, i] - X[:, j], axis=-1) - truth[i, j]
    geometry = float(np.nanmedian(np.abs(d)))
    held = []
    for c, cam in enumerate(cams):
        others = [k for k in range(len(cams)) if k != c]
        Y = cams.subset([cams.names[k] for k in others]).triangulate(np.swapaxes(corners[:, others], 1, 2))
        ok = np.isfinite(Y).all(axis=-1) & np.isfinite(corners[:, c]).all(axis=-1)
        proj = cv2.projectPoints(Y[ok], np.asarray(cam.rotation), np.asarray(cam.translation),
                                 np.asarray(cam.matrix), np.asarray(cam.distortion))[0].reshape(-1, 2)
        held.append(np.linalg.norm(proj - corners[:, c][ok], axis=-1))
    return geometry, float(np.median(np.concatenate(held)))


def test_caliscope_offset_is_written_and_improves_the_board_scores(caliscope_rig, tmp_path):
    result, board, points = caliscope_rig
    path = tmp_path / "calibration.toml"
    result.cameras.to_toml(path)
    cams = CameraGroup.from_toml(path)
    assert cams.frame_offsets == {"cam_1": 1.0}                       # camera frame i + 1 shows the others' frame i
    corners = np.moveaxis(points, 0, 1)                               # (frames, cams, points, 2)
    offsets, origin = trial_offsets(cams.names, None, cams.frame_offsets)
    assert origin == "calibration.toml"
    synced, lost = shift_tracks(corners, offsets)
    assert lost.tolist() == [0, 1, 0, 0]
    geo_on, held_on = _board_scores(cams, board, synced)
    geo_off, held_off = _board_scores(cams, board, corners)
    # issue 22 measured 0.66 -> 0.29 mm and 4.54 -> 1.13 px
    assert geo_on < 0.6 * geo_off and held_on < 0.5 * held_off, (geo_on, geo_off, held_on, held_off)
    assert geo_on < 0.35 and held_on < 1.3 and geo_off > 0.6 and held_off > 4.0   # here 0.30 / 0.67 mm, 1.13 / 4.54 px


# -- qa applies them too ---------------------------------------------------------
def test_qa_applies_the_sessions_offsets_to_its_reconstruction_and_rig_check(tmp_path):
    from sportspose.pipeline.io.arrays import load_keypoints2d
    from sportspose.qa.synth import write_session
    from sportspose.qa.validation.workbench import run_qa

    root = write_session(tmp_path / "s", seed=2, activities=("jump",), n_frames=60)
    path = root / "trials" / "jump_01" / "keypoints2d.npz"
    kp = load_keypoints2d(path)
    c = kp.cameras.index("cam_04")
    late, _ = shift_tracks(kp.keypoints, np.where(np.arange(len(kp.cameras)) == c, -2.0, 0.0))  # frame i+2 shows i
    save_keypoints2d(path, late, kp.cameras, fps=kp.fps)
    text = (root / "session.toml").read_text()
    (root / "session.toml").write_text(text.replace('keypoints2d = "trials/jump_01/keypoints2d.npz"',
                                                    'keypoints2d = "trials/jump_01/keypoints2d.npz"\n'
                                                    "camera_frame_offsets = { cam_04 = 2 }"))
    result = run_qa(root, tmp_path / "qa", progress=False, poses3d_dir=tmp_path / "p3d")
    rows = result.camera_check.cameras.set_index(["trial", "camera"])
    assert rows.loc[("jump_01", "cam_04"), "flag"] == "ok"
    assert abs(rows.loc[("jump_01", "cam_04"), "frame_offset"] - 2.0) < 0.2
    assert rows.loc[("jump_01", "cam_04"), "frame_offset_applied"] == 2.0
    assert any("jump_01: camera time offsets from session.toml applied" in n for n in result.camera_check.notes)
    rec = load_poses3d(tmp_path / "p3d" / "jump_01" / "poses3d.npz")
    assert rec.extras["frame_offsets"][c] == 2.0


def test_auto_sync_applies_nothing_to_the_real_pose2sim_trials():
    from pose2sim_demo import FPS, calibration, keypoints
    cams = calibration()
    for trial in ("static", "P1", "P2"):
        offsets, estimates = estimate_trial_offsets(keypoints(trial), cams, np.zeros(len(cams)), fps=FPS)
        assert offsets.tolist() == [0.0] * len(cams), (trial, offsets)
        known = [e for e in estimates if e.known]
        assert (trial == "static") == (not known)                      # 12 still frames tell nothing
        assert all(abs(e.offset) < 0.3 for e in known)
