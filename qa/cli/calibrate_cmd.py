"""``sportspose calibrate``: calibrate the rig from board videos or image folders (ArUco, ChArUco, chessboard).

The options are :class:`~sportspose.pipeline.calibration.params.CalibrationParams`'
fields (``pipeline/calibration/params.py``), with its defaults; ``--board``, ``--intrinsics`` and ``--out`` are the files.
"""
import argparse
from dataclasses import fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sportspose.pipeline.calibration.params import (
    DISTORTION_MODELS,
    INTRINSICS,
    LOSSES,
    REFINEMENTS,
    SOLVERS,
    SYNC_MODES,
    VIEW_METHODS,
    WORLD_FRAMES,
    CalibrationParams,
)
from sportspose.protocols.board import default_board, load_board
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import check_output_dir
from sportspose.qa.cli.options import number

if TYPE_CHECKING:
    from sportspose.qa.cli.options import Subparsers

_D = CalibrationParams()

# CalibrationParams field -> (option, argparse keywords, help). Choices and defaults come from the params.
_OPTIONS: dict[str, tuple[str, dict[str, Any], str]] = {
    "every": ("--every", dict(type=number(lo=1, hi=100_000, integer=True), metavar="K"), "detect the board in every K-th frame"),
    "views": ("--views", dict(choices=VIEW_METHODS),
              "'cover': keep the frames that cover each camera's image and board poses, up to --max-views; "
              "'all': every frame with a usable view"),
    "max_views": ("--max-views", dict(type=number(lo=2, hi=100_000, integer=True), metavar="N"), "most frames kept by --views cover"),
    "world": ("--world", dict(choices=WORLD_FRAMES),
              "world frame: the reference camera's frame, or the board lying on the floor in --floor-frame "
              "(Z up, floor z = 0)"),
    "reference_camera": ("--reference-camera", dict(metavar="NAME"),
                         "camera fixed as the world for --world camera (default: the first INPUT)"),
    "floor_frame": ("--floor-frame", dict(type=number(lo=0, integer=True), metavar="I"),
                    "for --world floor: index of the frame (after --every) in which the board lies on the floor"),
    "distortion_model": ("--distortion", dict(choices=tuple(DISTORTION_MODELS)),
                         "lens model of intrinsics from the views: OpenCV's 5 coefficients (k3 held at 0 for a "
                         "camera whose lens it folds back inside the image, when its corners fit as well), "
                         "4 (k3 = 0), 'rational' (8) or 'fisheye' (cv2.fisheye, 4)"),
    "intrinsics": ("--intrinsics-mode", dict(choices=INTRINSICS),
                   "refine the intrinsics estimated from the views in the bundle adjustment, or keep Zhang's"),
    "loss": ("--loss", dict(choices=LOSSES), "robust loss of the bundle adjustment"),
    "loss_scale_px": ("--loss-scale", dict(type=number(lo=0, lo_open=True, hi=1e4, unit="px"), metavar="PX"), "robust loss scale, px"),
    "solver": ("--solver", dict(choices=SOLVERS), "bundle adjustment solver"),
    "max_iterations": ("--max-iterations", dict(type=number(lo=1, hi=10_000, integer=True), metavar="N"), "iterations per bundle adjustment"),
    "min_views": ("--min-views", dict(type=number(lo=3, hi=100_000, integer=True), metavar="N"), "usable board views needed per camera for intrinsics (default: as many as the lens model "
                  "and the corners per view need, 3 for a 4 x 7 chessboard; k3 is left out below what it needs)"),
    "min_corners": ("--min-corners", dict(type=number(lo=4, hi=100_000, integer=True), metavar="N"),
                    "corners a view needs to count (default: the board's; 6 for ChArUco, 2 markers for ArUco, "
                    "all for a chessboard)"),
    "reject_view_factor": ("--reject-view-factor", dict(type=number(lo=1, lo_open=True, hi=1e3), metavar="F"),
                           "drop a camera's view whose RMS error after the first adjustment exceeds F times the "
                           "median view's (and 1 px)"),
    "outlier_px": ("--outlier-px", dict(type=number(lo=0, lo_open=True, hi=1e4, unit="px"), metavar="PX"),
                   "drop corners whose residual exceeds this (px) after adjusting, then adjust again "
                   "(default: keep all)"),
    "sync": ("--sync", dict(choices=SYNC_MODES),
             "frame offsets between cameras: 'auto' shifts a camera whose corners fit the others' board poses "
             "clearly better a frame or two on (and says so), 'check' only warns, 'none' trusts the frame index"),
    "max_frame_offset": ("--max-frame-offset", dict(type=number(lo=1, hi=100, integer=True), metavar="N"), "largest frame offset --sync tries"),
    "corner_refinement": ("--corner-refinement", dict(choices=tuple(REFINEMENTS)),
                          "ArUco boards: marker corner refinement ('edges': lines fitted to the marker sides)"),
}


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
    p.add_argument("--intrinsics", dest="intrinsics_files", type=Path, action="append", default=None, metavar="FILE",
                   help="take K and distortion from this calibration (calibration.toml, or any file "
                        "`calibration convert` reads) and keep them fixed; cameras matched by name; repeatable")
    for name, (flag, kw, text) in _OPTIONS.items():
        default = getattr(_D, name)
        shown = "" if default is None else f" (default {default})"
        p.add_argument(flag, dest=name, default=default, help=text + shown, **kw)
    p.add_argument("--scene-points", type=Path, default=None, metavar="FILE",
                   help="extrinsics from known scene points instead of board views (Pose2Sim's 'scene' method): "
                        "a TOML of 3D points in metres and their pixels per camera (docs/scene_points.md); each "
                        "camera posed by solvePnP, then all refined together with the --intrinsics fixed; no INPUT")
    p.add_argument("--no-view-rejection", action="store_true", help="keep every view in the bundle adjustment")
    p.add_argument("--no-report", action="store_true", help="write calibration.toml only")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def params_from_args(args: argparse.Namespace) -> CalibrationParams:
    """CalibrationParams from parsed options (InputError on bad values)."""
    known = {f.name for f in fields(CalibrationParams)}
    values = {k: v for k, v in vars(args).items() if k in known}
    if args.no_view_rejection:
        values["reject_view_factor"] = None
    return CalibrationParams(**values)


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
