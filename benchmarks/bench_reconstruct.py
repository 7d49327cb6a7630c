"""Speed of the markerless reconstruction (paper Sec. 3.1) on 900 frames x 7 cameras x 17 joints.

Rounds are interleaved (each round times every configuration, the arithmetic
floor and aniposelib once), so that a change of the machine's load hits every
column alike; medians over the rounds are printed with the load average before
and after. Per method and path cost: the median wall time, frames per second,
the peak traced memory of one run (tracemalloc, which sees numpy's buffers) and
the mean 3D error of that run against the synthetic truth. Every configuration
runs on the thread budget (``SPORTSPOSE_THREADS``, default the CPUs); the
default also on one thread, and with the exact path (``--path-beam 0``). Then
the default's ratio to its arithmetic floor on the same input
(``reconstruction_floor.py`` with the default beam, target <= 2.0), the exact
path's to its own floor, the process's peak resident memory, and with
``--memory-frames 9000 27000`` the peak traced memory against trial length
(target: flat, <= 1.2x). The input uses the synthetic detector's default
profile (fitted to real detections); ``--harsh`` uses the former, harsher one.

With ``--aniposelib-python PATH`` (a separate venv with aniposelib and
opencv-contrib, e.g. /work/peers/anipose/bin/python) aniposelib's
``CameraGroup.triangulate`` runs in its own process, kept alive, one timed call
per round (paired with ours; target: default <= 8x), and
``triangulate_ransac`` once on ``--ransac-frames`` frames, scaled.

    .venv/bin/python benchmarks/bench_reconstruct.py [--runs 5] [--aniposelib-python PATH]
    .venv/bin/python benchmarks/bench_reconstruct.py --default-only --runs 3 --memory-frames 9000 27000
    .venv/bin/python benchmarks/bench_reconstruct.py --default-only --runs 1 --beams 0 16 24 32 48

``--beams`` also prints the mean 3D error of the default with each path beam
(``--path-beam``) on ten synthetic trials (five activities, the fitted and the
harsh detector, 600 frames, 7 cameras) and its change against the exact path
(beam 0): deterministic, the same on any machine.
"""
import argparse
import json
import os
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
from sportspose.pipeline.threads import thread_budget
from sportspose.qa.synth import synth_trial

sys.path.insert(0, str(Path(__file__).resolve().parent))
from loadavg import load_average  # noqa: E402
from reconstruction_floor import PARTS, Floor, medians  # noqa: E402

