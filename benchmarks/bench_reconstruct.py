"""Speed of the markerless reconstruction (paper Sec. 3.1) on 900 frames x 7 cameras x 17 joints.

Prints, per method and path cost, the median wall time of several runs, frames
per second, the peak traced memory of one run (tracemalloc, which sees
numpy's buffers), the process's peak resident memory (which includes making
the synthetic trial), and the mean 3D error of that run against the synthetic
truth (so the paper's Eq. 1 path and the default node cost are compared on
accuracy as well as speed). Target: the full method in <= 1.0 s (10x real time at 90 Hz)
and < 2 GB. The input uses the synthetic detector's default profile (fitted to real
detections); ``--harsh`` uses the former, harsher one.

With ``--aniposelib-python PATH`` (a separate venv with aniposelib and
opencv-contrib, e.g. /tmp/anipose-venv/bin/python) it also times aniposelib's
``CameraGroup.triangulate`` and ``triangulate_ransac`` on the same input and
prints the ratios; ransac runs on ``--ransac-frames`` frames and is scaled.

    .venv/bin/python benchmarks/bench_reconstruct.py [--runs 5] [--aniposelib-python PATH]
    .venv/bin/python benchmarks/bench_reconstruct.py --frames 9000 --runs 1 --default-only
"""
import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from sportspose.pipeline.reconstruction.reconstruct import ReconstructionParams, reconstruct_trial
from sportspose.qa.synth import synth_trial

CONFIGS = (
    ("all", {"method": "all"}),
    ("best-subset", {"method": "best-subset"}),
    ("subsets, path distance (paper Eq. 1, Fig. 2 at 0.5)", {"path_cost": "distance", "confidence_threshold": 0.5}),
    ("subsets, former constants (2 mm/px, 5 mm/camera, Fig. 2 at 0.5)",
     {"path_cost": "distance+reprojection", "confidence_threshold": 0.5}),
    ("subsets, robust node cost (default)", {}),
)

_ANIPOSE_SCRIPT = r"""
import json, sys, time
import numpy as np
from aniposelib.cameras import Camera, CameraGroup
d = np.load(sys.argv[1], allow_pickle=False)
cams = [Camera(name=str(n), size=tuple(s), matrix=m, dist=k, rvec=r, tvec=t)
        for n, s, m, k, r, t in zip(d["names"], d["size"], d["matrix"], d["dist"], d["rvec"], d["tvec"])]
cg = CameraGroup(cams)
pts = d["points"]                       # (C, N, 2)
n_ransac = int(sys.argv[2])
cg.triangulate(pts[:, :100], progress=False)
times = []
for _ in range(3):
    t0 = time.perf_counter(); cg.triangulate(pts, undistort=True, progress=False); times.append(time.perf_counter() - t0)
t0 = time.perf_counter()
cg.triangulate_ransac(pts[:, :n_ransac], undistort=True, min_cams=2, progress=False)
ransac = time.perf_counter() - t0
print(json.dumps({"triangulate_s": sorted(times)[1], "ransac_s": ransac, "ransac_points": n_ransac}))
"""


def time_config(trial, params, runs):
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        reconstruct_trial(trial.keypoints2d, trial.rig, fps=trial.fps, params=params)
        times.append(time.perf_counter() - t0)
    tracemalloc.start()
    rec = reconstruct_trial(trial.keypoints2d, trial.rig, fps=trial.fps, params=params)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    err = np.linalg.norm(rec.joints - trial.keypoints3d, axis=-1)
    return statistics.median(times), peak, float(np.nanmean(err)) if np.isfinite(err).any() else np.nan


def run_aniposelib(python, trial, ransac_frames):
    kp = trial.keypoints2d
    pts = np.moveaxis(kp[..., :2], 1, 0).reshape(kp.shape[1], -1, 2)          # (C, F*J, 2)
    rig = trial.rig
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "input.npz"
        np.savez(data, names=np.array(rig.names), size=np.array([c.size for c in rig]),
                 matrix=np.array([c.matrix for c in rig]), dist=np.array([c.distortion for c in rig]),
                 rvec=np.array([c.rotation for c in rig]), tvec=np.array([c.translation for c in rig]),
                 points=pts)
        script = Path(tmp) / "anipose_bench.py"
        script.write_text(_ANIPOSE_SCRIPT)
        n_ransac = ransac_frames * kp.shape[2]
        res = subprocess.run([python, str(script), str(data), str(n_ransac)], capture_output=True, text=True)
    if res.returncode != 0:
        print(f"aniposelib run failed:\n{res.stderr[-2000:]}")
        return None
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="timed runs per configuration (median reported)")
    ap.add_argument("--frames", type=int, default=900, help="frames (90 Hz)")
    ap.add_argument("--default-only", action="store_true",
                    help="time only the default configuration (for long --frames runs)")
    ap.add_argument("--aniposelib-python", metavar="PATH", help="python of a venv with aniposelib")
    ap.add_argument("--ransac-frames", type=int, default=10, help="frames given to triangulate_ransac (scaled)")
    ap.add_argument("--harsh", action="store_true", help="the harsh detector profile (DetectorErrors.harsh())")
    args = ap.parse_args(argv)

    from sportspose.qa.synth.detector import DetectorErrors
    errors = DetectorErrors.harsh() if args.harsh else DetectorErrors()
    trial = synth_trial("range_of_motion", seed=0, n_frames=args.frames, errors=errors)
    n_frames, n_cams, n_joints, _ = trial.keypoints2d.shape
    import os
    print(f"load average: {' '.join(f'{v:.2f}' for v in os.getloadavg())} ({os.cpu_count()} CPUs)")
    print(f"input: {n_frames} frames x {n_cams} cameras x {n_joints} joints, synthetic lab with detector errors "
          f"({'harsh' if args.harsh else 'fitted to real detections'})")
    rss_input = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10
    reconstruct_trial(trial.keypoints2d, trial.rig, fps=trial.fps)  # warm-up
    results = {}
    configs = [c for c in CONFIGS if c[1] == {}] if args.default_only else CONFIGS
    for name, kw in configs:
        med, peak, err = time_config(trial, ReconstructionParams(**kw), args.runs)
        results[name] = med
        print(f"{name:62s} median {med:6.3f} s  {n_frames / med:8.0f} frames/s  "
              f"{n_frames / trial.fps / med:5.1f}x real time  peak {peak / 2**20:6.0f} MiB  "
              f"mean 3D error {err:5.1f} mm")

    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10
    print(f"peak resident memory of the process: {rss:.0f} MiB ({rss_input:.0f} MiB after making the input)")
    if args.aniposelib_python:
        ani = run_aniposelib(args.aniposelib_python, trial, args.ransac_frames)
        if ani:
            full = results["subsets, robust node cost (default)"]
            ransac_full = ani["ransac_s"] * n_frames * n_joints / ani["ransac_points"]
            print(f"aniposelib triangulate: {ani['triangulate_s']:.3f} s for {n_frames * n_joints} points "
                  f"(full method / that = {full / ani['triangulate_s']:.1f})")
            print(f"aniposelib triangulate_ransac: {ani['ransac_s']:.2f} s for {ani['ransac_points']} points, "
                  f"~{ransac_full:.0f} s for all (that / full method = {ransac_full / full:.0f}x)")
    else:
        try:
            import aniposelib  # noqa: F401
            print("aniposelib is importable here, but pass --aniposelib-python to run it in its own venv")
        except ImportError:
            print("aniposelib comparison skipped: pass --aniposelib-python PATH (a venv with aniposelib "
                  "and opencv-contrib-python-headless)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
