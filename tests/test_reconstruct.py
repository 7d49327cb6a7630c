"""Reconstruction of trials and sessions: accuracy on the synthetic lab, provenance, bad input, CLI."""
import json
from types import SimpleNamespace

import numpy as np
import pytest

from sportspose.pipeline.io.arrays import load_poses3d, save_keypoints2d
from sportspose.pipeline.reconstruction.filtering import butterworth_filter
from sportspose.pipeline.reconstruction.reconstruct import ReconstructionParams, reconstruct_session, reconstruct_trial
from sportspose.protocols.errors import InputError
from sportspose.protocols.skeleton import JOINT_INDEX
from sportspose.qa.cli import main
from sportspose.qa.synth import make_rig, synth_trial
from sportspose.qa.synth.detector import DetectorErrors

ACCURACY_ACTIVITIES = ("tennis", "jump", "soccer")


def _mean_error(rec, truth):
    e = np.linalg.norm(rec.joints - truth, axis=-1)
    assert np.isfinite(e).mean() > 0.95
    return float(np.nanmean(e))


@pytest.fixture(scope="module")
def accuracy():
    """Mean 3D error (mm) per activity and method: the harsh detector profile, the one measured on real
    detections (the default), and errors off."""
    methods = {"full": {}, "paper": {"path_cost": "distance", "confidence_threshold": 0.5}, "all": {"method": "all"},
               "best": {"method": "best-subset"}, "floor": {"method": "all", "refine": False},
               "old": {"path_cost": "distance+reprojection", "confidence_threshold": 0.5}}
    out = {}
    for errors_name, errors in (("on", DetectorErrors.harsh()), ("real", DetectorErrors()),
                                ("off", DetectorErrors.off())):
        for act in ACCURACY_ACTIVITIES:
            tr = synth_trial(act, seed=3, errors=errors)
            for name, kw in methods.items():
                rec = reconstruct_trial(tr.keypoints2d, tr.rig, fps=tr.fps, params=ReconstructionParams(**kw))
                out[errors_name, act, name] = _mean_error(rec, tr.keypoints3d)
    return out


@pytest.mark.parametrize("activity", ACCURACY_ACTIVITIES)
def test_full_method_beats_baselines_with_detector_errors(accuracy, activity):
    full, all_, best = (accuracy["on", activity, k] for k in ("full", "all", "best"))
    assert full <= 0.7 * all_, (full, all_)
    assert full < best, (full, best)
    # The paper's Eq. 1 alone is selectable and also far better than "all".
    assert accuracy["on", activity, "paper"] <= 0.7 * all_


@pytest.mark.parametrize("activity", ACCURACY_ACTIVITIES)
def test_full_method_beats_all_cameras_with_real_detector_errors(accuracy, activity):
    # The profile fitted to real OpenPose detections: constant offsets dominate and gross errors are
    # rare, so the gain is small (3-4 %), and the former hand-set node cost (old) is worse than all
    # cameras there, as on the real footage (issue #10).
    full, all_, old = (accuracy["real", activity, k] for k in ("full", "all", "old"))
    assert full <= 0.98 * all_, (full, all_)
    assert old > 1.1 * all_, (old, all_)
    assert full < accuracy["real", activity, "best"]


@pytest.mark.parametrize("activity", ACCURACY_ACTIVITIES)
def test_full_method_reaches_noise_floor_without_errors(accuracy, activity):
    # Noise floor: weighted DLT on all cameras of the noise-only detections + the same smoothing.
    full, floor = accuracy["off", activity, "full"], accuracy["off", activity, "floor"]
    assert abs(full - floor) <= 1.0, (full, floor)


@pytest.fixture(scope="module")
def small():
    return synth_trial("jump", seed=5, n_frames=60, errors=DetectorErrors.harsh())


def test_provenance_fields(small):
    rec = reconstruct_trial(small.keypoints2d, small.rig, fps=small.fps)
    F = small.keypoints2d.shape[0]
    assert rec.joints.shape == (F, 17, 3) and rec.subsets.shape == rec.n_views.shape == (F, 17)
    has = rec.subsets > 0
    # n_views is the popcount of the subset bitmask; every used camera saw the joint.
    popcount = np.array([[bin(int(b)).count("1") for b in row] for row in rec.subsets])
    np.testing.assert_array_equal(popcount, rec.n_views)
    assert (rec.n_views[has] >= 2).all() and (rec.n_views <= rec.n_seen).all()
    seen = np.isfinite(small.keypoints2d[..., 0]) & (small.keypoints2d[..., 2] > 0)   # (F, C, J)
    bits = (rec.subsets[:, None, :] >> np.arange(7)[None, :, None]) & 1               # (F, C, J)
    assert not (bits.astype(bool) & ~seen).any()
    assert np.isfinite(rec.reprojection_error[has]).all() and np.isnan(rec.reprojection_error[~has]).all()
    assert np.nanmedian(rec.reprojection_error) < 5.0
    assert rec.params == ReconstructionParams()


