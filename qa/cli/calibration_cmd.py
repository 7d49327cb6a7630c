"""``sportspose calibration convert IN OUT``: other calibration files into calibration.toml."""
import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sportspose.protocols.errors import InputError
from sportspose.protocols.files import check_output_dir
from sportspose.qa.cli.options import number, option

if TYPE_CHECKING:
    from sportspose.qa.cli.options import Subparsers


def add_parser(subparsers: "Subparsers") -> None:
    p = subparsers.add_parser(
        "calibration", help="calibration file tools (convert Qualisys .qca.txt, calib.pkl, OpenCV YAML, caliscope)",
        description="Calibration file tools.")
    sub = p.add_subparsers(dest="action", metavar="ACTION")
    c = sub.add_parser(
        "convert", help="convert a calibration into calibration.toml",
        description="Read IN (Qualisys QTM .qca.txt, SportsPose calib.pkl, OpenCV YAML/XML, caliscope "
                    "camera_array.toml or calibration.toml) and write OUT as calibration.toml (translations in "
                    "metres). QTM files are read in Pose2Sim's convention (see --distortion-divisor).")
    c.add_argument("input", type=Path, metavar="IN", help="calibration file to read")
    c.add_argument("output", type=Path, metavar="OUT", help="calibration.toml to write")
    c.add_argument("--from", dest="format", choices=("auto", "toml", "caliscope", "qca", "pkl", "yaml"), default="auto",
                   help="input format (default: from the file name)")
    option(c, "--units", choices=("auto", "m", "mm"), default="auto",
           help="translation unit of calib.pkl / YAML (default: from the values)",
           doc="translation unit of calib.pkl / YAML (default auto: metres when every |T| < 100)")
    c.add_argument("--subpixel", type=number(lo=0, lo_open=True, hi=1e6), default=64.0,
                   help="QTM sub-pixel units per pixel (default 64)")
    option(c, "--distortion-divisor", type=number(lo=0, lo_open=True, hi=1e6), default=1.0, metavar="D",
           help="QTM: divide the distortion coefficients by D",
           doc="QTM: divide the distortion coefficients by D (default 1: as written; 64 reproduces "
               "Pose2Sim's conversion)")
    option(c, "--view-rotation", choices=("apply", "ignore"), default="apply",
           help="cameras of the upright video (apply) or the recorded frames",
           doc="QTM viewrotation / calib.pkl numtimesrot90clockwise: cameras of the upright (turned) "
               "video (apply, default) or of the recorded frames (ignore)")
    c.add_argument("--image-size", type=number(lo=1, hi=100_000, unit="px"), nargs=2, default=(1920.0, 1200.0),
                   metavar=("W", "H"),
                   help="image size for calib.pkl files without one, px (default 1920 1200)")
    c.set_defaults(func=run)
    from sportspose.qa.cli import calibration_compare_cmd, calibration_refine_cmd

    calibration_compare_cmd.add_parser(sub)
    calibration_refine_cmd.add_parser(sub)
    p.set_defaults(func=_no_action, parser=p)


def _no_action(args: argparse.Namespace) -> int:
    args.parser.print_help()
    return 2


def run(args: argparse.Namespace) -> int:
    from sportspose.pipeline.camera.importers import calibration_format, load_calibration

    if not args.output.name.endswith(".toml"):
        raise InputError(f"OUT is {args.output} but calibration files are written as .toml")
    check_output_dir(args.output, [args.input], what="OUT")
    options: dict[str, Any] = {}
    if not args.input.exists():
        raise InputError(f"calibration file not found: {args.input}")
    fmt = calibration_format(args.input) if args.format == "auto" else args.format
    if fmt == "qca":
        options = {"subpixel": args.subpixel, "distortion_divisor": args.distortion_divisor,
                   "view_rotation": args.view_rotation}
    elif fmt == "pkl":
        options = {"units": args.units, "image_size": tuple(args.image_size), "view_rotation": args.view_rotation}
    elif fmt == "yaml":
        options = {"units": args.units}
    group = load_calibration(args.input, format=fmt, **options)
    group.to_toml(args.output)
    print(f"wrote {args.output}: {len(group)} cameras ({', '.join(group.names)})")
    for key, what in (("ignored_cameras", "left out (ignore = true)"),
                      ("cameras_without_extrinsics", "have no rotation or translation: they sit at the world origin")):
        if group.metadata.get(key):
            print(f"note: cameras {', '.join(group.metadata[key])} {what}")
    # A lens that folds back inside its image (or a wrong convention, e.g. QTM's distortion divisor) has no ray there.
    from sportspose.pipeline.calibration.views import fold_warning, lens_fold

    for cam in group:
        line = fold_warning(cam.name, lens_fold(cam), None)
        if line:
            print(f"warning: {line}")
    return 0
