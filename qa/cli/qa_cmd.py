"""``sportspose qa SESSION --out DIR``: validate markerless results against markers (paper Sec. 5)."""
import argparse
import sys
import warnings
from typing import TYPE_CHECKING, TextIO

from sportspose.qa.cli.options import add_settings, number, option, settings_from_args

if TYPE_CHECKING:  # the QA core loads only when the command runs
    from sportspose.qa.cli.options import Subparsers
    from sportspose.qa.validation.thresholds import Thresholds
    from sportspose.qa.validation.workbench import QAResult


def add_parser(subparsers: "Subparsers") -> argparse.ArgumentParser:
    from sportspose.qa.validation.thresholds import Thresholds

    p = subparsers.add_parser(
        "qa", help="validate markerless 3D joints against a marker-based system (Table 2, report.html)",
        description="Section 5 of the SportsPose paper for one session: read the C3D markers of every "
                    "calibration and evaluation trial (mm, gaps as NaN), synchronise them with the "
                    "markerless joints (marker_frame_offset, same rate), fit the joint-protocol weights "
                    "(three markers to each joint) over all calibration trials, map the evaluation markers to "
                    "reference joints and score them (mean error, hip-aligned MPJPE, PA-MPJPE). "
                    "Trials without poses3d are reconstructed from keypoints2d first (into DIR/poses3d). "
                    "Writes per_activity.csv, per_joint.csv, protocol_fit.csv and report.html into DIR "
                    "and prints the Table-2 layout; where trials have keypoints2d, also the rig check and camera "
                    "ablation of 'sportspose check-cameras' (judged against the markers) as files and a report "
                    "section. The verdict is PASS, FAIL (a threshold exceeded) or "
                    "INCOMPLETE (a trial, joint or activity could not be scored; each is named in a warning). "
                    "The session folder is never modified; DIR may not be or hold its files.")
    p.add_argument("session", metavar="SESSION", help="session folder or its session.toml")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    option(p, "--trial", action="append", metavar="NAME",
           help="score only this evaluation trial (repeatable; default: all)",
           doc="score only this evaluation trial (repeatable; default: all). "
               "Calibration trials are always all used for the fit")
    option(p, "--resample", action="store_true",
           help="resample markers to the session fps when the C3D rate differs",
           doc="resample markers to the session fps (linear) when the C3D rate differs; "
               "default: a rate mismatch is an error")
    p.add_argument("--keep-prefix", action="store_true",
                   help="keep subject prefixes of C3D labels ('Derrick:LASI'); default: strip them")
    option(p, "--keypoints", metavar="DIR", help="read DIR/<trial>/keypoints2d.npz (detect's output) instead",
           doc="read DIR/<trial>/keypoints2d.npz (the output of 'sportspose detect') in place of the "
               "session's keypoints2d")
    p.add_argument("--poses3d-dir", metavar="DIR",
                   help="where reconstructions of trials without poses3d go (default: OUT/poses3d)")
    p.add_argument("--max-lag", type=number(lo=1, hi=100_000, integer=True), default=10, metavar="FRAMES",
                   help="search range of the sync cross-correlation check, frames (default: 10)")
    add_settings(p, Thresholds)
    option(p, "--no-camera-check", action="store_true", help="skip the rig check and camera ablation",
           doc="skip the rig check and camera ablation on trials with keypoints2d (default: run them; "
               "camera_check.csv, camera_check_joints.csv, camera_ablation.csv/.png and a report section)")
    option(p, "--fail-exit-code", action="store_true", help="exit 1 when the verdict is FAIL or INCOMPLETE",
           doc="exit with status 1 when the verdict is FAIL or INCOMPLETE (default: 0 whenever QA ran)")
    p.set_defaults(func=run)
    return p


def thresholds_from_args(args: argparse.Namespace) -> "Thresholds":
    """Thresholds from parsed options."""
    from sportspose.qa.validation.thresholds import Thresholds

    return settings_from_args(Thresholds, args)


def print_result(result: "QAResult", *, stream: TextIO | None = None) -> None:
    """Table 2, the verdict, findings and where the files are."""
    stream = stream or sys.stdout
    print(result.table2, file=stream)
    print(f"\n{result.verdict.line()}", file=stream)
    from sportspose.qa.validation.coverage import warning_line

    for warning in result.verdict.not_scored:
        print(warning_line(warning), file=stream)
    for note in result.warnings:
        print(f"note: {note}", file=stream)
    for part in result.skipped:
        print(f"note: skipped: {part}", file=stream)
    check = result.camera_check
    if check is not None:
        print(f"cameras held out in turn: {check.flag_line()} (camera_check.csv, camera_ablation.csv)", file=stream)
        print(f"rig check: {check.verdict}", file=stream)
    elif result.camera_check_skipped and not result.skipped:
        print(f"note: camera check not run: {result.camera_check_skipped}", file=stream)
    print(f"report: {result.files['report']}", file=stream)


def run(args: argparse.Namespace) -> int:
    from sportspose.qa.cli.keypoints_dir import session_from_args
    from sportspose.qa.validation.workbench import SyncWarning, run_qa

    thresholds = thresholds_from_args(args)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SyncWarning)  # printed below as notes
        result = run_qa(session_from_args(args, "qa"), args.out, thresholds=thresholds, progress=True, trials=args.trial,
                        resample_markers=args.resample, strip_prefix=not args.keep_prefix,
                        poses3d_dir=args.poses3d_dir, max_lag=args.max_lag,
                        camera_check=not args.no_camera_check)
    print_result(result)
    return 1 if (args.fail_exit_code and not result.verdict.passed) else 0
