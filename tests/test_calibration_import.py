"""Importers: Qualisys .qca.txt, SportsPose calib.pkl, OpenCV YAML -> CameraGroup / calibration.toml."""
import pickle

import cv2
import numpy as np
import pytest

from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.camera.importers import from_calib_pkl, from_qca, load_calibration, qca_text
from sportspose.protocols.errors import InputError
from sportspose.qa.cli import main
from sportspose.qa.synth import make_rig

POINTS = np.random.default_rng(0).uniform([-800, -800, 0], [800, 800, 2000], (50, 3))

# A camera at (1000, 0, 500) mm looking along world -X: camera x = world +Y, y = world -Z, z = world -X.
# QTM's matrix holds those axes as its columns; focal length 1000 px = 64000 sub-pixel units.
HAND_QCA = """<?xml version="1.0"?>
<calibration source="hand" type="regular">
 <cameras>
  <camera active="1" serial="51234" model="Miqus Video">
   <fov_video left="100" top="50" right="1379" bottom="849"/>
   <transform x="1000" y="0" z="500" r11="0" r12="0" r13="-1" r21="1" r22="0" r23="0" r31="0" r32="-1" r33="0"/>
   <intrinsic focallength="8" sensorMinU="0" sensorMaxU="122880" sensorMinV="0" sensorMaxV="69120"
    focalLengthU="64000" focalLengthV="64000" centerPointU="47360" centerPointV="28800" skew="0"
    radialDistortion1="0" radialDistortion2="0" radialDistortion3="0" tangentalDistortion1="0" tangentalDistortion2="0"/>
  </camera>
 </cameras>
</calibration>
"""


def test_qca_hand_computed(tmp_path):
    p = tmp_path / "hand.qca.txt"
    p.write_text(HAND_QCA)
    cam = from_qca(p)["51234"]
    assert cam.size == (1280.0, 800.0)
    # centre (740, 450) px on the sensor, minus the video window's (100, 50) offset
    np.testing.assert_allclose(cam.matrix, [[1000, 0, 640], [0, 1000, 400], [0, 0, 1]])
    np.testing.assert_allclose(cam.center, [1000, 0, 500], atol=1e-9)
    # A point 2 m in front, 100 mm to world +Y (camera right) and 50 mm up (camera up):
    # u = 640 + 1000 * 100 / 2000 = 690, v = 400 - 1000 * 50 / 2000 = 375.
    np.testing.assert_allclose(cam.project([-1000.0, 100.0, 550.0]), [690.0, 375.0], atol=1e-9)
    # The other convention (camera looks along its -z, y up) flips the view: the same point is behind it.
    flipped = from_qca(p, optical_axis="-z")["51234"]
    assert flipped.depth([-1000.0, 100.0, 550.0]) < 0


def test_qca_without_video_window_takes_the_sensor_size(tmp_path):
    # As QTM writes it: the last sub-pixel index, (1920 * 64 - 1) x (1088 * 64 - 1).
    p = tmp_path / "sensor.qca.txt"
    text = HAND_QCA.replace('<fov_video left="100" top="50" right="1379" bottom="849"/>', "")
    p.write_text(text.replace('sensorMaxU="122880"', 'sensorMaxU="122879"').replace('sensorMaxV="69120"', 'sensorMaxV="69631"'))
    cam = from_qca(p)["51234"]
    assert cam.size == (1920.0, 1088.0)
    np.testing.assert_allclose(cam.matrix[:2, 2], [740.0, 450.0])     # no window offset to subtract


def test_qca_round_trip(tmp_path):
    rig = make_rig()
    p = tmp_path / "rig.qca.txt"
    p.write_text(qca_text(rig))
    back = load_calibration(p)
    assert back.names == rig.names
    np.testing.assert_allclose(back.project(POINTS), rig.project(POINTS), atol=1e-8)


def test_qca_bad_rotation_and_missing_attribute(tmp_path):
    p = tmp_path / "bad.qca.txt"
    p.write_text(HAND_QCA.replace('r11="0"', 'r11="2"'))
    with pytest.raises(InputError, match=r"camera 51234: r11..r33 is not a rotation matrix"):
        from_qca(p)
    p.write_text(HAND_QCA.replace('focalLengthU="64000"', ""))
    with pytest.raises(InputError, match=r"camera 51234: <intrinsic> lacks attribute 'focalLengthU'"):
        from_qca(p)


