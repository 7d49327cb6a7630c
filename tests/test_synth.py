"""The synthetic lab: rigid markers, exact protocol weights, detector statistics, C3D, session."""
import re
import subprocess
import sys
from pathlib import Path

import ezc3d
import numpy as np
import pytest

from sportspose.pipeline.io.arrays import load_keypoints2d
from sportspose.protocols.errors import InputError
from sportspose.protocols.session import load_session
from sportspose.protocols.skeleton import FLIP_PERMUTATION
from sportspose.qa.cli import main
from sportspose.qa.synth import (
    ACTIVITIES,
    MISSED,
    OCCLUDED,
    OK,
    OUTLIER,
    OUTSIDE,
    SEGMENTS,
    SWAPPED,
    DetectorErrors,
    make_rig,
    make_subject,
    protocol_joints,
    synth_trial,
    true_protocol_weights,
    write_c3d,
    write_session,
)
from sportspose.qa.synth.body import SEGMENT_INDEX
from sportspose.qa.synth.forward_kinematics import to_world
from sportspose.qa.synth.motion import keyframe_curve

VALIDATOR = Path(__file__).resolve().parents[1].parent / "shared" / "tools" / "validate_session.py"


@pytest.fixture(scope="module")
def tennis():
    return synth_trial("tennis", seed=3)


def _speeds(points, fps):
    return np.linalg.norm(np.gradient(points, 1.0 / fps, axis=0), axis=-1) / 1000.0


def test_markers_rigid_on_their_segments(tennis):
    s = tennis.subject
    for seg in range(len(SEGMENTS)):
        idx = np.flatnonzero(s.marker_segments == seg)
        if idx.size < 2:
            continue
        i, j = np.triu_indices(idx.size, 1)
        clean = np.linalg.norm(tennis.markers_clean[:, idx[i]] - tennis.markers_clean[:, idx[j]], axis=-1)
        assert np.ptp(clean, axis=0).max() < 1e-9
        noisy = np.linalg.norm(tennis.markers[:, idx[i]] - tennis.markers[:, idx[j]], axis=-1)
        dev = np.abs(noisy - clean[0])
        bound = 5 * (s.soft_tissue_mm[idx[i]] + s.soft_tissue_mm[idx[j]])
        assert np.nanmax(dev - bound) < 0, SEGMENTS[seg]
        assert np.nanmax(dev) > 0.1           # the noise is there
    # RMS displacement as configured (3D), per marker
    d = tennis.markers - tennis.markers_clean
    rms = np.sqrt(np.nanmean(np.sum(d * d, axis=-1), axis=0))
    np.testing.assert_allclose(rms, s.soft_tissue_mm, rtol=0.25)
    assert np.isnan(tennis.markers).any() and not np.isnan(tennis.markers_clean).any()


def test_protocol_weights_reproduce_keypoints(tennis):
    w = true_protocol_weights(tennis.subject)
    assert w.shape == (17, 3) and np.isfinite(w).all()
    off = tennis.marker_frame_offset
    joints = protocol_joints(tennis.markers_clean, tennis.marker_labels, w)[off:off + tennis.n_frames]
    assert np.abs(joints - tennis.keypoints3d).max() < 1e-6
    # Independent check: paper Eq. 5 by least squares over the frames gives the same w.
    lab = {m: i for i, m in enumerate(tennis.marker_labels)}
    m1, m2, m3 = (tennis.markers_clean[off:off + tennis.n_frames, lab[m]] for m in ("RWRA", "RWRB", "RFRA"))
    v1, v2 = m2 - m1, m3 - m1
    v3 = np.cross(v1, v2)
    A = np.stack([v / np.linalg.norm(v, axis=-1, keepdims=True) for v in (v1, v2, v3)], axis=-1)
    wl = np.linalg.lstsq(A.reshape(-1, 3), (tennis.keypoints3d[:, 10] - m1).ravel(), rcond=None)[0]
    np.testing.assert_allclose(wl, w[10], atol=1e-6)
    # keypoints are offset from the joint centres (paper Fig. 8), by a few cm
    gap = np.linalg.norm(tennis.keypoints3d - tennis.joint_centres, axis=-1)
    assert 20 < gap[:, 11].mean() < 80 and np.ptp(gap, axis=0).max() < 1e-9


