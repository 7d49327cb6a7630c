"""OpenPose JSON folders and COCO results JSON -> COCO-17 keypoints."""
import json

import numpy as np
import pytest

from sportspose.pipeline.detection.import_2d import LAYOUTS, load_coco_results, load_openpose
from sportspose.protocols.errors import InputError
from sportspose.protocols.skeleton import JOINT_INDEX

# Names of the OpenPose BODY_25 points, to build files independently of the mapping table.
BODY_25_NAMES = ["nose", "neck", "right_shoulder", "right_elbow", "right_wrist", "left_shoulder", "left_elbow",
                 "left_wrist", "mid_hip", "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee",
                 "left_ankle", "right_eye", "left_eye", "right_ear", "left_ear", "l_big_toe", "l_small_toe",
                 "l_heel", "r_big_toe", "r_small_toe", "r_heel"]
COCO18_NAMES = [n for n in BODY_25_NAMES[:19] if n != "mid_hip"]


def _person(names, offset, conf=0.9):
    """Flat x, y, c list where point `name` sits at (10 * index_in_coco17 + offset, 2 * that)."""
    flat = []
    for name in names:
        j = JOINT_INDEX.get(name)
        if j is None:
            flat += [999.0, 999.0, 0.5]
        else:
            flat += [10.0 * j + offset, 2.0 * j, conf]
    return flat


def _write_openpose(folder, frames):
    folder.mkdir(parents=True)
    for i, people in enumerate(frames):
        (folder / f"clip_{i:012d}_keypoints.json").write_text(json.dumps(
            {"version": 1.3, "people": [{"person_id": [-1], "pose_keypoints_2d": p} for p in people]}))


def test_openpose_body25_maps_to_coco17(tmp_path):
    weak = _person(BODY_25_NAMES, 500.0, conf=0.2)
    strong = _person(BODY_25_NAMES, 0.0)
    strong[3 * BODY_25_NAMES.index("left_knee") + 2] = 0.0     # not detected -> NaN
    _write_openpose(tmp_path / "cam_a", [[weak, strong], [strong]])
    _write_openpose(tmp_path / "cam_b", [[strong], []])
    kp, cams = load_openpose({"cam_a": tmp_path / "cam_a", "cam_b": tmp_path / "cam_b"}, layout="BODY_25")
    assert cams == ("cam_a", "cam_b") and kp.shape == (2, 2, 17, 3)
    j = np.arange(17.0)
    lk = JOINT_INDEX["left_knee"]
    ok = np.arange(17) != lk
    np.testing.assert_allclose(kp[0, 0, ok, 0], 10 * j[ok])      # the stronger person, every joint in place
    np.testing.assert_allclose(kp[0, 0, ok, 1], 2 * j[ok])
    assert np.isnan(kp[0, 0, lk, :2]).all() and kp[0, 0, lk, 2] == 0.0
    assert np.isnan(kp[1, 1, :, :2]).all() and (kp[1, 1, :, 2] == 0).all()   # nobody in that frame


def test_openpose_coco18_and_body25b(tmp_path):
    _write_openpose(tmp_path / "c1", [[_person(COCO18_NAMES, 0.0)]])
    kp, cams = load_openpose([tmp_path / "c1"])          # 18 points: COCO inferred
    assert cams == ("c1",)
    np.testing.assert_allclose(kp[0, 0, :, 0], 10 * np.arange(17.0))
    body25b = _person([*JOINT_INDEX] + ["neck", "head"] + ["toe"] * 6, 0.0)
    _write_openpose(tmp_path / "c2", [[body25b]])
    kp, _ = load_openpose([tmp_path / "c2"], layout="BODY_25B")
    np.testing.assert_allclose(kp[0, 0, :, 0], 10 * np.arange(17.0))
    assert LAYOUTS["BODY_25"][JOINT_INDEX["left_eye"]] == 16


def test_openpose_errors(tmp_path):
    _write_openpose(tmp_path / "c1", [[_person(BODY_25_NAMES, 0.0)]])
    with pytest.raises(InputError, match="25 keypoints per person; name the layout"):
        load_openpose([tmp_path / "c1"])
    _write_openpose(tmp_path / "c2", [[_person(BODY_25_NAMES, 0.0)], [_person(BODY_25_NAMES, 0.0)]])
    with pytest.raises(InputError, match="different numbers of frames: c1 1, c2 2"):
        load_openpose([tmp_path / "c1", tmp_path / "c2"], layout="BODY_25")
    with pytest.raises(InputError, match="OpenPose folder for camera 'x' not found"):
        load_openpose({"x": tmp_path / "missing"})
    bad = _person(BODY_25_NAMES, 0.0, conf=1.5)
    _write_openpose(tmp_path / "c3", [[bad]])
    with pytest.raises(InputError, match=r"confidence must lie in \[0, 1\]"):
        load_openpose([tmp_path / "c3"], layout="BODY_25")


