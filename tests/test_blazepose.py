"""BlazePose default detector: converter vs LiteRT, and real images from installed packages.

The models come from the mediapipe 0.10.21 wheel, the photo from scikit-image,
the video from the sports2d 0.8.34 wheel (scripts/setup.sh test installs them);
the tests skip, saying which, where one is absent.
"""
import hashlib
import importlib.util
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from sportspose.pipeline.detection import blazepose
from sportspose.pipeline.detection.blazepose import (
    BLAZEPOSE_TO_COCO,
    BlazePoseDetector,
    alignment_rect,
    detector_windows,
    mediapipe_model_files,
    model_files,
    ssd_anchors,
)
from sportspose.pipeline.detection import tflite_to_onnx
from sportspose.pipeline.detection.tflite_to_onnx import convert_tflite, converted_onnx, densify
from sportspose.protocols.errors import InputError
from sportspose.protocols.skeleton import BONES, JOINT_INDEX


def test_densify_expands_a_csr_tensor():
    # dims 0 dense (3 rows), dim 1 compressed: row 0 -> cols 1, 3; row 1 -> none; row 2 -> col 0.
    dims = [{"dense_size": 3}, {"segments": np.array([0, 2, 2, 3]), "indices": np.array([1, 3, 0])}]
    out = densify(np.array([5.0, 6.0, 7.0]), (3, 4), (0, 1), dims)
    np.testing.assert_array_equal(out, [[0, 5, 0, 6], [0, 0, 0, 0], [7, 0, 0, 0]])


def test_anchors_and_alignment_rect():
    a = ssd_anchors()
    assert a.shape == (2254, 2)
    np.testing.assert_allclose(a[0], [0.5 / 28, 0.5 / 28])
    np.testing.assert_allclose(a[-1], [6.5 / 7, 6.5 / 7])
    centre, size, rot = alignment_rect(np.array([[100.0, 200.0], [0, 0]]), np.array([[100.0, 120.0], [50, 0]]))
    np.testing.assert_allclose(size, [2 * 80 * 1.25, 2 * 50 * 1.25])
    np.testing.assert_allclose(rot, [0.0, np.pi / 2], atol=1e-12)   # upright body; body lying to the right
    assert BLAZEPOSE_TO_COCO[JOINT_INDEX["left_hip"]] == 23


def test_detector_windows_cover_wide_and_tall_frames():
    owner, centre, side = detector_windows(np.array([[1768.0, 994.0], [500.0, 500.0], [480.0, 1000.0]]))
    np.testing.assert_array_equal(owner, [0, 0, 0, 1, 2, 2, 2, 2])
    # Letterboxed full frame first, then squares of the short side from one end to the other.
    np.testing.assert_allclose(side, [1768, 994, 994, 500, 1000, 480, 480, 480])
    np.testing.assert_allclose(centre[:3], [[883.5, 496.5], [496.5, 496.5], [1768 - 497.5, 496.5]])
    np.testing.assert_allclose(centre[4:], [[239.5, 499.5], [239.5, 239.5], [239.5, 499.5], [239.5, 759.5]])
    # Every pixel of the wide frame lies in some square window.
    lo, hi = centre[1:3, 0] + 0.5 - side[1:3] / 2, centre[1:3, 0] + 0.5 + side[1:3] / 2
    assert lo[0] == 0 and hi[-1] == 1768 and np.all(lo[1:] <= hi[:-1])


def test_missing_model_files_say_how_to_install(monkeypatch, tmp_path):
    real = importlib.util.find_spec
    monkeypatch.setattr(blazepose.importlib.util, "find_spec", lambda name: None if name == "mediapipe" else real(name))
    with pytest.raises(InputError, match=r"pip install --no-deps mediapipe==0.10.21"):
        mediapipe_model_files()
    assert model_files()[0].parent == blazepose.PACKAGED_MODELS          # shipped: mediapipe not needed
    monkeypatch.setattr(blazepose, "PACKAGED_MODELS", tmp_path)
    with pytest.raises(InputError, match=r"model files are missing from .*reinstall sportspose"):
        model_files()


