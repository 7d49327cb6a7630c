"""The faster detection path: pruned landmark graph, decode thread, heatmap windows, --device.

Each speed-up must leave the keypoints as they were: the pruned graph against the whole one and
the threaded decode against the plain loop, on the real Pose2Sim videos in tests/data (BlazePose
tests skip, saying so, without the mediapipe 0.10.21 wheel); the heatmap refinement against an
explicit loop; CUDA tests skip, saying so, where onnxruntime has no CUDA provider.
"""
import threading
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from sportspose.pipeline.detection import runtime
from sportspose.pipeline.detection.blazepose import (
    LANDMARK_OUTPUTS,
    BlazePoseDetector,
    model_files,
    refine_from_heatmaps,
)
from sportspose.pipeline.detection.detect import detect_videos
from sportspose.pipeline.detection.runtime import CPU_PROVIDER, CUDA_PROVIDER, onnx_session, providers_for
from sportspose.pipeline.detection.tflite_to_onnx import converted_onnx, prune_outputs
from sportspose.pipeline.detection.video import find_camera_videos
from sportspose.pipeline.threads import prefetch
from sportspose.protocols.errors import InputError

DEMO = Path(__file__).parent / "data" / "pose2sim_demo"
VIDEOS = DEMO / "S00_P00_T00_StaticTrial" / "videos"
CAMERAS = ("cam01", "cam02", "cam03", "cam04")


def two_branch_model(path):
    """x -> Relu -> "kept";  x -> Sigmoid -> Neg -> "dropped" (the branch pruning must remove)."""
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, ["batch", 4])
    kept = helper.make_tensor_value_info("kept", TensorProto.FLOAT, ["batch", 4])
    dropped = helper.make_tensor_value_info("dropped", TensorProto.FLOAT, ["batch", 4])
    nodes = [helper.make_node("Relu", ["x"], ["kept"]), helper.make_node("Sigmoid", ["x"], ["s"]),
             helper.make_node("Neg", ["s"], ["dropped"])]
    model = helper.make_model(helper.make_graph(nodes, "g", [x], [kept, dropped]),
                              opset_imports=[helper.make_opsetid("", 17)])
    onnx.save(model, path)
    return model


def test_prune_outputs_keeps_only_what_the_outputs_need(tmp_path):
    model = two_branch_model(tmp_path / "m.onnx")
    pruned = prune_outputs(model, ["kept"])
    assert [n.op_type for n in pruned.graph.node] == ["Relu"]
    assert [o.name for o in pruned.graph.output] == ["kept"]
    onnx.save(pruned, tmp_path / "p.onnx")
    x = np.array([[-1.0, 0.5, 2.0, -3.0], [1, 2, 3, 4]], dtype=np.float32)     # batch of 2: still dynamic
    (out,) = onnx_session(tmp_path / "p.onnx").run(["kept"], {"x": x})
    np.testing.assert_array_equal(out, np.maximum(x, 0))
    with pytest.raises(InputError, match="no output.*segmentation.*outputs are kept, dropped"):
        prune_outputs(model, ["kept", "segmentation"])


def test_prefetch_keeps_order_raises_in_place_and_closes_early():
    assert list(prefetch(range(50), depth=2)) == list(range(50))
    assert list(prefetch(range(5), depth=0)) == list(range(5))

    def failing():
        yield from range(3)
        raise InputError("cam02.mp4: camera cam02 ended at frame 3")
    got = []
    with pytest.raises(InputError, match="ended at frame 3"):
        for v in prefetch(failing()):
            got.append(v)
    assert got == [0, 1, 2]                                  # every frame before the error arrives
    closed = threading.Event()

    def source():
        try:
            yield from range(1000)
        finally:
            closed.set()
    it = prefetch(source(), depth=2)
    assert next(it) == 0
    it.close()                                               # the consumer stops early
    assert closed.is_set()                                   # ... and the reader's finally has run


def refine_reference(xy, heatmaps):
    """MediaPipe's refinement, one landmark at a time (the independent computation)."""
    n, h, w, k = heatmaps.shape
    out = xy.copy()
    for i in range(n):
        for j in range(k):
            c, r = int(np.floor(xy[i, j, 0] * w)), int(np.floor(xy[i, j, 1] * h))
            if not (0 <= c < w and 0 <= r < h):
                continue
            total = sx = sy = peak = 0.0
            for rr in range(r - 3, r + 4):
                for cc in range(c - 3, c + 4):
                    if 0 <= rr < h and 0 <= cc < w:
                        v = 1.0 / (1.0 + np.exp(-float(heatmaps[i, rr, cc, j])))
                        total, sx, sy, peak = total + v, sx + v * cc, sy + v * rr, max(peak, v)
            if peak >= 0.5 and total > 0:
                out[i, j] = sx / total / w, sy / total / h
    return out


def test_heatmap_windows_refine_as_the_explicit_loop():
    rng = np.random.default_rng(3)
    heat = rng.normal(-1.0, 2.5, (2, 64, 64, 6)).astype(np.float32)
    xy = rng.uniform(-0.05, 1.05, (2, 6, 2))                 # some outside the map, some at its edges
    xy[0, 0] = [0.0, 0.0]
    xy[1, 1] = [0.999, 0.5]
    np.testing.assert_allclose(refine_from_heatmaps(xy, heat), refine_reference(xy, heat), atol=1e-12)


