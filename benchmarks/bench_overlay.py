"""Time ``sportspose overlay`` on the real Pose2Sim videos, and what the worst-frame gallery adds to a report.

Target (issue 23): 4 cameras x 100 frames in under 20 s; the gallery under 2 s.

Setup (not timed): the Pose2Sim demo's walking trial (P1, 100 frames of
OpenPose 2D, tests/data/pose2sim_demo, BSD-3) reconstructed, and a 100-frame
video per camera made of the real static trial's 11 frames (1088 x 1920 and
1080 x 1920 px, H.264) played forwards and back, re-encoded once with the
codec this OpenCV writes. Then, each in a fresh process so that its peak
memory is its own:

- the overlay of 4 cameras x 100 frames (and of 25 frames: memory must not
  grow with length), median wall time of ``--runs`` runs, frames/s, peak
  resident memory;
- the check-cameras gallery (8 thumbnails from the videos) of that trial's
  rig check, and the qa gallery (8 thumbnails) of a synthetic session with
  markers, median of ``--runs``.

    .venv/bin/python benchmarks/bench_overlay.py [--runs 3]
"""
import argparse
import multiprocessing
import resource
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from loadavg import load_average  # noqa: E402

N_FRAMES = 100


def _peak_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def make_session(root):
    """The P1 walking trial with 100-frame videos of real frames; returns the session folder."""
    import cv2
    import numpy as np

    import pose2sim_demo as demo
    from sportspose.pipeline.io.arrays import save_keypoints2d, save_poses3d
    from sportspose.pipeline.overlay.render import mp4_codec
    from sportspose.pipeline.reconstruction.reconstruct import reconstruct_trial

    root.mkdir(parents=True)
    cams = demo.calibration()
    cams.to_toml(root / "calibration.toml")
    kp = demo.keypoints("P1")
    rec = reconstruct_trial(kp, cams, fps=demo.FPS)
    save_keypoints2d(root / "kp.npz", kp, cams.names, fps=demo.FPS)
    save_poses3d(root / "poses" / "walk" / "poses3d.npz", rec.joints, fps=demo.FPS)
    (root / "videos").mkdir()
    codec = mp4_codec()
    for c, cam in enumerate(cams.names, start=1):
        cap = cv2.VideoCapture(str(demo.ROOT / "S00_P00_T00_StaticTrial" / "videos" / f"cam{c:02d}.mp4"))
        frames = []
        while True:
            ok, f = cap.read()
            if not ok:
                break
            frames.append(f)
        cap.release()
        loop = frames + frames[-2:0:-1]                              # forwards and back
        h, w = frames[0].shape[:2]
        out = cv2.VideoWriter(str(root / "videos" / f"{cam}.mp4"), cv2.VideoWriter.fourcc(*codec), demo.FPS, (w, h))
        for i in range(N_FRAMES):
            out.write(loop[i % len(loop)])
        out.release()
    (root / "session.toml").write_text('subject = "pose2sim_demo"\nfps = 60.0\ncalibration = "calibration.toml"\n'
                                       '[[trial]]\nname = "walk"\nkind = "capture"\nkeypoints2d = "kp.npz"\n'
                                       'videos = "videos"\n')
    assert np.isfinite(rec.joints).any()
    return root


def _overlay(args):
    session_dir, out, frames = args
    from sportspose.protocols.session import load_session
    from sportspose.qa.validation.overlays import write_overlays

    session = load_session(session_dir)
    t0 = time.perf_counter()
    run = write_overlays(session, Path(session_dir) / "poses", Path(out), frames=(0, frames), progress=False)
    wall = time.perf_counter() - t0
    assert len(run.files) == 4, run.errors
    return wall, _peak_mb(), run.codec


def _galleries(args):
    session_dir, synth_dir, qa_out, runs = args
    import warnings

    from sportspose.protocols.session import load_session
    from sportspose.qa.validation.camera_check import check_trials
    from sportspose.qa.validation.camera_report import session_trials
    from sportspose.qa.validation.gallery import heldout_section, marker_section
    from sportspose.qa.validation.workbench import SyncWarning, run_qa

    session = load_session(session_dir)
    check = check_trials(session_trials(session), fps=session.fps)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SyncWarning)
        qa = run_qa(synth_dir, qa_out, progress=False, camera_check=False)
    held, marker = [], []
    for _ in range(runs):
        t0 = time.perf_counter()
        text = heldout_section(session, check)
        held.append(time.perf_counter() - t0)
        assert text.count("<figure") == 8
        t0 = time.perf_counter()
        text = marker_section(qa.session, qa.evaluation)
        marker.append(time.perf_counter() - t0)
        assert text.count("<figure") == 8
    return statistics.median(held), statistics.median(marker), _peak_mb()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args(argv)
    print(f"load average before: {load_average()}")
    ctx = multiprocessing.get_context("spawn")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        session = make_session(tmp / "session")
        from sportspose.qa.synth import write_session

        synth = write_session(tmp / "synth", seed=1, activities=("tennis", "jump"), n_frames=120)
        for frames in (N_FRAMES, 25):
            walls, peaks = [], []
            for r in range(args.runs):
                out = tmp / f"out_{frames}_{r}"
                with ctx.Pool(1) as pool:
                    wall, peak, codec = pool.apply(_overlay, ((session, out, frames),))
                walls.append(wall)
                peaks.append(peak)
                shutil.rmtree(out)
            med = statistics.median(walls)
            print(f"overlay 4 cameras x {frames} frames (1088 x 1920 / 1080 x 1920 px, codec {codec}): median "
                  f"{med:.2f} s of {args.runs} (min {min(walls):.2f}, max {max(walls):.2f}), "
                  f"{4 * frames / med:.1f} frames/s, peak RSS {max(peaks):.0f} MB")
        with ctx.Pool(1) as pool:
            held, marker, peak = pool.apply(_galleries, ((session, synth, tmp / "qa", args.runs),))
        print(f"check-cameras gallery (8 thumbnails from the real videos): median {held:.2f} s of {args.runs}")
        print(f"qa gallery (8 thumbnails, synthetic canvas, 7 cameras): median {marker:.2f} s of {args.runs}; "
              f"peak RSS {peak:.0f} MB")
    print(f"load average after: {load_average()}")


if __name__ == "__main__":
    main()
