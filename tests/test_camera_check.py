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
    # The demo's calibration sits 7-33 px from every camera's detections: cam_01, cam_03 and cam_04 are off by
    # 2-3 times the trials' detector noise (11-13 px), so the calibration fits this footage nowhere (issue 22).
    assert check.flagged == ("cam_01", "cam_03", "cam_04")
    assert check.misfit and not check.passed
    assert check.verdict.startswith("FAIL: the calibration does not fit this footage")
    assert "sportspose calibration refine" in check.verdict
    assert check.notes[0].startswith("the calibration does not fit this footage: 3 of 4 cameras")
    # rows and summary agree: a camera flagged in a trial is flagged in its pooled row, and only then
    rows = table[table["trial"] != ALL_TRIALS]
    for name in cams.names:
        in_trials = set(rows.loc[rows["camera"] == name, "flag"]) - {"ok"}
        pooled_flag = table.loc[(table["trial"] == ALL_TRIALS) & (table["camera"] == name), "flag"].item()
        assert (pooled_flag == "ok") == (not in_trials), name
    assert set(rows.loc[rows["camera"] == "cam_02", "flag"]) == {"ok"}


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


@pytest.mark.parametrize("frames", [120, 300])
def test_the_full_rig_of_the_ablation_is_the_default_reconstruction(frames):
    # The default cost: sigma and mm per px are the full rig's, so for the full rig the ablation is the
    # pipeline (before refinement) bit for bit: the candidates shared, the node cost, the batched paths
    # (other blocks of frames than the pipeline's) and the consensus rounds (resolve_chosen) included.
    t = _trials(DetectorErrors(), n=1, frames=frames)[0]
    *_, (k, rigs, joints) = rig_reconstructions(t.keypoints2d, RIG, fps=90.0)
    ref = reconstruct_trial(t.keypoints2d, RIG, fps=90.0, params=ReconstructionParams(refine=False))
    assert k == 7 and rigs.all()
    assert np.isfinite(ref.joints).any()
    assert np.array_equal(joints[:, 0], ref.joints, equal_nan=True)


def test_the_ablations_node_cost_of_a_rig_is_the_reconstructions():
    # node_cost_of_views over a rig's cameras is msac_node_cost with only those cameras active, bit for bit.
    from sportspose.pipeline.reconstruction.path_cost import msac_node_cost, node_cost_of_views, view_costs
    from sportspose.pipeline.reconstruction.reconstruct import focal_lengths, observations, path_noise
    from sportspose.pipeline.reconstruction.triangulation import candidate_generator, normal_terms

    t = _trials(DetectorErrors(), n=1, frames=40)[0]
    conf, seen, _, xy = observations(t.keypoints2d, RIG)
    P, focal = RIG.extrinsics, focal_lengths(RIG)
    gen = candidate_generator(len(RIG), min_size=2)
    cand = gen.solve(normal_terms(xy, conf, P), xy, seen, P, focal)
    params = ReconstructionParams()
    noise = path_noise(xy, conf, seen, RIG, params)
    views = view_costs(cand.points, cand.valid, xy, P, focal, noise, 3.7)
    rig = np.array([True, False, True, True, False, True, True])
    for active in (seen, seen & rig):
        expected = msac_node_cost(cand.points, cand.valid, xy, active, P, focal, noise, 3.7)
        got = np.where(cand.valid, node_cost_of_views(views, active, noise), 0.0)
        assert expected.dtype == got.dtype == np.float64
        assert np.array_equal(got, expected)
    # and the rig's cost is not the full rig's: a camera left out changes it
    assert not np.array_equal(msac_node_cost(cand.points, cand.valid, xy, seen & rig, P, focal, noise, 3.7),
                              msac_node_cost(cand.points, cand.valid, xy, seen, P, focal, noise, 3.7))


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


