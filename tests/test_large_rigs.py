"""Rigs beyond 8 cameras (issue 15): ``synth --cameras``, the consensus candidates against the
exhaustive search, the ``--max-candidates`` cap and the up-front memory check, the ablation's search."""
import numpy as np
import pytest

from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.reconstruction import reconstruct as rc
from sportspose.pipeline.reconstruction.reconstruct import ReconstructionParams, reconstruct_trial
from sportspose.protocols.errors import InputError
from sportspose.qa.cli import main
from sportspose.qa.synth import DetectorErrors, make_rig, synth_trial, write_session


def _one_line_exit_2(capsys, *needles):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, err
    return err


# ------------------------------------------------------------------------------------------- synth

def test_synth_cameras_writes_that_rig(tmp_path, capsys):
    out = tmp_path / "s10"
    assert main(["synth", str(out), "--seed", "1", "--frames", "12", "--activities", "jump", "--cameras", "10"]) == 0
    rig = CameraGroup.from_toml(out / "calibration.toml")
    assert rig.names == tuple(f"cam_{i:02d}" for i in range(1, 11))
    kp = np.load(out / "trials" / "jump_01" / "keypoints2d.npz", allow_pickle=False)
    assert kp["keypoints"].shape == (12, 10, 17, 3) and list(kp["cameras"]) == list(rig.names)
    # Around the volume: every camera sees the subject, from azimuths spread over the circle.
    centres = np.array([c.center for c in rig])
    az = np.sort(np.degrees(np.arctan2(centres[:, 1], centres[:, 0])) % 360)
    gaps = np.diff(np.r_[az, az[0] + 360])
    assert gaps.max() < 2.0 * 360 / 10
    assert (np.isfinite(kp["keypoints"][..., 0]).mean(axis=(0, 2)) > 0.8).all()


def test_synth_subjects_share_one_rig_of_n_cameras(tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["synth", str(out), "--subjects", "2", "--frames", "12", "--activities", "jump", "--cameras", "5"]) == 0
    rigs = [CameraGroup.from_toml(p) for p in sorted(out.glob("*/calibration.toml"))]
    assert len(rigs) == 2 and all(len(r) == 5 for r in rigs)
    np.testing.assert_array_equal(rigs[0].extrinsics, rigs[1].extrinsics)


@pytest.mark.parametrize("count", ["1", "3", "17", "40", "7.5", "x"])
def test_synth_cameras_out_of_range_exits_2(count, tmp_path, capsys):
    assert main(["synth", str(tmp_path / "s"), "--frames", "10", "--cameras", count]) == 2
    _one_line_exit_2(capsys, "--cameras")
    assert not (tmp_path / "s").exists()


def test_write_session_refuses_a_bad_camera_count(tmp_path):
    for bad in (1, 33, 2.5, True):
        with pytest.raises(InputError, match="cameras is .* but expected a whole number of cameras"):
            write_session(tmp_path / "s", n_frames=10, cameras=bad)


def test_seven_cameras_are_the_paper_rig():
    # synth --cameras 7 (the default) is the paper's layout, unchanged; other counts the ring.
    assert make_rig(seed=0).names == make_rig(seed=0, n_cams=7, layout="paper").names
    np.testing.assert_array_equal(make_rig(seed=0).extrinsics, make_rig(seed=0, n_cams=7, layout="paper").extrinsics)
    assert not np.allclose(make_rig(seed=0, n_cams=7, layout="ring").extrinsics, make_rig(seed=0).extrinsics)
    assert len(make_rig(seed=0, n_cams=16)) == 16


# ------------------------------------------------------------------------------- consensus candidates

@pytest.fixture(scope="module")
def ten_camera_trial():
    rig = make_rig(seed=4, n_cams=10)
    return synth_trial("tennis", seed=4, n_frames=60, rig=rig)