def test_smoothing_is_the_filtering_modules_butterworth(small):
    params = ReconstructionParams(max_gap_frames=0)
    rec = reconstruct_trial(small.keypoints2d, small.rig, fps=small.fps, params=params)
    expected = butterworth_filter(rec.unsmoothed, 6.0, fs=small.fps, order=4)
    np.testing.assert_allclose(rec.joints, expected, equal_nan=True)
    raw = reconstruct_trial(small.keypoints2d, small.rig, fps=small.fps, params=ReconstructionParams(smooth=False))
    np.testing.assert_allclose(raw.joints, raw.unsmoothed, equal_nan=True)


def test_a_12_frame_trial_is_smoothed(small):
    # Order 4 (one 2nd-order section) needs 10 frames in sosfiltfilt; 12 are enough.
    kp = small.keypoints2d[:12]
    rec = reconstruct_trial(kp, small.rig, fps=small.fps)
    assert not any("not smoothed" in line for line in rec.log)
    np.testing.assert_allclose(rec.joints, butterworth_filter(rec.unsmoothed, 6.0, fs=small.fps), equal_nan=True)
    assert np.nanmax(np.abs(rec.joints - rec.unsmoothed)) > 0.1
    short = reconstruct_trial(kp[:9], small.rig, fps=small.fps)
    assert "trial has 9 frames, fewer than the 10 the Butterworth filter needs: not smoothed" in short.log
    np.testing.assert_array_equal(short.joints, short.unsmoothed)


def test_joint_never_seen_by_two_cameras_is_nan_and_logged(small):
    kp = small.keypoints2d.copy()
    ankle = JOINT_INDEX["left_ankle"]
    kp[:, 1:, ankle, :2] = np.nan           # only camera 0 sees it
    kp[:, 1:, ankle, 2] = 0.0
    kp[10:22, :, JOINT_INDEX["nose"], :2] = np.nan    # a 12-frame gap for the nose
    kp[40:43, 1:, JOINT_INDEX["right_wrist"], :2] = np.nan      # 3 frames by one camera, 2 by none
    kp[43:45, :, JOINT_INDEX["right_wrist"], :2] = np.nan
    rec = reconstruct_trial(kp, small.rig, fps=small.fps)
    assert np.isnan(rec.joints[:, ankle]).all() and (rec.subsets[:, ankle] == 0).all()
    by_one = int((np.isfinite(kp[:, 0, ankle, :2]).all(-1) & (kp[:, 0, ankle, 2] > 0)).sum())   # the detector's own misses
    assert 0 < kp.shape[0] - by_one < 5
    assert f"left_ankle: {by_one} frames seen by only 1 camera, {kp.shape[0] - by_one} frames by no camera" in rec.log
    assert "nose: 12 frames seen by no camera" in rec.log
    assert "right_wrist: 3 frames seen by only 1 camera, 2 frames by no camera" in rec.log
    three = reconstruct_trial(kp, small.rig, fps=small.fps, params=ReconstructionParams(min_cameras=3))
    assert "right_wrist: 3 frames seen by only 1 to 2 cameras, 2 frames by no camera" in three.log
    assert any(line.startswith("nose: 1 gaps (12 frames) longer than max_gap_frames=10") for line in rec.log)
    assert np.isnan(rec.joints[10:22, JOINT_INDEX["nose"]]).all()
    # Missing frames at the ends are no interior gap, whatever their length.
    ends = kp.copy()
    ends[:2, :, JOINT_INDEX["left_eye"], :2] = np.nan
    ends[-3:, :, JOINT_INDEX["left_eye"], :2] = np.nan
    log = reconstruct_trial(ends, small.rig, fps=small.fps).log
    assert "left_eye: no point in the first 2 and the last 3 frames, left as NaN" in log
    assert not any(line.startswith("left_eye: ") and "gaps" in line for line in log)
    assert any(line.startswith("nose: 1 gaps (12 frames)") for line in log)
    # A short gap is bridged: with max_gap_frames=12 the nose is filled there.
    filled = reconstruct_trial(kp, small.rig, fps=small.fps, params=ReconstructionParams(max_gap_frames=12))
    assert np.isfinite(filled.joints[10:22, JOINT_INDEX["nose"]]).all()
    assert (filled.subsets[10:22, JOINT_INDEX["nose"]] == 0).all()


