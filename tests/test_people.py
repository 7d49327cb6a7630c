"""Several people per view: association across views, identity over time, `reconstruct --person`."""
import numpy as np
import pytest

import pose2sim_demo as demo
from sportspose.pipeline.detection.import_2d import load_openpose_people
from sportspose.pipeline.io.arrays import load_poses3d, save_keypoints2d
from sportspose.pipeline.reconstruction.association import associate_people, select_people
from sportspose.pipeline.reconstruction.params import ReconstructionParams
from sportspose.pipeline.reconstruction.reconstruct import reconstruct_session, reconstruct_trial
from sportspose.protocols.errors import InputError
from sportspose.qa import cli
from sportspose.qa.synth.rig import make_rig
from sportspose.qa.synth.trial import synth_trial

FPS = 90.0
N_FRAMES = 90


@pytest.fixture(scope="module")
def rig():
    return make_rig(seed=3, n_cams=7)


@pytest.fixture(scope="module")
def body():
    """A moving body (jump), its hips' mean at the origin on the floor: (frames, 17, 3) mm."""
    joints = synth_trial("jump", seed=1, n_frames=N_FRAMES, rig=make_rig(seed=3, n_cams=7)).joint_centres
    hips = joints[:, 11:13, :2].mean(axis=(0, 1))
    return joints - np.array([hips[0], hips[1], 0.0])


def _line(start, end):
    """(frames, 3) offsets walking from start to end (mm, on the floor)."""
    s = np.linspace(0.0, 1.0, N_FRAMES)[:, None]
    return np.asarray(start, float) * (1 - s) + np.asarray(end, float) * s


def _render(rig, joints, *, seed, noise_px=1.5, extra=0):
    """Detections of every person in every view, order shuffled per view and frame.

    joints : (frames, n_people, 17, 3), NaN where a person is absent.
    Returns people (frames, cams, n_people + extra, 17, 3): points outside an
    image or behind its camera are missing; ``extra`` false detections per view.
    """
    rng = np.random.default_rng(seed)
    n_frames, n_people = joints.shape[:2]
    px = rig.project(np.nan_to_num(joints))                               # (F, P, J, C, 2)
    px = px + rng.normal(0, noise_px, px.shape)
    ext = rig.extrinsics
    depth = np.einsum("ck,fpjk->fpjc", ext[:, 2, :3], np.nan_to_num(joints)) + ext[:, 2, 3]
    size = np.array([c.size for c in rig], float)
    seen = np.isfinite(joints).all(axis=-1)[..., None] & (depth > 0) & (px >= 0).all(-1) & (px <= size).all(-1)
    px = np.where(seen[..., None], px, np.nan)
    people = np.concatenate([px, np.where(seen, 0.9, 0.0)[..., None]], axis=-1)    # (F, P, J, C, 3)
    people = np.moveaxis(people, 3, 1)                                     # (F, C, P, J, 3)
    if extra:
        fake = np.empty(people.shape[:2] + (extra,) + people.shape[3:])
        centre = rng.uniform(0.2, 0.8, (n_frames, len(rig), extra, 1, 2)) * size[None, :, None, None]
        fake[..., :2] = centre + rng.normal(0, 60, fake[..., :2].shape)
        fake[..., 2] = rng.uniform(0.3, 0.9, fake.shape[:-1])
        people = np.concatenate([people, fake], axis=2)
    order = np.argsort(rng.random(people.shape[:3]), axis=-1)
    return np.take_along_axis(people, order[..., None, None], axis=2)


def _labels(points, tracked, truth):
    """Nearest true person (median joint distance) of each track in each frame, -1 where not tracked."""
    d = np.linalg.norm(points[:, :, None] - truth[:, None], axis=-1)      # (F, T, P, J)
    med = np.median(np.where(np.isfinite(d), d, np.inf), axis=-1)      # inf where mostly unseen
    return np.where(tracked, med.argmin(axis=-1), -1), np.where(tracked, med.min(axis=-1), np.nan)


def identity_switches(points, tracked, truth):
    """Times a track changes the true person it follows, plus people followed by more than one track."""
    labels, _ = _labels(points, tracked, truth)
    switches = 0
    for t in range(labels.shape[1]):
        seq = labels[labels[:, t] >= 0, t]
        switches += int((seq[1:] != seq[:-1]).sum())
    for p in range(truth.shape[1]):
        followed = {t for t in range(labels.shape[1]) if (labels[:, t] == p).sum() >= 10}
        switches += max(0, len(followed) - 1)
    return switches