# -- issue 22: time offsets per trial, a rig that fits nowhere, rows and summary agreeing --------------------
@pytest.mark.parametrize("k", [2.0, 0.75])
def test_a_camera_out_of_time_is_flagged_out_of_sync_with_its_offset(real_profile_trials, k):
    from sportspose.qa.synth.camera_clock import camera_clock_keypoints
    trials = [(t.activity, camera_clock_keypoints(t, {"cam_06": k}), RIG) for t in real_profile_trials[:2]]
    check = check_trials(trials, fps=90.0)
    rows = check.cameras.set_index(["trial", "camera"])
    for name, _, _ in trials:
        assert rows.loc[(name, "cam_06"), "flag"] == "out_of_sync"
        assert abs(rows.loc[(name, "cam_06"), "frame_offset"] - k) < 0.15
        assert rows.loc[(name, "cam_06"), "frame_offset_se"] < 0.25
        others = rows.loc[name].drop("cam_06")
        assert set(others["flag"]) == {"ok"} and (others["frame_offset"].abs() < 0.5).all()
    assert check.out_of_sync == ("cam_06",) and check.flagged == ()
    assert rows.loc[(ALL_TRIALS, "cam_06"), "flag"] == "out_of_sync"
    assert not check.passed and "out of time: cam_06" in check.verdict
    assert any(n.startswith("camera cam_06: out of time by") for n in check.notes)


def test_applied_offsets_count_in_frame_offset_and_clear_the_flag(real_profile_trials):
    from sportspose.pipeline.reconstruction.time_offsets import shift_tracks
    from sportspose.qa.synth.camera_clock import camera_clock_keypoints
    t = real_profile_trials[0]
    applied = np.zeros(len(RIG))
    applied[5] = 2.0
    kp, _ = shift_tracks(camera_clock_keypoints(t, {"cam_06": 2.0}), applied)
    check = check_trials([(t.activity, kp, RIG)], fps=90.0, applied={t.activity: applied})
    row = check.cameras.set_index(["trial", "camera"]).loc[(t.activity, "cam_06")]
    assert row["flag"] == "ok" and row["frame_offset_applied"] == 2.0
    assert abs(row["frame_offset"] - 2.0) < 0.15


def test_a_still_trial_leaves_the_frame_offset_empty():
    t = synth_trial("static", seed=3, errors=DetectorErrors(), rig=RIG, n_frames=60)
    check = check_trials([("static", t.keypoints2d, RIG)], fps=90.0)
    assert check.cameras["frame_offset"].isna().all() and set(check.cameras["flag"]) == {"ok"}


def test_pose2sim_trials_raise_no_false_sync_alarm(real_check):
    _, check = real_check
    assert "out_of_sync" not in set(check.cameras["flag"])
    moving = check.cameras[check.cameras["trial"] != "static"]
    assert moving["frame_offset"].notna().all() and (moving["frame_offset"].abs() < 0.5).all()
    assert check.cameras.loc[check.cameras["trial"] == "static", "frame_offset"].isna().all()   # 12 still frames


def test_a_rig_whose_calibration_fits_no_camera_fails(real_profile_trials):
    # every camera panned by 1.5 degrees, one way or the other: none stands out against the others
    bad = RIG.replace_cameras([_turned(c, 1.5 if i % 2 else -1.5) for i, c in enumerate(RIG)])
    check = _check(real_profile_trials, bad)
    assert check.misfit and len(check.flagged) >= 4, check.cameras
    assert check.verdict.startswith("FAIL: the calibration does not fit this footage")
    assert "sportspose calibration refine" in check.notes[0]


