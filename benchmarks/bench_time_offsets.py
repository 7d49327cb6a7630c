"""Time the camera time offsets: shifting a trial's 2D onto the common clock, estimating one camera's offset,
and a trial's offsets estimated as ``reconstruct --sync auto`` does (each camera held out, in rounds).

Prints medians of several runs, frames per second and peak memory (tracemalloc), on a synthetic tennis
serve of 7 cameras with cam_03 two frames and cam_05 half a frame late (known truth), and the offsets found.

    .venv/bin/python benchmarks/bench_time_offsets.py [--frames 900] [--runs 3]
"""
import argparse
import time
import tracemalloc

import numpy as np
from sportspose.pipeline.reconstruction.reconstruct import reconstruct_trial
from sportspose.pipeline.reconstruction.sync_estimate import estimate_trial_offsets
from sportspose.pipeline.reconstruction.time_offsets import estimate_time_offset, shift_tracks
from sportspose.qa.synth import make_rig, synth_trial
from sportspose.qa.synth.camera_clock import camera_clock_keypoints

from loadavg import load_average


def timed(fn, runs):
    """Median seconds of ``runs`` calls, the last result, and the peak traced memory (MiB) of one call."""
    times, out = [], None
    for _ in range(runs):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    return float(np.median(times)), out, peak


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=900)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    rig = make_rig()
    trial = synth_trial("tennis", seed=1, rig=rig, n_frames=args.frames)
    truth = {"cam_03": 2.0, "cam_05": 0.5}
    kp = camera_clock_keypoints(trial, truth)
    n = kp.shape[0]
    print(f"load average before: {load_average()}")
    offsets = np.array([0, 0, 2.0, 0, 0.5, 0, 0])
    t, _, peak = timed(lambda: shift_tracks(kp, offsets), args.runs * 5)
    print(f"shift_tracks {n} frames x 7 cameras (fractional): {t * 1e3:.2f} ms ({n / t:,.0f} frames/s), "
          f"peak {peak:.1f} MiB")
    others = [i for i in range(7) if i != 2]
    rec = reconstruct_trial(kp[:, others], rig.subset([rig.names[i] for i in others]), fps=90.0)
    det = np.where((kp[:, 2, :, 2] >= 0.5)[..., None], kp[:, 2, :, :2], np.nan)
    Q, S = rig[2].project(rec.unsmoothed), rig[2].project(rec.joints)
    t, est, peak = timed(lambda: estimate_time_offset(Q, det, smooth=S), args.runs * 3)
    print(f"estimate_time_offset, one camera, {n} frames: {t * 1e3:.1f} ms ({n / t:,.0f} frames/s), peak "
          f"{peak:.1f} MiB; cam_03 {est.offset:+.3f} +- {est.se:.3f} frames (truth +2)")
    t, (found, _), peak = timed(lambda: estimate_trial_offsets(kp, rig, np.zeros(7), fps=90.0), args.runs)
    t_rec, _, _ = timed(lambda: reconstruct_trial(kp, rig, fps=90.0), args.runs)
    print(f"estimate_trial_offsets (--sync auto), {n} frames x 7 cameras: {t:.2f} s ({n / t:,.0f} frames/s, "
          f"{t / t_rec:.1f}x one reconstruction of {t_rec:.2f} s), peak {peak:.0f} MiB; found "
          + ", ".join(f"{name} {k:+.2f}" for name, k in zip(rig.names, found) if k) + " (truth cam_03 +2, cam_05 +0.5)")
    print(f"load average after: {load_average()}")


if __name__ == "__main__":
    main()
