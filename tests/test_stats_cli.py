"""compute_stats / write_stats and ``sportspose stats`` end to end on small data."""
import warnings

import cv2
import numpy as np
import pandas as pd
import pytest

from sportspose.pipeline.io.arrays import save_poses3d
from sportspose.protocols.errors import InputError
from sportspose.protocols.skeleton import FLIP_PERMUTATION, JOINT_INDEX
from sportspose.qa.cli import main
from sportspose.qa.stats.compute import (
    CURVE_COLUMNS,
    KINEMATICS_COLUMNS,
    LOCAL_MOVEMENT_COLUMNS,
    OUTPUT_FILES,
    compute_stats,
    draw_poses,
    sequence_movement,
    valid_poses,
    write_stats,
)
from sportspose.qa.stats.datasets import Dataset, Sequence
from sportspose.qa.stats.plots import plot_local_movement

J = JOINT_INDEX
FPS = 90.0


def swinging_poses(n, *, amplitude=300.0, freq=1.0, seed=0):
    """A standing body whose wrists and ankles swing on ellipses, mm: (n, 17, 3)."""
    rng = np.random.default_rng(seed)
    p = np.zeros((n, 17, 3))
    for side, sx in (("left", -1), ("right", 1)):
        p[:, J[f"{side}_shoulder"]] = (200 * sx, 0, 1400)
        p[:, J[f"{side}_elbow"]] = (220 * sx, 0, 1120)
        p[:, J[f"{side}_hip"]] = (100 * sx, 0, 900)
        p[:, J[f"{side}_knee"]] = (100 * sx, 0, 480)
    t = np.arange(n) / FPS
    phase = rng.uniform(0, 2 * np.pi)
    swing = np.stack([0 * t, np.cos(2 * np.pi * freq * t + phase), np.sin(2 * np.pi * freq * t + phase)], -1)
    for side, sx in (("left", -1), ("right", 1)):
        p[:, J[f"{side}_wrist"]] = (250 * sx, 0, 850) + amplitude * swing
        p[:, J[f"{side}_ankle"]] = (100 * sx, 0, 80) + 0.3 * amplitude * swing
    p[:, :5] = (0, 0, 1650)
    return p + rng.normal(0, 2.0, p.shape)


def dataset(name, n, **kw):
    return Dataset(name, (Sequence("take", swinging_poses(n, **kw), FPS),))


def test_tables_have_the_formats_columns_and_faster_data_is_faster():
    fast, slow = dataset("fast", 600, freq=2.0), dataset("slow", 600, freq=0.5)
    r = compute_stats([fast, slow], n_poses=500, n_sides=12)
    assert tuple(r.kinematics.columns) == KINEMATICS_COLUMNS
    assert tuple(r.local_movement.columns) == LOCAL_MOVEMENT_COLUMNS
    assert tuple(r.local_movement_curve.columns) == CURVE_COLUMNS
    assert r.kinematics[["dataset", "joint"]].values.tolist() == [
        [d, j] for d in ("fast", "slow") for j in ("wrist", "ankle", "hip")]
    k = r.kinematics.set_index(["dataset", "joint"])
    # Wrists swing on a 300 mm circle: r w = 0.3 * 2 pi f m/s (noise adds a little).
    assert k.loc[("fast", "wrist"), "median_speed_m_s"] == pytest.approx(0.3 * 2 * np.pi * 2.0, rel=0.05)
    assert k.loc[("slow", "wrist"), "median_speed_m_s"] == pytest.approx(0.3 * 2 * np.pi * 0.5, rel=0.1)
    assert k.loc[("fast", "wrist"), "n_samples"] == 2 * (600 - 2)
    assert r.local_movement["n_poses"].tolist() == [500] * 4
    assert len(r.local_movement_curve) == 2 * 2 * 12


