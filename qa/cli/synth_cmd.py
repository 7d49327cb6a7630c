"""``sportspose synth OUT``: write a synthetic session folder with its ground truth."""
import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from sportspose.protocols.activities import ACTIVITIES, CALIBRATION_ACTIVITIES
from sportspose.qa.cli.options import number, option

if TYPE_CHECKING:
    from sportspose.qa.synth import DetectorErrors

MIN_CAMERAS, MAX_CAMERAS = 4, 16


def add_parser(subparsers: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    p = subparsers.add_parser(
        "synth", help="write a synthetic session (rig, subject, markers, 2D detections) with ground truth",
        description="Simulate the paper's lab: 7 cameras (1920x1200, lens distortion; --cameras N for 4 to 16) "
                    "around a 2 x 2 m volume, "
                    "a subject doing calibration trials (static, range of motion) and the sports at 90 Hz, "
                    "markers (C3D, soft-tissue noise, gaps) and 2D detections with the errors measured on real "
                    "OpenPose detections (noise, occlusion, left/right swaps, outliers, misses; --detector harsh "
                    "for the former, harsher profile). Writes OUT/session.toml, "
                    "calibration.toml, markerset.toml, trials/<trial>/{keypoints2d.npz,markers.c3d} and "
                    "ground_truth.npz.")
    p.add_argument("out", metavar="OUT", type=Path, help="session folder to create (must be empty or absent)")
    p.add_argument("--seed", type=number(lo=0, hi=2**63 - 1, integer=True), default=0, help="random seed; the same seed writes the same session "
                                                       "(default: 0)")
    option(p, "--frames", type=number(lo=10, hi=1_000_000, integer=True), default=None, metavar="N",
           help="markerless frames per trial at 90 Hz (default: each activity's)",
           doc="markerless frames per trial at 90 Hz (default: each activity's natural length, "
               "about 2-3 s; range of motion 10 s)")
    p.add_argument("--reps", type=number(lo=1, hi=100, integer=True), default=1, metavar="N", help="repetitions of each activity (default: 1)")
    option(p, "--cameras", type=number(lo=MIN_CAMERAS, hi=MAX_CAMERAS, integer=True), default=7, metavar="N",
           help="cameras of the rig, 4 to 16 (default: 7, the paper's lab)",
           doc=f"cameras of the rig, {MIN_CAMERAS} to {MAX_CAMERAS} (default: 7, the paper's lab; other counts are "
               "spread around the volume on its pattern, alternately at chest height and on the ceiling)")
    option(p, "--activities", nargs="+", default=list(ACTIVITIES), metavar="ACTIVITY",
           choices=list(ACTIVITIES + CALIBRATION_ACTIVITIES), help="evaluation activities (default: all)",
           doc=f"evaluation activities (default: all of {', '.join(ACTIVITIES)})")
    option(p, "--detector", choices=("real", "harsh"), default="real",
           help="detector error profile: real (default) or harsh",
           doc="detector error profile: 'real' (default: measured on real OpenPose detections) "
               "or 'harsh' (2 px noise, 2% confident swaps, 1% strays "
               "anywhere in the image)")
    option(p, "--no-errors", action="store_true", help="detections with Gaussian pixel noise only",
           doc="detections with Gaussian pixel noise only: no offsets, swaps, outliers, occlusion errors "
               "or misses")
    option(p, "--pixel-sigma", type=number(lo=0, hi=1000, unit="px"), default=None, metavar="PX",
           help="SD of the 2D pixel jitter per axis (default: the profile's)",
           doc="SD of the 2D pixel jitter, px per axis (default: the profile's, 4.8 real / 2.0 harsh "
               "and --no-errors)")
    option(p, "--subject-prefix", default=None, metavar="S",
           help="prefix C3D marker labels as S:LABEL (default: none)",
           doc="prefix C3D marker labels as S:LABEL, as Qualisys and Vicon do (default: none)")
    option(p, "--subjects", type=number(lo=1, hi=999, integer=True), default=None, metavar="N",
           help="write a dataset of N subject sessions and its dataset.toml",
           doc="write a dataset instead: OUT/S01 ... OUT/SNN, one session per subject with its own seed, "
               "body and activities (a subset of --activities), one rig, and OUT/dataset.toml listing "
               "them (for `sportspose batch`)")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty OUT")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from sportspose.qa.synth import DetectorErrors, write_session

    if args.no_errors:
        errors = DetectorErrors.off(**({} if args.pixel_sigma is None else {"pixel_sigma": args.pixel_sigma}))
    else:
        errors = DetectorErrors() if args.detector == "real" else DetectorErrors.harsh()
        if args.pixel_sigma is not None:
            errors = errors.replace(pixel_sigma=args.pixel_sigma)
    if args.subjects is not None:
        return _run_dataset(args, errors)
    path = write_session(args.out, seed=args.seed, activities=tuple(args.activities), reps=args.reps,
                         n_frames=args.frames, errors=errors, subject_prefix=args.subject_prefix, cameras=args.cameras,
                         overwrite=args.overwrite,
                         progress=lambda items: tqdm(items, desc="synth trials", unit="trial", disable=None))
    files = sorted(p for p in path.rglob("*") if p.is_file())
    size = sum(p.stat().st_size for p in files)
    print(f"wrote {path}: {len(files)} files, {size / 1e6:.2f} MB "
          f"(session.toml, calibration.toml, markerset.toml, trials/*/keypoints2d.npz, trials/*/markers.c3d, "
          f"ground_truth.npz)")
    return 0


def _run_dataset(args: argparse.Namespace, errors: "DetectorErrors") -> int:
    from tqdm import tqdm

    from sportspose.qa.synth import write_dataset

    path = write_dataset(args.out, n_subjects=args.subjects, seed=args.seed, activities=tuple(args.activities),
                         reps=args.reps, n_frames=args.frames, errors=errors, subject_prefix=args.subject_prefix,
                         overwrite=args.overwrite, cameras=args.cameras,
                         progress=lambda items: tqdm(items, desc="synth subjects", unit="subject", disable=None))
    files = sorted(p for p in path.parent.rglob("*") if p.is_file())
    size = sum(p.stat().st_size for p in files)
    print(f"wrote {path.parent}: {args.subjects} subject sessions, {len(files)} files, {size / 1e6:.2f} MB "
          f"({path.name} lists them)")
    return 0
