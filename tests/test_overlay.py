"""``sportspose overlay``: the drawing lies where the reconstruction projects (checked with cv2.projectPoints),
frame count, size and rate kept on the real Pose2Sim videos, a bumped camera's residuals on it alone, the
camera's frame offset, and bad input named."""
import shutil
import textwrap

import cv2
import numpy as np
import pytest

from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.io.arrays import save_keypoints2d, save_poses3d
from sportspose.pipeline.overlay.draw import (RESIDUAL_COLOURS, Tracks, camera_tracks, draw_frame, make_style,
                                              shift_in_time)
from sportspose.protocols.errors import InputError
from sportspose.protocols.skeleton import BONES
from sportspose.qa.cli import main
from sportspose.qa.synth.rig import make_rig

import pose2sim_demo

VIDEOS = pose2sim_demo.ROOT / "S00_P00_T00_StaticTrial" / "videos"


def walker(n_frames, seed=0):
    """A standing body (17 joints, mm) swaying in front of the synthetic rig, (n_frames, 17, 3)."""
    rng = np.random.default_rng(seed)
    base = np.array([[0, 0, 1650], [-30, 0, 1680], [30, 0, 1680], [-70, 0, 1660], [70, 0, 1660],
                     [-180, 0, 1420], [180, 0, 1420], [-220, 0, 1130], [220, 0, 1130], [-230, 0, 860],
                     [230, 0, 860], [-110, 0, 950], [110, 0, 950], [-120, 0, 500], [120, 0, 500],
                     [-120, 0, 80], [120, 0, 80]], float)
    t = np.arange(n_frames)[:, None, None]
    return base + 40 * np.sin(t / 5.0 + rng.uniform(0, 6, (1, 17, 3)))


def cv2_project(cam, points):
    """Pixels by OpenCV's own projectPoints (the independent check of Camera.project)."""
    pts = np.ascontiguousarray(points.reshape(-1, 3), dtype=float)
    px, _ = cv2.projectPoints(pts, cam.rotation, cam.translation, cam.matrix, cam.distortion)
    return px.reshape(points.shape[:-1] + (2,))


def segment_distance(pixels, a, b):
    """Distance of each pixel (P, 2) to the nearest of segments a -> b (S, 2), shape (P,)."""
    d = b - a
    L = np.maximum((d ** 2).sum(-1), 1e-12)
    t = np.clip(((pixels[:, None] - a[None]) * d[None]).sum(-1) / L, 0, 1)
    nearest = a[None] + t[..., None] * d[None]
    return np.linalg.norm(pixels[:, None] - nearest, axis=-1).min(axis=1)


def test_drawing_lies_where_the_reconstruction_projects():
    cam = make_rig(seed=0, n_cams=4)[1]
    joints = walker(3)
    truth = cv2_project(cam, joints)                                              # (3, 17, 2)
    rng = np.random.default_rng(1)
    det = np.concatenate([truth + rng.normal(0, 3, truth.shape), rng.uniform(0.1, 1, truth.shape[:2] + (1,))], -1)
    tracks = camera_tracks(cam, joints, detections=det)
    np.testing.assert_allclose(tracks.reprojection, truth, atol=1e-6)
    w, h = (int(v) for v in cam.size)
    style = make_style(w, h)
    source = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)                    # texture: every change shows
    drawn = draw_frame(source.copy(), tracks, 1, style, legend=False)
    changed = np.argwhere((drawn != source).any(axis=-1))[:, ::-1].astype(float)   # (x, y)
    assert len(changed) > 500
    # every changed pixel is within a dot's or a line's reach of a bone, a joint or a residual of frame 1
    bones = np.array(BONES)
    a = np.concatenate([truth[1, bones[:, 0]], det[1, :, :2], truth[1]])
    b = np.concatenate([truth[1, bones[:, 1]], truth[1], truth[1]])
    reach = style.radius + style.thickness + 2.5
    far = segment_distance(changed, a, b) > reach
    assert not far.any(), f"{far.sum()} changed pixels away from the skeleton, e.g. {changed[far][:3]}"
    # ... and every joint is drawn: changed pixels at each projected joint
    near = np.linalg.norm(changed[:, None] - truth[1][None], axis=-1).min(axis=0)
    assert (near < 1.5).all()
    # the legend changes its corner only
    with_legend = draw_frame(source.copy(), tracks, 1, style, header="frame 1")
    x0, y0, x1, y1 = style.legend_box
    outside = (with_legend != drawn).any(axis=-1)
    outside[y0:y1, x0:x1] = False
    assert not outside.any() and (with_legend[y0:y1, x0:x1] != drawn[y0:y1, x0:x1]).any()