def test_coco_results(tmp_path):
    person = _person(list(JOINT_INDEX), 0.0)
    other = _person(list(JOINT_INDEX), 300.0)
    (tmp_path / "a.json").write_text(json.dumps([
        {"image_id": 100, "category_id": 1, "keypoints": person, "score": 0.9},
        {"image_id": 100, "category_id": 1, "keypoints": other, "score": 0.3},
        {"image_id": 102, "category_id": 1, "keypoints": other, "score": 0.8}]))
    (tmp_path / "b.json").write_text(json.dumps([{"image_id": 101, "keypoints": person, "score": 0.7}]))
    kp, cams = load_coco_results({"a": tmp_path / "a.json", "b": tmp_path / "b.json"}, first_image_id=100)
    assert cams == ("a", "b") and kp.shape == (3, 2, 17, 3)
    np.testing.assert_allclose(kp[0, 0, :, 0], 10 * np.arange(17.0))        # the higher score wins
    np.testing.assert_allclose(kp[2, 0, :, 0], 10 * np.arange(17.0) + 300)
    assert np.isnan(kp[0, 1, :, :2]).all() and np.isfinite(kp[1, 1]).all()
    with pytest.raises(InputError, match="lacks 'image_id' or 'keypoints'"):
        (tmp_path / "c.json").write_text(json.dumps([{"keypoints": person}]))
        load_coco_results({"c": tmp_path / "c.json"})
    with pytest.raises(InputError, match="not valid JSON"):
        (tmp_path / "d.json").write_text("[{")
        load_coco_results({"d": tmp_path / "d.json"})


def test_cli_imports_openpose_folders(tmp_path, capsys):
    from sportspose.pipeline.io.arrays import load_keypoints2d
    from sportspose.qa.cli import main

    _write_openpose(tmp_path / "op1", [[_person(BODY_25_NAMES, 0.0)], [_person(BODY_25_NAMES, 5.0)]])
    _write_openpose(tmp_path / "op2", [[_person(BODY_25_NAMES, 1.0)], []])
    out = tmp_path / "keypoints2d.npz"
    code = main(["keypoints", "import", "--from", "openpose", "--layout", "BODY_25", "--fps", "90",
                 f"cam_02={tmp_path / 'op2'}", f"cam_01={tmp_path / 'op1'}", "--out", str(out)])
    assert code == 0 and "2 frames x 2 cameras (cam_02, cam_01)" in capsys.readouterr().out
    kp = load_keypoints2d(out)
    assert kp.cameras == ("cam_02", "cam_01") and kp.fps == 90.0
    np.testing.assert_allclose(kp.keypoints[1, 1, :, 0], 10 * np.arange(17.0) + 5)
    assert np.isnan(kp.keypoints[1, 0, :, :2]).all()
    # bad input: exit 2 with the reason, nothing written
    assert main(["keypoints", "import", "--from", "openpose", str(tmp_path / "op1"), "--out", str(tmp_path / "x.npz")]) == 2
    assert "is not CAMERA=PATH" in capsys.readouterr().err
    assert main(["keypoints", "import", "--from", "openpose", f"c={tmp_path / 'op1'}", "--out", str(tmp_path / "x.npz")]) == 2
    assert "name the layout" in capsys.readouterr().err
    assert not (tmp_path / "x.npz").exists()


def test_cli_imports_coco_results(tmp_path, capsys):
    from sportspose.pipeline.io.arrays import load_keypoints2d
    from sportspose.qa.cli import main

    (tmp_path / "a.json").write_text(json.dumps([{"image_id": 7, "keypoints": _person(list(JOINT_INDEX), 0.0), "score": 1}]))
    out = tmp_path / "k.npz"
    assert main(["keypoints", "import", "--from", "coco", "--first-image-id", "7", f"cam_a={tmp_path / 'a.json'}",
                 "--out", str(out)]) == 0
    kp = load_keypoints2d(out)
    assert kp.keypoints.shape == (1, 1, 17, 3) and kp.fps is None
    np.testing.assert_allclose(kp.keypoints[0, 0, :, 0], 10 * np.arange(17.0))


def test_openpose_associated_person_index(tmp_path):
    # Pose2Sim's associated JSON: the people in the same order in every camera; an empty entry is a miss.
    folder = tmp_path / "cam_01"
    folder.mkdir()
    a = np.arange(75, dtype=float).reshape(25, 3)
    a[:, 2] = 0.9
    b = a.copy()
    b[:, :2] += 500.0
    b[:, 2] = 1.0                                   # the more confident one
    frames = [{"people": [{"pose_keypoints_2d": a.ravel().tolist()}, {"pose_keypoints_2d": b.ravel().tolist()}]},
              {"people": [{"pose_keypoints_2d": a.ravel().tolist()}, {}]}]
    for i, frame in enumerate(frames):
        (folder / f"f.{i:04d}.json").write_text(json.dumps(frame))
    best, _ = load_openpose([folder], layout="BODY_25B")
    np.testing.assert_allclose(best[0, 0, :, :2], b[:17, :2])
    second, _ = load_openpose([folder], layout="BODY_25B", person=1)
    np.testing.assert_allclose(second[0, 0, :, :2], b[:17, :2])
    assert np.isnan(second[1, 0, :, :2]).all() and (second[1, 0, :, 2] == 0).all()
    first, _ = load_openpose([folder], layout="BODY_25B", person=0)
    np.testing.assert_allclose(first[:, 0, :, :2], np.stack([a[:17, :2]] * 2))
    with pytest.raises(InputError, match="person is -1 but expected an index >= 0"):
        load_openpose([folder], layout="BODY_25B", person=-1)
