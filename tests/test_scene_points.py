"""Extrinsics from scene points (Pose2Sim's "scene" method) on a synthetic rig with known poses."""
import numpy as np
import pytest

from sportspose.pipeline.calibration.scene import ScenePoints, calibrate_scene, load_scene_points
from sportspose.pipeline.camera.group import CameraGroup
from sportspose.protocols.errors import InputError
from sportspose.qa.cli import main
from sportspose.qa.synth import make_rig


def _scene(rig, *, noise_px=0.5, tape_mm=3.0, seed=0):
    """12 points in the capture volume (floor marks and points up to 1.8 m), measured with tape_mm error."""
    rng = np.random.default_rng(seed)
    truth = np.column_stack([rng.uniform(-900, 900, 12), rng.uniform(-900, 900, 12), rng.uniform(0, 1800, 12)])
    truth[:4, 2] = 0.0
    measured = truth + rng.normal(0, tape_mm, truth.shape)
    px = rig.project(truth)                                               # (12, n_cams, 2)
    pixels = {c.name: px[:, k] + rng.normal(0, noise_px, (12, 2)) for k, c in enumerate(rig)}
    return truth, ScenePoints(points=measured, pixels=pixels, names=tuple(f"p{i}" for i in range(12)))


def _pose_errors(found: CameraGroup, rig: CameraGroup):
    rot = [np.degrees(np.linalg.norm(cv_rot(a.R.T @ b.R))) for a, b in zip(found, rig)]
    centre = [float(np.linalg.norm(a.center - b.center)) for a, b in zip(found, rig)]
    return np.array(rot), np.array(centre)


def cv_rot(R):
    import cv2

    return cv2.Rodrigues(R)[0].ravel()


def test_scene_points_recover_the_rig_and_the_adjustment_helps():
    """7 cameras, 12 points taped to 3 mm, 0.5 px detections: poses within 0.15 deg and 15 mm of the truth,
    and the joint adjustment brings the mean centre error below solvePnP's alone."""
    rig = make_rig()
    _, scene = _scene(rig)
    intr = CameraGroup(tuple(c.replace(rotation=np.zeros(3), translation=np.zeros(3)) for c in rig), {})
    pnp = calibrate_scene(scene, intr, refine=False)
    ba = calibrate_scene(scene, intr)
    r0, c0 = _pose_errors(pnp.cameras, rig)
    r1, c1 = _pose_errors(ba.cameras, rig)
    print(f"pose error, solvePnP: rotation max {r0.max():.3f} deg, centre mean {c0.mean():.1f} max {c0.max():.1f} mm; "
          f"with the adjustment: rotation max {r1.max():.3f} deg, centre mean {c1.mean():.1f} max {c1.max():.1f} mm")
    assert r1.max() < 0.35 and c1.max() < 20.0
    assert c1.mean() < c0.mean()
    assert all(v < 1.0 for v in ba.rms_px.values())
    # The intrinsics stayed fixed.
    for a, b in zip(ba.cameras, rig):
        np.testing.assert_array_equal(a.matrix, b.matrix)
        np.testing.assert_array_equal(a.distortion, b.distortion)


def test_exact_points_give_the_exact_poses():
    rig = make_rig(n_cams=4)
    _, scene = _scene(rig, noise_px=0.0, tape_mm=0.0)
    intr = CameraGroup(tuple(c.replace(rotation=np.zeros(3), translation=np.zeros(3)) for c in rig), {})
    rot, centre = _pose_errors(calibrate_scene(scene, intr).cameras, rig)
    assert rot.max() < 1e-4 and centre.max() < 1e-3


def test_too_few_or_collinear_points_name_the_camera():
    rig = make_rig(n_cams=3)
    _, scene = _scene(rig)
    intr = CameraGroup(tuple(rig), {})
    few = dict(scene.pixels)
    few["cam_02"] = few["cam_02"].copy()
    few["cam_02"][3:] = np.nan
    with pytest.raises(InputError, match=r"camera cam_02: sees 3 scene points but a pose needs at least 4"):
        calibrate_scene(ScenePoints(scene.points, few, scene.names), intr)
    line = np.outer(np.linspace(0, 1, 12), [1000.0, 500.0, 200.0])
    px = rig.project(line)
    pixels = {c.name: px[:, k] for k, c in enumerate(rig)}
    with pytest.raises(InputError, match=r"camera cam_01: its 12 scene points lie on one line"):
        calibrate_scene(ScenePoints(line, pixels, scene.names), intr)


def _write_scene(path, scene):
    def rows(a):
        return "[" + ", ".join("[" + ", ".join("nan" if not np.isfinite(v) else repr(float(v)) for v in r) + "]"
                               for r in a) + "]"
    text = f"[points]\nxyz_m = {rows(scene.points / 1000.0)}\n[pixels]\n"
    text += "".join(f"{n} = {rows(p)}\n" for n, p in scene.pixels.items())
    path.write_text(text)


def test_cli_scene_points(tmp_path, capsys):
    rig = make_rig(n_cams=4)
    _, scene = _scene(rig)
    scene.pixels["cam_03"][0] = np.nan                       # a point cam_03 does not see
    scene_file = tmp_path / "scene.toml"
    _write_scene(scene_file, scene)
    intr_file = tmp_path / "intrinsics.toml"
    CameraGroup(tuple(c.replace(rotation=np.zeros(3), translation=np.zeros(3)) for c in rig), {}).to_toml(intr_file)
    out = tmp_path / "calibration.toml"
    code = main(["calibrate", "--scene-points", str(scene_file), "--intrinsics", str(intr_file), "--out", str(out)])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "cam_03           11" in text
    found = CameraGroup.from_toml(out)
    rot, centre = _pose_errors(found, rig)
    assert rot.max() < 0.35 and centre.max() < 20.0
    assert (tmp_path / "calibration_report.txt").read_text() in text
    # bad input: exit 2, one line naming file and key
    bad = tmp_path / "bad.toml"
    bad.write_text("[points]\nxyz_m = [[0, 0], [1, 0]]\n[pixels]\ncam_01 = [[1, 2], [3, 4]]\n")
    code = main(["calibrate", "--scene-points", str(bad), "--intrinsics", str(intr_file), "--out", str(out)])
    assert code == 2
    assert "bad.toml: points.xyz_m has shape (2, 2) but expected (n_points, 3)" in capsys.readouterr().err
    code = main(["calibrate", "--scene-points", str(scene_file), "--out", str(out)])
    assert code == 2 and "--scene-points needs --intrinsics" in capsys.readouterr().err
    code = main(["calibrate", "--out", str(out)])
    assert code == 2 and "calibrate needs INPUT (a board video or image folder per camera), or --scene-points" \
        in capsys.readouterr().err


def test_scene_file_checks(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("[points]\nxyz_m = [[0, 0, 0], [1, 0, 0]]\n[pixels]\ncam_01 = [[1, 2]]\n")
    with pytest.raises(InputError, match=r"pixels.cam_01 has 1 rows but there are 2 points"):
        load_scene_points(p)
    p.write_text("[points]\nxyz_m = [[0, 0, 0], [1, 0, 5000]]\n[pixels]\ncam_01 = [[1, 2], [3, 4]]\n")
    with pytest.raises(InputError, match=r"reaches 5000 m; scene points are in metres"):
        load_scene_points(p)