def test_subsets_are_seeded_and_the_mirrored_dataset_agrees():
    a = dataset("a", 900, seed=3)
    mirrored = Dataset("m", (Sequence("take", a.sequences[0].joints[:, list(FLIP_PERMUTATION)]
                                      * np.array([-1.0, 1.0, 1.0]), FPS),))
    r1 = compute_stats([a, mirrored], n_poses=400, seed=7, n_sides=10)
    r2 = compute_stats([a], n_poses=400, seed=7, n_sides=10)
    lm = r1.local_movement.set_index("dataset")
    pd.testing.assert_frame_equal(lm.loc[["a"]].reset_index(drop=True),
                                  lm.loc[["m"]].reset_index(drop=True), check_exact=False, rtol=1e-12)
    np.testing.assert_allclose(r1.kinematics.iloc[:3, 2:].to_numpy(float), r1.kinematics.iloc[3:, 2:].to_numpy(float),
                               rtol=1e-9)
    # A dataset's numbers do not depend on which others are compared with it.
    pd.testing.assert_frame_equal(r1.local_movement.iloc[:2], r2.local_movement)
    poses = a.sequences[0].joints
    np.testing.assert_array_equal(draw_poses(poses, 100, seed=1), draw_poses(poses, 100, seed=1))
    assert not np.array_equal(draw_poses(poses, 100, seed=1), draw_poses(poses, 100, seed=2))


def test_subset_gathered_per_sequence_equals_the_draw_from_pooled_poses():
    seqs = [swinging_poses(n, seed=n) for n in (120, 80, 200)]
    seqs[1][10:30, J["left_knee"]] = np.nan  # invalid poses are never drawn
    d = Dataset("d", tuple(Sequence(f"s{k}", x, FPS) for k, x in enumerate(seqs)))
    pooled = np.concatenate(seqs)
    pooled = pooled[np.isfinite(pooled[:, 5:]).all(axis=(1, 2))]
    assert len(valid_poses(d)) == 380
    np.testing.assert_array_equal(valid_poses(d, 150, seed=4), draw_poses(pooled, 150, seed=4))


def test_sequence_movement_plots_as_figure_6(tmp_path):
    d = Dataset("d", (Sequence("tennis", swinging_poses(300, amplitude=400), FPS),
                      Sequence("soccer", swinging_poses(300, amplitude=50), FPS)))
    curves = sequence_movement(d, n_sides=10)
    assert curves["tennis"]["wrist"].auc > curves["soccer"]["wrist"].auc
    plot_local_movement(curves, tmp_path / "fig6.png")
    assert cv2.imread(str(tmp_path / "fig6.png")) is not None


def test_very_different_sizes_without_subsampling_are_refused():
    big, small = dataset("big", 900), dataset("small", 200)
    with pytest.raises(InputError, match=r"'small' \(200 poses\) and 'big' \(900 poses\) differ by more than 2x"):
        compute_stats([big, small], subsample=False)
    with pytest.warns(UserWarning, match=r"differ by more than 2x even after subsampling"):
        r = compute_stats([big, small], n_poses=500, n_sides=5)
    assert r.notes and r.local_movement["n_poses"].tolist() == [500, 500, 200, 200]
    assert "pass --n-poses 200 (n_poses=200) for subsets of equal size" in r.notes[0]
    # Following the advice gives subsets of equal size, and no warning.
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        equal = compute_stats([big, small], n_poses=200, n_sides=5)
    assert not equal.notes and equal.local_movement["n_poses"].tolist() == [200, 200, 200, 200]
    with pytest.raises(InputError, match=r"drop --no-subsample \(subsample=False\) and pass --n-poses 200"):
        compute_stats([big, small], subsample=False)
    no_wrists = swinging_poses(300)
    no_wrists[:, [J["left_wrist"], J["right_wrist"]]] = np.nan
    with pytest.warns(UserWarning, match=r"'nowrists': no wrist samples"), \
            pytest.warns(UserWarning, match=r"'nowrists' has no pose with shoulders, elbows, wrists"):
        r = compute_stats([big, Dataset("nowrists", (Sequence("take", no_wrists, FPS),))], n_sides=5)
    assert np.isnan(r.local_movement["auc"].iloc[2:]).all()
    ok = compute_stats([big, dataset("similar", 600)], subsample=False, n_sides=5)
    assert ok.local_movement["n_poses"].tolist() == [900, 900, 600, 600]