def test_marker_frame_offset_alignment(tennis):
    off = tennis.marker_frame_offset
    assert off == 5
    assert tennis.markers.shape[0] == tennis.n_frames + off + 3
    lab = {m: i for i, m in enumerate(tennis.marker_labels)}
    # the left knee keypoint is a fixed point of the thigh frame of its markers
    knee = tennis.keypoints3d[:, 13]
    mk = tennis.markers_clean[off:off + tennis.n_frames, lab["LKNE"]]
    d = np.linalg.norm(knee - mk, axis=-1)
    assert np.ptp(d) < 1e-9
    wrong = np.linalg.norm(knee - tennis.markers_clean[off + 1:off + 1 + tennis.n_frames, lab["LKNE"]], axis=-1)
    assert np.ptp(wrong) > 1.0


@pytest.fixture(scope="module")
def rom_with_errors():
    errors = DetectorErrors.harsh(pixel_sigma=1.5).replace(swap_rate=0.03, outlier_rate=0.02, miss_rate=0.04)
    return synth_trial("range_of_motion", seed=1, errors=errors)        # 900 frames x 7 cams x 17


def test_detector_error_rates_as_configured(rom_with_errors):
    t = rom_with_errors
    codes = t.error_kind
    seen = codes != OUTSIDE
    n = seen.sum()
    rate = {k: (codes == k).sum() / n for k in (SWAPPED, OUTLIER, MISSED, OCCLUDED)}
    assert abs(rate[MISSED] - 0.04) < 0.006
    assert abs(rate[OUTLIER] - 0.02) < 0.005
    assert abs(rate[SWAPPED] - 0.03) < 0.012        # runs over frames: fewer independent draws
    assert 0.05 < rate[OCCLUDED] < 0.45
    kp = t.keypoints2d
    conf = kp[..., 2]
    assert np.isnan(kp[..., 0][codes == MISSED]).all() and (conf[codes == MISSED] == 0).all()
    assert np.isnan(kp[..., 0][codes == OUTSIDE]).all()
    assert conf[codes == SWAPPED].min() >= 0.75           # swaps are confident
    assert conf[codes == OCCLUDED].max() <= 0.4            # occlusions are not
    assert conf[codes == OK].min() >= 0.8
    uv = t.rig.project(t.keypoints3d).swapaxes(1, 2)      # keypoints2d layout (F, C, J, 2)
    res = kp[..., :2] - uv
    ok = codes == OK
    np.testing.assert_allclose(res[ok].std(axis=0), 1.5, rtol=0.05)
    occ = np.linalg.norm(res[codes == OCCLUDED], axis=-1)
    assert np.median(occ) > 10 and occ.max() < 40 + 8 * 1.5
    # swapped points sit at the twin's projection
    sw = codes == SWAPPED
    twin = uv[:, :, list(FLIP_PERMUTATION)]
    assert np.abs(kp[..., :2][sw] - twin[sw]).max() < 8 * 1.5