def test_consensus_at_10_cameras_is_within_5_percent_of_exhaustive(ten_camera_trial):
    # The target: the bounded generator's mean error within 5 % of the exhaustive search's
    # (1,013 subsets) on the synthetic lab; both against the known truth.
    t = ten_camera_trial
    errors = {}
    for kind in ("exhaustive", "consensus"):
        params = ReconstructionParams(candidates=kind, max_candidates=1013)
        rec = reconstruct_trial(t.keypoints2d, t.rig, fps=t.fps, params=params)
        errors[kind] = float(np.nanmean(np.linalg.norm(rec.joints - t.keypoints3d, axis=-1)))
    assert errors["exhaustive"] < 40.0                     # the real detector profile: about 23 mm here
    assert abs(errors["consensus"] - errors["exhaustive"]) <= 0.05 * errors["exhaustive"], errors


def test_auto_is_consensus_beyond_8_cameras_and_exhaustive_up_to_it(ten_camera_trial):
    t = ten_camera_trial
    auto = reconstruct_trial(t.keypoints2d, t.rig, fps=t.fps)
    cons = reconstruct_trial(t.keypoints2d, t.rig, fps=t.fps, params=ReconstructionParams(candidates="consensus"))
    np.testing.assert_array_equal(auto.joints, cons.joints)
    eight = [f"cam_{i:02d}" for i in range(1, 9)]
    kp8 = t.keypoints2d[:, :8]
    auto8 = reconstruct_trial(kp8, t.rig.subset(eight), fps=t.fps)
    exh8 = reconstruct_trial(kp8, t.rig.subset(eight), fps=t.fps, params=ReconstructionParams(candidates="exhaustive"))
    np.testing.assert_array_equal(auto8.joints, exh8.joints)


def test_sixteen_cameras_reconstruct_within_the_default_cap():
    rig = make_rig(seed=5, n_cams=16)
    t = synth_trial("jump", seed=5, n_frames=30, rig=rig, errors=DetectorErrors.harsh())
    rec = reconstruct_trial(t.keypoints2d, rig, fps=t.fps)
    err = np.linalg.norm(rec.joints - t.keypoints3d, axis=-1)
    assert np.isfinite(err).mean() > 0.95 and np.nanmedian(err) < 15.0
    assert (rec.n_views[rec.n_views > 0] >= 2).all() and rec.n_views.max() <= 16


# ------------------------------------------------------------------------------- the cap, memory

def test_max_candidates_must_be_positive():
    for bad in (0, -3, 2.5, True):
        with pytest.raises(InputError, match="max_candidates is .* but expected (an integer|>= 1)"):
            ReconstructionParams(max_candidates=bad)


@pytest.fixture(scope="module")
def ten_camera_session(tmp_path_factory):
    return write_session(tmp_path_factory.mktemp("rig10") / "s", seed=3, activities=("jump",), n_frames=20,
                         cameras=10)


@pytest.mark.parametrize("value", ["0", "-5", "2.5"])
def test_cli_max_candidates_not_positive_exits_2(value, ten_camera_session, tmp_path, capsys):
    assert main(["reconstruct", str(ten_camera_session), "--out", str(tmp_path / "o"), "--max-candidates", value,
                 "--no-progress"]) == 2
    _one_line_exit_2(capsys, "--max-candidates")


@pytest.mark.parametrize("value", ["-1", "2.5", "many"])
def test_cli_path_beam_not_a_count_exits_2(value, ten_camera_session, tmp_path, capsys):
    assert main(["reconstruct", str(ten_camera_session), "--out", str(tmp_path / "o"), "--path-beam", value,
                 "--no-progress"]) == 2
    _one_line_exit_2(capsys, "--path-beam")
    for bad in (-1, 2.5, True):
        with pytest.raises(InputError, match="path_beam is .* but expected (an integer|>= 0)"):
            ReconstructionParams(path_beam=bad)


def test_cli_path_beam_is_used_and_recorded(ten_camera_session, tmp_path):
    # 90 consensus candidates: a beam of 8 narrows the path, 0 keeps every candidate; both recorded.
    import json
    out = {}
    for beam in ("8", "0"):
        assert main(["reconstruct", str(ten_camera_session), "--out", str(tmp_path / beam), "--path-beam", beam,
                     "--no-progress"]) == 0
        with np.load(tmp_path / beam / "jump_01" / "poses3d.npz", allow_pickle=False) as z:
            assert json.loads(str(z["params"]))["path_beam"] == int(beam)
            out[beam] = z["joints"]
    assert np.isfinite(out["8"]).mean() > 0.9 and np.nanmax(np.abs(out["8"] - out["0"])) < 50.0