def test_duplicate_names_are_refused():
    with pytest.raises(InputError, match=r"dataset name 'x' is given twice"):
        compute_stats([dataset("x", 100), dataset("x", 100)])


def test_write_stats_writes_all_files(tmp_path):
    r = compute_stats([dataset("a", 300), dataset("b", 300, freq=3.0, seed=2)], n_poses=200, n_sides=8)
    written = write_stats(r, tmp_path / "out")
    assert [p.name for p in written] == list(OUTPUT_FILES)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(OUTPUT_FILES)  # no temporaries left
    # Each table is the result's own, read back.
    for name, table in (("kinematics.csv", r.kinematics), ("local_movement.csv", r.local_movement),
                        ("local_movement_curve.csv", r.local_movement_curve)):
        pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "out" / name), table, check_exact=False, rtol=1e-12)
    # The three figures are pictures (not blank) and each a different one.
    images = [cv2.imread(str(tmp_path / "out" / f)) for f in OUTPUT_FILES[3:]]
    assert all(img is not None and img.shape[1] > 300 and img.std() > 5 for img in images)
    assert len({img.tobytes() for img in images}) == 3


def _inputs(tmp_path):
    save_poses3d(tmp_path / "sports.npz", swinging_poses(400, freq=2.0), fps=FPS)
    np.save(tmp_path / "lab.npy", swinging_poses(300, freq=0.5, seed=1) / 1000.0)
    return [str(tmp_path / "sports.npz"), str(tmp_path / "lab.npy")]


def test_cli_end_to_end(tmp_path, capsys):
    out = tmp_path / "stats"
    rc = main(["stats", *_inputs(tmp_path), "--out", str(out), "--fps", "90", "--name", "SportsPose",
               "--name", "Lab", "--n-poses", "250", "--n-sides", "10"])
    assert rc == 0
    for name in OUTPUT_FILES:
        assert (out / name).is_file(), name
    for png in ("speed_cdf.png", "acceleration_cdf.png", "local_movement.png"):
        img = cv2.imread(str(out / png))
        assert img is not None and img.shape[0] > 100 and img.shape[1] > 300 and img.std() > 5
    kin = pd.read_csv(out / "kinematics.csv")
    assert tuple(kin.columns) == KINEMATICS_COLUMNS and set(kin["dataset"]) == {"SportsPose", "Lab"}
    # Known motion: wrists on a 0.3 m circle at 2 Hz (the npz, mm) and 0.5 Hz (the npy, in metres):
    # speed r w, centripetal acceleration r w^2; n_samples = 2 wrists x (frames - 2).
    k = kin.set_index(["dataset", "joint"])
    for name, freq, n in (("SportsPose", 2.0, 400), ("Lab", 0.5, 300)):
        w = 2 * np.pi * freq
        assert k.loc[(name, "wrist"), "median_speed_m_s"] == pytest.approx(0.3 * w, rel=0.05), name
        assert k.loc[(name, "wrist"), "median_acceleration_m_s2"] == pytest.approx(0.3 * w * w, rel=0.1), name
        assert k.loc[(name, "wrist"), "n_samples"] == 2 * (n - 2)
    lm = pd.read_csv(out / "local_movement.csv")
    assert lm["n_poses"].tolist() == [250, 250, 250, 250]
    assert "warning" not in capsys.readouterr().err
    first = (out / "local_movement_curve.csv").read_bytes()
    assert main(["stats", *_inputs(tmp_path), "--out", str(out), "--fps", "90", "--name", "SportsPose",
                 "--name", "Lab", "--n-poses", "250", "--n-sides", "10"]) == 0
    assert (out / "local_movement_curve.csv").read_bytes() == first  # reruns are identical


