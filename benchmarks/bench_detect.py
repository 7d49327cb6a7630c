"""Speed of 2D detection (BlazePose, CPU): this code against the commit before the speed-up, in one run.

`sportspose detect`'s loop, end to end (decode + detection), on:

- the shared real Pose2Sim videos (S00_P00_T00_StaticTrial, 4 cameras 1088 x 1920;
  tests/data/pose2sim_demo or --real DIR);
- a 7-camera rig assembled from them (the 4 views and 3 of them mirrored, frames
  played forward then backward to --frames), written as mp4 to a temporary folder.

The baseline is the BlazePose detector and detect loop of ``--baseline REV`` (default: main
before the speed-up), read with ``git show`` and run in this same process on the same files.
Per stage (ms per synchronised frame): decode (time the loop waits for the next frames), the
person detector, crop and resize (warpAffine), the landmark model, the rest (conversion,
heatmap refinement, tracking). Accuracy: the 3D triangulated (the demo's QTM calibration) from
the new keypoints against the 3D from the baseline's (median and max, mm).

    .venv/bin/python benchmarks/bench_detect.py [--frames N] [--repeats R] [--baseline REV]
"""
import argparse
import importlib.util
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from loadavg import load_average

from sportspose.pipeline.detection import blazepose, detect
from sportspose.pipeline.detection.video import SyncedVideos, find_camera_videos, write_video

ROOT = Path(__file__).resolve().parents[1]
BASELINE = "acee605"     # main at the start of the speed-up (issue 25)
TRIAL = "S00_P00_T00_StaticTrial"
CAMERAS = ("cam01", "cam02", "cam03", "cam04")


def baseline_module(rev, path, name):
    """The module ``path`` as it was at ``rev`` (git show), importable under ``name``."""
    source = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{path}"], check=True,
                            capture_output=True, text=True).stdout
    spec = importlib.util.spec_from_loader(name, loader=None)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    exec(compile(source, f"{rev}:{path}", "exec"), module.__dict__)
    return module


class Timed:
    """An onnxruntime session (or function) that adds its run time to ``stages[key]``."""

    def __init__(self, inner, stages, key):
        self.inner, self.stages, self.key = inner, stages, key

    def run(self, *a, **k):
        t = time.perf_counter()
        try:
            return self.inner.run(*a, **k)
        finally:
            self.stages[self.key] += time.perf_counter() - t

    def __call__(self, *a, **k):
        t = time.perf_counter()
        try:
            return self.inner(*a, **k)
        finally:
            self.stages[self.key] += time.perf_counter() - t

    def __getattr__(self, name):
        return getattr(self.inner, name)


class TimedVideos(SyncedVideos):
    """SyncedVideos whose consumer-side wait for each frame is counted as decode."""

    stages: dict = {}

    def __iter__(self):
        it = super().__iter__()
        while True:
            t = time.perf_counter()
            try:
                item = next(it)
            except StopIteration:
                return
            finally:
                self.stages["decode"] += time.perf_counter() - t
            yield item


def run_once(detector, module, detect_mod, videos, stages, **kw):
    """keypoints, seconds of one detect_videos pass with per-stage timers."""
    for key in ("decode", "person detector", "crop/resize", "landmark model"):
        stages[key] = 0.0
    detector.detector = Timed(detector.detector.inner if isinstance(detector.detector, Timed) else detector.detector,
                              stages, "person detector")
    detector.landmarks = Timed(detector.landmarks.inner if isinstance(detector.landmarks, Timed)
                               else detector.landmarks, stages, "landmark model")
    crop = module.crop_images.inner if isinstance(module.crop_images, Timed) else module.crop_images
    module.crop_images = Timed(crop, stages, "crop/resize")
    orig = detect_mod.SyncedVideos
    TimedVideos.stages = stages
    detect_mod.SyncedVideos = TimedVideos
    try:
        t = time.perf_counter()
        kp, _ = detect_mod.detect_videos(videos, detector, **kw)
        total = time.perf_counter() - t
    finally:
        detect_mod.SyncedVideos = orig
    return kp, total


def seven_camera_rig(real, folder, n_frames):
    """7 mp4 videos: the 4 real views and 3 of them mirrored, forward then backward to n_frames."""
    with SyncedVideos(real) as v:
        frames = [f for _, f in v]
    order = list(range(len(frames))) + list(range(len(frames) - 2, 0, -1))
    idx = [order[i % len(order)] for i in range(n_frames)]
    paths = {}
    for c in range(7):
        cam = c % 4
        seq = np.stack([frames[i][cam] for i in idx])
        if c >= 4:
            seq = seq[:, :, ::-1]
        paths[f"cam_{c}"] = folder / f"cam_{c}.mp4"
        write_video(paths[f"cam_{c}"], seq, fps=30.0)
    return paths


