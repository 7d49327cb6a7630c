"""Qualisys QTM .qca.txt: Pose2Sim's convention, checked on the real file of Pose2Sim's demo and by hand."""
import cv2
import numpy as np
import pytest
from pose2sim_demo import POSE2SIM_TOML, QCA, calibration, keypoints, refined_rms, trc_joints
from scipy.spatial.transform import Rotation

from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.camera.importers import load_calibration
from sportspose.pipeline.camera.qualisys import from_qca, qca_text
from sportspose.pipeline.camera.view_rotation import rotate_view
from sportspose.protocols.errors import InputError
from sportspose.qa.cli import main
from sportspose.qa.synth import make_rig

POINTS = np.random.default_rng(0).uniform([-800, -800, 0], [800, 800, 2000], (50, 3))

# A camera at (1000, 0, 500) mm looking along world -X, image x = world +Y, image y (down) = world -Z:
# OpenCV's R has rows (0, 1, 0), (0, 0, -1), (-1, 0, 0); QTM writes M = diag(1, -1, -1) R. The video
# window starts at (100, 50); focal length 1000 px = 64000 sub-pixel units.
HAND_QCA = """<?xml version="1.0"?>
<calibration source="hand" type="regular">
 <cameras>
  <camera active="1" serial="51234" model="Miqus Video" viewrotation="0">
   <fov_video left="100" top="50" right="1379" bottom="849"/>
   <transform x="1000" y="0" z="500" r11="0" r12="1" r13="0" r21="0" r22="0" r23="1" r31="1" r32="0" r33="0"/>
   <intrinsic focallength="8" sensorMinU="0" sensorMaxU="122880" sensorMinV="0" sensorMaxV="69120"
    focalLengthU="64000" focalLengthV="64000" centerPointU="47360" centerPointV="28800" skew="0"
    radialDistortion1="0.05" radialDistortion2="-0.01" radialDistortion3="0" tangentalDistortion1="0.001"
    tangentalDistortion2="-0.002"/>
  </camera>
 </cameras>
</calibration>
"""