def test_bad_input_messages(small):
    kp, rig = small.keypoints2d, small.rig
    with pytest.raises(InputError, match=r"keypoints has shape \(60, 6, 17, 3\).*7 cameras \(cam_01"):
        reconstruct_trial(kp[:, :6], rig, fps=90.0)
    with pytest.raises(InputError, match=r"keypoints has shape \(60, 7, 12, 3\) but expected \(n, n, 17, 3\)"):
        reconstruct_trial(kp[:, :, :12], rig, fps=90.0)
    bad = kp.copy()
    bad[0, 0, 0, 2] = 1.7
    with pytest.raises(InputError, match=r"confidence must lie in \[0, 1\]"):
        reconstruct_trial(bad, rig, fps=90.0)
    with pytest.raises(InputError, match="method is 'fancy'"):
        ReconstructionParams(method="fancy")
    with pytest.raises(InputError, match="path_cost is 'time'"):
        ReconstructionParams(path_cost="time")
    with pytest.raises(InputError, match="fps is 0"):
        reconstruct_trial(kp, rig, fps=0)
    with pytest.raises(InputError, match=r"min_cameras is 8 but the calibration gives only 7 cameras \(cam_01"):
        reconstruct_trial(kp, rig, fps=90.0, params=ReconstructionParams(min_cameras=8))
    with pytest.raises(InputError, match=r"keypoints has shape \(0, 7, 17, 3\): no frames"):
        reconstruct_trial(kp[:0], rig, fps=90.0)


def _outside(session_root):
    """An output folder beside the session (an --out inside it is refused)."""
    return session_root.with_name(session_root.name + "-out")


def _write_session(root, trial, *, cameras=None):
    rig = trial.rig
    rig.to_toml(root / "calibration.toml")
    names = cameras or rig.names
    save_keypoints2d(root / "trials" / "t1" / "keypoints2d.npz", trial.keypoints2d, names, fps=trial.fps)
    (root / "session.toml").write_text(
        'subject = "S01"\nfps = 90.0\ncalibration = "calibration.toml"\n\n'
        '[[trial]]\nname = "t1"\nkind = "capture"\nactivity = "jump"\n'
        'keypoints2d = "trials/t1/keypoints2d.npz"\n\n'
        '[[trial]]\nname = "t2"\nkind = "capture"\nactivity = "jump"\nposes3d = "trials/t2/poses3d.npz"\n')


def test_session_writes_poses3d_with_provenance(tmp_path, small):
    _write_session(tmp_path, small)
    before = (tmp_path / "trials" / "t1" / "keypoints2d.npz").read_bytes()
    paths = reconstruct_session(tmp_path, _outside(tmp_path), progress=False)
    assert list(paths) == ["t1"] and paths["t1"] == _outside(tmp_path) / "t1" / "poses3d.npz"
    poses = load_poses3d(paths["t1"])
    assert poses.joints.shape == (60, 17, 3) and poses.fps == 90.0
    for key in ("subsets", "reprojection_error", "n_views", "params", "cameras"):
        assert key in poses.extras
    params = json.loads(str(poses.extras["params"]))
    assert params["method"] == "subsets" and params["cutoff_hz"] == 6.0
    assert tuple(poses.extras["cameras"]) == small.rig.names
    direct = reconstruct_trial(small.keypoints2d, small.rig.subset(small.rig.names), fps=90.0)
    np.testing.assert_allclose(poses.joints, direct.joints, equal_nan=True, atol=1e-9)
    assert (tmp_path / "trials" / "t1" / "keypoints2d.npz").read_bytes() == before
    with pytest.raises(InputError, match="t2 have no keypoints2d"):
        reconstruct_session(tmp_path, _outside(tmp_path), trials=["t2"], progress=False)


