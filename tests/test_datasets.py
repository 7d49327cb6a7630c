"""Loaders of the statistics inputs: every layout, units, Human3.6M mapping, bad input."""
import numpy as np
import pandas as pd
import pytest

from sportspose.pipeline.io.arrays import save_poses3d
from sportspose.protocols.errors import InputError
from sportspose.protocols.skeleton import JOINT_INDEX, JOINT_NAMES
from sportspose.qa.stats.datasets import h36m_to_coco, load_dataset

J = JOINT_INDEX


def joints(n=30, seed=0):
    return np.random.default_rng(seed).normal(0, 500, (n, 17, 3))


def test_poses3d_npz_keeps_mm_and_its_rate(tmp_path):
    x = joints()
    x[3, 5] = np.nan
    save_poses3d(tmp_path / "take.npz", x, fps=120.0)
    d = load_dataset(tmp_path / "take.npz", fps=30.0)  # the file's rate wins
    assert d.name == "take" and len(d.sequences) == 1
    np.testing.assert_array_equal(d.sequences[0].joints, x)
    assert d.sequences[0].fps == 120.0
    assert load_dataset(tmp_path / "take.npz", name="mine").name == "mine"


def test_poses3d_npz_without_fps_needs_one(tmp_path):
    np.savez(tmp_path / "nofps.npz", joints=joints())
    with pytest.raises(InputError, match=r"nofps\.npz: no frame rate.*--fps"):
        load_dataset(tmp_path / "nofps.npz")
    assert load_dataset(tmp_path / "nofps.npz", fps=50.0).sequences[0].fps == 50.0


def test_poses3d_npz_of_the_wrong_shape(tmp_path):
    np.savez(tmp_path / "bad.npz", joints=np.zeros((10, 15, 3)), fps=90.0)
    with pytest.raises(InputError, match=r"bad\.npz: joints has shape \(10, 15, 3\) but expected \(n, 17, 3\)"):
        load_dataset(tmp_path / "bad.npz")


def _session(tmp_path, fps_in_file=90.0):
    root = tmp_path / "S07"
    save_poses3d(root / "trials/tennis_01/poses3d.npz", joints(40, 1), fps=fps_in_file)
    save_poses3d(root / "trials/jump_01/poses3d.npz", joints(20, 2), fps=fps_in_file)
    (root / "session.toml").write_text(
        'subject = "S07"\nfps = 90.0\ncalibration = "calibration.toml"\n'
        '[[trial]]\nname = "tennis_01"\nkind = "capture"\nactivity = "tennis"\n'
        'poses3d = "trials/tennis_01/poses3d.npz"\n'
        '[[trial]]\nname = "static_01"\nkind = "calibration"\nvideos = "trials/static_01/videos"\n'
        '[[trial]]\nname = "jump_01"\nkind = "capture"\nposes3d = "trials/jump_01/poses3d.npz"\n')
    return root


def test_session_folder_uses_the_trials_with_poses3d(tmp_path):
    with pytest.warns(UserWarning, match=r"trial static_01 gives only videos; run `sportspose detect` first"):
        d = load_dataset(_session(tmp_path))
    assert d.name == "S07"
    assert [s.name for s in d.sequences] == ["tennis_01", "jump_01"]
    assert [s.joints.shape[0] for s in d.sequences] == [40, 20] and d.n_frames == 60
    assert all(s.fps == 90.0 for s in d.sequences)


def test_session_folder_reconstructs_trials_with_only_keypoints2d():
    from pathlib import Path

    sample = Path(__file__).resolve().parents[1] / "data_samples"
    d = load_dataset(sample)
    assert [s.name for s in d.sequences][:3] == ["static_01", "rom_01", "baseball_pitch_01"]
    with np.load(sample / "ground_truth.npz", allow_pickle=False) as gt:
        truth = gt["tennis_01/keypoints3d"]
    tennis = next(s for s in d.sequences if s.name == "tennis_01")
    err = np.linalg.norm(tennis.joints - truth, axis=-1)
    # 23 mm with the synthetic detector fitted to real detections (qa/synth/detector.py): the trial was
    # reconstructed, not read as zeros or another trial's joints (those are metres off).
    assert tennis.fps == 90.0 and np.nanmean(err) < 30.0


def test_session_folder_whose_poses_disagree_on_the_rate(tmp_path):
    with pytest.raises(InputError, match=r"poses3d\.npz: fps 60.0 Hz but .*session\.toml says fps = 90.0"):
        load_dataset(_session(tmp_path, fps_in_file=60.0))