def triangulate(keypoints, group):
    """All-camera DLT of keypoints (frames, cams, 17, 3) with confidence >= 0.3: (frames, 17, 3) mm."""
    pixels = np.where((keypoints[..., 2] >= 0.3)[..., None], keypoints[..., :2], np.nan)
    return group.triangulate(np.swapaxes(pixels, 1, 2))


def pose2sim_demo():
    """tests/pose2sim_demo.py (the demo's QTM calibration and Pose2Sim's TRC), or None."""
    sys.path.insert(0, str(ROOT / "tests"))
    try:
        import pose2sim_demo
    except ImportError:
        return None
    return pose2sim_demo


def bench(label, pairs, videos, repeats, n_cams):
    print(f"\n{label}: {n_cams} cameras; median of {repeats} passes (ms per synchronised frame)")
    stages_keys = ("decode", "person detector", "crop/resize", "landmark model", "rest")
    print(f"{'code':10s} " + " ".join(f"{k:>15s}" for k in stages_keys) + f" {'total':>8s} {'fps':>7s}")
    fps, keypoints = {}, {}
    runs = {name: [] for name in pairs}
    for _ in range(repeats):            # interleaved, so that both see the same load
        for name, (det, module, detect_mod, kw) in pairs.items():
            stages = {}
            kp, total = run_once(det, module, detect_mod, videos, stages, **kw)
            # The new loop decodes in a thread of its own, overlapped: its decode time is not part of the total.
            stages["rest"] = total - sum(v for k, v in stages.items() if name == "baseline" or k != "decode")
            runs[name].append((total, stages, len(kp)))
            keypoints[name] = kp
    for name in pairs:
        total, stages, n = sorted(runs[name], key=lambda r: r[0])[len(runs[name]) // 2]
        fps[name] = n / total
        print(f"{name:10s} " + " ".join(f"{1000 * stages[k] / n:15.1f}" for k in stages_keys)
              + f" {1000 * total / n:8.1f} {fps[name]:7.2f}")
    print(f"speed-up (frames/s new / baseline): {fps['new'] / fps['baseline']:.2f}x  "
          "(new: decode in its own thread, overlapped with the rest)")
    return keypoints


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--real", type=Path, default=ROOT / "tests" / "data" / "pose2sim_demo",
                    help="Pose2Sim demo folder (default tests/data/pose2sim_demo)")
    ap.add_argument("--frames", type=int, default=40, help="frames of the 7-camera rig (default 40)")
    ap.add_argument("--repeats", type=int, default=3, help="passes; the median is printed (default 3)")
    ap.add_argument("--threads", type=int, help="onnxruntime threads of the new code (default: as detect's)")
    ap.add_argument("--baseline", default=BASELINE, help=f"git revision of the old code (default {BASELINE})")
    args = ap.parse_args()
    print(f"load average before: {load_average()} ({os.cpu_count()} CPUs)")
    old_bp = baseline_module(args.baseline, "pipeline/detection/blazepose.py", "baseline_blazepose")
    old_detect = baseline_module(args.baseline, "pipeline/detection/detect.py", "baseline_detect")
    pairs = {"baseline": (old_bp.BlazePoseDetector(), old_bp, old_detect, {}),
             "new": (blazepose.BlazePoseDetector(threads=args.threads), blazepose, detect, {})}
    print(f"baseline: {args.baseline} (git show); new: working tree; onnxruntime CPU, "
          f"{pairs['new'][0].provider}")
    real = find_camera_videos(args.real / TRIAL / "videos", CAMERAS)
    kps = bench(f"real Pose2Sim {TRIAL}", pairs, real, args.repeats, len(real))
    demo = pose2sim_demo()
    if demo is not None:
        group = demo.calibration()           # the QTM calibration of the demo (Calib.qca.txt), mm
        new3d, old3d = triangulate(kps["new"], group), triangulate(kps["baseline"], group)
        d = np.linalg.norm(new3d - old3d, axis=-1)
        print(f"accuracy: 3D new vs baseline: median {np.nanmedian(d):.4f} mm, max {np.nanmax(d):.4f} mm "
              f"({np.isfinite(d).sum()} joint-frames; 2D max |diff| "
              f"{np.nanmax(np.abs(kps['new'][..., :2] - kps['baseline'][..., :2])):.4f} px)")
        # Not against Pose2Sim's TRC: it triangulates OpenPose JSON in another pixel frame than these videos'
        # (frame 0, cam01: nose at (1021, 602) in the JSON, (555, 433) detected here).
    with tempfile.TemporaryDirectory() as tmp:
        rig = seven_camera_rig(real, Path(tmp), args.frames)
        bench(f"7-camera rig from the real views ({args.frames} frames)", pairs, rig, args.repeats, 7)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\npeak resident memory: {peak:.0f} MiB")
    print(f"load average after: {load_average()}")


if __name__ == "__main__":
    main()
