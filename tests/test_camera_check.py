"""The rig check (each camera held out) and the camera ablation: synthetic rigs with a known bad camera,
the real 4-camera demo against an independent leave-one-out computation, the CLI and the QA report section."""
import cv2
import numpy as np
import pandas as pd
import pytest
from pose2sim_demo import FPS, TRIALS, calibration, keypoints

from sportspose.pipeline.camera.rotation import matrix_to_rodrigues, rodrigues_to_matrix
from sportspose.pipeline.io.arrays import save_keypoints2d
from sportspose.pipeline.reconstruction.reconstruct import ReconstructionParams, reconstruct_trial
from sportspose.protocols.errors import InputError
from sportspose.qa.cli import main
from sportspose.qa.synth import make_rig, synth_trial, write_session
from sportspose.qa.synth.detector import DetectorErrors
from sportspose.qa.validation.camera_ablation import ablation, rig_reconstructions
from sportspose.qa.validation.camera_check import ALL_TRIALS, check_trials

RIG = make_rig()


def _turned(cam, degrees):
    """The camera panned by ``degrees`` about its own y axis, its centre kept."""
    R = rodrigues_to_matrix(np.array([0.0, 1.0, 0.0]) * np.radians(degrees)) @ cam.R
    return cam.replace(rotation=matrix_to_rodrigues(R), translation=-R @ cam.center)


def _moved(cam, mm):
    """The camera moved ``mm`` along its own x axis (sideways), its orientation kept."""
    return cam.replace(translation=-cam.R @ (cam.center + mm * cam.R[0]))


def _trials(errors, n=3, frames=100):
    acts = (("tennis", 1), ("jump", 2), ("soccer", 3), ("volleyball", 4))[:n]
    return [synth_trial(a, seed=s, errors=errors, rig=RIG, n_frames=frames) for a, s in acts]


@pytest.fixture(scope="module")
def real_profile_trials():
    return _trials(DetectorErrors())


def _check(trials, rig):
    return check_trials([(t.activity, t.keypoints2d, rig) for t in trials], fps=90.0)


def test_a_camera_turned_by_one_degree_is_flagged_and_no_other(real_profile_trials):
    # The detector fitted to real detections (9 px offsets per camera and joint, 5 px jitter).
    bad = RIG.replace_cameras([_turned(c, 1.0) if i == 2 else c for i, c in enumerate(RIG)])
    check = _check(real_profile_trials, bad)
    assert check.flagged == ("cam_03",)
    pooled = check.cameras[check.cameras["trial"] == ALL_TRIALS].set_index("camera")
    assert pooled.loc["cam_03", "offset_px"] > 18.0                 # f tan(1 deg) = 21 px
    assert (pooled.drop("cam_03")["offset_px"] < 8.0).all()
    assert any("cam_03 flagged" in n for n in check.notes)


def test_the_unperturbed_rig_flags_nothing(real_profile_trials):
    check = _check(real_profile_trials, RIG)
    assert check.flagged == ()
    assert set(check.cameras["flag"]) == {"ok"}


def test_a_camera_moved_20_mm_is_flagged_and_no_other():
    # 20 mm sideways at 3.6 m is 7 px: flagged against a detector without per-joint offsets (the harsh
    # profile). With the real profile's 9 px offsets per joint it is within their noise with a few
    # trials (its offset is not significant): the check finds a degree, not a centimetre, there.
    bad = RIG.replace_cameras([_moved(c, 20.0) if i == 4 else c for i, c in enumerate(RIG)])
    check = _check(_trials(DetectorErrors.harsh(), n=2), bad)
    assert check.flagged == ("cam_05",)
    pooled = check.cameras[check.cameras["trial"] == ALL_TRIALS].set_index("camera")
    assert 5.0 < pooled.loc["cam_05", "offset_px"] < 9.0
    assert (pooled.drop("cam_05")["offset_px"] < 1.0).all()


@pytest.fixture(scope="module")
def real_check():
    cams = calibration()
    return cams, check_trials([(t, keypoints(t), cams) for t in TRIALS], fps=FPS)


def _independent_leave_one_out(kp, cams):
    """Per camera: residuals (F, 17, 2) of the reconstruction without it, projected by OpenCV."""
    out = []
    for c, cam in enumerate(cams):
        others = [i for i in range(len(cams)) if i != c]
        rec = reconstruct_trial(kp[:, others], cams.subset([cams.names[i] for i in others]), fps=FPS)
        pts = rec.joints.reshape(-1, 3)
        ok = np.isfinite(pts).all(axis=1)
        proj = np.full((pts.shape[0], 2), np.nan)
        proj[ok] = cv2.projectPoints(pts[ok], np.asarray(cam.rotation), np.asarray(cam.translation),
                                     np.asarray(cam.matrix), np.asarray(cam.distortion))[0].reshape(-1, 2)
        res = proj.reshape(kp.shape[0], 17, 2) - kp[:, c, :, :2]
        res[~(kp[:, c, :, 2] >= 0.5)] = np.nan
        out.append(res)
    return out