def test_folder_of_poses3d_files(tmp_path):
    save_poses3d(tmp_path / "out/a/poses3d.npz", joints(15), fps=90.0)
    save_poses3d(tmp_path / "out/b/poses3d.npz", joints(16), fps=90.0)
    d = load_dataset(tmp_path / "out")
    assert d.name == "out" and [s.name for s in d.sequences] == ["a", "b"]


def test_sportspose_release_layout_in_metres(tmp_path):
    base = tmp_path / "SportsPose" / "data"
    metres = joints(25) / 1000.0
    extra = np.concatenate([metres, np.ones((25, 17, 1))], axis=-1)  # a 4th column is ignored
    for group, subj, act, k, arr in [("indoors", "S02", "tennis", 1, extra), ("outdoors", "S11", "jump", 3, metres)]:
        folder = base / group / subj / act
        folder.mkdir(parents=True)
        np.save(folder / f"{act}{k:04d}.npy", arr)
        (base / group / subj / "calib.pkl").write_bytes(b"not read")
    np.save(base / "indoors/S02/tennis/notes.npy", np.zeros(3))  # not a take: skipped
    d = load_dataset(tmp_path / "SportsPose")
    assert d.name == "SportsPose"
    assert [s.name for s in d.sequences] == ["indoors/S02/tennis/tennis0001", "outdoors/S11/jump/jump0003"]
    np.testing.assert_allclose(d.sequences[0].joints, metres * 1000.0)
    assert d.sequences[0].fps == 90.0


def test_release_file_of_the_wrong_shape_is_named(tmp_path):
    folder = tmp_path / "rel" / "indoors" / "S01" / "soccer"
    folder.mkdir(parents=True)
    np.save(folder / "soccer0001.npy", np.zeros((10, 16, 3)))
    with pytest.raises(InputError, match=r"soccer0001\.npy: array has shape \(10, 16, 3\).*\(n_frames, 17, >=3\)"):
        load_dataset(tmp_path / "rel")


def _csv_frame(x, **extra):
    cols = {f"{name}_{a}": x[:, i, k] for i, name in enumerate(JOINT_NAMES) for k, a in enumerate("xyz")}
    return pd.DataFrame({**extra, **cols})


def test_csv_of_joints_with_sequences_frames_and_metres(tmp_path):
    x = joints(12)
    table = _csv_frame(x / 1000.0, frame=list(range(12)), sequence=["a"] * 6 + ["b"] * 6)
    table = table.drop(columns=["nose_x", "nose_y", "nose_z"]).iloc[::-1]  # reversed rows, no nose
    table.loc[table.index[0], "left_wrist_x"] = np.nan
    table.to_csv(tmp_path / "mocap.csv", index=False)
    d = load_dataset(tmp_path / "mocap.csv", fps=100.0, unit="m")
    assert [s.name for s in d.sequences] == ["a", "b"] and d.sequences[1].fps == 100.0
    got = np.concatenate([s.joints for s in d.sequences])
    expect = x.copy()
    expect[:, J["nose"]] = np.nan
    expect[11, J["left_wrist"], 0] = np.nan
    np.testing.assert_allclose(got, expect, rtol=1e-12)


def test_csv_needs_a_rate_and_joint_columns(tmp_path):
    _csv_frame(joints(5)).to_csv(tmp_path / "j.csv", index=False)
    with pytest.raises(InputError, match=r"j\.csv: a CSV of joints carries no frame rate; pass fps \(--fps HZ\)"):
        load_dataset(tmp_path / "j.csv")
    pd.DataFrame({"frame": [0, 1], "wrist": [1.0, 2.0]}).to_csv(tmp_path / "k.csv", index=False)
    with pytest.raises(InputError, match=r"k\.csv: no joint columns; expected <joint>_x"):
        load_dataset(tmp_path / "k.csv", fps=90)
    pd.DataFrame({"left_wrist_x": [1.0], "left_wrist_y": [2.0]}).to_csv(tmp_path / "p.csv", index=False)
    with pytest.raises(InputError, match=r"p\.csv: joint 'left_wrist' needs all of left_wrist_x"):
        load_dataset(tmp_path / "p.csv", fps=90)


