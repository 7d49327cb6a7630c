"""``sportspose calibrate``: calibrate the rig from board videos or image folders (ArUco, ChArUco, chessboard).

The options are the fields of :class:`~sportspose.pipeline.calibration.params.CalibrationParams`,
built from their settings (range, unit, help, default); ``--board``, ``--intrinsics`` and ``--out`` are the files.
"""
import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from sportspose.pipeline.calibration.params import CalibrationParams
from sportspose.protocols.board import default_board, load_board
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import check_output_dir
from sportspose.qa.cli.options import add_settings, option, settings_from_args

if TYPE_CHECKING:
    from sportspose.qa.cli.options import Subparsers


def add_parser(subparsers: "Subparsers") -> None:
    p = subparsers.add_parser(
        "calibrate", help="calibrate cameras from board recordings (ArUco, ChArUco, chessboard; Zhang + bundle adjustment)",
        description="Each INPUT is one camera: a video file or a folder of images, named by its file or folder "
                    "name without extension; frames are simultaneous by index. Detects the board (BOARD.toml: "
                    "ArUco, ChArUco or chessboard), chooses the views that cover each image, calibrates each "
                    "camera's intrinsics (Zhang) or takes them from --intrinsics, chains the extrinsics through "
                    "shared views and bundle-adjusts everything. One INPUT gives intrinsics only. Writes "
                    "calibration.toml (translations in metres) and a report beside it: <out>_report.csv/.txt "
                    "(reprojection error per camera, px; views; coverage), <out>_cameras.png and "
                    "<out>_coverage.png.")
    p.add_argument("inputs", nargs="*", type=Path, metavar="INPUT", help="video file or image folder, one per camera")
    p.add_argument("--board", type=Path, default=None, help="BOARD.toml (default: the built-in six-marker ArUco board)")
    p.add_argument("--out", type=Path, required=True, help="calibration.toml to write")
    option(p, "--intrinsics", dest="intrinsics_files", type=Path, action="append", default=None, metavar="FILE",
           help="take K and distortion from this calibration, fixed (repeatable)",
           doc="take K and distortion from this calibration (calibration.toml, or any file "
               "`calibration convert` reads) and keep them fixed; cameras matched by name; repeatable")
    add_settings(p, CalibrationParams)
    option(p, "--scene-points", type=Path, default=None, metavar="FILE",
           help="extrinsics from known scene points instead of board views (no INPUT)",
           doc="extrinsics from known scene points instead of board views (Pose2Sim's 'scene' method): "
               "a TOML of 3D points in metres and their pixels per camera (docs/scene_points.md); each "
               "camera posed by solvePnP, then all refined together with the --intrinsics fixed; no INPUT")
    p.add_argument("--no-view-rejection", action="store_true", help="keep every view in the bundle adjustment")
    p.add_argument("--no-report", action="store_true", help="write calibration.toml only")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def params_from_args(args: argparse.Namespace) -> CalibrationParams:
    """CalibrationParams from parsed options (InputError on bad values)."""
    overrides = {"reject_view_factor": None} if args.no_view_rejection else {}
    return settings_from_args(CalibrationParams, args, **overrides)


def run(args: argparse.Namespace) -> int:
    from sportspose.pipeline.calibration.rig import calibrate_files
    from sportspose.qa.validation.calibration_report import report_paths, report_text, write_calibration_report

    params = params_from_args(args)
    if args.out.suffix.lower() != ".toml":
        raise InputError(f"--out is {args.out} but calibration files are written as .toml")
    if args.scene_points is not None:
        return _run_scene(args)
    if not args.inputs:
        raise InputError("calibrate needs INPUT (a board video or image folder per camera), or --scene-points")
    report = report_paths(args.out.with_suffix(""))
    inputs = list(args.inputs) + ([args.board] if args.board is not None else []) + list(args.intrinsics_files or [])
    for out in [args.out] + ([] if args.no_report else list(report.values())):
        check_output_dir(out, inputs)
    board = load_board(args.board) if args.board is not None else default_board()
    observations, result = calibrate_files(args.inputs, board, params=params, intrinsics=args.intrinsics_files,
                                           progress=not args.no_progress)
    result.cameras.to_toml(args.out)
    print(report_text(result, observations), end="")                  # warnings included
    print(f"wrote {args.out}")
    if not args.no_report:
        paths = write_calibration_report(result, args.out.with_suffix(""), board=board, observations=observations)
        print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0 if result.success else 1


def _run_scene(args: argparse.Namespace) -> int:
    """``--scene-points``: poses from known points, intrinsics fixed from ``--intrinsics``."""
    from sportspose.pipeline.calibration.rig import load_intrinsics
    from sportspose.pipeline.calibration.scene import calibrate_scene, load_scene_points, scene_report
    from sportspose.protocols.files import write_text_atomic

    if args.inputs:
        raise InputError("--scene-points takes no INPUT: the poses come from the scene points, the intrinsics "
                         "from --intrinsics")
    if not args.intrinsics_files:
        raise InputError("--scene-points needs --intrinsics FILE: the scene method poses cameras whose K and "
                         "distortion are known (calibrate each camera on a chessboard first)")
    report = args.out.with_name(args.out.stem + "_report.txt")
    for out in (args.out, report):
        check_output_dir(out, [args.scene_points, *args.intrinsics_files])
    scene = load_scene_points(args.scene_points)
    group, _ = load_intrinsics(args.intrinsics_files)
    result = calibrate_scene(scene, group)
    result.cameras.to_toml(args.out)
    text = scene_report(result)
    print(text, end="")
    write_text_atomic(report, text)
    print(f"wrote {args.out}, {report}")
    return 0
