"""End-to-end QA on sessions with known truth.

``make_scene_session`` writes a small lab session of rigid segments: every
joint and the markers of its default triplet ride on one segment, so the
joint-protocol mapping (paper Eq. 3) is exact and known. Markerless results
are the true joints plus known noise, given as poses3d so no reconstruction
is involved.
"""
import csv
import shutil
import textwrap

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sportspose.pipeline.io.arrays import save_poses3d
from sportspose.protocols.errors import InputError
from sportspose.protocols.markerset import default_markerset
from sportspose.protocols.skeleton import JOINT_NAMES
from sportspose.qa.cli import main
from sportspose.qa.synth import make_rig
from sportspose.qa.validation.metrics import procrustes_align
from sportspose.qa.validation.protocol_fit import local_frames
from sportspose.qa.validation.workbench import run_qa

FPS = 90.0

# Segment of every joint, and the markers on each segment (default marker set).
SEGMENTS = {
    "head": (["HATF", "HATL", "HATR"], ["nose", "left_eye", "right_eye", "left_ear", "right_ear"]),
    "trunk": (["C7", "CLAV", "STRN", "LSHO", "RSHO"], ["left_shoulder", "right_shoulder"]),
    "pelvis": (["LASI", "RASI", "LPSI", "RPSI"], ["left_hip", "right_hip"]),
    "l_upper": (["LUPA", "LELB", "LELM"], ["left_elbow"]),
    "r_upper": (["RUPA", "RELB", "RELM"], ["right_elbow"]),
    "l_fore": (["LFRA", "LWRA", "LWRB"], ["left_wrist"]),
    "r_fore": (["RFRA", "RWRA", "RWRB"], ["right_wrist"]),
    "l_thigh": (["LTHI", "LKNE", "LKNM"], ["left_knee"]),
    "r_thigh": (["RTHI", "RKNE", "RKNM"], ["right_knee"]),
    "l_shank": (["LTIB", "LANK", "LMED"], ["left_ankle"]),
    "r_shank": (["RTIB", "RANK", "RMED"], ["right_ankle"]),
    "l_foot": (["LHEE", "LTOE"], []),
    "r_foot": (["RHEE", "RTOE"], []),
}
LABELS = tuple(m for markers, _ in SEGMENTS.values() for m in markers)


def write_c3d(path, positions, labels, *, rate=FPS, units="mm"):
    """Write markers (n_frames, n_markers, 3) in ``units`` (NaN gaps) with ezc3d."""
    import ezc3d

    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [float(rate)]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = tuple(labels)
    c3d["parameters"]["POINT"]["UNITS"]["value"] = [units]
    data = np.ones((4, len(labels), positions.shape[0]))
    data[:3] = np.moveaxis(positions, 0, -1).transpose(1, 0, 2)
    c3d["data"]["points"] = data
    c3d.write(str(path))


def scene(seed, n_frames, motion_seed):
    """Markers (n_frames, M, 3) and joints (n_frames, 17, 3), mm, of rigid moving segments.

    The body (segment geometry) comes from ``seed``, the motion from ``motion_seed``.
    """
    body = np.random.default_rng(seed)
    motion = np.random.default_rng(10_000 + motion_seed)
    t = np.arange(n_frames) / FPS
    markers = np.zeros((n_frames, len(LABELS), 3))
    joints = np.zeros((n_frames, 17, 3))
    for mlabels, jnames in SEGMENTS.values():
        centre = np.array([0.0, 0.0, 1000.0]) + body.normal(0, 300, 3)
        local_m = body.normal(0, 60, (len(mlabels), 3))
        local_j = body.normal(0, 40, (len(jnames), 3))
        base = Rotation.from_rotvec(body.normal(0, 1, 3))
        axis = motion.normal(size=3)
        axis /= np.linalg.norm(axis)
        freq, phase = motion.uniform(0.3, 1.2), motion.uniform(0, 2 * np.pi)
        angle = 1.2 * np.sin(2 * np.pi * freq * t + phase)
        R = (Rotation.from_rotvec(angle[:, None] * axis) * base).as_matrix()
        shift = centre + 200 * np.sin(2 * np.pi * 0.4 * t[:, None] + motion.uniform(0, 6, 3))
        cols = [LABELS.index(m) for m in mlabels]
        markers[:, cols] = np.einsum("fij,mj->fmi", R, local_m) + shift[:, None]
        if jnames:
            idx = [JOINT_NAMES.index(j) for j in jnames]
            joints[:, idx] = np.einsum("fij,mj->fmi", R, local_j) + shift[:, None]
    return markers, joints