DEFAULT = "subsets, robust node cost (default)"
ONE_THREAD = "subsets, robust node cost (default), 1 thread"
EXACT = "subsets, robust, exact path (--path-beam 0)"
CONFIGS = (          # (name, ReconstructionParams keywords, threads: None = the budget)
    ("all", {"method": "all"}, None),
    ("best-subset", {"method": "best-subset"}, None),
    ("subsets, path distance (paper Eq. 1, Fig. 2 at 0.5)", {"path_cost": "distance", "confidence_threshold": 0.5},
     None),
    ("subsets, former constants (2 mm/px, 5 mm/camera, Fig. 2 at 0.5)",
     {"path_cost": "distance+reprojection", "confidence_threshold": 0.5}, None),
    (EXACT, {"path_beam": 0}, None),
    (ONE_THREAD, {}, 1),
    (DEFAULT, {}, None),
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
cg.triangulate(pts[:, :100], progress=False)
print("ready", flush=True)
for line in sys.stdin:                  # one timed call per request, so that runs interleave with ours
    what, n = line.split()
    n = int(n)
    t0 = time.perf_counter()
    if what == "triangulate":
        cg.triangulate(pts, undistort=True, progress=False)
    else:
        cg.triangulate_ransac(pts[:, :n], undistort=True, min_cams=2, progress=False)
    print(json.dumps({"s": time.perf_counter() - t0, "points": pts.shape[1] if what == "triangulate" else n}),
          flush=True)
"""


def traced(trial, params, threads=None):
    """Peak traced memory (bytes) of one reconstruction, and its mean 3D error against the truth (mm)."""
    tracemalloc.start()
    rec = reconstruct_trial(trial.keypoints2d, trial.rig, fps=trial.fps, params=params, threads=threads)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    err = np.linalg.norm(rec.joints - trial.keypoints3d, axis=-1)
    return peak, float(np.nanmean(err)) if np.isfinite(err).any() else np.nan


class Aniposelib:
    """aniposelib in its own venv, kept running: each :meth:`time` is one timed call there."""

    def __init__(self, python, trial, tmp):
        kp = trial.keypoints2d
        pts = np.moveaxis(kp[..., :2], 1, 0).reshape(kp.shape[1], -1, 2)          # (C, F*J, 2)
        rig = trial.rig
        data = Path(tmp) / "input.npz"
        np.savez(data, names=np.array(rig.names), size=np.array([c.size for c in rig]),
                 matrix=np.array([c.matrix for c in rig]), dist=np.array([c.distortion for c in rig]),
                 rvec=np.array([c.rotation for c in rig]), tvec=np.array([c.translation for c in rig]),
                 points=pts)
        script = Path(tmp) / "anipose_bench.py"
        script.write_text(_ANIPOSE_SCRIPT)
        self.proc = subprocess.Popen([python, str(script), str(data)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        if self.proc.stdout.readline().strip() != "ready":
            raise RuntimeError(f"aniposelib failed to start:\n{self.proc.stderr.read()[-2000:]}")

    def time(self, what="triangulate", n=0):
        self.proc.stdin.write(f"{what} {n}\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"aniposelib failed:\n{self.proc.stderr.read()[-2000:]}")
        return json.loads(line)

    def close(self):
        self.proc.stdin.close()
        self.proc.wait(timeout=60)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="interleaved rounds: each times every configuration, "
                                                        "the floor and aniposelib once (medians reported)")
    ap.add_argument("--frames", type=int, default=900, help="frames (90 Hz)")
    ap.add_argument("--default-only", action="store_true",
                    help="time only the default configuration (for long --frames runs)")
    ap.add_argument("--aniposelib-python", metavar="PATH", help="python of a venv with aniposelib")
    ap.add_argument("--ransac-frames", type=int, default=10, help="frames given to triangulate_ransac (scaled)")
    ap.add_argument("--harsh", action="store_true", help="the harsh detector profile (DetectorErrors.harsh())")
    ap.add_argument("--beams", type=int, nargs="*", default=(), metavar="K",
                    help="also the mean 3D error with each of these path beams on ten synthetic trials (0: exact)")
    ap.add_argument("--memory-frames", type=int, nargs="*", default=(), metavar="N",
                    help="also the peak traced memory of the default and best-subset at these trial lengths "
                         "(e.g. 9000 27000), and its ratio to the first")
    args = ap.parse_args(argv)

    from sportspose.qa.synth.detector import DetectorErrors
    print(f"load average before: {load_average()} ({os.cpu_count()} CPUs)")
    errors = DetectorErrors.harsh() if args.harsh else DetectorErrors()
    trial = synth_trial("range_of_motion", seed=0, n_frames=args.frames, errors=errors)
    n_frames, n_cams, n_joints, _ = trial.keypoints2d.shape
    print(f"input: {n_frames} frames x {n_cams} cameras x {n_joints} joints, synthetic lab with detector errors "
          f"({'harsh' if args.harsh else 'fitted to real detections'})")
    rss_input = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10
    reconstruct_trial(trial.keypoints2d, trial.rig, fps=trial.fps)  # warm-up
    configs = [c for c in CONFIGS if c[0] == DEFAULT] if args.default_only else list(CONFIGS)
    floor, exact_floor = Floor(trial), Floor(trial, beam=0)
    floor.time_once()
    with tempfile.TemporaryDirectory() as tmp:
        ani = Aniposelib(args.aniposelib_python, trial, tmp) if args.aniposelib_python else None
        times = {name: [] for name, _, _ in configs}
        floor_runs, exact_floor_runs, ani_runs = [], [], []
        for _ in range(args.runs):        # interleaved: a change of load hits every column alike
            for name, kw, threads in configs:
                params = ReconstructionParams(**kw)
                t0 = time.perf_counter()
                reconstruct_trial(trial.keypoints2d, trial.rig, fps=trial.fps, params=params, threads=threads)
                times[name].append(time.perf_counter() - t0)
            floor_runs.append(floor.time_once())
            if not args.default_only:
                exact_floor_runs.append(exact_floor.time_once())
            if ani is not None:
                ani_runs.append(ani.time()["s"])
        ransac = ani.time("ransac", args.ransac_frames * n_joints) if ani is not None else None
        if ani is not None:
            ani.close()
    results = {}
    print(f"thread budget: {thread_budget()} (SPORTSPOSE_THREADS or the CPUs)")
    for name, kw, threads in configs:
        med = results[name] = statistics.median(times[name])
        peak, err = traced(trial, ReconstructionParams(**kw), threads)
        print(f"{name:62s} median {med:6.3f} s  {n_frames / med:8.0f} frames/s  "
              f"{n_frames / trial.fps / med:5.1f}x real time  peak {peak / 2**20:6.0f} MiB  "
              f"mean 3D error {err:5.1f} mm")
    full = results[DEFAULT]
    fl = medians(floor_runs)
    parts = ", ".join(f"{p} {fl[p]:.3f} s" for p in PARTS)
    print(f"arithmetic floor, beam {floor.beam} (benchmarks/reconstruction_floor.py, same input, same rounds, one "
          f"core): {fl['total']:.3f} s ({parts})")
    line = f"default / floor = {full / fl['total']:.2f} on {thread_budget()} threads"
    if ONE_THREAD in results:
        line += f", {results[ONE_THREAD] / fl['total']:.2f} on 1 thread"
    print(f"{line} (target <= 2.0); without the node cost in the floor ({fl['total_without_node_cost']:.3f} s): "
          f"{full / fl['total_without_node_cost']:.2f}")
    if exact_floor_runs:
        ex = medians(exact_floor_runs)
        print(f"exact path's floor (beam 0): {ex['total']:.3f} s (path sweep {ex['path sweep']:.3f} s); exact path / "
              f"that = {results[EXACT] / ex['total']:.2f}")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10
    print(f"peak resident memory of the process: {rss:.0f} MiB ({rss_input:.0f} MiB after making the input)")
    if ani_runs:
        ani_s = statistics.median(ani_runs)
        print(f"aniposelib triangulate (one thread): median {ani_s:.3f} s for {n_frames * n_joints} points")
        for name in (DEFAULT, ONE_THREAD, EXACT):
            if name in times:
                pairs = [ours / theirs for ours, theirs in zip(times[name], ani_runs)]
                print(f"  {name} / that = {results[name] / ani_s:.1f} (median of the {len(pairs)} paired rounds' "
                      f"ratios {statistics.median(pairs):.1f}; target <= 8)")
        ransac_full = ransac["s"] * n_frames * n_joints / ransac["points"]
        print(f"aniposelib triangulate_ransac: {ransac['s']:.2f} s for {ransac['points']} points, "
              f"~{ransac_full:.0f} s for all (that / default = {ransac_full / full:.0f}x)")
    elif not args.aniposelib_python:
        print("aniposelib comparison skipped: pass --aniposelib-python PATH (a venv with aniposelib "
              "and opencv-contrib-python-headless)")
    if args.beams:
        beam_accuracy(args.beams)
    if args.memory_frames:
        memory_scaling(args.memory_frames, errors)
    print(f"load average after: {load_average()}")
    return 0


def beam_accuracy(beams):
    """Mean 3D error (mm) of the default with each path beam on ten synthetic trials, and its change
    against the exact path (beam 0, always run first)."""
    from sportspose.qa.synth.detector import DetectorErrors

    beams = [0] + [b for b in beams if b != 0]
    print(f"path beam: mean 3D error (mm) per trial, 600 frames, 7 cameras (120 candidates); beams {beams}")
    change = {b: [] for b in beams[1:]}
    for detector, errors in (("fitted", DetectorErrors()), ("harsh", DetectorErrors.harsh())):
        for activity, seed in (("tennis", 3), ("jump", 3), ("soccer", 3), ("baseball_pitch", 4), ("volleyball", 5)):
            trial = synth_trial(activity, seed=seed, n_frames=600, errors=errors)
            row = []
            for b in beams:
                rec = reconstruct_trial(trial.keypoints2d, trial.rig, fps=trial.fps,
                                        params=ReconstructionParams(path_beam=b))
                err = float(np.nanmean(np.linalg.norm(rec.joints - trial.keypoints3d, axis=-1)))
                if b == 0:
                    exact = err
                else:
                    change[b].append(err - exact)
                row.append(f"{b}: {err:.3f}")
            print(f"  {detector:6s} {activity:15s} " + "  ".join(row))
    for b, d in change.items():
        print(f"  beam {b}: change against the exact path mean {np.mean(d):+.3f} mm, largest {max(d, key=abs):+.3f} mm")


def memory_scaling(lengths, errors, repeats=3):
    """Peak traced memory of the default and of best-subset per trial length, and the ratio to the first.

    On one thread the peak is deterministic. On the thread budget it depends on how the blocks
    in flight happen to overlap (each thread's temporaries), so the largest of ``repeats`` runs
    is given: it is bounded by the blocks in flight, not by the trial.
    """
    first = {}
    for n in lengths:
        trial = synth_trial("range_of_motion", seed=0, n_frames=n, errors=errors)
        for name, kw, threads in (("default, 1 thread", {}, 1), ("best-subset, 1 thread", {"method": "best-subset"}, 1),
                                  (f"default, {thread_budget()} threads", {}, None),
                                  (f"best-subset, {thread_budget()} threads", {"method": "best-subset"}, None)):
            runs = 1 if threads == 1 else repeats
            peak = max(traced(trial, ReconstructionParams(**kw), threads)[0] for _ in range(runs))
            first.setdefault(name, peak)
            print(f"{n:7d} frames, {name:22s}: peak traced {peak / 2**20:7.1f} MiB"
                  f"{'' if runs == 1 else f' (largest of {runs})'} ({peak / first[name]:.2f}x that at "
                  f"{lengths[0]} frames; target <= 1.2x)")


if __name__ == "__main__":
    sys.exit(main())
