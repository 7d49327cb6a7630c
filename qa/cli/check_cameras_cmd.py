"""``sportspose check-cameras SESSION --out DIR``: a rig check without markers, and the camera ablation."""
import argparse
import sys
from typing import TYPE_CHECKING

from sportspose.qa.cli.options import add_settings, option
from sportspose.qa.validation.thresholds import RigCheckSettings

if TYPE_CHECKING:
    from sportspose.qa.cli.options import Subparsers


def add_parser(subparsers: "Subparsers") -> None:
    p = subparsers.add_parser(
        "check-cameras", help="hold out each camera in turn: flag a camera whose calibration is off; camera ablation",
        description="For every trial with keypoints2d and every camera: reconstruct the trial from the other "
                    "cameras (the default method), project it into the held-out camera and compare with its own "
                    "detections (confidence >= --min-confidence). A camera whose systematic offset is significant "
                    "(0.001) and more than 1.5 times the trial's own detector noise (where none is measured: twice "
                    "the other cameras' median) is flagged 'outlier' (at least half the rig flagged: the calibration does not "
                    "fit this footage); a camera whose detections fit the others best shifted in time by half a "
                    "frame or more (significant at 0.001) beyond the offsets session.toml / calibration.toml give "
                    "(applied first) is flagged 'out_of_sync' (frame_offset, frame_offset_se: its whole offset). Then, for every number of "
                    "cameras k, the best and worst k-camera rig by held-out error (from the candidates already "
                    "triangulated). Writes DIR/camera_check.csv, camera_check_joints.csv, camera_ablation.csv, "
                    "camera_ablation.png and report.html. The session folder is not modified.")
    p.add_argument("session", metavar="SESSION", help="session folder or its session.toml")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    p.add_argument("--trial", action="append", metavar="NAME",
                   help="check only this trial (repeatable; default: every trial with keypoints2d)")
    option(p, "--keypoints", metavar="DIR", help="read DIR/<trial>/keypoints2d.npz (detect's output) instead",
           doc="read DIR/<trial>/keypoints2d.npz (the output of 'sportspose detect') in place of the "
               "session's keypoints2d")
    add_settings(p, RigCheckSettings)
    p.add_argument("--no-ablation", action="store_true", help="skip the camera ablation")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from sportspose.protocols.files import check_output_dir, check_writable_dir
    from sportspose.qa.cli.keypoints_dir import session_from_args
    from sportspose.qa.validation.camera_check import ALL_TRIALS
    from sportspose.qa.validation.camera_report import check_session_cameras

    session = session_from_args(args, "check-cameras")
    out = check_writable_dir(check_output_dir(Path(args.out), session.protected))
    check, ablation, files = check_session_cameras(session, out, trials=args.trial,
                                                   min_confidence=args.min_confidence,
                                                   ablation=not args.no_ablation, progress=not args.no_progress)
    pooled = check.cameras[check.cameras["trial"] == ALL_TRIALS]
    print(f"{'camera':10s} {'points':>7s} {'median px':>10s} {'p90 px':>8s} {'offset px':>10s} {'frames':>12s}  flag")
    for r in pooled.itertuples(index=False):
        frames = f"{r.frame_offset:+.2f}+-{r.frame_offset_se:.2f}" if r.frame_offset == r.frame_offset else "-"
        trials = check.flagged_trials(r.camera)
        where = f" (in {', '.join(trials)})" if r.flag != "ok" and trials else ""
        print(f"{r.camera:10s} {r.points:7d} {r.median_px:10.1f} {r.p90_px:8.1f} {r.offset_px:10.1f} {frames:>12s}  "
              f"{r.flag}{where}")
    print(check.flag_line())
    if check.out_of_sync:
        print("out of sync: " + ", ".join(check.out_of_sync))
    print(f"verdict: {check.verdict}")
    for note in check.notes:
        print(f"note: {note}")
    if ablation is not None:
        for r in ablation.table.itertuples(index=False):
            print(f"{r.cameras} cameras, {r.which:5s}: {r.rig}  {r.value:.1f} {r.metric}")
    for name, path in files.items():
        print(f"{name}: {path}", file=sys.stderr if name != "report" else sys.stdout)
    return 0