def test_real_trials_equal_an_independent_leave_one_out(real_check):
    cams, check = real_check
    table = check.cameras
    pooled = {c: [] for c in cams.names}
    for trial in TRIALS:
        for name, res in zip(cams.names, _independent_leave_one_out(keypoints(trial), cams)):
            err = np.linalg.norm(res, axis=-1)
            err = err[np.isfinite(err)]
            pooled[name].append(err)
            row = table[(table["trial"] == trial) & (table["camera"] == name)].iloc[0]
            assert row["points"] == err.size
            np.testing.assert_allclose([row["mean_px"], row["median_px"], row["p90_px"]],
                                       [err.mean(), np.median(err), np.quantile(err, 0.9)], rtol=1e-9)
    for name, errs in pooled.items():
        err = np.concatenate(errs)
        row = table[(table["trial"] == ALL_TRIALS) & (table["camera"] == name)].iloc[0]
        assert row["points"] == err.size
        np.testing.assert_allclose([row["mean_px"], row["median_px"]], [err.mean(), np.median(err)], rtol=1e-9)
    # The demo's calibration sits 7-33 px from every camera's detections: none stands out, all are noted.
    assert check.flagged == ()
    assert any("calibration as a whole" in n for n in check.notes)


def test_joint_table_pools_the_trials(real_check):
    _, check = real_check
    j = check.joints
    assert len(j) == 4 * 17 and set(j.columns) == {"camera", "joint", "points", "mean_px", "median_px"}
    per_cam = j.groupby("camera")["points"].sum()
    pooled = check.cameras[check.cameras["trial"] == ALL_TRIALS].set_index("camera")["points"]
    pd.testing.assert_series_equal(per_cam.sort_index(), pooled.sort_index(), check_names=False)
    # eyes and ears: never reported in the static trial and P1, partly in P2
    eye, hip = (j[j["joint"] == n]["points"].to_numpy() for n in ("left_eye", "left_hip"))
    assert (eye < hip).all()


def test_fewer_than_three_cameras_is_refused():
    t = _trials(DetectorErrors.off(), n=1, frames=30)[0]
    two = RIG.subset(["cam_01", "cam_02"])
    with pytest.raises(InputError, match=r"2 cameras \(cam_01, cam_02\) but the rig check needs at least 3"):
        check_trials([("t", t.keypoints2d[:, :2], two)], fps=90.0)


# ------------------------------------------------------------------------------------------- ablation

def test_a_rig_from_the_shared_candidates_is_that_rig_reconstructed():
    # Without a node cost (the paper's Eq. 1 path) nothing depends on the full rig: every rig of the
    # ablation must be exactly the pipeline run on those cameras alone (before refinement).
    t = _trials(DetectorErrors(), n=1, frames=90)[0]
    params = ReconstructionParams(path_cost="distance", refine=False)
    for _k, rigs, joints in rig_reconstructions(t.keypoints2d, RIG, fps=90.0, params=params):
        for r in (0, len(rigs) - 1):
            cams = np.flatnonzero(rigs[r])
            ref = reconstruct_trial(t.keypoints2d[:, cams], RIG.subset([RIG.names[i] for i in cams]), fps=90.0,
                                    params=params)
            np.testing.assert_allclose(joints[:, r], ref.joints, atol=1e-6, equal_nan=True)


def test_the_full_rig_of_the_ablation_is_the_default_reconstruction():
    # The default cost: sigma and mm per px are the full rig's, so for the full rig the ablation is the
    # pipeline (before refinement), the candidates shared, the batched paths and the consensus included.
    t = _trials(DetectorErrors(), n=1, frames=120)[0]
    *_, (k, rigs, joints) = rig_reconstructions(t.keypoints2d, RIG, fps=90.0)
    ref = reconstruct_trial(t.keypoints2d, RIG, fps=90.0, params=ReconstructionParams(refine=False))
    assert k == 7 and rigs.all()
    np.testing.assert_allclose(joints[:, 0], ref.joints, atol=1e-6, equal_nan=True)


