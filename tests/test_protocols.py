import numpy as np
import pytest

from sportspose.protocols.errors import InputError, check_number, check_shape
from sportspose.protocols.markerset import default_markerset, load_markerset
from sportspose.protocols.session import load_session
from sportspose.protocols.skeleton import (BONES, FLIP_PERMUTATION, JOINT_NAMES, LEFT_RIGHT_PAIRS,
                                           joint_index, mid_hip)

GOOD = """
subject = "S01"
fps = 90.0
calibration = "calibration.toml"
markerset = "markerset.toml"

[[trial]]
name = "static_01"
kind = "calibration"
activity = "static"
keypoints2d = "trials/static_01/keypoints2d.npz"
markers = "trials/static_01/markers.c3d"
marker_frame_offset = 4

[[trial]]
name = "tennis_01"
kind = "evaluation"
activity = "tennis"
poses3d = "trials/tennis_01/poses3d.npz"
"""


def write(tmp_path, text):
    (tmp_path / "session.toml").write_text(text)
    return tmp_path


def test_coco17_skeleton_facts():
    assert len(JOINT_NAMES) == 17 and JOINT_NAMES[0] == "nose" and JOINT_NAMES[16] == "right_ankle"
    for left, right in LEFT_RIGHT_PAIRS:
        assert JOINT_NAMES[left].replace("left", "right") == JOINT_NAMES[right]
    flipped = np.array(JOINT_NAMES)[list(FLIP_PERMUTATION)]
    assert flipped[5] == "right_shoulder" and flipped[0] == "nose"
    assert all(0 <= i < 17 and 0 <= j < 17 for i, j in BONES)
    pts = np.zeros((2, 17, 3))
    pts[:, 11] = [0, 100, 900]
    pts[:, 12] = [0, -100, 1000]
    np.testing.assert_allclose(mid_hip(pts), [[0, 0, 950]] * 2)
    with pytest.raises(ValueError, match="unknown joint 'hip'"):
        joint_index("hip")


def test_load_session_resolves_paths(tmp_path):
    s = load_session(write(tmp_path, GOOD))
    assert s.subject == "S01" and s.fps == 90.0
    assert s.calibration == tmp_path.resolve() / "calibration.toml"
    static = s.trial("static_01")
    assert static.kind == "calibration" and static.marker_frame_offset == 4
    assert static.keypoints2d == tmp_path.resolve() / "trials/static_01/keypoints2d.npz"
    assert static.poses3d is None
    assert [t.name for t in s.trials_of_kind("evaluation")] == ["tennis_01"]
    # the session.toml path works as well as the folder
    assert load_session(tmp_path / "session.toml").trials == s.trials


@pytest.mark.parametrize("change, message", [
    (("kind = \"evaluation\"", "kind = \"eval\""), r"trial\[1\] \(tennis_01\)\.kind is 'eval' but expected one of calibration, evaluation, capture"),
    (("fps = 90.0", "fps = \"fast\""), r"key 'fps' is 'fast' \(str\) but expected a number"),
    (("fps = 90.0", ""), r"missing key 'fps'"),
    (("name = \"tennis_01\"", "name = \"static_01\""), r"trial name 'static_01' appears more than once"),
    (("poses3d = \"trials/tennis_01/poses3d.npz\"", ""), r"trial\[1\] \(tennis_01\) gives none of keypoints2d, poses3d, markers, videos"),
    (("marker_frame_offset = 4", "marker_frame_offset = 4.5"), r"marker_frame_offset' is 4.5 \(float\) but expected an integer"),
])
def test_session_errors_name_file_and_key(tmp_path, change, message):
    write(tmp_path, GOOD.replace(*change))
    with pytest.raises(InputError, match=message) as info:
        load_session(tmp_path)
    assert str(tmp_path / "session.toml") in str(info.value)


def test_session_missing_or_malformed(tmp_path):
    with pytest.raises(InputError, match="session file not found"):
        load_session(tmp_path)
    write(tmp_path, "subject = \n")
    with pytest.raises(InputError, match="not valid TOML"):
        load_session(tmp_path)
    with pytest.raises(InputError, match="no trial named 'nope'; trials are static_01, tennis_01"):
        load_session(write(tmp_path, GOOD)).trial("nope")


def test_default_markerset_triplets_use_known_markers():
    ms = default_markerset()
    assert len(ms.markers) == 40 and set(ms.triplets) == set(JOINT_NAMES)
    for joint, triplet in ms.triplets.items():
        assert set(triplet) <= set(ms.markers), joint
        assert ms.landmarks[triplet[0]]


def test_markerset_errors(tmp_path):
    path = tmp_path / "markerset.toml"
    path.write_text('markers = ["A", "B", "C"]\n[triplets]\nleft_knee = ["A", "B", "D"]\n')
    with pytest.raises(InputError, match=r"triplets.left_knee uses D, not in 'markers'"):
        load_markerset(path)
    path.write_text('[triplets]\nknee = ["A", "B", "C"]\n')
    with pytest.raises(InputError, match=r"triplets.knee is not a COCO-17 joint"):
        load_markerset(path)
    path.write_text('[triplets]\nleft_knee = ["A", "B"]\n')
    with pytest.raises(InputError, match=r"expected three marker labels"):
        load_markerset(path)
    path.write_text('[triplets]\nleft_knee = ["A", "B", "A"]\n')
    with pytest.raises(InputError, match=r"repeats a marker"):
        load_markerset(path)
    path.write_text('[triplets]\nleft_knee = ["A", "B", "C"]\n')
    ms = load_markerset(path)
    assert ms.markers is None and ms.triplets["left_knee"] == ("A", "B", "C")


def test_check_shape_message():
    with pytest.raises(InputError, match=r"k.npz: keypoints has shape \(90, 6, 17, 2\) but expected \(n, n, 17, 3\)"):
        check_shape("keypoints", np.zeros((90, 6, 17, 2)), (None, None, 17, 3), source="k.npz")


@pytest.mark.parametrize("value, integer, expected", [
    (3, False, 3.0), (2.5, False, 2.5), (np.int64(4), False, 4.0), (np.float32(0.5), False, 0.5),
    (3, True, 3), (np.int16(-7), True, -7),
])
def test_check_number_accepts_numbers_of_the_asked_kind(value, integer, expected):
    got = check_number("n", value, integer=integer)
    assert got == expected and type(got) is (int if integer else float)


@pytest.mark.parametrize("value, integer, want", [
    (True, False, "a number"), ("1.0", False, "a number"), (None, False, "a number"), ([1.0], False, "a number"),
    (np.bool_(True), False, "a number"), (True, True, "an integer"), (2.0, True, "an integer"),
    (np.float64(2.0), True, "an integer"), ("2", True, "an integer"),
])
def test_check_number_refuses_other_kinds(value, integer, want):
    with pytest.raises(InputError, match=rf"f.toml: n is .* \({type(value).__name__}\) but expected {want}$"):
        check_number("n", value, integer=integer, source="f.toml")


def test_toml_string_round_trips_quotes_and_backslashes():
    import tomllib

    from sportspose.protocols.tomlfile import toml_string

    for text in ['cam "A"', "C:\\rig\\cam_01", "S01"]:
        assert tomllib.loads(f"k = {toml_string(text)}")["k"] == text