def test_detector_defaults_are_the_real_profile():
    # Constant offsets per camera and joint, jitter per frame, strays at a measured distance,
    # face points missed far more often than body joints (qa/synth/detector.py docstring).
    t = synth_trial("range_of_motion", seed=4)
    e, codes, kp = t.errors, t.error_kind, t.keypoints2d
    assert (e.pixel_sigma, e.bias_sigma, e.outlier_error_px) == (4.8, 9.2, (53.0, 238.0))
    uv = np.swapaxes(t.rig.project(t.keypoints3d), 1, 2)                   # (F, C, J, 2), as keypoints2d
    res = kp[..., :2] - uv
    ok = codes == OK
    masked = np.where(ok[..., None], res, np.nan)
    def mean_over_frames(a):
        n = np.isfinite(a).sum(axis=0)
        return np.where(n > 0, np.nansum(a, axis=0) / np.maximum(n, 1), np.nan)
    offset = mean_over_frames(masked)                                      # (C, J, 2) over 900 frames
    jitter = (masked - offset)[np.isfinite(masked).all(axis=-1)]
    np.testing.assert_allclose(jitter.std(axis=0), 4.8, rtol=0.05)
    np.testing.assert_allclose(offset[np.isfinite(offset).all(axis=-1)].std(axis=0), 9.2, rtol=0.25)   # 7 x 17 draws
    seen = codes != OUTSIDE
    out = np.linalg.norm(res[codes == OUTLIER] - offset[None].repeat(len(kp), 0)[codes == OUTLIER], axis=-1)
    out = out[np.isfinite(out)]                             # (camera-joints with an offset estimate)
    assert abs((codes == OUTLIER).sum() / seen.sum() - 0.016) < 0.004
    assert out.min() > 53 - 8 * 4.8 and out.max() < 238 + 8 * 4.8 and 100 < np.median(out) < 190
    face = [0, 1, 2, 3, 4]
    miss_face = (codes[:, :, face] == MISSED).sum() / seen[:, :, face].sum()
    miss_body = (codes[:, :, 5:] == MISSED).sum() / seen[:, :, 5:].sum()
    assert abs(miss_face - 0.20) < 0.02 and abs(miss_body - 0.004) < 0.003
    conf = kp[..., 2][ok]
    assert abs(conf.mean() - 0.59) < 0.03 and abs(conf.std() - 0.14) < 0.03
    # The offset is constant over the trial: the mean residual of the first and second half agree.
    half = len(kp) // 2
    first, second = (mean_over_frames(masked[sl]) for sl in (slice(None, half), slice(half, None)))
    both = np.isfinite(first).all(axis=-1) & np.isfinite(second).all(axis=-1)
    assert np.abs(first - second)[both].mean() < 1.0 and np.abs(offset[both]).mean() > 5.0


def test_detector_off_is_only_pixel_noise():
    t = synth_trial("jump", seed=2, errors=DetectorErrors.off(pixel_sigma=2.0))
    codes = t.error_kind
    assert set(np.unique(codes)) <= {OK, OUTSIDE}
    uv = t.rig.project(t.keypoints3d).swapaxes(1, 2)      # keypoints2d layout (F, C, J, 2)
    res = (t.keypoints2d[..., :2] - uv)[codes == OK]
    np.testing.assert_allclose(res.std(axis=0), 2.0, rtol=0.05)
    assert np.abs(res.mean(axis=0)).max() < 0.1
    assert t.keypoints2d[..., 2][codes == OK].min() >= 0.8


@pytest.mark.parametrize("activity,joints,low,high", [
    ("tennis", [9, 10], 5.0, 20.0), ("baseball_pitch", [9, 10], 5.0, 20.0), ("soccer", [15, 16], 5.0, 20.0),
    ("volleyball", [9, 10], 5.0, 20.0), ("jump", [11, 12], 1.5, 5.0), ("static", list(range(17)), 0.0, 0.1),
    ("range_of_motion", list(range(17)), 0.2, 1.5)])
def test_speed_ranges(activity, joints, low, high):
    t = synth_trial(activity, seed=0, errors=DetectorErrors.off())
    peak = _speeds(t.keypoints3d, t.fps)[:, joints].max()
    assert low < peak < high
    kp = t.keypoints3d
    assert np.abs(kp[..., :2]).max() < 1300                       # inside the volume (arms may reach out)
    pelvis = kp[:, 11:13, :2].mean(axis=1)
    assert np.abs(pelvis).max() < 1000
    if activity not in ("jump", "volleyball", "tennis"):
        assert abs(kp[:, [15, 16], 2].min() - t.subject.lengths["ankle_height"]) < 25   # feet on the floor


def test_jump_rises_and_accelerations_are_sporty():
    t = synth_trial("jump", seed=0)
    hip = t.keypoints3d[:, 11:13, 2].mean(axis=1)
    assert 300 < hip.max() - hip[0] < 500
    s = synth_trial("tennis", seed=0)
    acc = np.linalg.norm(np.gradient(np.gradient(s.keypoints3d, 1 / 90, axis=0), 1 / 90, axis=0), axis=-1) / 1000
    assert 100 < acc[:, 10].max() < 1500


