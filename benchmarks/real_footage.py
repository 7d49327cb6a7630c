"""Real footage (Pose2Sim's 4-camera demo) and the synthetic lab: the figures of issue #10.

Prints, from the copy in tests/data/pose2sim_demo (BSD-3):

1. the QTM distortion reading: the all-camera RMS residual and the held-out
   mean error with the coefficients as written and divided by 64 (Pose2Sim);
2. the path cost targets on the real trials: each camera held out, the trial
   reconstructed from the other three and projected into it (detections of
   confidence >= 0.5), mean error per method: the default (robust node cost),
   the former constants (2 mm per px, 5 mm per camera left out, with the
   paper's Fig. 2 confidence dropping), the paper's Eq. 1 path, best-subset,
   and the all-camera DLT; and the share of joint-frames the full 4-camera
   reconstruction builds from 2 cameras;
3. the synthetic lab (tennis, jump, soccer, seed 3, 7 cameras): mean 3D error
   against the truth for the default, the former constants and all cameras,
   with the detector fitted to real detections, the harsh one, and errors off
   (against the noise floor: all cameras, no refinement);
4. the detector figures of every real trial (qa/synth/detector_fit.py) and the
   fitted settings (the synthetic detector's defaults).

    .venv/bin/python benchmarks/real_footage.py [--skip-synthetic] [--skip-fit]

Deterministic (no timings): the numbers are the same on any machine.
"""
import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import pose2sim_demo as demo  # noqa: E402

from sportspose.pipeline.reconstruction.reconstruct import ReconstructionParams, reconstruct_trial  # noqa: E402
from sportspose.qa.synth import synth_trial  # noqa: E402
from sportspose.qa.synth.detector import DetectorErrors  # noqa: E402
from sportspose.qa.synth.detector_fit import fit_detector, measure_detections  # noqa: E402
from sportspose.qa.validation.camera_check import heldout_residuals  # noqa: E402

METHODS = (
    ("default (robust node cost)", {}),
    ("former constants 2 mm/px + 5 mm/camera, Fig. 2 at 0.5", {"path_cost": "distance+reprojection",
                                                               "confidence_threshold": 0.5}),
    ("paper's Eq. 1 path, Fig. 2 at 0.5", {"path_cost": "distance", "confidence_threshold": 0.5}),
    ("best-subset", {"method": "best-subset"}),
    ("all cameras (weighted DLT)", {"method": "all"}),
)


def heldout_mean(kp, cams, params):
    res = heldout_residuals(kp, cams, fps=demo.FPS, params=params)
    err = np.linalg.norm(res, axis=-1)
    return float(np.nanmean(err))


def distortion_reading():
    print("1. QTM distortion coefficients: as written / divided by 64 (Pose2Sim)")
    print(f"   {'trial':8s} {'all-camera RMS px':>22s} {'held-out mean px':>22s}")
    for trial in demo.TRIALS:
        kp = demo.keypoints(trial)
        a, b = (demo.calibration(distortion_divisor=d) for d in (1.0, 64.0))
        rms = (demo.refined_rms(a, kp), demo.refined_rms(b, kp))
        held = tuple(heldout_mean(kp, c, ReconstructionParams(method="all")) for c in (a, b))
        print(f"   {trial:8s} {rms[0]:10.2f} / {rms[1]:<9.2f} {held[0]:10.2f} / {held[1]:<9.2f}")


def real_targets():
    print("\n2. Real trials, each camera held out (mean px over the held-out detections, confidence >= 0.5)")
    cams = demo.calibration()
    head = "".join(f"{t:>9s}" for t in demo.TRIALS)
    print(f"   {'method':56s}{head}")
    for name, kw in METHODS:
        row = [heldout_mean(demo.keypoints(t), cams, ReconstructionParams(**kw)) for t in demo.TRIALS]
        print(f"   {name:56s}" + "".join(f"{v:9.2f}" for v in row))
    for name, kw in METHODS[:2]:
        shares = []
        for t in demo.TRIALS:
            rec = reconstruct_trial(demo.keypoints(t), cams, fps=demo.FPS, params=ReconstructionParams(**kw))
            n = rec.n_views[rec.n_views > 0]
            shares.append(f"{t} {np.mean(n == 2):.0%}")
        print(f"   2-camera joint-frames of the 4-camera reconstruction, {name}: {', '.join(shares)}")


