"""Importers: SportsPose calib.pkl, OpenCV YAML -> CameraGroup / calibration.toml (Qualisys: test_qualisys.py)."""
import pickle

import cv2
import numpy as np
import pytest

from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.camera.importers import from_calib_pkl, load_calibration, qca_text
from sportspose.protocols.errors import InputError
from sportspose.qa.cli import main
from sportspose.qa.synth import make_rig

POINTS = np.random.default_rng(0).uniform([-800, -800, 0], [800, 800, 2000], (50, 3))


def _release_calib(rig, turns):
    """A calib.pkl payload in the release's layout, as its loader reads it (metres, tpr and R, A and P)."""
    entries = []
    for c in rig:
        K = np.asarray(c.matrix)
        T = c.translation / 1000.0
        entries.append({"f": np.array([K[0, 0], K[1, 1]]), "c": K[:2, 2].copy(), "k": np.r_[c.distortion, 0.0, 0.0, 0.0],
                        "R": c.R, "T": T, "tpr": np.asarray(c.rotation).copy(), "A": K.copy(),
                        "P": K @ np.hstack([c.R, T[:, None]])})
    return {"calibration": entries, "numtimesrot90clockwise": list(turns)}


def _release_projection(entry, points_mm):
    """The release's own projection: cv2.projectPoints with tpr, T (m), f/c and k, points in metres."""
    A = np.array([[entry["f"][0], 0, entry["c"][0]], [0, entry["f"][1], entry["c"][1]], [0, 0, 1]])
    uv, _ = cv2.projectPoints(points_mm / 1000.0, entry["tpr"], entry["T"], A, entry["k"])
    return uv.reshape(-1, 2)


@pytest.mark.parametrize("protocol", [2, 4])
def test_release_layout_as_its_loader_reads_it(tmp_path, protocol):
    rig = make_rig()
    data = _release_calib(rig, [0, 1, 2, 3, 1, 0, 3])
    p = tmp_path / "calib.pkl"
    p.write_bytes(pickle.dumps(data, protocol=protocol))
    recorded = from_calib_pkl(p, view_rotation="ignore")
    assert recorded.names == tuple(f"CAM{i}" for i in range(7))
    assert recorded.metadata["translation_units_read"] == "m"
    for cam, entry in zip(recorded, data["calibration"]):
        assert cam.size == (1920.0, 1200.0)
        np.testing.assert_allclose(cam.project(POINTS), _release_projection(entry, POINTS), atol=1e-6)
    # Upright cameras: pixels of np.rot90(frame, -n), the release's turn of its frames.
    upright = from_calib_pkl(p)
    assert upright.metadata["numtimesrot90clockwise"] == [0, 1, 2, 3, 1, 0, 3]
    for cam, sensor, n in zip(upright, recorded, data["numtimesrot90clockwise"]):
        w, h = sensor.size
        assert cam.size == ((h, w) if n % 2 else (w, h))
        index = np.arange(int(w) * int(h)).reshape(int(h), int(w))       # index[v, u] = v * w + u
        turned = np.rot90(index, -n)
        uv, uv_up = sensor.project(POINTS), cam.project(POINTS)
        inside = sensor.in_image(uv, margin=1)
        assert inside.sum() > 10
        u, v = np.rint(uv[inside]).astype(int).T
        up_u, up_v = np.rint(uv_up[inside]).astype(int).T
        np.testing.assert_array_equal(turned[up_v, up_u], v * int(w) + u)


def test_release_layout_int_keyed_dicts_and_python2_pickle(tmp_path):
    rig = make_rig(n_cams=3)
    data = _release_calib(rig, [1, 0, 0])
    data = {"calibration": {i: e for i, e in enumerate(data["calibration"])},
            "numtimesrot90clockwise": {np.int64(0): 1, 1: 0, 2: 0}}
    p = tmp_path / "calib.pkl"
    p.write_bytes(pickle.dumps(data, protocol=2))
    back = from_calib_pkl(p, view_rotation="ignore")
    np.testing.assert_allclose(back.project(POINTS), rig.project(POINTS), atol=1e-6)
    assert from_calib_pkl(p)[0].size == (1200.0, 1920.0)