def test_cli_names_default_to_the_file_stems(tmp_path):
    out = tmp_path / "o"
    assert main(["stats", *_inputs(tmp_path), "--out", str(out), "--fps", "90", "--n-sides", "4",
                 "--n-poses", "300"]) == 0
    assert pd.read_csv(out / "local_movement.csv")["dataset"].unique().tolist() == ["sports", "lab"]


def test_cli_bad_input_exits_2_with_one_line(tmp_path, capsys):
    inputs = _inputs(tmp_path)
    assert main(["stats", *inputs, "--out", str(tmp_path / "o")]) == 2  # the .npy has no rate
    err = capsys.readouterr().err
    assert "lab.npy: no frame rate" in err and "--fps" in err and "Traceback" not in err
    np.save(tmp_path / "wrong.npy", np.zeros((50, 17, 2)))
    assert main(["stats", str(tmp_path / "wrong.npy"), "--fps", "90", "--out", str(tmp_path / "o")]) == 2
    assert "wrong.npy: array has shape (50, 17, 2)" in capsys.readouterr().err
    assert main(["stats", *inputs, "--fps", "90", "--name", "only_one", "--out", str(tmp_path / "o")]) == 2
    assert "--name given 1 times but there are 2 inputs" in capsys.readouterr().err
    assert main(["stats", *inputs, "--fps", "90", "--no-subsample", "--out", str(tmp_path / "o")]) == 0
    # Inputs are all read before anything is written: a bad second input leaves no output.
    assert main(["stats", inputs[0], str(tmp_path / "wrong.npy"), "--fps", "90", "--out", str(tmp_path / "o2")]) == 2
    assert not (tmp_path / "o2").exists()


def _synth_trial():
    try:
        from sportspose.qa.synth import synth_trial
    except ImportError:
        try:
            from sportspose.qa.synth.trial import synth_trial
        except ImportError:
            pytest.skip("the synthetic lab (sportspose.qa.synth.synth_trial) is not in this checkout")
    return synth_trial


def test_synthetic_tennis_has_fast_wrists():
    trial = _synth_trial()("tennis", seed=0)
    r = compute_stats([Dataset("tennis", (Sequence("tennis", trial.keypoints3d, trial.fps),))], n_sides=20)
    k = r.kinematics.set_index("joint")
    # A serve: wrists reach several m/s, well above the hips.
    assert 2.0 < k.loc["wrist", "p95_speed_m_s"] < 20.0
    assert k.loc["wrist", "mean_speed_m_s"] > 2 * k.loc["hip", "mean_speed_m_s"]
    n = len(trial.keypoints3d)
    assert all(1 / (2 * n) < auc < 1 for auc in r.local_movement["auc"])


def test_cli_per_sequence_plot_is_fig6(tmp_path, capsys):
    from sportspose.qa.stats.compute import sequence_movement
    from sportspose.qa.stats.datasets import load_dataset

    out = tmp_path / "o"
    inputs = _inputs(tmp_path)
    assert main(["stats", *inputs, "--out", str(out), "--fps", "90", "--n-sides", "6", "--n-poses", "300",
                 "--name", "SportsPose", "--name", "Lab", "--per-sequence"]) == 0
    printed = capsys.readouterr().out
    for name in ("SportsPose", "Lab"):
        png = out / f"local_movement_sequences_{name}.png"
        assert str(png) in printed
        img = cv2.imread(str(png))
        assert img is not None and img.shape[1] > 300 and img.std() > 5
    # one curve per sequence, each from that sequence's poses alone
    d = load_dataset(inputs[0], fps=90.0)
    per_seq = sequence_movement(d, n_sides=6)
    assert list(per_seq) == [s.name for s in d.sequences]