def test_session_matches_cameras_by_name(tmp_path, small):
    # Keypoints in another camera order than the calibration file.
    order = [6, 0, 3, 1, 5, 2, 4]
    names = [small.rig.names[i] for i in order]
    shuffled = SimpleNamespace(rig=small.rig, fps=small.fps, keypoints2d=small.keypoints2d[:, order])
    _write_session(tmp_path, shuffled, cameras=names)
    poses = load_poses3d(reconstruct_session(tmp_path, _outside(tmp_path), progress=False)["t1"])
    direct = reconstruct_trial(small.keypoints2d, small.rig, fps=90.0)
    np.testing.assert_allclose(poses.joints, direct.joints, equal_nan=True, atol=1e-6)


def test_cli_reconstruct(tmp_path, small, capsys):
    _write_session(tmp_path, small)
    out = _outside(tmp_path)
    assert main(["reconstruct", str(tmp_path), "--out", str(out), "--no-progress", "--export", "csv",
                 "--export", "trc"]) == 0
    joints = load_poses3d(out / "t1" / "poses3d.npz").joints
    np.testing.assert_allclose(joints, reconstruct_trial(small.keypoints2d, small.rig, fps=90.0).joints,
                               equal_nan=True, atol=1e-6)
    rows = (out / "t1" / "poses3d.csv").read_text().splitlines()
    assert len(rows) == joints.shape[0] + 1 and rows[0].startswith("frame,time_s,nose_x_mm")
    trc = (out / "t1" / "poses3d.trc").read_text().splitlines()
    assert trc[0].startswith("PathFileType\t4") and len(trc) == joints.shape[0] + 6
    assert main(["reconstruct", str(tmp_path), "--out", str(out), "--trial", "nope", "--no-progress"]) == 2
    assert "no trial named 'nope'" in capsys.readouterr().err
    assert main(["reconstruct", str(tmp_path), "--out", str(out), "--confidence-threshold", "3"]) == 2