def test_two_people_crossing_keep_their_identity(rig, body):
    paths = [_line((-1500, 200, 0), (1500, 200, 0)), _line((1500, -200, 0), (-1500, -200, 0))]
    truth = np.stack([body + p[:, None] for p in paths], axis=1)           # (F, 2, 17, 3)
    people = _render(rig, truth, seed=0, extra=1)
    assoc = associate_people(people, rig, fps=FPS)
    long = assoc.tracked.sum(axis=0) >= 10
    assert long.sum() == 2
    pts, tracked = assoc.points[:, long], assoc.tracked[:, long]
    assert tracked.all()                                                   # seen in every frame, crossing too
    assert identity_switches(pts, tracked, truth) == 0
    _, err = _labels(pts, tracked, truth)
    assert np.nanmedian(err) < 10.0                                        # mm, with 1.5 px of noise


def test_three_people_bystander_and_one_entering_and_leaving(rig, body):
    truth = np.stack([body + _line((-1400, 150, 0), (1400, -150, 0))[:, None],
                      body + _line((1400, 150, 0), (-1400, -150, 0))[:, None],      # crosses the first
                      body + _line((0, -1500, 0), (0, 1500, 0))[:, None]], axis=1)   # enters, leaves
    truth[:20, 2] = np.nan
    truth[70:, 2] = np.nan
    # a bystander 0.7 m in front of the first camera, below its axis: huge in its view, at the
    # edge of the others', inside the volume only part of the time
    cam = rig[0]
    toward = -cam.center / np.linalg.norm(cam.center)
    bystander = body - body[:, 11:13].mean(axis=(0, 1)) + cam.center + 700 * toward + np.array([0, 0, -400.0])
    everyone = np.concatenate([truth, bystander[:, None]], axis=1)
    people = _render(rig, everyone, seed=2, extra=1)
    found = select_people(people, rig, fps=FPS, person="all", min_track=10, max_px=30.0, max_gap=10, trial="synth")
    assert len(found.keypoints) == 4
    assoc = associate_people(people, rig, fps=FPS)
    long = assoc.tracked.sum(axis=0) >= 10
    pts, tracked = assoc.points[:, long], assoc.tracked[:, long]
    assert identity_switches(pts, tracked, everyone) == 0
    labels, err = _labels(pts, tracked, everyone)
    assert sorted(int(np.max(labels[:, k])) for k in range(4)) == [0, 1, 2, 3]
    assert np.nanmedian(err) < 10.0
    counts = {int(np.max(labels[:, k])): int(f.sum()) for k, f in enumerate(found.frames_tracked)}
    assert counts[2] == 50                                                 # only while it is in
    assert counts[0] == counts[1] == 90
    # auto: one of the two inside the volume all along, neither the one passing through nor the bystander
    assert int(np.max(labels[:, found.chosen])) in (0, 1) and found.in_volume[found.chosen] == 90
    assert found.in_volume[int(np.flatnonzero(np.max(labels, axis=0) == 3)[0])] < 90
    with pytest.raises(InputError, match=r"trial synth: --person 4 but 4 people were tracked .* \(K is 0 to 3\)"):
        select_people(people, rig, fps=FPS, person="4", min_track=10, max_px=30.0, max_gap=10, trial="synth")


def test_nobody_seen_by_two_cameras_names_the_trial(rig, body):
    people = _render(rig, (body + _line((0, 0, 0), (500, 0, 0))[:, None])[:, None], seed=4)
    people[:, 1:] = np.nan                                                 # only the first camera sees anyone
    people[:, 1:, ..., 2] = 0.0
    with pytest.raises(InputError, match="trial lonely: nobody is seen by two cameras in any frame"):
        select_people(people, rig, fps=FPS, person="auto", min_track=10, max_px=30.0, max_gap=10, trial="lonely")


def _t02_raw(seed=0):
    """T02's associated JSON as raw output looks: order shuffled per file, two false detections per view."""
    cams = demo.calibration()
    folder = demo.ROOT / "S00_P01_T02_Participants1-2" / "pose-associated"
    _, people, names = load_openpose_people({f"cam_{c:02d}": folder / f"cam{c:02d}_json" for c in range(1, 5)},
                                            layout="BODY_25B")
    rng = np.random.default_rng(seed)
    n_frames, n_cams = people.shape[:2]
    size = np.array([c.size for c in cams], float)
    fake = np.empty((n_frames, n_cams, 2) + people.shape[3:])
    fake[..., :2] = (rng.uniform(0.2, 0.8, (n_frames, n_cams, 2, 1, 2)) * size[None, :, None, None]
                     + rng.normal(0, 80, fake[..., :2].shape))
    fake[..., 2] = rng.uniform(0.3, 0.9, fake.shape[:-1])
    raw = np.concatenate([people, fake], axis=2)
    order = np.argsort(rng.random(raw.shape[:3]), axis=-1)
    return cams, names, np.take_along_axis(raw, order[..., None, None], axis=2)