def test_npy_needs_a_rate_and_a_known_shape(tmp_path):
    np.save(tmp_path / "a.npy", joints() / 1000)
    with pytest.raises(InputError, match=r"a\.npy: no frame rate"):
        load_dataset(tmp_path / "a.npy")
    np.testing.assert_allclose(load_dataset(tmp_path / "a.npy", fps=50).sequences[0].joints, joints())
    np.save(tmp_path / "b.npy", np.zeros((4, 17)))
    with pytest.raises(InputError, match=r"b\.npy: array has shape \(4, 17\)"):
        load_dataset(tmp_path / "b.npy", fps=50)
    np.save(tmp_path / "c.npy", np.zeros((4, 20, 3)))
    with pytest.raises(InputError, match=r"c\.npy: array has shape \(4, 20, 3\) but a COCO-17 array"):
        load_dataset(tmp_path / "c.npy", fps=50)


def _h36m32(n=6):
    x = np.random.default_rng(4).normal(0, 0.5, (n, 32, 3))
    return x


def test_human36m_32_joints_map_onto_coco_with_nan_for_the_face(tmp_path):
    x = _h36m32()
    np.save(tmp_path / "S1_walking.npy", x)
    d = load_dataset(tmp_path / "S1_walking.npy", fps=50)  # 32 joints: recognised, metres by default
    coco = d.sequences[0].joints
    assert np.isnan(coco[:, [J[n] for n in ("nose", "left_eye", "right_eye", "left_ear", "right_ear")]]).all()
    # Human3.6M names: 17 LeftArm, 19 LeftHand, 25 RightArm, 1 RightUpLeg, 8 LeftFoot.
    for coco_name, h36m_index in [("left_shoulder", 17), ("left_wrist", 19), ("right_shoulder", 25),
                                  ("right_hip", 1), ("left_ankle", 8), ("right_knee", 2)]:
        np.testing.assert_allclose(coco[:, J[coco_name]], x[:, h36m_index] * 1000)


def test_human36m_17_joints_need_the_layout_named(tmp_path):
    x17 = _h36m32()[:, [0, 1, 2, 3, 6, 7, 8, 12, 13, 14, 15, 17, 18, 19, 25, 26, 27]]
    np.save(tmp_path / "h17.npy", x17)
    d = load_dataset(tmp_path / "h17.npy", fps=50, layout="h36m17", unit="mm")
    np.testing.assert_allclose(d.sequences[0].joints, h36m_to_coco(_h36m32()))
    with pytest.raises(InputError, match=r"layout h36m32 is \(n_frames, 32, 3\)"):
        load_dataset(tmp_path / "h17.npy", fps=50, layout="h36m32")


def test_videopose3d_pickle_is_refused_and_its_conversion_loads(tmp_path):
    import subprocess
    import sys

    from sportspose.qa.stats.datasets import VIDEOPOSE3D_CONVERSION

    data = {"S1": {"Walking": _h36m32(8), "Eating": _h36m32(5)}, "S5": {"Sitting": _h36m32(7)}}
    np.savez(tmp_path / "data_3d_h36m.npz", positions_3d=np.array(data, dtype=object))
    with pytest.raises(InputError, match=r"data_3d_h36m.npz: key 'positions_3d' is VideoPose3D's pickled dict.*"
                                         r"never unpickles.*Convert it once") as info:
        load_dataset(tmp_path / "data_3d_h36m.npz")
    # The message's own command converts the file, and the result loads.
    command = VIDEOPOSE3D_CONVERSION.split('python -c "', 1)[1].split('" and give', 1)[0]
    subprocess.run([sys.executable, "-c", command], cwd=tmp_path, check=True)
    assert command in str(info.value)
    d = load_dataset(tmp_path / "data_3d_h36m_arrays.npz")
    assert [s.name for s in d.sequences] == ["S1/Eating", "S1/Walking", "S5/Sitting"]
    assert all(s.fps == 50.0 for s in d.sequences)
    np.testing.assert_allclose(d.sequences[2].joints[:, J["right_wrist"]], _h36m32(7)[:, 27] * 1000)


def test_unknown_inputs(tmp_path):
    with pytest.raises(InputError, match=r"input not found: .*nothing\.npz"):
        load_dataset(tmp_path / "nothing.npz")
    (tmp_path / "x.txt").write_text("hi")
    with pytest.raises(InputError, match=r"x\.txt: unknown input type '\.txt'"):
        load_dataset(tmp_path / "x.txt")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match=r"empty: neither a session folder"):
        load_dataset(tmp_path / "empty")