def test_cli_names_cameras_missing_from_calibration(tmp_path, small, capsys):
    _write_session(tmp_path, small, cameras=["cam_01", "cam_02", "cam_03", "cam_04", "cam_05", "cam_06", "cam_99"])
    assert main(["reconstruct", str(tmp_path), "--out", str(_outside(tmp_path)), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "cam_99" in err and "not in the calibration" in err and "Traceback" not in err


def test_camera_group_triangulate():
    rig = make_rig(seed=2)
    X = np.array([[0.0, 0.0, 1000.0], [300.0, -200.0, 1500.0]])
    np.testing.assert_allclose(rig.triangulate(rig.project(X)), X, atol=1e-6)
    pix = rig.project(X)                                    # (points, cams, 2)
    assert pix.shape == (2, len(rig), 2)
    pix[0, 0] += 40.0
    conf = np.ones(pix.shape[:-1])
    conf[0, 0] = 0.0
    np.testing.assert_allclose(rig.triangulate(pix, confidence=conf)[0], X[0], atol=1e-6)
    with pytest.raises(InputError, match=r"pixels has shape \(2, 6, 2\) but expected \(\.\.\., 7, 2\)"):
        rig.triangulate(pix[:, :6])                         # one camera short


def test_refinement_reaches_the_least_squares_optimum_of_the_full_lens_model():
    # Independent reference: scipy least_squares on the confidence-weighted pixel
    # residuals of cv2.projectPoints (k1, k2, p1, p2, k3 of the synthetic rig).
    import cv2
    from scipy.optimize import least_squares

    from sportspose.pipeline.reconstruction.refine import refine_points
    from sportspose.pipeline.reconstruction.triangulation import triangulate_weighted

    rig = make_rig(seed=3)
    rng = np.random.default_rng(4)
    n = 12
    X = rng.uniform([-800, -800, 200], [800, 800, 1800], (n, 3))
    pix = np.stack([cv2.projectPoints(X, c.rotation, c.translation, c.matrix, c.distortion)[0][:, 0]
                    for c in rig], axis=1)                                    # (n, C, 2)
    pix = pix + rng.normal(0, 3.0, pix.shape)
    w = rng.uniform(0.3, 1.0, (n, len(rig)))
    w[:, 5] = 0.0                                   # camera 5 is left out ...
    pix[:, 5] += 300.0                              # ... so its garbage must not matter
    start = triangulate_weighted(rig.undistort(pix), w, rig.extrinsics)
    refined = refine_points(rig, start, pix, w, iterations=10)
    default = refine_points(rig, start, pix, w)     # the pipeline's 3 iterations

    def residuals(p, i):
        r = [w[i, c] * (cv2.projectPoints(p[None], cam.rotation, cam.translation, cam.matrix,
                                          cam.distortion)[0][0, 0] - pix[i, c]) for c, cam in enumerate(rig)]
        return np.concatenate(r)

    for i in range(n):
        opt = least_squares(residuals, start[i], args=(i,), x_scale=100.0, xtol=1e-12, ftol=1e-12).x
        np.testing.assert_allclose(refined[i], opt, atol=0.05)
        cost = lambda p: float((residuals(p, i) ** 2).sum())
        assert cost(refined[i]) <= cost(start[i]) and cost(default[i]) <= cost(opt) * 1.001 + 1e-6


def _refine_per_camera(cameras, points, pixels, weights, iterations=3):
    """refine_points as it was, one camera at a time (each iteration projects twice): the reference."""
    from sportspose.pipeline.linalg import solve_symmetric3
    sym = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))

    def cost(X, P, W2):
        total = np.zeros(X.shape[0])
        for c, camera in enumerate(cameras):
            r = camera.project(X) - P[:, c]
            total += np.where(W2[:, c] > 0, W2[:, c] * (r * r).sum(axis=1), 0.0)
        return total

    x = np.array(points, dtype=float)
    w = np.where(np.isfinite(pixels).all(axis=-1), weights, 0.0)
    w = np.where(np.isfinite(w), w, 0.0)
    pix = np.where(w[..., None] > 0, pixels, 0.0)
    idx = np.flatnonzero(np.isfinite(x).all(axis=1) & ((w > 0).sum(axis=1) >= 2))
    X, P, W2 = x[idx], pix[idx], w[idx] ** 2
    c0 = cost(X, P, W2)
    lam = np.full(X.shape[0], 1e-3)
    for _ in range(iterations):
        A, g = np.zeros((6, X.shape[0])), np.zeros((3, X.shape[0]))
        for c, camera in enumerate(cameras):
            proj, J = camera.project_jacobian(X)
            r = proj - P[:, c]
            wc = np.where((W2[:, c] > 0) & np.isfinite(J).all(axis=(1, 2)) & np.isfinite(r).all(axis=1), W2[:, c], 0.0)
            J, r = np.where(wc[:, None, None] > 0, J, 0.0), np.where(wc[:, None] > 0, r, 0.0)
            j0, j1 = J[:, 0].T * wc, J[:, 1].T * wc
            for k, (i, m) in enumerate(sym):
                A[k] += j0[i] * J[:, 0, m] + j1[i] * J[:, 1, m]
            g += j0 * r[:, 0] + j1 * r[:, 1]
        diag, eps = 1.0 + lam, lam * 1e-12
        step = -solve_symmetric3(A[0] * diag + eps, A[1], A[2], A[3] * diag + eps, A[4], A[5] * diag + eps, *g)
        X_new = X + np.where(np.isfinite(step), step, 0.0)
        c1 = cost(X_new, P, W2)
        better = np.isfinite(c1) & (c1 < c0)
        X, c0, lam = np.where(better[:, None], X_new, X), np.where(better, c1, c0), np.where(better, lam * 0.3, lam * 10.0)
    x[idx] = X
    return x


def test_refinement_is_bit_identical_to_the_per_camera_loop(small):
    # refine_points projects the whole rig at once and reuses the projection at the tried
    # point; reprojection_error projects the rig at once: the same bits as camera by camera.
    from sportspose.pipeline.camera.model import Camera
    from sportspose.pipeline.reconstruction.reconstruct import observations
    from sportspose.pipeline.reconstruction.refine import refine_points, reprojection_error

    rig = small.rig
    rec = reconstruct_trial(small.keypoints2d, rig, fps=small.fps, params=ReconstructionParams(refine=False, smooth=False))
    conf, _, pixels, _ = observations(small.keypoints2d, rig)
    used = (rec.subsets[..., None] >> np.arange(len(rig))) & 1 == 1                      # (F, J, C)
    pts, pix = rec.unsmoothed.reshape(-1, 3), pixels.reshape(-1, len(rig), 2)
    w, mask = np.where(used, conf, 0.0).reshape(-1, len(rig)), used.reshape(-1, len(rig))
    for iterations in (1, 3, 6):
        ours = refine_points(rig, pts, pix, w, iterations=iterations)
        np.testing.assert_array_equal(ours, _refine_per_camera(rig, pts, pix, w, iterations))
    old_error = np.sqrt(np.where(mask, ((np.stack([c.project(ours) for c in rig], axis=1) - pix) ** 2).sum(-1), 0.0).sum(1)
                        / mask.sum(1))
    err = reprojection_error(rig, ours, pix, mask)
    np.testing.assert_array_equal(err, np.where((mask.sum(1) > 0) & np.isfinite(old_error), old_error, np.nan))
    assert np.isfinite(err).mean() > 0.9
    # A camera whose residual and Jacobian are not finite at the start (the point in its
    # image plane, z = 0) is left out of that point's normal equations, as before.
    odd = rig.replace_cameras([Camera(name="origin", size=(1920, 1080), matrix=rig[0].matrix, distortion=rig[0].distortion,
                                      rotation=np.zeros(3), translation=np.zeros(3)), *rig.cameras[1:]])
    X = np.array([[300.0, -200.0, 0.0], [250.0, 100.0, 900.0]])
    P = odd.project(X + [[8.0, -5.0, 3.0]])
    P[0, 0] = [900.0, 500.0]
    W = np.full((2, len(odd)), 0.8)
    with np.errstate(all="ignore"):
        ours, ref = refine_points(odd, X, P, W), _refine_per_camera(odd, X, P, W)
    np.testing.assert_array_equal(ours, ref)
    # the first point's cost is not finite, so no step is taken; the other point, in the same solve, moves
    np.testing.assert_array_equal(ours[0], X[0])
    assert np.abs(ours[1] - X[1]).max() > 1.0