def true_weights(markers, joints):
    """Generator mapping w (17, 3) for the default triplets, from frame 0 (exact for rigid segments)."""
    ms = default_markerset()
    w = np.zeros((17, 3))
    for j, name in enumerate(JOINT_NAMES):
        m = [markers[0, LABELS.index(x)] for x in ms.triplets[name]]
        A = local_frames(*m)
        w[j] = np.linalg.solve(A, joints[0, j] - m[0])
    return w


def make_scene_session(root, *, activities=("jump", "tennis"), reps=1, n_frames=160, offset=3,
                       noise=(1.0, 8.0), bias_mm=(0.0, 0.0, 0.0), marker_rate=FPS, gap_fraction=0.05,
                       markerset=True, seed=0, frames_by_activity=None, eval_noise_by_activity=None):
    """Write a session folder with known truth; returns (root, truth dict).

    ``reps`` (trials per activity), ``frames_by_activity`` and
    ``eval_noise_by_activity`` may differ per activity (dicts), for unequal activities.
    """
    reps_of = reps if isinstance(reps, dict) else dict.fromkeys(activities, reps)
    frames_of = dict.fromkeys(activities, n_frames) | dict(frames_by_activity or {})
    sigma_of = dict.fromkeys(activities, noise[1]) | dict(eval_noise_by_activity or {})
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed + 1000)
    make_rig(seed=0).to_toml(root / "calibration.toml")
    truth, lines = {}, [f'subject = "T1"\nfps = {FPS}\ncalibration = "calibration.toml"']
    if markerset:
        shutil.copy(default_markerset().source, root / "markerset.toml")
        lines.append('markerset = "markerset.toml"')
    trials = [("static_01", "calibration", "static"), ("rom_01", "calibration", "range_of_motion")]
    trials += [(f"{a}_{r + 1:02d}", "evaluation", a) for a in activities for r in range(reps_of[a])]
    for i, (name, kind, activity) in enumerate(trials):
        d = root / "trials" / name
        d.mkdir(parents=True)
        n_trial = frames_of[activity] if kind == "evaluation" else n_frames
        n_marker_frames = n_trial + offset + 5
        markers, joints = scene(seed, n_marker_frames, i)  # one body, a new motion per trial
        sl = slice(offset, offset + n_trial)
        sigma = noise[0] if kind == "calibration" else sigma_of[activity]
        pred = joints[sl] + rng.normal(0, sigma, (n_trial, 17, 3)) + np.asarray(bias_mm)
        if kind == "evaluation":
            pred[rng.random((n_trial, 17)) < 0.02] = np.nan  # markerless misses
        gapped = markers.copy()
        gapped[rng.random(markers.shape[:2]) < gap_fraction] = np.nan
        if marker_rate != FPS:
            from sportspose.qa.validation.sync import resample
            gapped = resample(gapped, FPS, marker_rate)
        write_c3d(d / "markers.c3d", gapped, LABELS, rate=marker_rate)
        save_poses3d(d / "poses3d.npz", pred, fps=FPS)
        truth[name] = {"joints": joints[sl], "pred": pred, "markers": gapped, "activity": activity, "kind": kind}
        lines.append(textwrap.dedent(f"""\
            [[trial]]
            name = "{name}"
            kind = "{kind}"
            activity = "{activity}"
            poses3d = "trials/{name}/poses3d.npz"
            markers = "trials/{name}/markers.c3d"
            marker_frame_offset = {offset}"""))
    (root / "session.toml").write_text("\n\n".join(lines) + "\n")
    truth["weights"] = true_weights(*scene(seed, 2, 0))
    return root, truth