def test_device_choice_and_the_refusal_without_cuda(monkeypatch, tmp_path):
    assert providers_for("cpu") == [CPU_PROVIDER]
    with pytest.raises(InputError, match="device is 'gpu' but expected one of auto, cpu, cuda"):
        providers_for("gpu")
    monkeypatch.setattr(runtime, "available_providers", lambda: [CPU_PROVIDER])
    assert providers_for("auto") == [CPU_PROVIDER]
    with pytest.raises(InputError, match=r"--device cuda: .* no CUDAExecutionProvider \(it has CPUExecutionProvider\)"):
        providers_for("cuda")
    monkeypatch.setattr(runtime, "available_providers", lambda: [CUDA_PROVIDER, CPU_PROVIDER])
    assert providers_for("auto") == [CUDA_PROVIDER, CPU_PROVIDER]
    assert providers_for("cpu") == [CPU_PROVIDER]


def test_cuda_provider_runs_where_installed(tmp_path):
    if CUDA_PROVIDER not in runtime.available_providers():
        pytest.skip(f"no CUDA here: the installed onnxruntime has {', '.join(runtime.available_providers())}")
    two_branch_model(tmp_path / "m.onnx")
    session = onnx_session(tmp_path / "m.onnx", device="cuda")
    assert session.get_providers()[0] == CUDA_PROVIDER
    x = np.linspace(-2, 2, 8, dtype=np.float32).reshape(2, 4)
    np.testing.assert_allclose(session.run(["kept"], {"x": x})[0], np.maximum(x, 0))


def test_cli_device_cuda_without_cuda_exits_2(tmp_path, capsys):
    if CUDA_PROVIDER in runtime.available_providers():
        pytest.skip("onnxruntime has CUDA here: nothing to refuse")
    from sportspose.qa.cli import main
    from test_detect import heatmap_model, make_session
    root = make_session(tmp_path)
    assert main(["detect", str(root), "--model", str(heatmap_model(tmp_path)), "--out", str(tmp_path / "o"),
                 "--device", "cuda"]) == 2
    err = capsys.readouterr().err
    assert "no CUDAExecutionProvider" in err and "Traceback" not in err
    assert main(["detect", str(root), "--model", str(heatmap_model(tmp_path)), "--out", str(tmp_path / "o"),
                 "--device", "auto"]) == 0
    assert f"on onnxruntime {CPU_PROVIDER} (--device auto)" in capsys.readouterr().err


def test_sessions_do_not_spin(tmp_path):
    two_branch_model(tmp_path / "m.onnx")
    options = onnx_session(tmp_path / "m.onnx").get_session_options()
    assert options.get_session_config_entry("session.intra_op.allow_spinning") == "0"


@pytest.fixture(scope="module")
def real_detector(tmp_path_factory):
    try:
        model_files()
    except InputError:
        pytest.skip("BlazePose model files neither shipped nor installed (mediapipe 0.10.21)")
    return BlazePoseDetector(cache=tmp_path_factory.mktemp("cache"), threads=1)


def test_pruned_landmark_graph_and_decode_thread_keep_the_real_keypoints(real_detector, tmp_path):
    """On the 4 real Pose2Sim videos: the whole landmark graph and the plain loop (the former path)
    give the same keypoints as the pruned graph with the threaded decode."""
    videos = find_camera_videos(VIDEOS, CAMERAS)
    fast, _ = detect_videos(videos, real_detector)
    assert fast.shape == (11, 4, 17, 3) and np.isfinite(fast[..., :2]).all()       # the person, every view
    assert [o.name for o in real_detector.landmarks.get_outputs()] == list(LANDMARK_OUTPUTS)
    _, landmark_tflite = model_files()
    whole = converted_onnx(landmark_tflite, cache=tmp_path)
    assert len(onnx.load(whole).graph.node) > 1.15 * len(onnx.load(
        converted_onnx(landmark_tflite, cache=tmp_path, outputs=LANDMARK_OUTPUTS)).graph.node)
    pruned_session = real_detector.landmarks
    real_detector.landmarks = onnx_session(whole, threads=1)
    try:
        old, _ = detect_videos(videos, real_detector, decode_thread=False)
    finally:
        real_detector.landmarks = pruned_session
    np.testing.assert_allclose(fast, old, atol=1e-4)


def test_threaded_decode_leaves_stderr_alone(monkeypatch):
    """The fd-2 redirect is process-wide: reads in the decode thread must not swallow the main thread's stderr."""
    from sportspose.pipeline.detection import video
    from sportspose.pipeline.detection.video import SyncedVideos
    calls = []
    real = video.quiet_native_stderr

    def counting():
        calls.append(threading.current_thread().name)
        return real()
    monkeypatch.setattr(video, "quiet_native_stderr", counting)
    paths = find_camera_videos(VIDEOS, CAMERAS[:2])
    with SyncedVideos(paths, max_frames=3, quiet_reads=False) as v:
        before = len(calls)                      # opening the files (video_info) stays quiet
        assert len(list(v)) == 3
    n_open = len(calls) - before
    assert n_open == 2                           # only the two files' opening, no read
    with SyncedVideos(paths, max_frames=3) as v:
        start = len(calls)
        list(v)
    assert len(calls) - start == n_open + 3 * 2  # the plain reader: every read of every camera redirected