def test_reconstruction_refinement_lowers_reprojection_error(small):
    # The chosen subsets are the same; refinement moves each point to lower its
    # confidence-weighted pixel residual (distorted image, full lens model).
    on = reconstruct_trial(small.keypoints2d, small.rig, fps=small.fps)
    off = reconstruct_trial(small.keypoints2d, small.rig, fps=small.fps, params=ReconstructionParams(refine=False))
    np.testing.assert_array_equal(on.subsets, off.subsets)
    used = (on.subsets[:, None, :] >> np.arange(7)[None, :, None]) & 1 == 1            # (F, C, J)
    w = np.where(used, small.keypoints2d[..., 2], 0.0)

    def cost(points):                                                                   # (F, J)
        proj = small.rig.project(points).swapaxes(1, 2)                                # (F, C, J, 2)
        r2 = ((proj - small.keypoints2d[..., :2]) ** 2).sum(axis=-1)
        return (w ** 2 * np.where(used, r2, 0.0)).sum(axis=1)

    has = on.subsets > 0
    c_on, c_off = cost(np.where(has[..., None], on.unsmoothed, 0.0)), cost(np.where(has[..., None], off.unsmoothed, 0.0))
    assert (c_on[has] <= c_off[has] * (1 + 1e-9)).all() and (c_on[has] < c_off[has]).mean() > 0.9
    assert np.mean(on.reprojection_error[has]) < np.mean(off.reprojection_error[has])
    assert np.nanmedian(np.linalg.norm(on.unsmoothed - off.unsmoothed, axis=-1)) > 0.1    # mm: it does move


@pytest.mark.parametrize("path_cost", ["distance", "distance+reprojection"])
def test_chosen_subsets_never_use_a_dropped_camera(small, path_cost):
    # Fig. 2 wired into the trial (the paper's rule, threshold 0.5): per frame and
    # joint, the up to two least confident cameras below it are out of every candidate.
    from sportspose.pipeline.reconstruction.triangulation import select_cameras
    kp = small.keypoints2d
    rec = reconstruct_trial(kp, small.rig, fps=small.fps,
                            params=ReconstructionParams(confidence_threshold=0.5, path_cost=path_cost))
    conf = np.moveaxis(kp[..., 2], 1, 2)                                          # (F, J, C)
    seen = np.isfinite(np.moveaxis(kp[..., 0], 1, 2)) & (conf > 0)
    kept = select_cameras(conf, seen, threshold=0.5)
    bits = (rec.subsets[..., None] >> np.arange(7)) & 1 == 1                      # (F, J, C)
    dropped = seen & ~kept
    assert dropped.sum() > 50                         # the detector errors do make cameras drop
    assert not (bits & dropped).any()