# ----------------------------------------------------------------------------- helpers

def _hashes(root):
    import hashlib
    return {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*")) if p.is_file()}


def _read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def synth_session_with_poses(root, *, noise=3.0, n_frames=120, seed=0):
    """The synthetic lab's session plus poses3d = true COCO keypoints + known noise."""
    from sportspose.qa.synth import write_session

    write_session(root, seed=seed, activities=("jump", "tennis"), n_frames=n_frames)
    truth = np.load(root / "ground_truth.npz", allow_pickle=False)
    rng = np.random.default_rng(seed + 7)
    text = (root / "session.toml").read_text()
    for name in ("static_01", "rom_01", "jump_01", "tennis_01"):
        k = truth[f"{name}/keypoints3d"]
        save_poses3d(root / "trials" / name / "poses3d.npz", k + rng.normal(0, noise, k.shape), fps=FPS)
        key = f'keypoints2d = "trials/{name}/keypoints2d.npz"'
        assert key in text
        text = text.replace(key, f'poses3d = "trials/{name}/poses3d.npz"\n{key}')
    (root / "session.toml").write_text(text)
    return root, truth


def independent_table(session_root, fit_csv):
    """Table 2 recomputed from the raw C3D with plain loops: Eq. (6), then Eq. (7)."""
    import tomllib

    import ezc3d

    from sportspose.pipeline.io.arrays import load_poses3d

    cfg = tomllib.loads((session_root / "session.toml").read_text())
    fit = {r["joint"]: r for r in _read_csv(fit_csv)}
    per_activity = {}
    for t in cfg["trial"]:
        if t["kind"] != "evaluation":
            continue
        c3d = ezc3d.c3d(str(session_root / t["markers"]))
        labels = [lab.split(":")[-1] for lab in c3d["parameters"]["POINT"]["LABELS"]["value"]]
        raw = c3d["data"]["points"][:3]  # (3, M, F), mm
        pred = load_poses3d(session_root / t["poses3d"]).joints
        off = t.get("marker_frame_offset", 0)
        frames = {"none": [], "hip": [], "procrustes": []}
        for f in range(pred.shape[0]):
            ref = np.full((17, 3), np.nan)
            for j, name in enumerate(JOINT_NAMES):
                r = fit[name]
                m1, m2, m3 = (raw[:, labels.index(r[k]), f + off] for k in ("m1", "m2", "m3"))
                v1, v2 = m2 - m1, m3 - m1
                v3 = np.cross(v1, v2)
                A = np.column_stack([v1 / np.linalg.norm(v1), v2 / np.linalg.norm(v2), v3 / np.linalg.norm(v3)])
                ref[j] = A @ np.array([float(r["w1"]), float(r["w2"]), float(r["w3"])]) + m1
            ok = np.isfinite(ref).all(1) & np.isfinite(pred[f]).all(1)
            if not ok.any():
                continue
            p, q = pred[f], ref
            frames["none"].append(np.linalg.norm(p[ok] - q[ok], axis=1).mean())
            hip = (q[11] + q[12]) / 2 - (p[11] + p[12]) / 2
            hip_ok = ok & np.isfinite(hip).all()
            if hip_ok.any():
                frames["hip"].append(np.linalg.norm(p[hip_ok] + hip - q[hip_ok], axis=1).mean())
            aligned = procrustes_align(p[None], q[None])[0][0]  # checked against an SVD in test_metrics
            frames["procrustes"].append(np.linalg.norm(aligned[ok] - q[ok], axis=1).mean())
        acc = per_activity.setdefault(t["activity"], {"none": [], "hip": [], "procrustes": []})
        for a in acc:
            acc[a].extend(frames[a])
    return {act: {a: float(np.mean(v)) for a, v in d.items()} for act, d in per_activity.items()}


# ----------------------------------------------------------------------------- tests

@pytest.fixture(scope="module")
def synth_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth") / "session"
    root, truth = synth_session_with_poses(root)
    before = _hashes(root)
    out = tmp_path_factory.mktemp("qa_out")
    result = run_qa(root, out, progress=False)
    return root, truth, result, out, before


def test_synth_lab_fitted_weights_reproduce_generator(synth_run):
    _, truth, result, _, _ = synth_run
    assert not result.fit.failures
    assert all(j.choice == "fixed" for j in result.fit.joints)
    # 3 mm markerless noise and ~2 mm marker noise over 240 calibration frames.
    np.testing.assert_allclose(result.fit.weights, truth["protocol_weights"], atol=2.0)
    for jf in result.fit.joints:
        assert jf.fit_rms_mm < 8.0 and jf.loto_rms_mm >= jf.fit_rms_mm * 0.95


def test_synth_lab_table_matches_independent_computation(synth_run):
    root, truth, result, out, _ = synth_run
    rows = _read_csv(out / "per_activity.csv")
    assert list(rows[0]) == ["activity", "n_trials", "n_frames", "mean_error_mm", "mpjpe_mm", "pa_mpjpe_mm"]
    assert [r["activity"] for r in rows] == ["jump", "tennis", "Total"]
    expect = independent_table(root, out / "protocol_fit.csv")
    for r in rows[:2]:
        for col, a in (("mean_error_mm", "none"), ("mpjpe_mm", "hip"), ("pa_mpjpe_mm", "procrustes")):
            assert float(r[col]) == pytest.approx(expect[r["activity"]][a], abs=0.1)
    for col in ("mean_error_mm", "mpjpe_mm", "pa_mpjpe_mm"):
        assert float(rows[2][col]) == pytest.approx((float(rows[0][col]) + float(rows[1][col])) / 2, abs=1e-3)
    assert int(rows[2]["n_trials"]) == 2 and int(rows[2]["n_frames"]) == sum(int(r["n_frames"]) for r in rows[:2])
    # And against the truth: the markerless noise is 3 mm per axis, so about 4.7 mm in 3D.
    pred = np.concatenate([t.prediction for t in result.evaluation])
    true = np.concatenate([truth[f"{t.name}/keypoints3d"] for t in result.evaluation])
    truth_error = np.nanmean(np.linalg.norm(pred - true, axis=-1))
    assert float(rows[2]["mean_error_mm"]) == pytest.approx(truth_error, abs=1.5)


def test_outputs_written_and_inputs_untouched(synth_run):
    root, _, result, out, before = synth_run
    assert _hashes(root) == before
    names = sorted(p.name for p in out.iterdir())
    assert names == ["camera_ablation.csv", "camera_ablation.png", "camera_check.csv", "camera_check_joints.csv",
                     "per_activity.csv", "per_joint.csv", "protocol_fit.csv", "report.html"]
    per_joint = _read_csv(out / "per_joint.csv")
    assert list(per_joint[0]) == ["trial", "activity", "joint", "n_frames", "mean_error_mm", "mpjpe_mm", "pa_mpjpe_mm"]
    assert len(per_joint) == 2 * 17 and per_joint[0]["joint"] == "nose"
    fit = _read_csv(out / "protocol_fit.csv")
    assert list(fit[0])[:9] == ["joint", "m1", "m2", "m3", "w1", "w2", "w3", "fit_rms_mm", "n_frames"]
    assert "loto_rms_mm" in fit[0]
    assert result.table2.splitlines()[0].split() == ["Sequence", "Mean", "error", "MPJPE", "PA-MPJPE"]


def test_rerun_is_identical(synth_run, tmp_path):
    root, _, _, out, _ = synth_run
    run_qa(root, tmp_path, progress=False)
    for name in ("per_activity.csv", "per_joint.csv", "protocol_fit.csv"):
        assert (tmp_path / name).read_bytes() == (out / name).read_bytes()


def test_total_is_the_unweighted_mean_of_unequal_activities(tmp_path):
    # Jump: 3 short trials (40 frames) with small errors; tennis: one long trial
    # (240 frames) with large ones. Table 2's Total is the plain mean of the two
    # activity rows; weighting by frames or by trials would land elsewhere.
    root, _ = make_scene_session(tmp_path / "s", reps={"jump": 3, "tennis": 1},
                                 frames_by_activity={"jump": 40, "tennis": 240},
                                 eval_noise_by_activity={"jump": 2.0, "tennis": 14.0})
    run_qa(root, tmp_path / "out", progress=False)
    rows = {r["activity"]: r for r in _read_csv(tmp_path / "out" / "per_activity.csv")}
    assert [int(rows[a]["n_trials"]) for a in ("jump", "tennis", "Total")] == [3, 1, 4]
    jump_frames, tennis_frames = int(rows["jump"]["n_frames"]), int(rows["tennis"]["n_frames"])
    assert jump_frames <= 120 and tennis_frames > 200 and int(rows["Total"]["n_frames"]) == jump_frames + tennis_frames
    for col in ("mean_error_mm", "mpjpe_mm", "pa_mpjpe_mm"):
        jump, tennis, total = (float(rows[a][col]) for a in ("jump", "tennis", "Total"))
        assert total == pytest.approx((jump + tennis) / 2, abs=1e-3)
        by_frames = (jump * jump_frames + tennis * tennis_frames) / (jump_frames + tennis_frames)
        by_trials = (3 * jump + tennis) / 4
        assert min(abs(total - by_frames), abs(total - by_trials)) > 2.0, col   # the test tells them apart


def test_scene_with_gaps_and_offset(tmp_path):
    root, truth = make_scene_session(tmp_path / "s", offset=4, gap_fraction=0.1)
    result = run_qa(root, tmp_path / "out", progress=False)
    np.testing.assert_allclose(result.fit.weights, truth["weights"], atol=0.5)
    for t in result.evaluation:
        assert t.sync.ok and t.sync.lag == 0
        assert t.missing_reference > 0 and t.scored + t.missing_reference >= 17 * t.n_frames - t.missing_prediction
    html = (tmp_path / "out" / "report.html").read_text()
    assert "no reference" in html and "xcorr lag" in html


def test_offset_direction_noise_free(tmp_path):
    # Marker frame i + 7 is markerless frame i. Without noise or gaps the rigid
    # mapping is exact, so the reference joints must equal the true joints frame
    # by frame (up to the C3D's float32 storage); a shift the wrong way (i - 7),
    # or none, would be off by the motion of 14 or 7 frames.
    root, truth = make_scene_session(tmp_path / "s", offset=7, noise=(0.0, 0.0), gap_fraction=0.0)
    result = run_qa(root, tmp_path / "out", progress=False)
    for t in result.evaluation:
        np.testing.assert_allclose(t.reference, truth[t.name]["joints"], atol=1e-2)
        assert t.sync.lag == 0
    assert (result.per_activity[["mean_error_mm", "mpjpe_mm", "pa_mpjpe_mm"]].to_numpy() < 1e-2).all()


def test_wrong_offset_is_reported(tmp_path):
    root, _ = make_scene_session(tmp_path / "s", offset=4)
    text = (root / "session.toml").read_text()
    for name in ("jump_01",):
        text = text.replace(f'markers = "trials/{name}/markers.c3d"\nmarker_frame_offset = 4',
                            f'markers = "trials/{name}/markers.c3d"\nmarker_frame_offset = 1')
    (root / "session.toml").write_text(text)
    from sportspose.qa.validation.workbench import SyncWarning
    with pytest.warns(SyncWarning, match=r"jump_01: marker_frame_offset 1, .* lag \+3 frames"):
        result = run_qa(root, tmp_path / "out", progress=False)
    assert not result.verdict.passed and "sync offset" in result.verdict.line()


def test_rate_mismatch_error_and_resampling(tmp_path):
    root, truth = make_scene_session(tmp_path / "s", marker_rate=100.0, offset=0)
    with pytest.raises(InputError, match=r"markers\.c3d: marker rate is 100 Hz but the session's markerless fps is 90 Hz"):
        run_qa(root, tmp_path / "out", progress=False)
    assert main(["qa", str(root), "--out", str(tmp_path / "out")]) == 2
    result = run_qa(root, tmp_path / "out", progress=False, resample_markers=True)
    assert all(t.resampled for t in result.evaluation)
    np.testing.assert_allclose(result.fit.weights, truth["weights"], atol=2.0)


def test_no_calibration_trials(tmp_path):
    root, _ = make_scene_session(tmp_path / "s")
    text = (root / "session.toml").read_text().replace('kind = "calibration"', 'kind = "capture"')
    (root / "session.toml").write_text(text)
    with pytest.raises(InputError, match="no calibration trials with markers"):
        run_qa(root, tmp_path / "out", progress=False)


def test_missing_triplet_marker_names_marker_and_joint(tmp_path):
    root, _ = make_scene_session(tmp_path / "s")
    # Rewrite static_01 without LTHI: the left_knee triplet cannot be formed.
    path = root / "trials" / "static_01" / "markers.c3d"
    from sportspose.qa.validation.c3d import Markers
    m = Markers.from_c3d(path)
    keep = [lab for lab in m.labels if lab != "LTHI"]
    write_c3d(path, m.get(keep), keep)
    with pytest.raises(InputError, match=r"static_01/markers\.c3d: marker 'LTHI' of the left_knee triplet"):
        run_qa(root, tmp_path / "out", progress=False)


def test_unreadable_c3d_names_the_file(tmp_path, capsys):
    root, _ = make_scene_session(tmp_path / "s")
    (root / "trials" / "tennis_01" / "markers.c3d").write_bytes(b"\x02Pnot a c3d" * 10)
    assert main(["qa", str(root), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "tennis_01/markers.c3d" in err and "Traceback" not in err


def test_failed_run_leaves_previous_outputs(tmp_path):
    root, _ = make_scene_session(tmp_path / "s")
    out = tmp_path / "out"
    run_qa(root, out, progress=False)
    before = (out / "per_activity.csv").read_bytes()
    (root / "trials" / "tennis_01" / "markers.c3d").write_bytes(b"junk")
    with pytest.raises(InputError):
        run_qa(root, out, progress=False)
    assert (out / "per_activity.csv").read_bytes() == before
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary files left


def test_cli_qa_prints_table2_and_thresholds(tmp_path, capsys):
    root, _ = make_scene_session(tmp_path / "s")
    assert main(["qa", str(root), "--out", str(tmp_path / "out"), "--trial", "jump_01"]) == 0
    out = capsys.readouterr().out
    assert "Sequence" in out and "Jump" in out and "Tennis" not in out and "PASS" in out
    assert main(["qa", str(root), "--out", str(tmp_path / "o2"), "--max-pa-mpjpe-mm", "1",
                 "--fail-exit-code"]) == 1
    assert "FAIL: Total pa_mpjpe_mm" in capsys.readouterr().out
    assert main(["qa", str(root), "--out", str(tmp_path / "o3"), "--max-mean-error-mm", "-1"]) == 2


def test_demo_runs_the_chain_with_reconstruction(tmp_path, capsys):
    from sportspose.qa.synth import write_session

    session = write_session(tmp_path / "sample", seed=1, activities=("jump", "soccer"), n_frames=90)
    assert main(["demo", "--session", str(session), "--out", str(tmp_path / "demo")]) == 0
    out = capsys.readouterr().out
    assert "Jump" in out and "Soccer" in out and "Total" in out
    assert sorted(p.name for p in (tmp_path / "demo" / "poses3d").iterdir()) == ["jump_01", "rom_01", "soccer_01", "static_01"]
    html = (tmp_path / "demo" / "qa" / "report.html").read_text()
    assert "Jump" in html and "Soccer" in html and "data:image/png;base64," in html