def test_shift_in_time_is_exact_on_a_linear_motion():
    t = np.arange(10, dtype=float)
    values = np.stack([3 * t, -t], axis=-1)[:, None, :]                         # (10, 1, 2)
    out = shift_in_time(values, 2.5)
    np.testing.assert_allclose(out[3:, 0], np.stack([3 * (t[3:] - 2.5), -(t[3:] - 2.5)], -1))
    assert np.isnan(out[:3]).all()
    back = shift_in_time(values, -1)
    np.testing.assert_allclose(back[:9, 0], values[1:, 0])
    assert np.isnan(back[9]).all()


def write_synthetic_session(root, *, rig, joints, detections, frame_offsets=None, videos=None):
    """A capture trial 'walk' with keypoints2d of ``rig``'s cameras and its reconstruction in root/poses."""
    root.mkdir(parents=True)
    text = rig.to_toml_string()
    if frame_offsets:
        text += "\n[metadata.frame_offsets]\n" + "".join(f"{k} = {v}\n" for k, v in frame_offsets.items())
    (root / "calibration.toml").write_text(text)
    save_keypoints2d(root / "walk_kp.npz", detections, rig.names, fps=60.0)
    save_poses3d(root / "poses" / "walk" / "poses3d.npz", joints, fps=60.0)
    extra = f'videos = "{videos}"\n' if videos else ""
    (root / "session.toml").write_text(textwrap.dedent("""\
        subject = "T"
        fps = 60.0
        calibration = "calibration.toml"
        [[trial]]
        name = "walk"
        kind = "capture"
        keypoints2d = "walk_kp.npz"
        """) + extra)
    return root


def detections_of(rig, joints):
    px = np.stack([cam.project(joints) for cam in rig], axis=1)                 # (F, C, 17, 2)
    return np.concatenate([px, np.ones(px.shape[:-1] + (1,))], axis=-1)


def residual_pixels(path):
    """Pixels drawn in the orange or red residual colour (exactly) in a PNG frame, outside the legend."""
    img = cv2.imread(str(path))
    x0, y0, x1, y1 = make_style(img.shape[1], img.shape[0]).legend_box
    img[y0:y1, x0:x1] = 0
    return int(sum((img == np.array(c, np.uint8)).all(-1).sum() for c in RESIDUAL_COLOURS[1:]))


def test_a_bumped_camera_shows_residual_lines_and_no_other(tmp_path):
    rig = make_rig(seed=0, n_cams=4)
    joints = walker(4)
    det = detections_of(rig, joints)
    pan = cv2.Rodrigues(np.array([0.0, 0.015, 0.0]))[0]                  # panned 0.9 degree about its centre
    bumped = rig[2].replace(rotation=cv2.Rodrigues(pan @ rig[2].R)[0].ravel(), translation=pan @ rig[2].translation)
    calib = rig.replace_cameras([bumped if c.name == bumped.name else c for c in rig])
    root = write_synthetic_session(tmp_path / "s", rig=calib, joints=joints, detections=det)
    out = tmp_path / "out"
    assert main(["overlay", str(root), "--poses", str(root / "poses"), "--out", str(out), "--format", "png",
                 "--frames", "1:3", "--no-progress"]) == 0
    counts = {cam: [residual_pixels(out / "walk" / cam / f"frame_{i:06d}.png") for i in (1, 2)]
              for cam in rig.names}
    assert min(counts[bumped.name]) > 100, counts
    assert all(max(v) == 0 for cam, v in counts.items() if cam != bumped.name), counts
    assert sorted(p.name for p in (out / "walk" / "cam_01").iterdir()) == ["frame_000001.png", "frame_000002.png"]