def test_shipped_models_are_mediapipes_with_their_licence():
    shipped = blazepose.packaged_model_files()
    assert shipped is not None
    notice = (blazepose.PACKAGED_MODELS / "NOTICE").read_text()
    assert "Apache License" in (blazepose.PACKAGED_MODELS / "LICENSE").read_text()
    for f in shipped:      # the NOTICE names each file's SHA-256 ...
        assert f"{f.name}   SHA-256 {hashlib.sha256(f.read_bytes()).hexdigest()}" in notice.replace("       ", "   ")
    try:
        wheel = mediapipe_model_files()
    except InputError:
        pytest.skip("mediapipe 0.10.21 wheel not installed: the shipped files' origin is not compared")
    for f, w in zip(shipped, wheel):   # ... and they are the wheel's, unmodified
        assert f.read_bytes() == w.read_bytes()


def _model_files():
    try:
        return model_files()
    except InputError:
        pytest.skip("mediapipe 0.10.21 wheel (BlazePose model files) not installed")


def _package_file(package, relative):
    spec = importlib.util.find_spec(package)
    if spec is None:
        pytest.skip(f"{package} not installed (pip install --no-deps sports2d==0.8.34)")
    return Path(list(spec.submodule_search_locations)[0]) / relative


@pytest.fixture(scope="module")
def detector(tmp_path_factory):
    _model_files()
    return BlazePoseDetector(cache=tmp_path_factory.mktemp("cache"))


@pytest.fixture(scope="module")
def astronaut():
    data = pytest.importorskip("skimage.data", reason="scikit-image not installed")
    return data.astronaut()


def test_converted_models_match_litert(astronaut):
    interp = pytest.importorskip("ai_edge_litert.interpreter", reason="ai-edge-litert (LiteRT) not installed")
    import cv2
    import onnxruntime as ort
    for path, size, lo in zip(_model_files(), (224, 256), (-1.0, 0.0)):
        x = cv2.resize(astronaut, (size, size)).astype(np.float32)[None]
        x = x / 127.5 - 1 if lo < 0 else x / 255
        ref = interp.Interpreter(model_path=str(path))
        ref.allocate_tensors()
        ref.set_tensor(ref.get_input_details()[0]["index"], x)
        ref.invoke()
        want = {o["name"]: ref.get_tensor(o["index"]) for o in ref.get_output_details()}
        sess = ort.InferenceSession(convert_tflite(path, dynamic_batch=True).SerializeToString(),
                                    providers=["CPUExecutionProvider"])
        got = dict(zip([o.name for o in sess.get_outputs()], sess.run(None, {sess.get_inputs()[0].name: np.repeat(x, 2, 0)})))
        assert set(got) == set(want)
        for name, w in want.items():
            assert got[name].shape == (2,) + w.shape[1:]
            scale = max(1.0, float(np.abs(w).max()))
            np.testing.assert_allclose(got[name][:1], w, atol=2e-4 * scale, err_msg=f"{path.name} {name}")
            np.testing.assert_array_equal(got[name][0], got[name][1])   # batch rows independent


def test_conversion_is_cached_by_content(tmp_path):
    det_path = _model_files()[0]
    first = converted_onnx(det_path, cache=tmp_path)
    stamp = first.stat().st_mtime_ns
    again = converted_onnx(det_path, cache=tmp_path)
    assert again == first and again.stat().st_mtime_ns == stamp and first.name.startswith("pose_detection-")
    assert [p.name for p in tmp_path.iterdir()] == [first.name]     # no temporary left behind


def test_conversion_cache_is_keyed_on_the_converters_source(tmp_path, monkeypatch):
    # A small stand-in model: the key is of its bytes, the options and the converter's own source.
    model = tmp_path / "tiny.tflite"
    model.write_bytes(b"not parsed while cached")
    calls = []

    def fake_convert(data, *, dynamic_batch):
        calls.append(data)
        return SimpleNamespace(SerializeToString=lambda: b"onnx bytes %d" % len(calls))

    monkeypatch.setattr(tflite_to_onnx, "convert_tflite", fake_convert)
    cache = tmp_path / "cache"
    source = Path(tflite_to_onnx.__file__).read_bytes()
    assert tflite_to_onnx.converter_fingerprint() == hashlib.sha256(source).hexdigest()
    first = converted_onnx(model, cache=cache)
    assert converted_onnx(model, cache=cache) == first and len(calls) == 1          # reused
    assert converted_onnx(model, cache=cache, dynamic_batch=False) != first and len(calls) == 2
    # An edited converter (here: a different fingerprint) must not reuse the old file.
    monkeypatch.setattr(tflite_to_onnx, "converter_fingerprint", lambda: "0" * 64)
    edited = converted_onnx(model, cache=cache)
    assert edited != first and len(calls) == 3 and edited.read_bytes() == b"onnx bytes 3"
    assert first.read_bytes() == b"onnx bytes 1"


