"""``sportspose calibration refine SESSION --out FILE``: the extrinsics refined from the people in view."""
import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from sportspose.qa.cli.options import number

if TYPE_CHECKING:
    from sportspose.qa.cli.options import Subparsers


def add_parser(sub: "Subparsers") -> None:
    """Register ``refine`` under ``sportspose calibration``."""
    r = sub.add_parser(
        "refine", help="refine the extrinsics from the trials' 2D keypoints (bundle adjustment)",
        description="Refine the cameras' extrinsics from the people in view: a bundle adjustment of the cameras "
                    "and every joint of every frame over the trials' keypoints2d, each trial's residuals scaled by "
                    "its own detector noise under a robust (Cauchy) loss, starting from the calibration and the "
                    "trials' reconstruction. The result is aligned to the original camera centres by a similarity, "
                    "so that the world frame and scale stay the original's. Writes FILE (calibration.toml) and "
                    "<FILE stem>_refine.csv: per camera the rotation and centre change and the held-out error "
                    "before and after, on the trials not refined on (all of them where every trial was). The "
                    "session folder is not modified. --intrinsics free warns where the keypoints cannot pin "
                    "the lens; --prior DEG MM is the SD of each camera's turn (deg) and centre move (mm) from "
                    "the calibration, holding what the keypoints cannot pin (turning against sideways travel). "
                    "See docs/calibration_refine.md.")
    r.add_argument("session", metavar="SESSION", help="session folder or its session.toml")
    r.add_argument("--out", required=True, type=Path, metavar="FILE", help="refined calibration.toml to write")
    r.add_argument("--trial", action="append", metavar="NAME",
                   help="refine on this trial (repeatable; default all); others judge")
    r.add_argument("--keypoints", metavar="DIR",
                   help="read detect's DIR/<trial>/keypoints2d.npz instead")
    r.add_argument("--intrinsics", choices=("held", "free"), default="held",
                   help="free: also focal lengths, principal point, k1, k2 (default held)")
    r.add_argument("--max-move", type=number(lo=0, lo_open=True, hi=1e6), nargs=2, default=(0.3, 5.0),
                   metavar=("M", "DEG"),
                   help="stop if a camera would move over M metres or turn over DEG (default 0.3 5)")
    r.add_argument("--prior", type=number(lo=0, hi=1e6), nargs=2, default=(0.25, 10.0), metavar=("DEG", "MM"),
                   help="pose prior: SD of each camera's turn and move (default 0.25 10; 0 0: none)")
    r.add_argument("--force", action="store_true", help="write the result even beyond --max-move")
    r.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from sportspose.protocols.errors import InputError
    from sportspose.protocols.files import check_output_dir
    from sportspose.qa.cli.keypoints_dir import session_from_args
    from sportspose.qa.validation.calibration_refine import refine_csv_path, refine_session

    if not args.out.name.endswith(".toml"):
        raise InputError(f"--out is {args.out} but calibration files are written as .toml")
    session = session_from_args(args, "calibration refine")
    for path in (args.out, refine_csv_path(args.out)):
        check_output_dir(path, session.inputs, what="--out")
    if (args.prior[0] == 0) != (args.prior[1] == 0):
        raise InputError(f"--prior is {args.prior[0]:g} {args.prior[1]:g} but expected both SDs positive, or 0 0 "
                         "for no prior")
    prior = None if args.prior[0] == 0 else (args.prior[0], args.prior[1])
    outcome = refine_session(session, args.out, trials=args.trial, intrinsics=args.intrinsics,
                             max_move_mm=args.max_move[0] * 1000.0, max_move_deg=args.max_move[1], force=args.force,
                             prior=prior)
    ref = outcome.refinement
    for line in ref.warnings:
        print(f"warning: {line}")
    sim = ref.alignment
    print(f"refined on {', '.join(ref.trials)}: {ref.n_points} joint-frames, {ref.n_observations} detections; "
          f"median reprojection {ref.median_before_px:.1f} -> {ref.median_after_px:.1f} px "
          f"({ref.info.n_iterations} iterations)")
    print(f"alignment to the original camera centres absorbed: scale {sim.scale:.5f}, rotation "
          f"{sim.angle_deg:.3f} deg, translation {np.linalg.norm(sim.translation):.1f} mm")
    where = "in-sample, on the trials refined on" if outcome.in_sample else f"on {', '.join(outcome.judged_on)}"
    print(f"{'camera':10s} {'turn deg':>9s} {'moved mm':>9s} {'held-out px before -> after':>28s}  ({where})")
    for r in outcome.table.itertuples(index=False):
        print(f"{r.camera:10s} {r.rotation_change_deg:9.2f} {r.centre_change_mm:9.1f} "
              f"{r.heldout_before_px:13.1f} -> {r.heldout_after_px:<10.1f}")
    for note in outcome.notes:
        print(f"note: {note}")
    print(f"wrote {args.out} and {refine_csv_path(args.out)}")
    return 0