def test_keyframe_curve_is_c2_and_passes_keys_without_stopping():
    kt = np.array([0.0, 0.4, 0.7, 1.0, 1.5, 2.0, 2.6])
    kv = np.array([10.0, 60.0, 100.0, 20.0, 20.0, -30.0, -30.0])
    np.testing.assert_allclose(keyframe_curve(kt, kv, kt), kv, atol=1e-12)
    dt = 1e-5

    def deriv(x, k):            # one-sided finite differences just left / right of x
        f = [keyframe_curve(kt, kv, np.array([x + s * dt])) for s in range(-2, 3)]
        left, right = (f[2] - f[0]) / (2 * dt), (f[4] - f[2]) / (2 * dt)
        if k == 2:
            left, right = (f[2] - 2 * f[1] + f[0]) / dt ** 2, (f[4] - 2 * f[3] + f[2]) / dt ** 2
        return left[0], right[0]
    for x in kt[1:-1]:
        for k, tol in ((1, 0.05), (2, 5.0)):
            lo, hi = deriv(x, k)
            assert abs(lo - hi) < tol + 1e-3 * abs(lo), (x, k, lo, hi)
    # the monotone key at 0.4 is passed at speed (the old blend stopped there), the turn at 0.7 is not
    assert deriv(0.4, 1)[0] > 100.0 and abs(deriv(0.7, 1)[0]) < 0.05
    t = np.linspace(-0.2, 2.8, 30001)
    y = keyframe_curve(kt, kv, t)
    i = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, kt.size - 2)
    assert (y <= np.maximum(kv[i], kv[i + 1]) + 1e-9).all() and (y >= np.minimum(kv[i], kv[i + 1]) - 1e-9).all()
    hold = (t > 1.0) & (t < 1.5)
    assert np.ptp(y[hold]) < 1e-9                          # equal keys hold flat, no ripple
    v = np.gradient(y, t)
    assert abs(v[np.searchsorted(t, 0.0)]) < 0.5 and abs(v[-1]) < 1e-9     # starts and ends at rest


@pytest.mark.parametrize("activity", ["baseball_pitch", "soccer", "jump", "static", "range_of_motion", "tennis"])
def test_planted_feet_stay_put_and_never_sink(activity):
    t = synth_trial(activity, seed=0, errors=DetectorErrors.off())
    sole = to_world(t.segment_rotations, t.segment_origins, t.subject.contact_segments, t.subject.contact_local)
    speed = np.linalg.norm(np.gradient(sole[..., :2], 1 / t.fps, axis=0), axis=-1)       # mm/s
    planted = sole[..., 2] < 2.0                           # the floor is a soft minimum: <= 1.4 mm hover
    assert planted.mean() > 0.2
    assert np.median(speed[planted]) < 3.0, np.median(speed[planted])
    assert sole[..., 2].min() > -0.01                      # never into the floor
    if activity in ("static", "range_of_motion"):
        assert sole[..., 2].min(axis=1).max() < 1.5        # and never hovers while standing


def test_volleyball_feet_mostly_planted():
    # The approach jump has double-support phases where the scripted legs move the feet apart;
    # root translation cannot pin both, so this one slides more than the others (documented).
    t = synth_trial("volleyball", seed=0, errors=DetectorErrors.off())
    sole = to_world(t.segment_rotations, t.segment_origins, t.subject.contact_segments, t.subject.contact_local)
    speed = np.linalg.norm(np.gradient(sole[..., :2], 1 / t.fps, axis=0), axis=-1)
    planted = sole[..., 2] < 2.0
    assert np.median(speed[planted]) < 30.0 and sole[..., 2].min() > -0.01


def test_tennis_serve_contact_looks_like_a_serve():
    for seed in (0, 3):
        t = synth_trial("tennis", seed=seed, errors=DetectorErrors.off())
        kp = t.keypoints3d
        f = int(np.argmax(kp[:, 10, 2]))                    # contact: the hitting wrist at its highest
        assert 1.15 < kp[f, 10, 2] / t.subject.stature < 1.3
        arm = kp[f, 10] - kp[f, 6]
        assert np.degrees(np.arccos(arm[2] / np.linalg.norm(arm))) < 30      # nearly vertical above the shoulder
        off = t.marker_frame_offset
        R = t.segment_rotations[off + f]
        assert R[SEGMENT_INDEX["thorax"], :, 2] @ R[SEGMENT_INDEX["pelvis"], :, 1] > 0.2   # leans to the left
        assert kp[f, 9, 2] < kp[f, 5, 2]                  # the tossing arm has dropped below its shoulder
        speed = _speeds(kp, t.fps)[:, 10]
        assert 10.0 < speed[f - 12:f + 1].max() < 20.0       # the whip peaks just before contact