def test_the_camera_frame_offset_retimes_the_reconstruction(tmp_path, capsys):
    rig = make_rig(seed=0, n_cams=3)
    joints = walker(12)
    det = detections_of(rig, joints)
    late = det.copy()
    late[2:, 1] = det[:-2, 1]                         # cam_02's frame i + 2 shows the rig's frame i
    late[:2, 1] = np.nan
    tracks = camera_tracks(rig[1], joints, detections=late[:, 1], frame_offset=2.0)
    assert np.nanmax(tracks.residual_px) < 1e-6
    assert np.nanmedian(camera_tracks(rig[1], joints, detections=late[:, 1]).residual_px) > 1.0
    root = write_synthetic_session(tmp_path / "s", rig=rig, joints=joints, detections=late,
                                   frame_offsets={"cam_02": 2})
    out = tmp_path / "out"
    assert main(["overlay", str(root), "--poses", str(root / "poses"), "--out", str(out), "--format", "png",
                 "--camera", "cam_02", "--frames", "4:6", "--no-progress"]) == 0
    assert residual_pixels(out / "walk" / "cam_02" / "frame_000004.png") == 0
    # the trial's camera_frame_offsets (session.toml) wins over the calibration's
    text = (root / "session.toml").read_text()
    (root / "session.toml").write_text(text + "camera_frame_offsets = { cam_02 = 0 }\n")
    assert main(["overlay", str(root), "--poses", str(root / "poses"), "--out", str(out), "--format", "png",
                 "--camera", "cam_02", "--frames", "4:6", "--no-progress"]) == 0
    assert residual_pixels(out / "walk" / "cam_02" / "frame_000004.png") > 30
    (root / "session.toml").write_text(text + "camera_frame_offsets = { cam_02 = 2.0 }\n")
    assert main(["overlay", str(root), "--poses", str(root / "poses"), "--out", str(out), "--format", "png",
                 "--camera", "cam_02", "--frames", "4:6", "--no-progress"]) == 0
    assert residual_pixels(out / "walk" / "cam_02" / "frame_000004.png") == 0


@pytest.fixture(scope="module")
def real_session(tmp_path_factory):
    """The real static trial of the Pose2Sim demo with its four videos (11 frames each) and a reconstruction."""
    from sportspose.pipeline.reconstruction.reconstruct import reconstruct_trial

    root = tmp_path_factory.mktemp("p2s") / "session"
    (root / "videos").mkdir(parents=True)
    cams = pose2sim_demo.calibration()
    cams.to_toml(root / "calibration.toml")
    for c in range(1, 5):
        shutil.copy(VIDEOS / f"cam{c:02d}.mp4", root / "videos" / f"cam_{c:02d}.mp4")
    kp = pose2sim_demo.keypoints("static")
    rec = reconstruct_trial(kp, cams, fps=pose2sim_demo.FPS)
    save_keypoints2d(root / "kp.npz", kp[:11], cams.names, fps=60.0)     # the videos have 11 frames
    save_poses3d(root / "poses" / "static" / "poses3d.npz", rec.joints[:11], fps=60.0)
    save_poses3d(root / "poses12" / "static" / "poses3d.npz", rec.joints, fps=60.0)
    (root / "session.toml").write_text('subject = "p2s"\nfps = 60.0\ncalibration = "calibration.toml"\n'
                                       '[[trial]]\nname = "static"\nkind = "capture"\nkeypoints2d = "kp.npz"\n'
                                       'videos = "videos"\n')
    return root, cams, rec.joints[:11]


def read_all(path):
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    fps = cap.get(cv2.CAP_PROP_FPS)
    cap.release()
    return np.array(frames), fps


def test_real_videos_keep_frame_count_size_and_rate_and_the_drawing_is_on_the_joints(real_session, tmp_path,
                                                                                     capsys):
    root, cams, joints = real_session
    out = tmp_path / "out"
    assert main(["overlay", str(root), "--poses", str(root / "poses"), "--out", str(out), "--no-progress"]) == 0
    captured = capsys.readouterr()
    assert "4 overlays written, codec " in captured.out
    assert ("codec avc1" in captured.out) or ("codec mp4v" in captured.out)
    assert "cam_03.mp4 is 1080 x 1920 px but the calibration gives 1088 x 1920 px" in captured.err
    for c, cam in enumerate(cams):
        src, src_fps = read_all(root / "videos" / f"{cam.name}.mp4")
        got, fps = read_all(out / "static" / f"{cam.name}.mp4")
        assert got.shape == src.shape and fps == src_fps == 60.0
        style = make_style(src.shape[2], src.shape[1])
        truth = cv2_project(cam, joints[5])
        diff = np.abs(got[5].astype(int) - src[5].astype(int)).max(axis=-1) > 60     # beyond compression noise
        x0, y0, x1, y1 = style.legend_box
        diff[y0:y1 + 4, x0:x1 + 4] = False
        ys, xs = np.nonzero(diff)
        pts = np.stack([xs, ys], -1).astype(float)
        kp = pose2sim_demo.keypoints("static")[5, c]
        seen = kp[:, 2] > 0
        bones = np.array(BONES)
        a = np.concatenate([truth[bones[:, 0]], kp[seen, :2], truth])
        b = np.concatenate([truth[bones[:, 1]], truth[seen], truth])
        far = segment_distance(pts, a, b) > style.radius + style.thickness + 6
        assert len(pts) > 200 and far.mean() < 0.002, (cam.name, len(pts), far.sum())


