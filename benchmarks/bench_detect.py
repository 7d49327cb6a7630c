"""Speed of 2D detection on CPU: ms per frame per camera, and fps of a 7-camera trial.

Frames: the first frames of Sports2D's demo video (pip install --no-deps sports2d==0.8.34),
the same frame given to all 7 cameras (synthetic noise frames if sports2d is absent).
Models: the default BlazePose and any ONNX COCO-17 models given as arguments.

    .venv/bin/python benchmarks/bench_detect.py [MODEL.onnx ...] [--frames N] [--repeats R]
"""
import argparse
import os
import importlib.util
import resource
import time
from pathlib import Path

import numpy as np
from sportspose.pipeline.detection.topdown import load_detector
from sportspose.pipeline.detection.video import SyncedVideos

from loadavg import load_average



def demo_frames(n):
    spec = importlib.util.find_spec("Sports2D")
    if spec is None:
        rng = np.random.default_rng(0)
        return [rng.integers(0, 255, (994, 1768, 3), dtype=np.uint8) for _ in range(n)], "noise 1768x994"
    video = Path(list(spec.submodule_search_locations)[0]) / "Demo" / "demo.mp4"
    return [f[0] for _, f in SyncedVideos([video], max_frames=n)], "sports2d demo.mp4 1768x994"


def time_detector(detector, frames, n_cams, repeats):
    """Median seconds per synchronised frame over ``repeats`` passes (tracking warm)."""
    cams = [f"cam_{i}" for i in range(n_cams)]
    detector.reset()
    detector.detect([frames[0]] * n_cams, cams)            # warm-up, starts the tracks
    runs = []
    for _ in range(repeats):
        t = time.perf_counter()
        for f in frames:
            detector.detect([f] * n_cams, cams)
        runs.append((time.perf_counter() - t) / len(frames))
    return float(np.median(runs))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("models", nargs="*", help="ONNX COCO-17 models (default model always included)")
    ap.add_argument("--frames", type=int, default=20, help="frames per pass (default 20)")
    ap.add_argument("--repeats", type=int, default=5, help="passes; the median is printed (default 5)")
    args = ap.parse_args()
    print(f"load average before: {load_average()} ({os.cpu_count()} CPUs)")
    frames, source = demo_frames(args.frames)
    print(f"frames: {len(frames)} of {source}; median of {args.repeats} passes; CPU onnxruntime")
    print(f"{'model':28s} {'1 cam ms/frame':>15s} {'7 cams ms/frame/cam':>20s} {'7-cam fps':>10s}")
    for model in [None] + args.models:
        det = load_detector(model)
        one = time_detector(det, frames, 1, args.repeats)
        seven = time_detector(det, frames, 7, args.repeats)
        print(f"{det.name:28s} {1000 * one:15.1f} {1000 * seven / 7:20.1f} {1 / seven:10.2f}")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory: {peak:.0f} MiB")
    print(f"load average after: {load_average()}")


if __name__ == "__main__":
    main()
