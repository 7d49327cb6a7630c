"""The extrinsics refined from keypoints (pipeline/calibration/refine_extrinsics): synthetic scenes with known truth."""
import numpy as np
import pytest

from sportspose.pipeline.calibration.refine_extrinsics import refine_extrinsics, umeyama
from sportspose.pipeline.camera.rotation import matrix_to_rodrigues, rodrigues_to_matrix
from sportspose.protocols.errors import InputError
from sportspose.qa.synth import make_rig, synth_trial

FPS = 90.0


def _angle(a, b):
    """Angle between two rotation matrices, degrees (explicit: arccos of (trace - 1) / 2)."""
    c = (np.trace(a @ b.T) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1, 1))))


def _keypoints(rig, joints, rng, *, sigma=1.0, outliers=0.0, confidence=0.9):
    """Detections (frames, cams, 17, 3): the true joints projected, Gaussian noise, a share displaced 50-200 px."""
    px = rig.project(joints).transpose(0, 2, 1, 3)                       # (F, C, 17, 2)
    px = px + rng.normal(0, sigma, px.shape)
    if outliers:
        hit = rng.random(px.shape[:3]) < outliers
        angle = rng.uniform(0, 2 * np.pi, hit.sum())
        r = rng.uniform(50, 200, hit.sum())
        px[hit] += np.stack([r * np.cos(angle), r * np.sin(angle)], axis=-1)
    conf = np.full(px.shape[:3] + (1,), confidence)
    return np.concatenate([px, conf], axis=-1)


@pytest.fixture(scope="module")
def scene():
    """A 4-camera rig and three 100-frame trials of true joints (tennis, jump, soccer)."""
    rig = make_rig(seed=1, n_cams=4)
    joints = [synth_trial(act, seed=i, n_frames=100, rig=rig, fps=FPS).keypoints3d
              for i, act in enumerate(("tennis", "jump", "soccer"))]
    return rig, joints


def _turned(rig, index, degrees, axis=(0.3, 1.0, -0.2)):
    """The rig with one camera turned about its own centre (its centre stays where it was)."""
    axis = np.asarray(axis) / np.linalg.norm(axis)
    D = rodrigues_to_matrix(np.radians(degrees) * axis)
    cams = [c if i != index else c.replace(rotation=matrix_to_rodrigues(D @ c.R), translation=D @ c.translation)
            for i, c in enumerate(rig)]
    return rig.replace_cameras(cams)


def test_umeyama_recovers_a_known_similarity():
    rng = np.random.default_rng(3)
    src = rng.normal(0, 1000, (6, 3))
    R = rodrigues_to_matrix(np.array([0.2, -0.5, 0.9]))
    t, s = np.array([120.0, -40.0, 900.0]), 1.037
    sim = umeyama(src, s * src @ R.T + t)
    assert np.allclose(sim.rotation, R, atol=1e-10)
    assert sim.scale == pytest.approx(s, rel=1e-10)
    assert np.allclose(sim.translation, t, atol=1e-6)
    assert sim.angle_deg == pytest.approx(np.degrees(np.linalg.norm([0.2, -0.5, 0.9])), rel=1e-9)
    # a mirror image is not a rotation: the best proper rotation, never a reflection
    mirrored = src * np.array([1.0, 1.0, -1.0])
    assert np.linalg.det(umeyama(src, mirrored).rotation) == pytest.approx(1.0)


def test_umeyama_refuses_centres_on_a_line():
    line = np.outer(np.arange(4.0), [1.0, 2.0, 0.5])
    with pytest.raises(InputError, match="on one line"):
        umeyama(line, line)


def test_a_turned_camera_is_recovered_and_the_others_stay(scene):
    rig, joints = scene
    rng = np.random.default_rng(0)
    trials = [(f"t{i}", _keypoints(rig, j, rng, sigma=1.0, outliers=0.02), rig.names) for i, j in enumerate(joints)]
    bad = _turned(rig, 1, 1.0)
    assert _angle(bad[1].R, rig[1].R) == pytest.approx(1.0, abs=1e-9)
    ref = refine_extrinsics(bad, trials, fps=FPS)
    errors = [_angle(a.R, b.R) for a, b in zip(ref.cameras, rig)]
    assert errors[1] < 0.1                                              # the turned camera recovered
    assert max(errors[0], errors[2], errors[3]) < 0.05                  # the others stay
    assert ref.rotation_change_deg[1] == pytest.approx(1.0, abs=0.1)
    assert max(np.linalg.norm(a.center - b.center) for a, b in zip(ref.cameras, rig)) < 5.0
    # the gauge: the world frame and scale are the original's
    spread = lambda g: np.linalg.norm(g.centers - g.centers.mean(axis=0), axis=1).mean()  # noqa: E731
    assert spread(ref.cameras) / spread(bad) == pytest.approx(1.0, abs=0.005)
    assert ref.median_after_px < ref.median_before_px
    assert set(ref.noise_px) == {"t0", "t1", "t2"} and ref.refined == rig.names and ref.fixed == ()
    # each trial's noise re-estimated on the refined rig: the detections' 1 px per axis, not the bumped camera's
    assert all(0.7 < v < 1.5 for v in ref.noise_px.values())
    assert not ref.warnings