def test_bad_input_is_named(real_session, tmp_path, capsys):
    root, _, _ = real_session
    out = tmp_path / "out"
    # poses3d of 12 frames against videos of 11: both counts, every camera named, nothing written
    assert main(["overlay", str(root), "--poses", str(root / "poses12"), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "kp.npz: 11 frames but the trial's poses3d has 12" in err
    # --frames outside the recording
    assert main(["overlay", str(root), "--poses", str(root / "poses"), "--out", str(out), "--frames", "5:40",
                 "--no-progress"]) == 2
    assert "--frames 5:40 lies outside the recording of 11 frames (0..10)" in capsys.readouterr().err
    assert main(["overlay", str(root), "--poses", str(root / "poses"), "--out", str(out), "--frames", "x"]) == 2
    assert "expected A:B" in capsys.readouterr().err
    # a video that cannot be decoded: named, the other cameras written
    broken = tmp_path / "broken"
    shutil.copytree(root, broken)
    (broken / "videos" / "cam_02.mp4").write_bytes(b"\x00not a video" * 100)
    assert main(["overlay", str(broken), "--poses", str(broken / "poses"), "--out", str(out),
                 "--no-progress"]) == 2
    captured = capsys.readouterr()
    assert "camera cam_02" in captured.err and "cam_02.mp4" in captured.err
    assert "3 overlays written" in captured.out
    assert sorted(p.name for p in (out / "static").iterdir()) == ["cam_01.mp4", "cam_03.mp4", "cam_04.mp4"]
    # a video of another size than the calibration's (rescaled): the camera named and skipped
    halved = tmp_path / "halved"
    shutil.copytree(root, halved)
    small = np.array([cv2.resize(f, (544, 960)) for f in read_all(root / "videos" / "cam_02.mp4")[0]])
    from sportspose.pipeline.detection.video import write_video
    write_video(halved / "videos" / "cam_02.mp4", small[..., ::-1], fps=60.0)
    assert main(["overlay", str(halved), "--poses", str(halved / "poses"), "--out", str(tmp_path / "out_half"),
                 "--no-progress"]) == 2
    captured = capsys.readouterr()
    assert "camera cam_02: cam_02.mp4 is 544 x 960 px but the calibration gives 1088 x 1920 px" in captured.err
    assert "3 overlays written" in captured.out
    # a videos folder that is not there: the trial named, nothing drawn on a canvas in its place
    gone = tmp_path / "gone"
    shutil.copytree(root, gone)
    shutil.rmtree(gone / "videos")
    assert main(["overlay", str(gone), "--poses", str(gone / "poses"), "--out", str(tmp_path / "out_gone"),
                 "--no-progress"]) == 2
    assert "trial static: its videos folder" in capsys.readouterr().err
    assert not (tmp_path / "out_gone" / "static").exists()
    # a trial without a reconstruction in --poses, asked for by name
    assert main(["overlay", str(root), "--poses", str(tmp_path / "none"), "--out", str(out), "--trial", "static",
                 "--no-progress"]) == 2
    assert "trial static: no " in capsys.readouterr().err


def test_a_session_without_calibration_names_the_trial(tmp_path, capsys):
    root = tmp_path / "s"
    save_poses3d(root / "walk.npz", walker(5), fps=60.0)
    (root / "session.toml").write_text('subject = "T"\nfps = 60.0\n[[trial]]\nname = "walk"\nkind = "capture"\n'
                                       'poses3d = "walk.npz"\n')
    assert main(["overlay", str(root), "--poses", str(tmp_path / "p"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "trials walk cannot be drawn" in err and "no image size" in err


def test_grey_canvas_overlay_has_the_calibrations_size_and_the_sessions_rate(tmp_path):
    rig = make_rig(seed=0, n_cams=3)
    joints = walker(7)
    root = write_synthetic_session(tmp_path / "s", rig=rig, joints=joints, detections=detections_of(rig, joints))
    out = tmp_path / "out"
    assert main(["overlay", str(root), "--poses", str(root / "poses"), "--out", str(out), "--camera", "cam_03",
                 "--no-progress"]) == 0
    frames, fps = read_all(out / "walk" / "cam_03.mp4")
    assert frames.shape == (7, int(rig[2].size[1]), int(rig[2].size[0]), 3) and fps == 60.0
    assert [p.name for p in (out / "walk").iterdir()] == ["cam_03.mp4"]
    first = (out / "walk" / "cam_03.mp4").read_bytes()
    assert main(["overlay", str(root), "--poses", str(root / "poses"), "--out", str(out), "--camera", "cam_03",
                 "--no-progress"]) == 0
    assert (out / "walk" / "cam_03.mp4").read_bytes() == first           # a rerun gives the same bytes


def test_tracks_of_missing_joints_draw_nothing():
    cam = make_rig(seed=0, n_cams=2)[0]
    tracks = Tracks(np.full((2, 17, 2), np.nan), np.full((2, 17, 3), np.nan), None)
    w, h = (int(v) for v in cam.size)
    img = np.zeros((h, w, 3), np.uint8)
    assert not draw_frame(img, tracks, 0, make_style(w, h), legend=False).any()


@pytest.mark.filterwarnings("ignore::sportspose.qa.validation.workbench.SyncWarning")
def test_marker_derived_joints_are_qas_and_drawn_where_they_project(tmp_path):
    from test_qa import make_scene_session

    from sportspose.pipeline.overlay.draw import MARKER_COLOUR
    from sportspose.protocols.session import load_session
    from sportspose.qa.validation.overlays import marker_joints, trial_poses
    from sportspose.qa.validation.workbench import run_qa

    root, _ = make_scene_session(tmp_path / "session", activities=("jump",), n_frames=40)
    session = load_session(root)
    poses, _ = trial_poses(session, tmp_path / "none", ["jump_01"])        # the session's own poses3d
    derived, notes = marker_joints(session, poses, ["jump_01"], poses_dir=tmp_path / "none")
    assert notes == []
    qa = run_qa(root, tmp_path / "qa", progress=False, camera_check=False)
    reference = next(t.reference for t in qa.evaluation if t.name == "jump_01")
    np.testing.assert_allclose(derived["jump_01"], reference, equal_nan=True)        # the QA's own fit
    out = tmp_path / "out"
    assert main(["overlay", str(root), "--poses", str(tmp_path / "none"), "--out", str(out), "--trial", "jump_01",
                 "--camera", "cam_01", "--frames", "10:11", "--format", "png", "--no-progress"]) == 0
    img = cv2.imread(str(out / "jump_01" / "cam_01" / "frame_000010.png"))
    x0, y0, x1, y1 = make_style(img.shape[1], img.shape[0], markers=True).legend_box
    img[y0:y1, x0:x1] = 0
    ys, xs = np.nonzero((img == np.array(MARKER_COLOUR, np.uint8)).all(-1))
    cam = CameraGroup.from_toml(root / "calibration.toml")["cam_01"]
    truth = cv2_project(cam, reference[10])
    truth = truth[np.isfinite(truth).all(-1)]
    assert len(xs) > 100 and len(truth) >= 10
    near = np.linalg.norm(np.stack([xs, ys], -1)[:, None] - truth[None], axis=-1).min(axis=0)
    assert (near < 2).mean() > 0.9            # a magenta diamond on (nearly) every projected joint


@pytest.mark.parametrize("value, message", [('"two"', "is 'two' (str) but expected a number"),
                                            ("1e9", "is 1e+09 but expected >= -10000 and <= 10000"),
                                            ("nan", "is nan but expected a finite number")])
def test_a_hostile_frame_offset_is_named(tmp_path, capsys, value, message):
    rig = make_rig(seed=0, n_cams=3)
    joints = walker(4)
    root = write_synthetic_session(tmp_path / "s", rig=rig, joints=joints, detections=detections_of(rig, joints),
                                   frame_offsets={"cam_02": value})
    assert main(["overlay", str(root), "--poses", str(root / "poses"), "--out", str(tmp_path / "o"),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "calibration.toml: key 'metadata.frame_offsets.cam_02'" in err and message in err
    assert "Traceback" not in err


def test_read_frame_seeks_to_the_frame_sequential_decoding_reaches():
    from sportspose.pipeline.overlay.render import read_frame

    path = VIDEOS / "cam02.mp4"
    frames, _ = read_all(path)
    for i in (0, 4, 10):
        np.testing.assert_array_equal(read_frame(path, i), frames[i])
    with pytest.raises(InputError, match="could not be decoded at frame 11"):
        read_frame(path, 11)