def test_release_layout_tpr_governs_and_units(tmp_path):
    rig = make_rig(n_cams=2)
    p = tmp_path / "calib.pkl"
    data = _release_calib(rig, [0, 0])
    data["calibration"][1]["R"] = None                                  # tpr alone
    p.write_bytes(pickle.dumps(data))
    np.testing.assert_allclose(from_calib_pkl(p).project(POINTS), rig.project(POINTS), atol=1e-6)
    data["calibration"][1]["tpr"] = None                                # R alone
    data["calibration"][1]["R"] = rig[1].R
    p.write_bytes(pickle.dumps(data))
    np.testing.assert_allclose(from_calib_pkl(p).project(POINTS), rig.project(POINTS), atol=1e-6)
    data["calibration"][1]["tpr"] = np.asarray(rig[1].rotation) + [0.0, 0.0, 0.01]   # R and tpr disagree
    p.write_bytes(pickle.dumps(data))
    with pytest.raises(InputError, match=r"camera CAM1 \(calibration\[1\]\): R and tpr disagree by 0\.\d{3} deg"):
        from_calib_pkl(p)
    data = _release_calib(rig, [0, 0])
    for entry in data["calibration"]:
        entry["T"] = entry["T"] * 1000.0                               # a file in mm
    p.write_bytes(pickle.dumps(data))
    with pytest.raises(InputError, match=r"T is \d+(\.\d+)? long; the release gives T in metres.*units='mm'"):
        from_calib_pkl(p)
    np.testing.assert_allclose(from_calib_pkl(p, units="mm").project(POINTS), rig.project(POINTS), atol=1e-6)


def test_release_layout_bad_values(tmp_path):
    rig = make_rig(n_cams=2)
    p = tmp_path / "calib.pkl"
    data = _release_calib(rig, [0, 1.5])
    p.write_bytes(pickle.dumps(data))
    with pytest.raises(InputError, match=r"numtimesrot90clockwise\[1\] is 1\.5 but expected a whole number"):
        from_calib_pkl(p)
    data = _release_calib(rig, [0])
    p.write_bytes(pickle.dumps(data))
    with pytest.raises(InputError, match=r"numtimesrot90clockwise has no entry for camera index 1"):
        from_calib_pkl(p)
    data = _release_calib(rig, [0, 0])
    data["calibration"][0]["f"] = np.array([np.nan, 1000.0])
    p.write_bytes(pickle.dumps(data))
    with pytest.raises(InputError, match=r"camera CAM0: key 'f' holds a value that is not finite"):
        from_calib_pkl(p)
    data = _release_calib(rig, [0, 0])
    data["calibration"][1]["R"] = -rig[1].R
    data["calibration"][1]["tpr"] = None
    p.write_bytes(pickle.dumps(data))
    with pytest.raises(InputError, match=r"camera CAM1 \(calibration\[1\]\): key 'R' is not a rotation matrix"):
        from_calib_pkl(p)
    p.write_bytes(pickle.dumps({"calibration": "cam0"}))
    with pytest.raises(InputError, match=r"key 'calibration' is str but expected a list or a dict keyed by camera"):
        from_calib_pkl(p)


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


def test_convert_warns_of_a_lens_that_folds_back(tmp_path, capsys):
    """A caliscope file whose first lens folds (k1 -0.5 at f 900: no ray past 490 px from the centre) is converted,
    with a warning that names the camera and the share of its image; the second lens is fine."""
    src = tmp_path / "camera_array.toml"
    src.write_text(CALISCOPE.replace("distortions = [-0.1, 0.01", "distortions = [-0.5, 0.0").replace(
        "ignore = true", "ignore = false"))
    out = tmp_path / "calibration.toml"
    assert main(["calibration", "convert", str(src), str(out)]) == 0
    printed = capsys.readouterr().out
    warned = [line for line in printed.splitlines() if line.startswith("warning: camera ")]
    assert len(warned) == 1 and warned[0].startswith("warning: camera cam_0: its lens model folds back inside the "
                                                     "image: "), printed
    share = float(warned[0].split("image: ")[1].split("%")[0]) / 100
    gx, gy = np.meshgrid(np.arange(4.0, 1280, 8), np.arange(4.0, 720, 8))
    reach = 900 * (2 / 3) / np.sqrt(1.5)                                 # r (1 + k1 r^2) at its maximum, px
    assert share == pytest.approx((np.hypot(gx - 640, gy - 360) > reach).mean(), abs=0.003)
    assert CameraGroup.from_toml(out)["cam_0"].distortion[0] == -0.5       # converted as given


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
     r"camera 0: key 'distortions' holds .*not finite"),
    (("[[900.0, 0.0, 640.0]", "[[-900.0, 0.0, 640.0]"), r"focal lengths \(-900, 900\) must be positive"),
])
def test_bad_caliscope_files_are_named(tmp_path, change, match):
    p = tmp_path / "camera_array.toml"
    p.write_text(CALISCOPE.replace(*change))
    with pytest.raises(InputError, match=match):
        load_calibration(p)
