"""The one line per trial that ``sportspose reconstruct`` prints."""
from pathlib import Path

import numpy as np

from sportspose.pipeline.reconstruction.summary import trial_summary
from sportspose.qa import cli

DATA_SAMPLES = Path(__file__).resolve().parents[1] / "data_samples"


def test_summary_of_a_known_trial():
    n = 10
    joints = np.zeros((n, 17, 3))
    joints[:, 3] = np.nan                      # left_ear: 10 of 170 joint-frames
    joints[:4, 0, 1] = np.nan                  # nose: 4 more
    err = np.full((n, 17), 2.0)
    err[:, 5] = 5.0                            # 10 of the 156 points at 5 px: the median stays 2
    subsets = np.full((n, 17), 0b0111)         # cam_a, cam_b, cam_c ...
    subsets[:5] = 0b1011                       # ... half the frames cam_d instead of cam_c
    subsets[5:, 0] = 0b0110                    # and the nose's last frames without cam_a
    line = trial_summary("t", joints, err, subsets, ["cam_a", "cam_b", "cam_c", "cam_d"])
    points = 170 - 14
    assert line.startswith("t: 10 frames, 8.2 % of joint-frames missing (never: left_ear), median residual 2.00 px")
    # cam_b is in every point; cam_d only in frames 0..4: 15 joints there, and the nose in frame 4
    cam_d = 100 * (5 * 15 + 1) / points
    assert line.endswith(f"cameras used most cam_b (100.0 %), least cam_d ({cam_d:.1f} %)"), line


def test_summary_without_missing_joints_names_the_worst_only_when_any():
    joints = np.zeros((4, 17, 3))
    line = trial_summary("t", joints, np.ones((4, 17)), np.full((4, 17), 0b11), ["a", "b"])
    assert line == "t: 4 frames, 0.0 % of joint-frames missing, median residual 1.00 px, every camera used in 100.0 %"
    joints[0, 16] = np.nan
    line = trial_summary("t", joints, np.ones((4, 17)), np.full((4, 17), 0b11), ["a", "b"])
    assert "1.5 % of joint-frames missing (most: right_ankle 25.0 %)" in line


def test_reconstruct_prints_one_line_per_trial(tmp_path, capsys):
    code = cli.main(["reconstruct", str(DATA_SAMPLES), "--trial", "tennis_01", "--trial", "jump_01",
                     "--out", str(tmp_path), "--no-progress"])
    assert code == 0
    out = capsys.readouterr().out.splitlines()
    lines = [line for line in out if line.startswith(("tennis_01: ", "jump_01: "))]
    assert [line.split(":")[0] for line in lines] == ["tennis_01", "jump_01"]
    for line in lines:
        assert "150 frames" in line and " px, cameras used most cam_0" in line and ", least cam_0" in line
    assert str(tmp_path / "jump_01" / "poses3d.npz") in out
