"""Top-down runner on tiny ONNX models whose outputs peak at known places.

The models ignore their input's values (they add zero times its mean to a
constant), so the keypoints they give in crop pixels are known exactly, and
the test checks the whole path: box, affine crop, inference, decoding, and the
map back to image pixels (computed here independently from the box).
"""
import numpy as np
import pytest
from onnx import TensorProto, helper, numpy_helper

from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.detection.detect import detect_session, detect_videos
from sportspose.pipeline.detection.topdown import TopDownDetector, TopDownModel
from sportspose.pipeline.detection.video import write_video
from sportspose.pipeline.io.arrays import load_keypoints2d
from sportspose.protocols.errors import InputError
from sportspose.qa.cli import main
from sportspose.qa.synth import make_rig

IN_W, IN_H = 48, 64
HM_W, HM_H = 12, 16
RNG = np.random.default_rng(0)
# Known peaks: heatmap cells (sub-cell x, y) and SimCC bins (split ratio 2).
HM_PEAKS = np.column_stack([RNG.uniform(1.2, HM_W - 2.2, 17), RNG.uniform(1.2, HM_H - 2.2, 17)])
SIMCC_BINS = np.column_stack([RNG.integers(0, 2 * IN_W, 17), RNG.integers(0, 2 * IN_H, 17)])


def _save(tmp_path, name, nodes, outputs, inits, *, batch="N"):
    inp = helper.make_tensor_value_info("image", TensorProto.FLOAT, [batch, 3, IN_H, IN_W])
    zero = [helper.make_node("ReduceMean", ["image"], ["mean"], axes=[1, 2, 3], keepdims=1),
            helper.make_node("Mul", ["mean", "zero"], ["nothing"])]
    inits = inits + [numpy_helper.from_array(np.zeros((1, 1, 1, 1), np.float32), "zero")]
    graph = helper.make_graph(zero + nodes, name, [inp], outputs, inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    path = tmp_path / f"{name}.onnx"
    path.write_bytes(model.SerializeToString())
    return path


def heatmap_model(tmp_path, peaks=HM_PEAKS, sigma=1.5, scale=1.0, batch="N"):
    yy, xx = np.mgrid[0:HM_H, 0:HM_W]
    hm = np.stack([np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma ** 2)) for x, y in peaks])
    const = numpy_helper.from_array((scale * hm[None]).astype(np.float32), "maps")
    out = helper.make_tensor_value_info("heatmaps", TensorProto.FLOAT, [batch, 17, HM_H, HM_W])
    return _save(tmp_path, f"heatmap_{batch}", [helper.make_node("Add", ["nothing", "maps"], ["heatmaps"])], [out],
                 [const], batch=batch)


def simcc_model(tmp_path):
    sx, sy = np.zeros((1, 17, 2 * IN_W), np.float32), np.zeros((1, 17, 2 * IN_H), np.float32)
    sx[0, np.arange(17), SIMCC_BINS[:, 0]] = 0.9
    sy[0, np.arange(17), SIMCC_BINS[:, 1]] = 0.8
    nodes = [helper.make_node("Squeeze", ["nothing", "axis3"], ["n3"]),
             helper.make_node("Add", ["n3", "sx"], ["simcc_x"]), helper.make_node("Add", ["n3", "sy"], ["simcc_y"])]
    outs = [helper.make_tensor_value_info("simcc_x", TensorProto.FLOAT, ["N", 17, 2 * IN_W]),
            helper.make_tensor_value_info("simcc_y", TensorProto.FLOAT, ["N", 17, 2 * IN_H])]
    inits = [numpy_helper.from_array(sx, "sx"), numpy_helper.from_array(sy, "sy"),
             numpy_helper.from_array(np.array([3], np.int64), "axis3")]
    return _save(tmp_path, "simcc", nodes, outs, inits)


