"""TRC axes: ours agree with Pose2Sim's TRC of the same real trial, and a known point lands where it should."""
import numpy as np
import pytest

from pose2sim_demo import ROOT, TRIALS, calibration, keypoints, read_trc
from sportspose.pipeline.io.exports import TRC_AXES, export_trc
from sportspose.protocols.skeleton import JOINT_NAMES


def _values(path):
    rows = [line.split("\t") for line in path.read_text().splitlines()[6:]]
    return np.array([[float(v) for v in r[2:]] for r in rows]).reshape(len(rows), -1, 3)


@pytest.mark.parametrize("axes, expected", [("pose2sim", (200.0, 300.0, 100.0)), ("rotate-x", (100.0, 300.0, -200.0)),
                                            ("world", (100.0, 200.0, 300.0))])
def test_a_known_point(tmp_path, axes, expected):
    joints = np.full((2, 17, 3), np.nan)
    joints[:, 5] = (100.0, 200.0, 300.0)                 # world x, y, z (Z up), mm
    export_trc(tmp_path / "p.trc", joints, fps=60.0, axes=axes)
    values = _values(tmp_path / "p.trc")
    np.testing.assert_array_equal(values[:, 5], [expected, expected])
    assert np.isnan(values[:, 0]).all()
    label = (tmp_path / "p.trc").read_text().splitlines()[0].split("\t")[4]
    assert label.startswith("TRC (X, Y, Z) = world (") and ("Z up" in label) == (axes == "world")
    assert axes in TRC_AXES


def test_our_trc_matches_pose2sims_trc_of_the_same_trial(tmp_path):
    # Our all-camera triangulation of Pose2Sim's real static trial, exported with the default axes,
    # against Pose2Sim's own TRC of the same JSON, column by column as the files stand (no conversion
    # but Pose2Sim's metres to our millimetres). With the former mapping they are
    # 0.19 m apart here (the person stands near the origin), metres where the capture volume lies further out.
    cams = calibration()
    kp = keypoints("static")
    pixels = np.where((kp[..., 2] > 0)[..., None], kp[..., :2], np.nan)
    ours = cams.triangulate(np.swapaxes(pixels, 1, 2))                 # (frames, 17, 3) world mm
    names, theirs = read_trc(ROOT / TRIALS["static"][0] / "pose-3d" / TRIALS["static"][2])
    pairs = [(JOINT_NAMES.index(j), names.index(m)) for j, m in
             [("nose", "Nose"), ("left_shoulder", "LShoulder"), ("right_hip", "RHip"), ("left_knee", "LKnee"),
              ("right_ankle", "RAnkle"), ("left_wrist", "LWrist")]]
    distance = {}
    for axes in ("pose2sim", "rotate-x"):
        export_trc(tmp_path / f"{axes}.trc", ours, fps=60.0, axes=axes)
        mine = _values(tmp_path / f"{axes}.trc")
        distance[axes] = np.median([np.linalg.norm(mine[:, j] - theirs[:, m] * 1000.0, axis=-1) for j, m in pairs])
    assert distance["pose2sim"] < 10.0, distance
    assert distance["rotate-x"] > 100.0, distance


@pytest.mark.parametrize("option, columns", [([], [1, 2, 0]), (["--trc-axes", "world"], [0, 1, 2])])
def test_reconstruct_exports_trc_in_the_axes_asked(tmp_path, option, columns):
    from pathlib import Path

    from sportspose.qa import cli
    samples = Path(__file__).resolve().parents[1] / "data_samples"
    code = cli.main(["reconstruct", str(samples), "--trial", "tennis_01", "--out", str(tmp_path), "--export", "trc",
                     "--no-progress", *option])
    assert code == 0
    with np.load(tmp_path / "tennis_01" / "poses3d.npz", allow_pickle=False) as z:
        joints = z["joints"]
    values = _values(tmp_path / "tennis_01" / "poses3d.trc")
    np.testing.assert_allclose(values, joints[..., columns], atol=1e-4, equal_nan=True)