def _write(tmp_path, text, name="rig.qca.txt"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_hand_computed_camera(tmp_path):
    cam = from_qca(_write(tmp_path, HAND_QCA))["51234"]
    assert cam.size == (1280.0, 800.0)
    # centre (740, 450) px on the sensor, minus the video window's (100, 50) offset
    np.testing.assert_allclose(cam.matrix, [[1000, 0, 640], [0, 1000, 400], [0, 0, 1]])
    np.testing.assert_allclose(cam.R, [[0, 1, 0], [0, 0, -1], [-1, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(cam.center, [1000, 0, 500], atol=1e-9)
    np.testing.assert_allclose(cam.distortion, [0.05, -0.01, 0.001, -0.002, 0.0])     # as written
    # A point 2 m in front, 100 mm to world +Y (image right) and 50 mm up (image up), no distortion:
    # u = 640 + 1000 * 100 / 2000 = 690, v = 400 - 1000 * 50 / 2000 = 375.
    flat = cam.replace(distortion=np.zeros(5))
    np.testing.assert_allclose(flat.project([-1000.0, 100.0, 550.0]), [690.0, 375.0], atol=1e-9)
    # With the lens: OpenCV's own projection of the same camera.
    ref, _ = cv2.projectPoints(np.array([[-1000.0, 100.0, 550.0]]), cam.rotation, cam.translation,
                               np.asarray(cam.matrix), np.asarray(cam.distortion))
    np.testing.assert_allclose(cam.project([-1000.0, 100.0, 550.0]), ref.reshape(2), atol=1e-9)
    assert from_qca(_write(tmp_path, HAND_QCA), distortion_divisor=64)[0].distortion[0] == pytest.approx(0.05 / 64)


def _angle_deg(R1, R2):
    return float(np.degrees(Rotation.from_matrix(R1.T @ R2).magnitude()))


def test_real_file_matches_pose2sim_conversion():
    ours, theirs = calibration(), CameraGroup.from_toml(POSE2SIM_TOML)
    assert ours.names == theirs.names == ("cam_01", "cam_02", "cam_03", "cam_04")
    for a, b in zip(ours, theirs):
        assert _angle_deg(a.R, b.R) <= 0.01
        assert np.linalg.norm(a.center - b.center) <= 1.0
        assert np.abs(np.asarray(a.matrix) - np.asarray(b.matrix)).max() <= 0.5
        assert a.size == b.size == (1088.0, 1920.0)
        # Distortion: read as written, Pose2Sim's divided by 64 (module docstring); 64 reproduces it.
        np.testing.assert_allclose(a.distortion[:4], 64 * np.asarray(b.distortion), rtol=1e-9)
    for a, b in zip(calibration(distortion_divisor=64), theirs):
        np.testing.assert_allclose(a.distortion[:4], b.distortion, rtol=1e-9)


def test_reading_m_as_camera_to_world_is_the_reported_166_degree_error():
    # The file's matrices read as R = M^T (the old reading) against Pose2Sim's: 84 to 166 deg off.
    import xml.etree.ElementTree as ET
    theirs = CameraGroup.from_toml(POSE2SIM_TOML)
    off = []
    for el, b in zip(ET.parse(QCA).getroot().findall("./cameras/camera"), theirs):
        tr = el.find("transform")
        M = np.array([[float(tr.get(f"r{i}{j}")) for j in "123"] for i in "123"])
        off.append(_angle_deg(M.T, b.R))
    assert min(off) > 60.0 and max(off) == pytest.approx(165.85, abs=0.01)


@pytest.mark.parametrize("trial", ["static", "P1"])
def test_real_trials_land_on_pose2sims_triangulation(trial):
    # All-camera DLT of the real JSON with our calibration against Pose2Sim's TRC of the same JSON.
    cams = calibration()
    kp = keypoints(trial)
    pixels = np.where((kp[..., 2] > 0)[..., None], kp[..., :2], np.nan)
    ours = cams.triangulate(np.swapaxes(pixels, 1, 2))
    d = np.linalg.norm(ours - trc_joints(trial), axis=-1)
    assert np.isfinite(d).sum() == 13 * kp.shape[0]        # the 13 joints OpenPose gave here
    assert np.nanmedian(d) <= 5.0 and np.nanmean(d) <= 5.0, (np.nanmedian(d), np.nanmean(d))
    # Pose2Sim's own distortion reading reproduces its triangulation to the millimetre.
    theirs = calibration(distortion_divisor=64).triangulate(np.swapaxes(pixels, 1, 2))
    assert np.nanmedian(np.linalg.norm(theirs - trc_joints(trial), axis=-1)) <= 1.0


@pytest.mark.parametrize("trial, as_written, divided", [("static", 10.91, 10.98), ("P1", 14.39, 14.50),
                                                         ("P2", 25.86, 25.84)])
def test_distortion_evidence_of_the_module_docstring(trial, as_written, divided):
    # As written fits the clean trials better; P2 (gross detection errors) cannot tell them apart.
    kp = keypoints(trial)
    ours, pose2sim = refined_rms(calibration(), kp), refined_rms(calibration(distortion_divisor=64), kp)
    assert (ours, pose2sim) == (pytest.approx(as_written, abs=0.005), pytest.approx(divided, abs=0.005))
    if trial != "P2":
        assert ours < pose2sim


def test_qca_text_round_trip_synthetic_rig(tmp_path):
    rig = make_rig()
    back = load_calibration(_write(tmp_path, qca_text(rig)))
    assert back.names == rig.names
    np.testing.assert_allclose(back.project(POINTS), rig.project(POINTS), atol=1e-8)


def test_qca_text_writes_the_real_files_convention(tmp_path):
    # Read the real file, write it again: the same r11..r33, centres and intrinsics come out.
    import xml.etree.ElementTree as ET
    real = calibration()
    written = _write(tmp_path, qca_text(real))
    for a, b in zip(ET.parse(QCA).getroot().iter("camera"), ET.parse(written).getroot().iter("camera")):
        for tag, keys in (("transform", ["x", "y", "z"] + [f"r{i}{j}" for i in "123" for j in "123"]),
                          ("intrinsic", ["focalLengthU", "focalLengthV", "radialDistortion1", "radialDistortion2",
                                         "tangentalDistortion1", "tangentalDistortion2"])):
            ta, tb = a.find(tag), b.find(tag)
            np.testing.assert_allclose([float(tb.get(k)) for k in keys], [float(ta.get(k)) for k in keys],
                                       rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(from_qca(written).project(POINTS), real.project(POINTS), atol=1e-8)


def test_view_rotation_is_applied_or_ignored(tmp_path):
    turned = _write(tmp_path, HAND_QCA.replace('viewrotation="0"', 'viewrotation="90"'))
    sensor = from_qca(_write(tmp_path, HAND_QCA, "plain.qca.txt"))[0]
    up = from_qca(turned)[0]
    assert up.size == (800.0, 1280.0)
    np.testing.assert_allclose(up.project(POINTS), rotate_view(sensor, 1).project(POINTS))
    assert from_qca(turned, view_rotation="ignore")[0].size == (1280.0, 800.0)
    with pytest.raises(InputError, match="viewrotation is 45 but expected a multiple of 90"):
        from_qca(_write(tmp_path, HAND_QCA.replace('viewrotation="0"', 'viewrotation="45"')))


def test_bad_files_get_named_errors(tmp_path):
    reflection = HAND_QCA.replace('r31="1"', 'r31="-1"')
    with pytest.raises(InputError, match=r"camera 51234: r11..r33 is a reflection, not a rotation \(determinant -1"):
        from_qca(_write(tmp_path, reflection))
    with pytest.raises(InputError, match=r"camera 51234: r11..r33 is not a rotation matrix \(determinant 2"):
        from_qca(_write(tmp_path, HAND_QCA.replace('r31="1"', 'r31="2"')))
    no_window = HAND_QCA.replace('<fov_video left="100" top="50" right="1379" bottom="849"/>', "")
    with pytest.raises(InputError, match=r"camera 51234 lacks <fov_video> \(the video image window"):
        from_qca(_write(tmp_path, no_window))
    cam = HAND_QCA[HAND_QCA.index("  <camera"):HAND_QCA.index(" </cameras>")]
    twice = HAND_QCA.replace(cam, cam + cam)
    with pytest.raises(InputError, match=r"rig.qca.txt: camera serial 51234 appears more than once"):
        from_qca(_write(tmp_path, twice))
    with pytest.raises(InputError, match=r"camera 51234: <intrinsic> lacks attribute 'focalLengthU'"):
        from_qca(_write(tmp_path, HAND_QCA.replace('focalLengthU="64000"', "")))
    with pytest.raises(InputError, match=r"<transform> attribute x='nan' is not a finite number"):
        from_qca(_write(tmp_path, HAND_QCA.replace('x="1000"', 'x="nan"')))
    with pytest.raises(InputError, match=r"focalLengthU/V are -64000, 64000 but must be positive"):
        from_qca(_write(tmp_path, HAND_QCA.replace('focalLengthU="64000"', 'focalLengthU="-64000"')))


def test_convert_cli(tmp_path, capsys):
    out = tmp_path / "calibration.toml"
    assert main(["calibration", "convert", str(QCA), str(out)]) == 0
    np.testing.assert_allclose(CameraGroup.from_toml(out).project(POINTS), calibration().project(POINTS), atol=1e-6)
    assert main(["calibration", "convert", str(QCA), str(out), "--distortion-divisor", "64"]) == 0
    np.testing.assert_allclose(CameraGroup.from_toml(out)[0].distortion[:4],
                               CameraGroup.from_toml(POSE2SIM_TOML)[0].distortion, rtol=1e-12)
    capsys.readouterr()
    bad = _write(tmp_path, HAND_QCA.replace('r31="1"', 'r31="-1"'))
    assert main(["calibration", "convert", str(bad), str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "reflection" in err and "Traceback" not in err