def expected_image_points(crop_xy, centre, size):
    """Crop pixels -> image pixels for an unrotated box (centre at (W/2, H/2))."""
    return centre + (crop_xy - [IN_W / 2, IN_H / 2]) * (np.asarray(size) / [IN_W, IN_H])


def full_frame_box(width, height):
    aspect = IN_W / IN_H
    size = (width, width / aspect) if width > aspect * height else (height * aspect, height)
    return np.array([width / 2 - 0.5, height / 2 - 0.5]), np.array(size)


class SpySession:
    """Wraps an onnxruntime session and records the batch size of each call."""

    def __init__(self, session):
        self.session, self.batches = session, []

    def run(self, names, feed):
        self.batches.append(len(next(iter(feed.values()))))
        return self.session.run(names, feed)


@pytest.fixture
def frames():
    return [RNG.integers(0, 255, (200, 300, 3), dtype=np.uint8), RNG.integers(0, 255, (240, 180, 3), dtype=np.uint8)]


def test_heatmap_model_through_full_frame_crop(tmp_path, frames):
    det = TopDownDetector(heatmap_model(tmp_path))
    assert det.model.layout == "heatmap" and det.model.input_size == (IN_W, IN_H)
    det.model.session = spy = SpySession(det.model.session)
    kp = det.detect(frames, ["a", "b"])
    assert spy.batches == [2]                              # both cameras in one call
    for i, f in enumerate(frames):
        centre, size = full_frame_box(f.shape[1], f.shape[0])
        want = expected_image_points(HM_PEAKS * (IN_W / HM_W), centre, size)
        np.testing.assert_allclose(kp[i, :, :2], want, atol=1e-4)   # log-parabola is exact for Gaussians
    assert np.all(kp[..., 2] > 0.8) and np.all(kp[..., 2] <= 1)