def _check_skeleton(kp, *, confident):
    """Limbs attached: every COCO bone shorter than the body's extent, confident joints named."""
    xy = kp[:, :2]
    assert np.isfinite(xy).all()
    extent = np.ptp(xy, axis=0).max()
    bones = np.linalg.norm(xy[[a for a, _ in BONES]] - xy[[b for _, b in BONES]], axis=1)
    assert bones.max() < 0.7 * extent
    assert np.all(kp[[JOINT_INDEX[j] for j in confident], 2] > 0.8)
    assert np.all((kp[:, 2] >= 0) & (kp[:, 2] <= 1))


def test_astronaut_gets_a_plausible_skeleton(detector, astronaut):
    detector.reset()
    kp = detector.detect([astronaut])[0]
    face = kp[[JOINT_INDEX[j] for j in ("nose", "left_eye", "right_eye")], :2]
    assert np.all((face[:, 0] > 170) & (face[:, 0] < 280) & (face[:, 1] > 70) & (face[:, 1] < 170))
    ls, rs = kp[JOINT_INDEX["left_shoulder"]], kp[JOINT_INDEX["right_shoulder"]]
    assert ls[0] > rs[0] + 100 and min(ls[1], rs[1]) > face[:, 1].max()       # facing the camera
    _check_skeleton(kp, confident=("nose", "left_eye", "right_eye", "left_shoulder", "right_shoulder"))


def test_demo_video_tracks_the_person(detector):
    from sportspose.pipeline.detection.detect import detect_videos
    video = _package_file("Sports2D", "Demo/demo.mp4")
    kp, fps = detect_videos({"cam": video}, detector, max_frames=8)
    assert kp.shape == (8, 1, 17, 3) and fps == 30.0
    # Letterboxed, the 16:9 frame's figure is too small for the detector (it fired on the wrong place
    # and the track took frames to settle); the square windows find the whole body at frame 0.
    assert np.isfinite(kp[..., :2]).all()
    tracked = kp[:, 0]
    for frame in tracked:
        _check_skeleton(frame, confident=("nose", "left_shoulder", "right_shoulder", "left_hip", "right_hip"))
    # The person stands on the box left of centre (x 550-800, y 50-500 of 1768 x 994).
    assert np.all((tracked[..., 0] > 500) & (tracked[..., 0] < 850) & (tracked[..., 1] > 30) & (tracked[..., 1] < 520))
    head_y, ankle_y = tracked[:, 0, 1], tracked[:, [15, 16], 1].mean(-1)
    assert np.all(ankle_y - head_y > 250)                                        # upright, full height
    trunk = [JOINT_INDEX[j] for j in ("nose", "left_shoulder", "right_shoulder", "left_hip", "right_hip")]
    assert np.abs(np.diff(tracked[:, trunk, :2], axis=0)).max() < 80             # no jumps of a quarter body


def test_cli_default_model_on_the_demo_video(tmp_path, detector, monkeypatch):
    from sportspose.pipeline.io.arrays import load_keypoints2d
    from sportspose.qa.cli import main
    from sportspose.qa.synth import make_rig
    video = _package_file("Sports2D", "Demo/demo.mp4")
    root = tmp_path / "session"
    from sportspose.pipeline.detection.video import video_info
    from test_detect import resized
    resized(make_rig().subset(["cam_02"]), *video_info(video)[2]).to_toml(root / "calibration.toml")
    (root / "trials" / "walk" / "videos").mkdir(parents=True)
    shutil.copy(video, root / "trials" / "walk" / "videos" / "cam_02.mp4")
    (root / "session.toml").write_text('fps = 30.0\ncalibration = "calibration.toml"\n[[trial]]\nname = "walk"\n'
                                       'kind = "capture"\nvideos = "trials/walk/videos"\n')
    monkeypatch.setattr("sportspose.pipeline.detection.detect.load_detector", lambda model=None, **options: detector)
    assert main(["detect", str(root), "--out", str(tmp_path / "out"), "--max-frames", "3"]) == 0
    kp = load_keypoints2d(tmp_path / "out" / "walk" / "keypoints2d.npz")
    assert kp.cameras == ("cam_02",) and kp.keypoints.shape == (3, 1, 17, 3)
    assert np.isfinite(kp.keypoints[..., :2]).all()