def test_real_t02_shuffled_with_false_detections_matches_pose2sim(tmp_path):
    cams, names, raw = _t02_raw()
    found = select_people(raw, cams, fps=demo.FPS, person="all", min_track=10, max_px=30.0, max_gap=10,
                          trial="T02")
    assert len(found.keypoints) == 2
    truth = np.stack([demo.trc_joints("P1"), demo.trc_joints("P2")], axis=1)   # (F, 2, 17, 3)
    recs = np.stack([reconstruct_trial(k, cams, fps=demo.FPS).joints for k in found.keypoints], axis=1)
    tracked = np.stack(found.frames_tracked, axis=1).astype(bool)
    assert tracked.all()
    assert identity_switches(recs, tracked, truth) == 0
    labels, err = _labels(recs, tracked, truth)
    assert sorted(labels[0]) == [0, 1]
    for k in range(2):
        assert np.nanmedian(err[:, k]) < 30.0, (k, np.nanmedian(err[:, k]))


def test_reconstruct_person_all_writes_each_person(tmp_path, capsys):
    cams, names, raw = _t02_raw(seed=1)
    root = tmp_path / "session"
    root.mkdir()
    cams.to_toml(root / "calibration.toml")
    best = raw[:, :, 0]
    save_keypoints2d(root / "t02" / "keypoints2d.npz", best, names, people=raw)
    (root / "session.toml").write_text(
        'subject = "S01"\nfps = 60.0\ncalibration = "calibration.toml"\n\n'
        '[[trial]]\nname = "t02"\nkind = "capture"\nactivity = "walk"\nkeypoints2d = "t02/keypoints2d.npz"\n')
    out = tmp_path / "out"
    assert cli.main(["reconstruct", str(root), "--out", str(out), "--person", "all", "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "t02: 2 people tracked for at least 10 frames" in err
    main = load_poses3d(out / "t02" / "poses3d.npz")
    each = [load_poses3d(out / "t02" / "people" / str(k) / "poses3d.npz") for k in range(2)]
    assert not (out / "t02" / "people" / "2").exists()
    chosen = int(main.extras["person"])
    np.testing.assert_array_equal(main.joints, each[chosen].joints)
    for k, p in enumerate(each):
        assert p.extras["frames_tracked"].shape == (100,) and int(p.extras["person"]) == k
    truth = np.stack([demo.trc_joints("P1"), demo.trc_joints("P2")], axis=1)
    d = [[np.nanmedian(np.linalg.norm(p.joints - truth[:, q], axis=-1)) for q in range(2)] for p in each]
    assert sorted(int(np.argmin(row)) for row in d) == [0, 1] and max(min(row) for row in d) < 30.0
    # K beyond the people tracked: exit 2, how many there were
    assert cli.main(["reconstruct", str(root), "--out", str(out), "--person", "2", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "trial t02: --person 2 but 2 people were tracked" in err and "Traceback" not in err
    # --person on a file without 'people': refused, naming the file
    save_keypoints2d(root / "t02" / "keypoints2d.npz", best, names)
    reconstruct_session(root, out, progress=False)                        # auto: as always
    with pytest.raises(InputError, match="keypoints2d.npz: --person 1 needs every person of each view"):
        reconstruct_session(root, out, progress=False, params=ReconstructionParams(person="1"))


def test_a_crowd_beyond_the_working_set_is_refused_before_work(rig):
    people = np.full((2, 7, 40, 17, 3), np.nan)
    people[..., 2] = 0.0
    with pytest.raises(InputError, match=r"people: 40 candidates per view in 7 cameras make 33600 hypotheses "
                                         r"per frame, .* MiB of work per frame against at most 1024 MiB"):
        associate_people(people, rig, fps=FPS)


def test_check_cameras_reads_the_chosen_person(tmp_path):
    from sportspose.protocols.session import load_session
    from sportspose.qa.validation.camera_report import session_trials
    cams, names, raw = _t02_raw(seed=2)
    root = tmp_path / "session"
    root.mkdir()
    cams.to_toml(root / "calibration.toml")
    # 'keypoints' as a careless import would leave it: whoever is first in each shuffled file
    save_keypoints2d(root / "t02" / "keypoints2d.npz", raw[:, :, 0], names, people=raw)
    (root / "session.toml").write_text(
        'subject = "S01"\nfps = 60.0\ncalibration = "calibration.toml"\n\n'
        '[[trial]]\nname = "t02"\nkind = "capture"\nactivity = "walk"\nkeypoints2d = "t02/keypoints2d.npz"\n')
    lines = []
    [(name, keypoints, _)] = session_trials(load_session(root), log=lines.append)
    found = select_people(raw, cams, fps=60.0, person="auto", min_track=10, max_px=30.0, max_gap=10, trial="t02")
    np.testing.assert_array_equal(keypoints, found.keypoints[found.chosen])
    assert not np.array_equal(np.nan_to_num(keypoints), np.nan_to_num(raw[:, :, 0]))
    assert any("checked on the person reconstruct --person auto keeps" in line for line in lines)