def _pkl_dict(rig, *, metres=True):
    return {c.name: {"f": np.array([c.matrix[0, 0], c.matrix[1, 1]]), "c": c.matrix[:2, 2].copy(),
                     "k": np.r_[c.distortion, 0.0, 0.0, 0.0], "R": c.R,
                     "T": c.translation / (1000.0 if metres else 1.0)} for c in rig}


@pytest.mark.parametrize("metres", [True, False])
def test_calib_pkl_units_detected(tmp_path, metres):
    rig = make_rig()
    p = tmp_path / "calib.pkl"
    p.write_bytes(pickle.dumps(_pkl_dict(rig, metres=metres)))
    back = from_calib_pkl(p)
    assert back.metadata["translation_units_read"] == ("m" if metres else "mm")
    assert back[0].distortion.size == 8
    np.testing.assert_allclose(back.project(POINTS), rig.project(POINTS), atol=1e-7)


@pytest.mark.parametrize("protocol", range(pickle.HIGHEST_PROTOCOL + 1))
def test_calib_pkl_every_pickle_protocol(tmp_path, protocol):
    # Protocols 0-2 (Python 2 compatible) store array buffers through _codecs.encode.
    rig = make_rig(n_cams=2)
    d = _pkl_dict(rig)
    d["cam_01"]["f"] = np.float64(d["cam_01"]["f"][0])               # a numpy scalar, one focal length
    d["cam_01"]["k"] = d["cam_01"]["k"].astype(np.float32)
    p = tmp_path / "calib.pkl"
    p.write_bytes(pickle.dumps(d, protocol=protocol))
    back = from_calib_pkl(p)
    assert back[0].matrix[0, 0] == back[0].matrix[1, 1] == rig[0].matrix[0, 0]
    np.testing.assert_allclose(back[1].project(POINTS), rig[1].project(POINTS), atol=1e-7)


def test_calib_pkl_refuses_code(tmp_path):
    class Evil:
        def __reduce__(self):
            return (print, ("this must never run",))

    p = tmp_path / "calib.pkl"
    p.write_bytes(pickle.dumps({"cam_01": Evil()}))
    with pytest.raises(InputError, match=r"refusing to load builtins.print"):
        from_calib_pkl(p)


def test_calib_pkl_missing_key(tmp_path):
    d = _pkl_dict(make_rig(n_cams=2))
    del d["cam_02"]["T"]
    p = tmp_path / "calib.pkl"
    p.write_bytes(pickle.dumps(d))
    with pytest.raises(InputError, match=r"camera cam_02 lacks key 'T'"):
        from_calib_pkl(p)


def _write_yaml(path, rig, *, rotation_as_matrix=False):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for c in rig:
        fs.startWriteStruct(c.name, cv2.FileNode_MAP)
        fs.write("image_width", int(c.size[0]))
        fs.write("image_height", int(c.size[1]))
        fs.write("camera_matrix", np.asarray(c.matrix))
        fs.write("distortion_coefficients", np.asarray(c.distortion).reshape(1, -1))
        fs.write("R" if rotation_as_matrix else "rvec", c.R if rotation_as_matrix else c.rotation.reshape(3, 1))
        fs.write("tvec", c.translation.reshape(3, 1))
        fs.endWriteStruct()
    fs.release()


@pytest.mark.parametrize("as_matrix", [False, True])
def test_opencv_yaml(tmp_path, as_matrix):
    rig = make_rig(n_cams=3)
    p = tmp_path / "rig.yml"
    _write_yaml(p, rig, rotation_as_matrix=as_matrix)
    back = load_calibration(p)
    assert back.names == rig.names
    np.testing.assert_allclose(back.project(POINTS), rig.project(POINTS), atol=1e-7)