def test_ablation_table_held_out_and_more_cameras_help(real_profile_trials):
    result = ablation([(t.activity, t.keypoints2d[:80], RIG) for t in real_profile_trials[:2]], fps=90.0)
    table = result.table
    assert result.metric == "heldout_px" and set(table["metric"]) == {"heldout_px"}
    assert sorted(set(table["cameras"])) == [2, 3, 4, 5, 6]              # 7: no camera left to judge by
    assert any("none is left to hold out" in n for n in result.notes)
    for k, group in table.groupby("cameras"):
        best, worst = (group[group["which"] == w].iloc[0] for w in ("best", "worst"))
        values = result.rigs[result.rigs["cameras"] == k]["value"]
        assert best["value"] == values.min() and worst["value"] == values.max()
        assert len(best["rig"].split("+")) == k
    assert len(result.rigs) == 21 + 35 + 35 + 21 + 7
    best = table[table["which"] == "best"].set_index("cameras")["value"]
    assert best.is_monotonic_decreasing                                  # more cameras, less error


# ------------------------------------------------------------------------------------------- CLI, QA

def test_check_cameras_cli(tmp_path, capsys):
    session = write_session(tmp_path / "s", seed=1, activities=("tennis",), n_frames=30)
    out = tmp_path / "out"
    before = sorted(p.read_bytes() for p in session.rglob("*") if p.is_file())
    assert main(["check-cameras", str(session), "--out", str(out), "--no-progress"]) == 0
    for name in ("camera_check.csv", "camera_check_joints.csv", "camera_ablation.csv", "camera_ablation.png",
                 "report.html"):
        assert (out / name).stat().st_size > 0
    table = pd.read_csv(out / "camera_check.csv")
    assert list(table.columns[:7]) == ["camera", "trial", "points", "mean_px", "median_px", "p90_px", "flag"]
    assert set(table["trial"]) == {"static_01", "rom_01", "tennis_01", "all"}
    html = (out / "report.html").read_text()
    assert html.count("<img") >= 3 and "flagged when its systematic offset" in html
    assert "flagged: none" in capsys.readouterr().out
    assert sorted(p.read_bytes() for p in session.rglob("*") if p.is_file()) == before


def test_check_cameras_cli_with_two_cameras_exits_2(tmp_path, capsys):
    t = _trials(DetectorErrors.off(), n=1, frames=30)[0]
    root = tmp_path / "s"
    RIG.subset(["cam_01", "cam_02"]).to_toml(root / "calibration.toml")
    save_keypoints2d(root / "trials" / "t1" / "keypoints2d.npz", t.keypoints2d[:, :2], ("cam_01", "cam_02"))
    (root / "session.toml").write_text('subject = "S01"\nfps = 90.0\ncalibration = "calibration.toml"\n\n'
                                       '[[trial]]\nname = "t1"\nkind = "capture"\nactivity = "jump"\n'
                                       'keypoints2d = "trials/t1/keypoints2d.npz"\n')
    assert main(["check-cameras", str(root), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "needs at least 3" in err and "Traceback" not in err


def test_qa_adds_the_section_and_judges_the_ablation_by_the_markers(tmp_path):
    from sportspose.qa.validation.workbench import run_qa
    session = write_session(tmp_path / "s", seed=2, activities=("jump",), n_frames=40)
    result = run_qa(session, tmp_path / "qa", progress=False)
    assert result.camera_check is not None and result.camera_ablation is not None
    table = pd.read_csv(tmp_path / "qa" / "camera_ablation.csv")
    assert set(table["metric"]) == {"total_mean_error_mm"} and sorted(set(table["cameras"])) == list(range(2, 8))
    full = table[table["cameras"] == 7]["value"].iloc[0]
    total = float(result.per_activity[result.per_activity["activity"] == "Total"]["mean_error_mm"].iloc[0])
    assert abs(full - total) < 1.5            # the 7-camera rig is the QA's reconstruction but for refinement
    html = (tmp_path / "qa" / "report.html").read_text()
    assert "Cameras: held-out check and ablation" in html and "Camera ablation" in html
    skipped = run_qa(session, tmp_path / "qa2", progress=False, camera_check=False)
    assert skipped.camera_check is None and not (tmp_path / "qa2" / "camera_check.csv").exists()


def test_check_cameras_output_never_holds_or_replaces_the_inputs(tmp_path, capsys):
    # The rules of every command (protocols.files.check_output_dir): an --out holding the session's
    # files is refused before anything is written.
    session = write_session(tmp_path / "s", seed=1, activities=("tennis",), n_frames=20)
    before = sorted(p.name for p in tmp_path.rglob("*"))
    assert main(["check-cameras", str(session), "--out", str(tmp_path), "--no-progress"]) == 2
    assert "holds the input" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.rglob("*")) == before
    assert main(["check-cameras", str(session), "--out", str(tmp_path / "o"), "--min-confidence", "1.5"]) == 2
    assert "out of range" in capsys.readouterr().err