def test_robust_cost_leaves_out_exactly_the_outlier_cameras(small):
    # The default: the cameras used at each point are the seen ones within tau sigma of it
    # (residuals computed here with OpenCV), so every camera left out is an outlier there.
    # Where no two cameras agree, the path's chosen subset stays: rare.
    import cv2
    from sportspose.pipeline.reconstruction.path_cost import outlier_threshold
    kp = small.keypoints2d
    params = ReconstructionParams(refine=False, smooth=False)
    rec = reconstruct_trial(kp, small.rig, fps=small.fps, params=params)
    sigma, tau = rec.noise.sigma_px, outlier_threshold(params.outlier_significance)
    assert 1.8 < sigma < 2.8                             # the synthetic detector's 2 px, from the trial alone
    used = (rec.subsets[..., None] >> np.arange(7)) & 1 == 1                      # (F, J, C)
    seen = np.moveaxis(np.isfinite(kp[..., 0]) & (kp[..., 2] > 0), 1, 2)
    has = rec.subsets > 0
    r = np.empty(used.shape)
    for c, cam in enumerate(small.rig):
        pts = np.where(has[..., None], rec.unsmoothed, 0.0).reshape(-1, 3)
        K, D = np.asarray(cam.matrix), np.asarray(cam.distortion)
        proj = cv2.projectPoints(pts, cam.rotation, cam.translation, K, D)[0].reshape(-1, 1, 2)
        ideal = cv2.undistortPoints(proj, K, D, P=K).reshape(rec.subsets.shape + (2,))
        obs = cv2.undistortPoints(np.nan_to_num(kp[:, c, :, :2]).reshape(-1, 1, 2), K, D, P=K)
        r[..., c] = np.linalg.norm(ideal - obs.reshape(ideal.shape), axis=-1)      # ideal-image px
    agree = seen & (r <= tau * sigma)
    settled = has & (agree.sum(axis=-1) >= 2)
    assert (has & ~settled).sum() <= 0.005 * has.sum()
    np.testing.assert_array_equal(used[settled], agree[settled])
    left_out = (seen & ~used)[settled].sum()
    assert left_out > 0.02 * seen[settled].sum()        # the swaps, strays and occluded points are left out


def _reference_choice(kp, cameras, params):
    """The same candidates in one block, their node costs, and the independent float64 path (tests/path_reference).

    Returns the reference choice, each joint's reference cost, the candidates and the node costs.
    """
    from path_reference import reference_path

    from sportspose.pipeline.reconstruction import reconstruct as rc
    from sportspose.pipeline.reconstruction.triangulation import candidate_generator, iter_candidates
    trial = rc._Trial(kp, cameras, params)
    conf, _, _, xy, active = trial.observe(slice(None))
    gen = candidate_generator(len(cameras), min_size=params.min_cameras)
    noise = trial.noise() if params.path_cost == "robust" else None
    (_, cand), = iter_candidates(xy, conf, active, trial.P, trial.focal, generator=gen, block_frames=len(kp),
                                 error=params.path_cost == "distance+reprojection")
    valid, node = rc.path_vertices(cand, xy, active, trial.P, trial.focal, params, noise)
    choice, cost = reference_path(cand.points, valid, node)
    return choice, cost, cand, node


@pytest.mark.parametrize("kw", [{}, {"path_cost": "distance", "confidence_threshold": 0.5},
                                {"chunk_frames": 5, "min_cameras": 3, "path_cost": "distance+reprojection",
                                 "confidence_threshold": 0.5}])