def test_opencv_yaml_single_camera_named_by_file(tmp_path):
    cam = make_rig()[0]
    p = tmp_path / "cam_09.yaml"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("image_size", np.array([[1920.0, 1200.0]]))
    fs.write("K", np.asarray(cam.matrix))
    fs.write("D", np.asarray(cam.distortion).reshape(1, -1))
    fs.release()
    back = load_calibration(p)
    assert back.names == ("cam_09",)
    np.testing.assert_allclose(back[0].matrix, cam.matrix)
    assert back[0].size == (1920.0, 1200.0)


def test_convert_cli(tmp_path):
    rig = make_rig()
    src = tmp_path / "lab.qca.txt"
    src.write_text(qca_text(rig))
    out = tmp_path / "calibration.toml"
    assert main(["calibration", "convert", str(src), str(out)]) == 0
    back = CameraGroup.from_toml(out)
    np.testing.assert_allclose(back.project(POINTS), rig.project(POINTS), atol=1e-6)
    assert main(["calibration", "convert", str(tmp_path / "missing.pkl"), str(out)]) == 2
    weird = tmp_path / "lab.json"
    weird.write_text("{}")
    assert main(["calibration", "convert", str(weird), str(out)]) == 2


# ---------------------------------------------------------------------------
# caliscope camera_array.toml
CALISCOPE = """[cameras.0]
cam_id = 0
rotation_count = 0
ignore = false
size = [1280, 720]
matrix = [[900.0, 0.0, 640.0], [0.0, 900.0, 360.0], [0.0, 0.0, 1.0]]
distortions = [-0.1, 0.01, 0.0, 0.0, 0.0]
translation = [0.1, -0.2, 1.5]
rotation = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]

[cameras.3]
cam_id = 3
rotation_count = 0
ignore = true
size = [1280, 720]
matrix = [[700.0, 0.0, 640.0], [0.0, 700.0, 360.0], [0.0, 0.0, 1.0]]
distortions = [0.0, 0.0, 0.0, 0.0, 0.0]
"""


def test_caliscope_hand_computed(tmp_path):
    p = tmp_path / "camera_array.toml"
    p.write_text(CALISCOPE)
    group = load_calibration(p)                               # told apart from calibration.toml by its tables
    assert group.names == ("cam_0",) and group.metadata["ignored_cameras"] == ["cam_3"]
    cam = group["cam_0"]
    # rotation is world -> camera, translation metres: X_cam = R X + t; the world origin lies at t.
    np.testing.assert_allclose(cam.R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(cam.translation, [100.0, -200.0, 1500.0])
    # world (200, 100, 0) mm -> camera (-100 + 100, 200 - 200, 1500) = (0, 0, 1500): the principal point
    np.testing.assert_allclose(cam.project([200.0, 100.0, 0.0]), [640.0, 360.0], atol=1e-9)
    out = tmp_path / "calibration.toml"
    assert main(["calibration", "convert", str(p), str(out)]) == 0
    np.testing.assert_allclose(CameraGroup.from_toml(out)["cam_0"].center, cam.center, atol=1e-9)


@pytest.mark.parametrize("change, match", [
    (("rotation_count = 0\nignore = false", "rotation_count = 1\nignore = false"),
     r"camera 0: rotation_count is 1: caliscope turns this camera's frames by 1 x 90 deg"),
    (("[0.0, 0.0, 1.0]]\n\n[cameras.3]", "[0.0, 0.0, 2.0]]\n\n[cameras.3]"), r"camera 0: key 'rotation' is not a rotation matrix"),
    (("translation = [0.1, -0.2, 1.5]\n", ""), r"camera 0 has rotation but not translation"),
    (("distortions = [-0.1, 0.01, 0.0, 0.0, 0.0]", "distortions = [-0.1, nan, 0.0, 0.0, 0.0]"),
     r"camera 0: key 'distortions' holds .* not finite numbers"),
    (("[[900.0, 0.0, 640.0]", "[[-900.0, 0.0, 640.0]"), r"focal lengths \(-900, 900\) must be positive"),
])
def test_bad_caliscope_files_are_named(tmp_path, change, match):
    p = tmp_path / "camera_array.toml"
    p.write_text(CALISCOPE.replace(*change))
    with pytest.raises(InputError, match=match):
        load_calibration(p)