def test_cli_rig_over_the_cap_exits_2_with_the_count(ten_camera_session, tmp_path, capsys):
    assert main(["reconstruct", str(ten_camera_session), "--out", str(tmp_path / "o"), "--candidates", "exhaustive",
                 "--no-progress"]) == 2
    _one_line_exit_2(capsys, "every subset of >= 2 of 10 cameras gives 1013 candidates per joint and frame",
                     "max_candidates 256 (--max-candidates)", "the consensus generator gives 90")
    assert main(["reconstruct", str(ten_camera_session), "--out", str(tmp_path / "o2"), "--max-candidates", "50",
                 "--no-progress"]) == 2
    _one_line_exit_2(capsys, "every camera pair of 10 cameras and its consensus set gives 90 candidates")
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").rglob("*.npz"))
    # Within the cap it runs: the default (consensus, 90 candidates).
    assert main(["reconstruct", str(ten_camera_session), "--out", str(tmp_path / "o3"), "--no-progress"]) == 0


def test_memory_is_refused_up_front_with_the_figure(ten_camera_session, tmp_path, capsys, monkeypatch):
    from sportspose.pipeline.threads import thread_budget
    need, n_cand = rc.memory_estimate(20, 10, threads=thread_budget())   # the blocks in flight on the CLI's threads
    assert n_cand == 90 and need > 0
    monkeypatch.setattr(rc, "available_memory", lambda: need - 1)
    assert main(["reconstruct", str(ten_camera_session), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = _one_line_exit_2(capsys, "static_01", "20 frames x 10 cameras x 90 candidates per joint and frame",
                           "--max-candidates")
    assert f"needs about {rc._size(need)} but this machine has {rc._size(need - 1)} available" in err
    assert not list((tmp_path / "o").rglob("*.npz"))            # refused before any trial was written
    monkeypatch.setattr(rc, "available_memory", lambda: need)
    assert main(["reconstruct", str(ten_camera_session), "--out", str(tmp_path / "o2"), "--no-progress"]) == 0


def test_memory_estimate_is_bounded_in_the_rig_and_the_trial():
    # The working set is one block (a fixed budget), what grows with the trial a few hundred bytes
    # per frame: 16 cameras and 27,000 frames stay far under 2 GB.
    small, _ = rc.memory_estimate(900, 7)
    big, n16 = rc.memory_estimate(27_000, 16)
    assert n16 == 240
    assert big < 2 * 2**30 and big < 10 * small
    per_frame = (rc.memory_estimate(27_000, 16)[0] - rc.memory_estimate(9_000, 16)[0]) / 18_000
    assert per_frame < 20_000


# ----------------------------------------------------------------------- the ablation beyond 8 cameras

def test_ablation_of_10_cameras_searches_backward(ten_camera_trial):
    from sportspose.qa.validation.camera_ablation import ablation
    t = ten_camera_trial
    result = ablation([("tennis", t.keypoints2d[:40], t.rig)], fps=t.fps)
    table = result.table
    assert sorted(set(table["cameras"])) == list(range(2, 10))
    assert any("backward search" in n and "of the 1013 rigs judged" in n for n in result.notes)
    assert len(result.rigs) < 2 * 10 * 10                      # about N^2 rigs, not 2^N
    for k, group in table.groupby("cameras"):
        best, worst = (group[group["which"] == w].iloc[0] for w in ("best", "worst"))
        assert len(best["rig"].split("+")) == k and best["value"] <= worst["value"]
    # Each best rig is the one above it less one camera.
    best = table[table["which"] == "best"].set_index("cameras")["rig"]
    for k in range(2, 9):
        assert set(best[k].split("+")) < set(best[k + 1].split("+"))
    values = table[table["which"] == "best"].set_index("cameras")["value"]
    assert values[9] < values[2]                               # more cameras, less held-out error