@pytest.mark.parametrize("batch", [1, 3])
def test_fixed_batch_models_take_any_number_of_cameras(tmp_path, frames, batch):
    det = TopDownDetector(heatmap_model(tmp_path, batch=batch))
    assert det.model.max_batch == batch
    det.model.session = spy = SpySession(det.model.session)
    kp = det.detect(frames, ["a", "b"])
    assert spy.batches == [batch] * -(-2 // batch)          # 2 crops: two calls of 1, or one of 3 padded
    for i, f in enumerate(frames):
        centre, size = full_frame_box(f.shape[1], f.shape[0])
        np.testing.assert_allclose(kp[i, :, :2], expected_image_points(HM_PEAKS * (IN_W / HM_W), centre, size),
                                   atol=1e-4)


def test_next_box_follows_the_previous_keypoints(tmp_path, frames):
    det = TopDownDetector(heatmap_model(tmp_path), box_margin=1.25)
    first = det.detect(frames, ["a", "b"])
    second = det.detect(frames, ["a", "b"])
    for i in range(2):
        lo, hi = first[i, :, :2].min(0), first[i, :, :2].max(0)
        size = (hi - lo) * 1.25
        aspect = IN_W / IN_H
        size = (size[0], size[0] / aspect) if size[0] > aspect * size[1] else (size[1] * aspect, size[1])
        want = expected_image_points(HM_PEAKS * (IN_W / HM_W), (lo + hi) / 2, size)
        np.testing.assert_allclose(second[i, :, :2], want, atol=1e-4)
    det.reset()
    np.testing.assert_allclose(det.detect(frames, ["a", "b"]), first)


def test_simcc_model_decodes_bins(tmp_path, frames):
    det = TopDownDetector(simcc_model(tmp_path))
    assert det.model.layout == "simcc"
    kp = det.detect(frames[:1])
    centre, size = full_frame_box(300, 200)
    np.testing.assert_allclose(kp[0, :, :2], expected_image_points(SIMCC_BINS / 2.0, centre, size), atol=1e-9)
    np.testing.assert_allclose(kp[0, :, 2], 0.8)


def test_lost_person_is_nan_and_searched_again(tmp_path, frames):
    det = TopDownDetector(heatmap_model(tmp_path, scale=0.05), lost_threshold=0.2)
    kp = det.detect(frames, ["a", "b"])
    assert np.isnan(kp[..., :2]).all() and np.all(kp[..., 2] < 0.2)
    assert det._previous == {}


def test_models_of_neither_layout_are_refused_with_their_shapes(tmp_path):
    inp = helper.make_tensor_value_info("image", TensorProto.FLOAT, ["N", 3, IN_H, IN_W])
    out = helper.make_tensor_value_info("mean", TensorProto.FLOAT, ["N", 1, 1, 1])
    node = helper.make_node("ReduceMean", ["image"], ["mean"], axes=[1, 2, 3], keepdims=1)
    graph = helper.make_graph([node], "bad", [inp], [out])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    path = tmp_path / "bad.onnx"
    path.write_bytes(model.SerializeToString())
    with pytest.raises(InputError, match=r"outputs match neither.*inputs \[\('N', 3, 64, 48\)\], outputs \[\('N', 1, 1, 1\)\]"):
        TopDownModel(path)
    (tmp_path / "junk.onnx").write_bytes(b"junk")
    with pytest.raises(InputError, match="junk.onnx: not a loadable ONNX model"):
        TopDownModel(tmp_path / "junk.onnx")


def resized(rig, width, height):
    """The rig's cameras at another image size, K scaled with it (the calibration of the videos' size)."""
    cams = []
    for c in rig:
        K = np.array(c.matrix, dtype=float)
        K[0] *= width / c.size[0]
        K[1] *= height / c.size[1]
        K[2] = [0.0, 0.0, 1.0]
        cams.append(c.replace(size=(float(width), float(height)), matrix=K))
    return rig.replace_cameras(cams)


def make_session(tmp_path, n_frames=(3, 3)):
    root = tmp_path / "session"
    rig = resized(make_rig().subset(["cam_03", "cam_01"]), 80, 60)     # the videos' size
    rig.to_toml(root / "calibration.toml")
    for cam, n in zip(rig.names, n_frames):
        write_video(root / "trials" / "t1" / "videos" / f"{cam}.avi",
                    RNG.integers(0, 255, (n, 60, 80, 3), dtype=np.uint8), fps=30)
    (root / "session.toml").write_text(
        'subject = "S01"\nfps = 30.0\ncalibration = "calibration.toml"\n'
        '[[trial]]\nname = "t1"\nkind = "capture"\nvideos = "trials/t1/videos"\n'
        '[[trial]]\nname = "t2"\nkind = "capture"\nkeypoints2d = "trials/t2/keypoints2d.npz"\n')
    return root


def _tree(root):
    return sorted((str(p.relative_to(root)), p.stat().st_mtime_ns) for p in root.rglob("*"))


def test_detect_session_writes_keypoints_in_calibration_order(tmp_path):
    root = make_session(tmp_path)
    before = _tree(root)
    assert main(["detect", str(root), "--model", str(heatmap_model(tmp_path)), "--out", str(tmp_path / "out")]) == 0
    kp = load_keypoints2d(tmp_path / "out" / "t1" / "keypoints2d.npz")
    assert kp.cameras == ("cam_03", "cam_01") and kp.keypoints.shape == (3, 2, 17, 3) and kp.fps == 30.0
    centre, size = full_frame_box(80, 60)
    np.testing.assert_allclose(kp.keypoints[0, 0, :, :2],
                               expected_image_points(HM_PEAKS * (IN_W / HM_W), centre, size), atol=1e-4)
    assert not (tmp_path / "out" / "t2").exists()
    assert _tree(root) == before                             # session folder untouched


def test_detect_videos_returns_fps(tmp_path):
    root = make_session(tmp_path)
    videos = {c: root / "trials" / "t1" / "videos" / f"{c}.avi" for c in ("cam_01", "cam_03")}
    kp, fps = detect_videos(videos, TopDownDetector(simcc_model(tmp_path)), max_frames=2)
    assert kp.shape == (2, 2, 17, 3) and fps == 30.0                       # 2 of the 3 frames, cameras in order
    # Frame 0: the full-frame box of every camera; frame 1: the box around frame 0's keypoints.
    first = expected_image_points(SIMCC_BINS / 2.0, *full_frame_box(80, 60))
    lo, hi = first.min(axis=0), first.max(axis=0)
    size = (hi - lo) * 1.25
    aspect = IN_W / IN_H
    size = (size[0], size[0] / aspect) if size[0] > aspect * size[1] else (size[1] * aspect, size[1])
    second = expected_image_points(SIMCC_BINS / 2.0, (lo + hi) / 2, size)
    for c in range(2):
        np.testing.assert_allclose(kp[0, c, :, :2], first, atol=1e-9)
        np.testing.assert_allclose(kp[1, c, :, :2], second, atol=1e-9)
    np.testing.assert_allclose(kp[..., 2], 0.8)


def test_bad_sessions_exit_2_with_the_reason(tmp_path, capsys):
    root = make_session(tmp_path, n_frames=(3, 2))
    model = str(heatmap_model(tmp_path))
    assert main(["detect", str(root), "--model", model, "--out", str(tmp_path / "o")]) == 2
    assert "different frame counts" in capsys.readouterr().err
    with pytest.raises(InputError, match="cam_03 .*: 3, cam_01 .*: 2"):
        detect_session(root, tmp_path / "o", model=model)
    assert main(["detect", str(root), "--model", model, "--out", str(root / "out")]) == 2
    assert "inside the input folder" in capsys.readouterr().err
    assert main(["detect", str(root), "--trial", "t2", "--model", model, "--out", str(tmp_path / "o")]) == 2
    assert "trial 't2' has no 'videos' folder" in capsys.readouterr().err
    (root / "trials" / "t1" / "videos" / "cam_01.avi").write_bytes(b"broken")
    assert main(["detect", str(root), "--model", model, "--out", str(tmp_path / "o")]) == 2
    assert "cam_01.avi: video could not be opened" in capsys.readouterr().err
    assert main(["detect", str(root), "--model", str(tmp_path / "none.onnx"), "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()


def test_videos_folder_without_a_calibrated_camera_names_it(tmp_path, capsys):
    root = make_session(tmp_path)
    (root / "trials" / "t1" / "videos" / "cam_01.avi").unlink()
    out = tmp_path / "o"
    assert main(["detect", str(root), "--model", str(heatmap_model(tmp_path)), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no video for camera(s) cam_01 (found cam_03.avi" in err and "Traceback" not in err
    assert not out.exists()


def test_onnx_sessions_keep_the_thread_budget(tmp_path, monkeypatch):
    # sportspose batch sets SPORTSPOSE_THREADS=1 so that a detect task does not contend with the other workers.
    from sportspose.pipeline.detection.runtime import onnx_session
    from sportspose.pipeline.threads import THREADS_ENV
    path = heatmap_model(tmp_path)
    monkeypatch.setenv(THREADS_ENV, "1")
    assert onnx_session(path).get_session_options().intra_op_num_threads == 1
    monkeypatch.setenv(THREADS_ENV, "3")
    assert onnx_session(path).get_session_options().intra_op_num_threads == 3
    assert onnx_session(path, threads=2).get_session_options().intra_op_num_threads == 2


def test_a_video_of_another_size_than_the_calibration_is_named(tmp_path, capsys):
    root = make_session(tmp_path)
    rig = CameraGroup.from_toml(root / "calibration.toml")
    model = str(heatmap_model(tmp_path))
    # 60 rows against a calibration of 64: an encoder's padding to 16 px, warned with both sizes
    resized(rig, 80, 64).to_toml(root / "calibration.toml")
    assert main(["detect", str(root), "--model", model, "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    assert "warning: t1: camera cam_03:" in err and "is 80 x 60 px but the calibration's image is 80 x 64 px" in err
    assert "padding to a multiple of 16 px" in err
    # rescaled footage (80 x 60 against 160 x 120) is refused, before any work
    resized(rig, 160, 120).to_toml(root / "calibration.toml")
    assert main(["detect", str(root), "--model", model, "--out", str(tmp_path / "out2")]) == 2
    err = capsys.readouterr().err
    assert "cam_03.avi is 80 x 60 px but the calibration's image is 160 x 120 px" in err and "Traceback" not in err
    assert not (tmp_path / "out2").exists()
    resized(rig, 60, 80).to_toml(root / "calibration.toml")
    assert main(["detect", str(root), "--model", model, "--out", str(tmp_path / "out3")]) == 2
    assert "turned: portrait against landscape" in capsys.readouterr().err


def test_padding_rule():
    from sportspose.pipeline.detection.video_size import padding_only
    assert padding_only((1080, 1920), (1088, 1920)) and padding_only((1920, 1088), (1920, 1080))
    assert padding_only((1080, 1920), (1080, 1920))
    assert not padding_only((1080, 1920), (1072, 1920))       # neither is the padded one: 1080 is not a multiple of 16
    assert not padding_only((1280, 720), (1920, 1080)) and not padding_only((1080, 1920), (1104, 1920))


def test_detect_checks_the_trials_time_offsets_and_leaves_them_to_the_readers(tmp_path, capsys):
    root = make_session(tmp_path)
    text = (root / "session.toml").read_text()
    model = str(heatmap_model(tmp_path))
    with_offsets = text.replace('videos = "trials/t1/videos"', 'videos = "trials/t1/videos"\n'
                                "camera_frame_offsets = { cam_01 = 1.5 }")
    (root / "session.toml").write_text(with_offsets)
    assert main(["detect", str(root), "--model", model, "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    assert "t1: camera time offsets from session.toml (cam_01 +1.5) are applied by the readers" in err
    kp = load_keypoints2d(tmp_path / "out" / "t1" / "keypoints2d.npz")
    plain = detect_videos({c: root / "trials" / "t1" / "videos" / f"{c}.avi" for c in ("cam_03", "cam_01")},
                          TopDownDetector(TopDownModel(model)))[0]
    np.testing.assert_array_equal(kp.keypoints, plain)                  # each video's own frames, unshifted
    (root / "session.toml").write_text(with_offsets.replace("cam_01 = 1.5", "cam_09 = 1"))
    assert main(["detect", str(root), "--model", model, "--out", str(tmp_path / "out2")]) == 2
    assert "camera_frame_offsets names cameras cam_09, which the calibration lacks" in capsys.readouterr().err


def test_the_real_pose2sim_videos_padded_against_their_qtm_calibration_are_named_with_both_sizes():
    """cam03 and cam04 of Pose2Sim's demo are 1080 x 1920 px against a QTM calibration of 1088 x 1920:
    an encoder's padding, warned about (each camera and both sizes named); cam01 and cam02 fit and say nothing."""
    import pose2sim_demo
    from sportspose.pipeline.detection.video_size import check_video_sizes
    cams = pose2sim_demo.calibration()
    videos = {f"cam_0{i}": pose2sim_demo.ROOT / "S00_P00_T00_StaticTrial" / "videos" / f"cam0{i}.mp4" for i in range(1, 5)}
    warned = check_video_sizes(videos, {c.name: c.size for c in cams})
    assert [line.split(":")[0] for line in warned] == ["camera cam_03", "camera cam_04"]
    assert all("1080 x 1920 px" in line and "1088 x 1920 px" in line and "padding" in line for line in warned)
    wrong = {name: (size[0] / 2, size[1] / 2) for name, size in ((c.name, c.size) for c in cams)}
    with pytest.raises(InputError, match=r"camera cam_01: .*cam01\.mp4 is 1088 x 1920 px but the calibration's image is 544 x 960"):
        check_video_sizes(videos, wrong)
