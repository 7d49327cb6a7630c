"""docs/tutorial.md runs: its shell blocks, in order, in a temporary folder, on the real Pose2Sim demo files.

Each ```bash block is run by one bash process (so variables and the working
folder carry over from block to block, as in a reader's terminal) with
``set -euo pipefail``; a marker line after each block tells which block failed.
Then the outputs are checked against what the tutorial says of them.
"""
import csv
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
TUTORIAL = ROOT / "docs" / "tutorial.md"
DEMO = ROOT / "tests" / "data" / "pose2sim_demo"


def shell_blocks(text):
    return re.findall(r"^```bash\n(.*?)^```", text, flags=re.S | re.M)


@pytest.fixture(scope="module")
def tutorial(tmp_path_factory):
    root = tmp_path_factory.mktemp("tutorial")
    (root / "tests" / "data").mkdir(parents=True)
    (root / "tests" / "data" / "pose2sim_demo").symlink_to(DEMO, target_is_directory=True)
    before = _digest(DEMO)
    blocks = shell_blocks(TUTORIAL.read_text(encoding="utf-8"))
    script = "set -euo pipefail\n" + "".join(f"{b}\necho '::block {i} done::'\n" for i, b in enumerate(blocks))
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    env.pop("SPORTSPOSE_DATA_SAMPLES", None)
    run = subprocess.run(["bash", "-c", script], cwd=root, env=env, capture_output=True, text=True, timeout=600)
    done = re.findall(r"::block (\d+) done::", run.stdout)
    assert run.returncode == 0, (f"block {len(done)} of docs/tutorial.md failed (exit {run.returncode}):\n"
                                 f"{blocks[len(done)] if len(done) < len(blocks) else ''}\n{run.stderr[-3000:]}")
    assert len(done) == len(blocks) >= 7
    assert "Traceback" not in run.stderr
    assert _digest(DEMO) == before                       # the demo files were only read
    return root / "tutorial", run


def _digest(folder):
    import hashlib
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_everything_is_written_under_tutorial(tutorial):
    work, _ = tutorial
    assert sorted(p.name for p in work.parent.iterdir()) == ["tests", "tutorial"]
    assert sorted(p.name for p in work.iterdir()) == ["check.txt", "poses3d", "reconstruct.txt", "refine.txt",
                                                      "refined", "rig_check", "session", "stats"]


def test_calibration_and_keypoints(tutorial):
    from sportspose.pipeline.camera import CameraGroup
    from sportspose.pipeline.io.arrays import load_keypoints2d
    work, _ = tutorial
    cams = CameraGroup.from_toml(work / "session" / "calibration.toml")
    assert cams.names == ("cam_01", "cam_02", "cam_03", "cam_04")
    assert all(c.size == (1088.0, 1920.0) for c in cams)
    frames = {"static": 12, "walk_p1": 100, "walk_p2": 100}
    for trial, n in frames.items():
        kp = load_keypoints2d(work / "session" / "trials" / trial / "keypoints2d.npz")
        assert kp.keypoints.shape == (n, 4, 17, 3) and kp.cameras == cams.names
    p1 = load_keypoints2d(work / "session" / "trials" / "walk_p1" / "keypoints2d.npz").keypoints
    p2 = load_keypoints2d(work / "session" / "trials" / "walk_p2" / "keypoints2d.npz").keypoints
    assert np.nanmedian(np.abs(p1[..., :2] - p2[..., :2])) > 50          # two people, not one twice


def test_reconstruct_outputs_and_summary(tutorial):
    work, _ = tutorial
    printed = (work / "reconstruct.txt").read_text().splitlines()
    for trial in ("static", "walk_p1", "walk_p2"):
        assert (work / "poses3d" / trial / "poses3d.npz").is_file()
        line = next(x for x in printed if x.startswith(f"{trial}: "))
        assert "median residual" in line and "px" in line
    assert "never: left_eye, right_eye, left_ear, right_ear" in next(x for x in printed if x.startswith("walk_p1: "))
    # the tutorial's sample line: the same trial's line as printed, up to the numbers
    sample = re.search(r"^```text\n(walk_p2: .*)$", TUTORIAL.read_text(), flags=re.M).group(1)
    line = next(x for x in printed if x.startswith("walk_p2: "))
    assert re.sub(r"[\d.]+", "N", line) == re.sub(r"[\d.]+", "N", sample)
    trc = (work / "poses3d" / "walk_p1" / "poses3d.trc").read_text().splitlines()
    assert trc[0].endswith("TRC (X, Y, Z) = world (y, z, x), Y up (Pose2Sim)")
    with open(work / "poses3d" / "walk_p1" / "poses3d.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0][:3] == ["frame", "time_s", "nose_x_mm"] and len(rows) == 101


def test_our_trc_lands_near_pose2sims(tutorial):
    _, run = tutorial
    found = re.search(r"median distance to Pose2Sim's TRC: ([\d.]+) mm", run.stdout)
    assert found and float(found.group(1)) < 30.0, run.stdout[-2000:]


def test_rig_check_and_stats(tutorial):
    work, _ = tutorial
    check = (work / "check.txt").read_text()
    # the QTM calibration does not fit this footage: three cameras sit 24-33 px off against ~12 px of noise
    assert "flagged: cam_01, cam_03, cam_04" in check and "verdict: FAIL" in check
    assert "calibration refine" in check
    with open(work / "rig_check" / "camera_check.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["camera"] for r in rows} == {"cam_01", "cam_02", "cam_03", "cam_04"}
    assert {r["trial"] for r in rows} >= {"static", "walk_p1", "walk_p2"}
    flagged = {r["camera"] for r in rows if r["flag"] != "ok"}
    assert flagged == {"cam_01", "cam_03", "cam_04"}                   # the rows agree with the console
    with open(work / "stats" / "kinematics.csv", newline="") as fh:
        kin = list(csv.DictReader(fh))
    assert {(r["dataset"], r["joint"]) for r in kin} == {(d, j) for d in ("P1", "P2") for j in ("wrist", "ankle", "hip")}
    assert all(0 < float(r["median_speed_m_s"]) < 5 for r in kin)          # people walking
    for png in ("speed_cdf.png", "acceleration_cdf.png", "local_movement.png"):
        assert (work / "stats" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_refined_calibration_fits_the_trial_it_never_saw(tutorial):
    work, _ = tutorial
    with open(work / "refined" / "calibration_refine.csv", newline="") as fh:
        rows = {r["camera"]: r for r in csv.DictReader(fh)}
    assert set(rows) == {"cam_01", "cam_02", "cam_03", "cam_04"}
    before = {c: float(r["heldout_before_px"]) for c, r in rows.items()}
    after = {c: float(r["heldout_after_px"]) for c, r in rows.items()}
    for cam in ("cam_01", "cam_03", "cam_04"):          # the cameras the rig check failed
        assert after[cam] < 0.9 * before[cam], (cam, before[cam], after[cam])
    assert after["cam_02"] < 1.1 * before["cam_02"]      # the one that fitted is not made worse
    assert all(float(r["rotation_change_deg"]) < 5 and float(r["centre_change_mm"]) < 300 for r in rows.values())
    assert "(on walk_p2)" in (work / "refine.txt").read_text()