def test_a_camera_in_no_trial_is_named_and_kept(scene):
    rig5 = make_rig(seed=1, n_cams=5)
    rng = np.random.default_rng(1)
    joints = scene[1]
    four = rig5.subset(rig5.names[:4])
    trials = [(f"t{i}", _keypoints(four, j, rng), four.names) for i, j in enumerate(joints)]
    bad = _turned(rig5, 0, 0.5)
    ref = refine_extrinsics(bad, trials, fps=FPS)
    assert ref.fixed == ("cam_05",)
    assert any("camera cam_05 is in no trial" in w for w in ref.warnings)
    assert np.array_equal(ref.cameras["cam_05"].rotation, bad["cam_05"].rotation)
    assert np.array_equal(ref.cameras["cam_05"].translation, bad["cam_05"].translation)
    assert ref.rotation_change_deg[4] == 0 and ref.centre_change_mm[4] == 0
    assert _angle(ref.cameras["cam_01"].R, rig5["cam_01"].R) < 0.1


def test_a_trial_with_too_few_joints_seen_twice_is_named(scene):
    rig, joints = scene
    rng = np.random.default_rng(2)
    good = _keypoints(rig, joints[0], rng)
    sparse = _keypoints(rig, joints[1][:3], rng)
    sparse[:, 1:, 3:] = np.nan                                           # 3 frames x 3 joints seen by 4 cameras
    sparse[:, 1:, 3:, 2] = 0.0
    ref = refine_extrinsics(rig, [("good", good, rig.names), ("sparse", sparse, rig.names)], fps=FPS)
    assert ref.trials == ("good",)
    assert any(w.startswith("trial sparse: 9 joint-frames seen by two cameras") for w in ref.warnings)
    with pytest.raises(InputError, match="trial sparse: 9 joint-frames"):
        refine_extrinsics(rig, [("sparse", sparse, rig.names)], fps=FPS)


def test_free_intrinsics_warn_where_the_keypoints_cannot_pin_them(scene):
    rig, joints = scene
    rng = np.random.default_rng(4)
    one_pose = np.repeat(joints[0][:1], 30, axis=0)                      # a person standing still, mid-image
    ref = refine_extrinsics(rig, [("still", _keypoints(rig, one_pose, rng), rig.names)], fps=FPS,
                            intrinsics="free")
    assert len(ref.warnings) == 4 and all("cannot pin its intrinsics" in w for w in ref.warnings)
    # points filling the cameras' views pin them: no warning, and a focal length 2 % off comes back
    centre = np.array([0.0, 0.0, 1000.0])
    cloud = centre + rng.uniform(-1500, 1500, (60, 17, 3)) * np.array([1.0, 1.0, 0.6])
    off = rig.replace_cameras([c.replace(matrix=c.matrix * np.array([[1.02], [1.02], [1.0]])) if i == 2 else c
                               for i, c in enumerate(rig)])
    ref = refine_extrinsics(off, [("cloud", _keypoints(rig, cloud, rng, sigma=0.5), rig.names)], fps=FPS,
                            intrinsics="free")
    assert not [w for w in ref.warnings if "intrinsics" in w]
    assert ref.cameras[2].focal[0] == pytest.approx(rig[2].focal[0], rel=0.003)


def test_a_calibration_that_puts_the_joints_behind_a_camera_is_refused(scene):
    rig, joints = scene
    rng = np.random.default_rng(5)
    kp = _keypoints(rig, joints[0], rng)
    flipped = _turned(rig, 2, 180.0, axis=(0.0, 1.0, 0.0))               # camera 3 faces away from the people
    with pytest.raises(InputError, match="behind a camera"):
        refine_extrinsics(flipped, [("t", kp, rig.names)], fps=FPS)


def test_a_camera_that_sees_too_little_is_named_and_kept(scene):
    rig5 = make_rig(seed=1, n_cams=5)
    rng = np.random.default_rng(6)
    kp = _keypoints(rig5, scene[1][0], rng)
    kp[:, 4] = np.nan                                                    # cam_05 sees 2 frames x 5 joints
    kp[:, 4, :, 2] = 0.0
    kp[:2, 4, :5] = _keypoints(rig5, scene[1][0][:2], rng)[:, 4, :5]
    ref = refine_extrinsics(rig5, [("t", kp, rig5.names)], fps=FPS)
    assert ref.fixed == ("cam_05",)
    assert any(w.startswith("camera cam_05 sees 10 joint-frames that another camera sees too") for w in ref.warnings)
    assert np.array_equal(ref.cameras["cam_05"].rotation, rig5["cam_05"].rotation)


@pytest.mark.parametrize("degrees", [3.0, 8.0])
def test_a_camera_knocked_by_several_degrees_comes_back(scene, degrees):
    """The first noise estimate is inflated by the knocked camera (tens of px); re-estimated on the refined rig
    the detections' own noise lets the keypoints outweigh the pose prior."""
    rig, joints = scene
    rng = np.random.default_rng(7)
    trials = [(f"t{i}", _keypoints(rig, j, rng, sigma=2.0, outliers=0.02), rig.names) for i, j in enumerate(joints)]
    ref = refine_extrinsics(_turned(rig, 1, degrees), trials, fps=FPS)
    errors = [_angle(a.R, b.R) for a, b in zip(ref.cameras, rig)]
    assert max(errors) < 0.15, errors
    assert ref.rotation_change_deg[1] == pytest.approx(degrees, abs=0.15)