def test_streamed_path_equals_whole_trial_path(kw):
    # 300 frames = several streamed blocks; a joint unseen for a while splits its path into
    # segments. The streamed path (float32 distances, compaction, blocks, frames decided as the
    # survivors meet) against a plain float64 Viterbi on the same candidates: the same optimum
    # for every joint (to float32 rounding), the same choices but where two paths cost the same.
    from sportspose.pipeline.reconstruction import reconstruct as rc
    from sportspose.pipeline.reconstruction.temporal_path import path_cost
    from sportspose.pipeline.reconstruction.triangulation import candidate_generator
    tr = synth_trial("tennis", seed=7, n_frames=300, errors=DetectorErrors.harsh())
    kp = tr.keypoints2d.copy()
    kp[100:130, 2:, JOINT_INDEX["left_wrist"], :2] = np.nan     # seen by 2 cameras: a 2-camera segment
    kp[150:170, 1:, JOINT_INDEX["left_wrist"], :2] = np.nan     # seen by 1: no candidate, a break
    params = ReconstructionParams(path_beam=0, **kw)          # the exact path (the beam: its own test)
    choice_ref, cost_ref, cand, node = _reference_choice(kp, tr.rig, params)
    trial = rc._Trial(kp, tr.rig, params)
    gen = candidate_generator(7, min_size=params.min_cameras)
    noise = trial.noise() if params.path_cost == "robust" else None
    block = min(params.chunk_frames, 64)
    choice = rc._choices(trial, gen, params, lambda: noise, block)
    np.testing.assert_array_equal(choice >= 0, choice_ref >= 0)
    np.testing.assert_allclose(path_cost(cand.points, choice, node_cost=node), cost_ref, rtol=2e-5)
    assert (choice != choice_ref).mean() < 0.02
    has = choice >= 0
    assert not has[150:170, JOINT_INDEX["left_wrist"]].any() and has.mean() > 0.95
    if params.path_cost != "robust":        # robust re-solves over the consensus (its own test)
        conf, seen, _, xy, active = trial.observe(slice(None))
        pts, used = rc._chosen(trial, gen, choice, conf, seen, xy, active, params, noise)
        np.testing.assert_array_equal(used, cand.cameras_of(choice))
        chosen = np.take_along_axis(cand.points, np.where(has, choice, 0)[..., None, None], axis=2)[:, :, 0]
        np.testing.assert_array_equal(np.isnan(pts), ~has[..., None].repeat(3, -1))
        np.testing.assert_allclose(pts[has], chosen[has], rtol=0, atol=1e-9)
    # The whole reconstruction then follows from those points: spot-check it.
    rec = reconstruct_trial(kp, tr.rig, fps=tr.fps, params=params)
    np.testing.assert_array_equal(rec.subsets > 0, has)
    assert np.isnan(rec.joints[150:170, JOINT_INDEX["left_wrist"]]).all()


def test_resolve_chosen_is_the_rounds_over_every_point_and_takes_rigs():
    # resolve_chosen re-checks only the points whose cameras changed; that must be the plain loop (every
    # point re-checked each round, at most CONSENSUS_ROUNDS times) bit for bit, with a (n, J, C) block and
    # with rigs x joints (n, R, J, C) against the same (n, 1, J, C) terms.
    from sportspose.pipeline.reconstruction.path_cost import consensus, outlier_threshold
    from sportspose.pipeline.reconstruction.reconstruct import (
        CONSENSUS_ROUNDS,
        focal_lengths,
        observations,
        path_noise,
        resolve_chosen,
    )
    from sportspose.pipeline.reconstruction.triangulation import normal_terms, triangulate_masked

    rig = make_rig()
    t = synth_trial("jump", seed=5, rig=rig, n_frames=60, errors=DetectorErrors.harsh())
    conf, seen, _, xy = observations(t.keypoints2d, rig)
    P, focal = rig.extrinsics, focal_lengths(rig)
    params = ReconstructionParams()
    noise = path_noise(xy, conf, seen, rig, params)
    terms = normal_terms(xy, conf, P)
    rng = np.random.default_rng(0)
    start = seen & (rng.random(seen.shape) < 0.6)            # some chosen subsets, some cameras left out

    def plain(terms, used, xy, seen):
        solve = lambda u: np.where(u.any(axis=-1)[..., None], triangulate_masked(terms, u), np.nan)  # noqa: E731
        pts = solve(used)
        tau = outlier_threshold(params.outlier_significance)
        rounds = 0
        for _ in range(CONSENSUS_ROUNDS):
            agree = consensus(pts, xy, seen, P, focal, noise, tau, fallback=used)
            if np.array_equal(agree, used):
                break
            used, pts, rounds = agree, solve(agree), rounds + 1
        return pts, used & np.isfinite(pts).all(axis=-1, keepdims=True), rounds

    ref_pts, ref_used, rounds = plain(terms, start, xy, seen)
    assert rounds >= 2                                       # the cameras changed more than once
    pts, used = resolve_chosen(terms, start, xy, seen, P, focal, params, noise)
    assert np.array_equal(pts, ref_pts, equal_nan=True) and np.array_equal(used, ref_used)
    rigs = np.array([[True] * 7, [True, False, True, True, False, True, True]])
    start_r = start[:, None] & rigs[None, :, None]
    seen_r = seen[:, None] & rigs[None, :, None]
    pts_r, used_r = resolve_chosen(terms[:, None], start_r, xy[:, None], seen_r, P, focal, params, noise)
    assert np.array_equal(pts_r[:, 0], ref_pts, equal_nan=True) and np.array_equal(used_r[:, 0], ref_used)
    ref_r = plain(terms, start_r[:, 1], xy, seen_r[:, 1])
    assert np.array_equal(pts_r[:, 1], ref_r[0], equal_nan=True) and not used_r[:, 1, :, [1, 4]].any()