def test_check_cameras_cli_rows_console_and_report_agree(tmp_path, capsys):
    from sportspose.qa.synth.camera_clock import camera_clock_keypoints
    t = _trials(DetectorErrors(), n=1, frames=100)[0]
    root = tmp_path / "s"
    RIG.to_toml(root / "calibration.toml") if root.mkdir() is None else None
    save_keypoints2d(root / "trials" / "t1" / "keypoints2d.npz", camera_clock_keypoints(t, {"cam_02": 2.0}),
                     RIG.names)
    (root / "session.toml").write_text('subject = "S01"\nfps = 90.0\ncalibration = "calibration.toml"\n\n'
                                       '[[trial]]\nname = "t1"\nkind = "capture"\nactivity = "tennis"\n'
                                       'keypoints2d = "trials/t1/keypoints2d.npz"\n')
    out = tmp_path / "out"
    assert main(["check-cameras", str(root), "--out", str(out), "--no-progress", "--no-ablation"]) == 0
    console = capsys.readouterr().out
    table = pd.read_csv(out / "camera_check.csv")
    assert list(table.columns[:9]) == ["camera", "trial", "points", "mean_px", "median_px", "p90_px", "flag",
                                       "frame_offset", "frame_offset_se"]
    flagged_rows = table.loc[table["flag"] != "ok", ["camera", "trial", "flag"]].values.tolist()
    assert flagged_rows == [["cam_02", "t1", "out_of_sync"], ["cam_02", "all", "out_of_sync"]]
    assert "out of sync: cam_02" in console and "verdict: FAIL: out of time: cam_02" in console
    html = (out / "report.html").read_text()
    assert '<div class="verdict fail">FAIL: out of time: cam_02' in html and "no camera flagged" not in html
    assert "Time offsets" in html
    # and set in session.toml, the offset is applied: nothing left to flag
    (root / "session.toml").write_text((root / "session.toml").read_text()
                                       + "camera_frame_offsets = { cam_02 = 2 }\n")
    assert main(["check-cameras", str(root), "--out", str(tmp_path / "out2"), "--no-progress", "--no-ablation"]) == 0
    console = capsys.readouterr().out
    table = pd.read_csv(tmp_path / "out2" / "camera_check.csv")
    assert set(table["flag"]) == {"ok"} and "verdict: PASS" in console
    row = table[(table["camera"] == "cam_02") & (table["trial"] == "t1")].iloc[0]
    assert abs(row["frame_offset"] - 2.0) < 0.15                  # the whole offset: applied + estimated
    assert '<div class="verdict pass">PASS' in (tmp_path / "out2" / "report.html").read_text()


def test_check_cameras_names_a_video_of_another_size(tmp_path, capsys):
    from sportspose.pipeline.detection.video import write_video
    t = _trials(DetectorErrors(), n=1, frames=40)[0]
    root = tmp_path / "s"
    RIG.to_toml(root / "calibration.toml") if root.mkdir() is None else None
    save_keypoints2d(root / "trials" / "t1" / "keypoints2d.npz", t.keypoints2d, RIG.names)
    (root / "session.toml").write_text('subject = "S01"\nfps = 90.0\ncalibration = "calibration.toml"\n\n'
                                       '[[trial]]\nname = "t1"\nkind = "capture"\nactivity = "tennis"\n'
                                       'keypoints2d = "trials/t1/keypoints2d.npz"\nvideos = "trials/t1/videos"\n')
    # cam_02's video is 1192 rows against the calibration's 1200: an encoder's padding, warned
    write_video(root / "trials" / "t1" / "videos" / "cam_02.avi", np.zeros((2, 1192, 1920, 3), np.uint8), fps=90)
    assert main(["check-cameras", str(root), "--out", str(tmp_path / "o"), "--no-progress", "--no-ablation"]) == 0
    out = capsys.readouterr().out
    assert "note: t1: camera cam_02:" in out and "is 1920 x 1192 px but the calibration's image is 1920 x 1200" in out
    write_video(root / "trials" / "t1" / "videos" / "cam_03.avi", np.zeros((2, 600, 960, 3), np.uint8), fps=90)
    assert main(["check-cameras", str(root), "--out", str(tmp_path / "o2"), "--no-progress", "--no-ablation"]) == 2
    err = capsys.readouterr().err
    assert "cam_03.avi is 960 x 600 px but the calibration's image is 1920 x 1200 px" in err