def test_determinism_and_windows():
    a = synth_trial("soccer", seed=7, n_frames=60)
    b = synth_trial("soccer", seed=7, n_frames=60)
    for name in ("keypoints3d", "keypoints2d", "error_kind", "markers", "markers_clean"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    c = synth_trial("soccer", seed=8, n_frames=60)
    assert not np.allclose(a.keypoints3d, c.keypoints3d)
    assert a.keypoints3d.shape == (60, 17, 3) and a.keypoints2d.shape == (60, 7, 17, 3)
    assert a.markers.shape == (68, 40, 3)
    with pytest.raises(InputError, match="unknown activity 'curling'"):
        synth_trial("curling")
    with pytest.raises(InputError, match="n_frames is 3"):
        synth_trial("jump", n_frames=3)
    with pytest.raises(InputError, match="swap_rate"):
        DetectorErrors(swap_rate=1.5)


def test_c3d_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    markers = rng.normal(500, 300, (20, 3, 3))
    markers[4:7, 1] = np.nan
    path = tmp_path / "m.c3d"
    write_c3d(path, markers, ["LASI", "RASI", "C7"], fps=90.0, subject_prefix="S01")
    c = ezc3d.c3d(str(path))
    assert list(c["parameters"]["POINT"]["LABELS"]["value"]) == ["S01:LASI", "S01:RASI", "S01:C7"]
    assert c["parameters"]["POINT"]["RATE"]["value"][0] == 90.0
    assert c["parameters"]["POINT"]["UNITS"]["value"][0] == "mm"
    pts = c["data"]["points"][:3].transpose(2, 1, 0)
    res = c["data"]["meta_points"]["residuals"][0].T
    gap = np.isnan(markers).any(-1)
    assert (res[gap] < 0).all() and (res[~gap] > 0).all()
    assert np.isnan(pts[gap]).all()
    np.testing.assert_allclose(pts[~gap], markers[~gap], atol=1e-3)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "session"
    write_session(out, seed=1, activities=("tennis", "jump"), n_frames=40, subject_prefix="S01")
    return out


def test_session_is_complete_and_valid(session):
    s = load_session(session)
    names = [t.name for t in s.trials]
    assert names == ["static_01", "rom_01", "tennis_01", "jump_01"]
    assert [t.kind for t in s.trials] == ["calibration", "calibration", "evaluation", "evaluation"]
    assert s.fps == 90.0 and all(t.marker_frame_offset == 5 for t in s.trials)
    assert s.subject == "S01"
    kp = load_keypoints2d(s.trial("tennis_01").keypoints2d)
    assert kp.keypoints.shape == (40, 7, 17, 3) and kp.cameras == make_rig(seed=1).names
    c = ezc3d.c3d(str(s.trial("tennis_01").markers))
    assert c["data"]["points"].shape == (4, 40, 48)
    assert c["parameters"]["POINT"]["LABELS"]["value"][0].startswith("S01:")
    gt = np.load(session / "ground_truth.npz", allow_pickle=False)
    assert gt["tennis_01/keypoints3d"].shape == (40, 17, 3)
    assert gt["tennis_01/error_kind"].shape == (40, 7, 17)
    np.testing.assert_allclose(gt["protocol_weights"], true_protocol_weights(make_subject(seed=1)))
    # the C3D markers agree with the truth where valid (within soft tissue)
    pts = c["data"]["points"][:3].transpose(2, 1, 0)
    clean = gt["tennis_01/markers_clean"]
    d = np.linalg.norm(pts - clean, axis=-1)
    assert np.nanmax(d) < 30
    if VALIDATOR.is_file():
        r = subprocess.run([sys.executable, str(VALIDATOR), str(session)], capture_output=True, text=True)
        assert r.returncode == 0 and "valid" in r.stdout, r.stdout + r.stderr


def test_session_rerun_is_identical(session, tmp_path):
    out = tmp_path / "again"
    write_session(out, seed=1, activities=("tennis", "jump"), n_frames=40, subject_prefix="S01")
    for name in ("ground_truth.npz", "session.toml", "calibration.toml", "trials/jump_01/markers.c3d"):
        assert (out / name).read_bytes() == (session / name).read_bytes(), name
    a = np.load(out / "trials/jump_01/keypoints2d.npz", allow_pickle=False)["keypoints"]
    np.testing.assert_array_equal(a, np.load(session / "trials/jump_01/keypoints2d.npz", allow_pickle=False)["keypoints"])


def test_refuses_non_empty_folder(session, capsys):
    with pytest.raises(InputError, match="not empty"):
        write_session(session)
    assert main(["synth", str(session), "--frames", "20"]) == 2
    assert "not empty" in capsys.readouterr().err


def test_cli_writes_session(tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["synth", str(out), "--seed", "2", "--frames", "20", "--activities", "soccer",
                 "--no-errors"]) == 0
    assert "wrote" in capsys.readouterr().out
    gt = np.load(out / "ground_truth.npz", allow_pickle=False)
    assert set(np.unique(gt["soccer_01/error_kind"])) <= {OK, OUTSIDE}
    assert main(["synth", str(tmp_path / "x"), "--frames", "3"]) == 2


# Each sport of the paper's Table 2 as the synthetic lab must move it (right-handed,
# right-footed athlete): the joint that moves fastest, how far the feet leave the
# floor (mm above standing), how one-sided the movement is, and whether it has a
# run-up (the pelvis faster than 3 m/s over the floor; below 2.5 m/s without).
SPORTS = {
    "baseball_pitch": ("right_wrist", (0, 100), ("right_wrist", "left_wrist", 1.3), False),
    "jump": ("wrist", (300, 700), ("right_wrist", "left_wrist", None), False),
    "tennis": ("right_wrist", (50, 300), ("right_wrist", "left_wrist", 1.3), False),
    "volleyball": ("right_wrist", (300, 800), ("right_wrist", "left_wrist", None), True),
    "soccer": ("right_ankle", (0, 100), ("right_ankle", "left_ankle", 1.5), True),
}


@pytest.mark.parametrize("activity", list(SPORTS))
def test_activities_cover_the_paper(activity):
    # Table 2's five activities, in its order, each with a movement of its own: a
    # script swapped, missing or shared between two sports fails here.
    from sportspose.protocols.skeleton import JOINT_INDEX, JOINT_NAMES
    assert ACTIVITIES == tuple(SPORTS)
    fastest, airborne, (side, other, ratio), run_up = SPORTS[activity]
    t = synth_trial(activity, seed=0, errors=DetectorErrors.off())
    peak = _speeds(t.keypoints3d, t.fps).max(axis=0)                        # (17,) m/s
    assert fastest in JOINT_NAMES[int(np.argmax(peak))]
    ankles = t.keypoints3d[:, [JOINT_INDEX["left_ankle"], JOINT_INDEX["right_ankle"]], 2]
    lift = ankles.min(axis=1).max() - t.subject.lengths["ankle_height"]     # both feet off the floor
    assert airborne[0] <= lift < airborne[1], lift
    a, b = peak[JOINT_INDEX[side]], peak[JOINT_INDEX[other]]
    if ratio is None:
        assert abs(a - b) < 0.1 * max(a, b)                                 # both arms swing alike
    else:
        assert a > ratio * b                                                # one arm (foot) leads
    pelvis = t.keypoints3d[:, [JOINT_INDEX["left_hip"], JOINT_INDEX["right_hip"]]].mean(axis=1)
    ground_speed = _speeds(pelvis[:, None, :2], t.fps).max()
    assert ground_speed > 3.0 if run_up else ground_speed < 2.5, ground_speed


def test_points_outside_the_image_are_nan_with_zero_confidence():
    # The default rig sees the whole body; zoom one camera so that part of it falls outside.
    rig = make_rig(seed=0)
    cam = rig[0]
    K = cam.matrix.copy()
    K[:2, :2] *= 3.0
    zoomed = rig.replace_cameras([cam.replace(matrix=K)] + list(rig.cameras[1:]))
    t = synth_trial("jump", seed=0, n_frames=60, rig=zoomed)
    codes, kp = t.error_kind, t.keypoints2d
    uv = zoomed[0].project(t.keypoints3d)
    inside = zoomed[0].in_image(uv) & (zoomed[0].depth(t.keypoints3d) > 0)
    assert 0.1 < (~inside).mean() < 0.9                    # the test exercises both cases
    np.testing.assert_array_equal(codes[:, 0] == OUTSIDE, ~inside)
    assert np.isnan(kp[:, 0][~inside][:, :2]).all() and (kp[:, 0][~inside][:, 2] == 0).all()
    reported = (codes != MISSED) & (codes != OUTSIDE)
    xy = kp[..., :2][reported]
    assert np.isfinite(xy).all()
    assert (xy >= 0).all() and (xy <= np.array(cam.size) - 1).all()     # every reported point lies in the image


def test_side_views_swap_more_often_than_front_views(rom_with_errors):
    t = rom_with_errors
    off = t.marker_frame_offset
    lateral = t.segment_rotations[off:off + t.n_frames, 0, :, 1]          # pelvis left axis (F, 3)
    view = t.keypoints3d[:, 11:13].mean(axis=1)[:, None] - t.rig.centers[None]
    view /= np.linalg.norm(view, axis=-1, keepdims=True)
    side = np.abs(np.einsum("fcd,fd->fc", view, lateral))
    swapping = (t.error_kind == SWAPPED).any(axis=-1)
    assert (side > 0.7).sum() > 500 and (side < 0.3).sum() > 500
    assert swapping[side > 0.7].mean() > 1.5 * swapping[side < 0.3].mean()


DATA_SAMPLES = Path(__file__).resolve().parents[1] / "data_samples"


def _assert_same_values(written, committed, rel):
    """Equal files, or equal to the last bits of a float: numpy and BLAS builds may differ there."""
    if written.read_bytes() == committed.read_bytes():
        return
    if rel.suffix == ".npz":
        with np.load(written, allow_pickle=False) as a, np.load(committed, allow_pickle=False) as b:
            assert sorted(a.files) == sorted(b.files), f"data_samples/{rel}: members differ"
            for key in a.files:
                x, y = a[key], b[key]
                assert x.dtype == y.dtype and x.shape == y.shape, f"data_samples/{rel}:{key} differs"
                if x.dtype.kind == "f":
                    np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-9, equal_nan=True,
                                               err_msg=f"data_samples/{rel}:{key}")
                else:
                    np.testing.assert_array_equal(x, y, err_msg=f"data_samples/{rel}:{key}")
    elif rel.suffix == ".toml":
        number = re.compile(r"-?\d+\.\d+(?:e-?\d+)?")
        a, b = written.read_text(), committed.read_text()
        assert number.sub("#", a) == number.sub("#", b), f"data_samples/{rel}: text differs"
        np.testing.assert_allclose([float(v) for v in number.findall(a)],
                                   [float(v) for v in number.findall(b)], rtol=1e-12, atol=1e-15,
                                   err_msg=f"data_samples/{rel}")
    else:
        raise AssertionError(f"data_samples/{rel} differs")


@pytest.mark.skipif(not (DATA_SAMPLES / "session.toml").is_file(), reason="data_samples/ is not in this checkout")
def test_data_samples_are_what_synth_writes_today(tmp_path):
    # data_samples/ is committed output of `sportspose synth data_samples --seed 0 --frames 150`:
    # a change to the synthetic lab must regenerate it (the demo and docs rely on it).
    out = tmp_path / "data_samples"
    assert main(["synth", str(out), "--seed", "0", "--frames", "150"]) == 0
    written = sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
    committed = sorted(p.relative_to(DATA_SAMPLES) for p in DATA_SAMPLES.rglob("*") if p.is_file())
    assert written == committed
    for rel in written:
        _assert_same_values(out / rel, DATA_SAMPLES / rel, rel)