def synthetic_targets():
    print("\n3. Synthetic lab, mean 3D error (mm) against the truth; gain = 1 - default / all cameras")
    configs = (("default", {}), ("former", {"path_cost": "distance+reprojection", "confidence_threshold": 0.5}),
               ("all", {"method": "all"}), ("floor", {"method": "all", "refine": False}))
    for profile, errors in (("fitted to real", DetectorErrors()), ("harsh", DetectorErrors.harsh()),
                            ("errors off", DetectorErrors.off())):
        for act in ("tennis", "jump", "soccer"):
            tr = synth_trial(act, seed=3, errors=errors)
            e = {k: float(np.nanmean(np.linalg.norm(
                reconstruct_trial(tr.keypoints2d, tr.rig, fps=tr.fps, params=ReconstructionParams(**kw)).joints
                - tr.keypoints3d, axis=-1))) for k, kw in configs}
            extra = (f"default - floor {e['default'] - e['floor']:+.2f} mm" if profile == "errors off"
                     else f"gain {1 - e['default'] / e['all']:.0%}")
            print(f"   {profile:15s} {act:7s} default {e['default']:6.2f}  former {e['former']:6.2f}  "
                  f"all {e['all']:6.2f}  floor {e['floor']:6.2f}  {extra}")


def detector_figures(fit=True):
    print("\n4. Detections against their robust consensus (qa/synth/detector_fit.py)")
    cams = demo.calibration()
    for trial in demo.TRIALS:
        s = measure_detections(demo.keypoints(trial), cams, fps=demo.FPS)
        print(f"   {trial:6s} {s.n_detections} joint-views: sigma {s.sigma_px:.1f} px, jitter {s.jitter_px:.2f} px, "
              f"offsets {s.offset_px:.2f} px (cameras' own: {s.camera_offset_spread_px:.1f} px), gross "
              f"{s.gross_rate:.2%} (swaps {s.swap_rate:.2%}), gross at {np.round(s.gross_px).tolist()} px "
              f"(10/50/90 %), runs {s.gross_run_frames:.1f} frames, misses body {s.body_miss_rate:.1%} face "
              f"{s.face_miss_rate:.1%}, confidence right {s.confidence_right[0]:.2f} +- {s.confidence_right[1]:.2f}")
    if fit:
        target = measure_detections(demo.keypoints("P2"), cams, fps=demo.FPS)
        errors, sim = fit_detector(target, cams, fps=demo.FPS)
        print(f"   fitted on P2 (simulated on the 4 cameras, measured back: jitter {sim.jitter_px:.2f}, offsets "
              f"{sim.offset_px:.2f}, gross {sim.gross_rate:.2%}, misses {sim.body_miss_rate:.1%} / "
              f"{sim.face_miss_rate:.1%}):")
        print(f"   pixel_sigma {errors.pixel_sigma:.2f}, bias_sigma {errors.bias_sigma:.2f}, outlier_rate "
              f"{errors.outlier_rate:.4f}, swap_rate {errors.swap_rate:.4f}, miss_rate {errors.miss_rate:.4f}, "
              f"face_miss_rate {errors.face_miss_rate:.3f}")
        d = DetectorErrors()
        print(f"   the defaults: pixel_sigma {d.pixel_sigma}, bias_sigma {d.bias_sigma}, outlier_rate "
              f"{d.outlier_rate}, swap_rate {d.swap_rate}, miss_rate {d.miss_rate}, face_miss_rate {d.face_miss_rate}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-synthetic", action="store_true", help="skip part 3 (the synthetic lab, ~1 min)")
    ap.add_argument("--skip-fit", action="store_true", help="skip the detector fit of part 4")
    args = ap.parse_args(argv)
    distortion_reading()
    real_targets()
    if not args.skip_synthetic:
        synthetic_targets()
    detector_figures(fit=not args.skip_fit)
    return 0


if __name__ == "__main__":
    sys.exit(main())
