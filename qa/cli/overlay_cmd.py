"""``sportspose overlay SESSION --poses DIR --out DIR``: the detections and the reprojected 3D drawn on the videos."""
import argparse
import sys
from typing import TYPE_CHECKING

from sportspose.qa.cli.options import option

if TYPE_CHECKING:
    from sportspose.qa.cli.options import Subparsers


def add_parser(subparsers: "Subparsers") -> None:
    p = subparsers.add_parser(
        "overlay", help="draw the detections, the reprojected reconstruction and its residuals on every video",
        description="For every trial with a reconstruction (DIR/<trial>/poses3d.npz of --poses) and every camera: "
                    "OUT/<trial>/<camera>.mp4 with the frame count, size and rate of the camera's video (the "
                    "trial's videos folder), or, without one, on a grey canvas of the calibration's image size at "
                    "the session's fps. Drawn: the 2D detections coloured by confidence, the reconstruction "
                    "projected through the calibration as a COCO skeleton, each joint's residual as a line from "
                    "detection to reprojection coloured by its length (< 5, 5-15, > 15 px), the marker-derived "
                    "joint centres of the protocol fitted on the calibration trials (where the session has "
                    "markers), the frame number, the time and a legend. A camera's frame offset "
                    "(camera_frame_offsets, [metadata] frame_offsets) re-times the 3D onto its frames. H.264 "
                    "(avc1) where OpenCV's FFmpeg can encode it, else mp4v; the codec is printed. A camera that "
                    "cannot be drawn is named and the others are written (exit status 2). The session folder is "
                    "not modified.")
    p.add_argument("session", metavar="SESSION", help="session folder or its session.toml")
    option(p, "--poses", required=True, metavar="DIR", help="read DIR/<trial>/poses3d.npz (reconstruct's output)",
           doc="the reconstructions to draw: DIR/<trial>/poses3d.npz, the output of 'sportspose reconstruct'; a "
               "trial without one there falls back to the session's own poses3d")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    p.add_argument("--trial", action="append", metavar="NAME",
                   help="only this trial (repeatable; default: every trial with a reconstruction)")
    p.add_argument("--camera", action="append", metavar="NAME",
                   help="only this camera (repeatable; default: every camera of the calibration)")
    option(p, "--frames", metavar="A:B", help="only video frames A to B-1 (100: and :50 too; default: all)",
           doc="only video frames A to B-1 of each camera; either side may be left empty (100: from frame 100 "
               "to the end, :50 the first 50). A range outside the recording is refused, naming its frame count")
    option(p, "--format", choices=("mp4", "png"), default="mp4", help="mp4 video or lossless PNG frames (default mp4)",
           doc="mp4: OUT/<trial>/<camera>.mp4, H.264 (avc1) where OpenCV's FFmpeg encodes it, else mp4v (named "
               "on stdout); png: OUT/<trial>/<camera>/frame_NNNNNN.png, one lossless image per frame")
    option(p, "--keypoints", metavar="DIR", help="read DIR/<trial>/keypoints2d.npz (detect's output) instead",
           doc="read DIR/<trial>/keypoints2d.npz (the output of 'sportspose detect') in place of the "
               "session's keypoints2d")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from sportspose.protocols.files import check_output_dir
    from sportspose.qa.cli.keypoints_dir import session_from_args
    from sportspose.qa.validation.overlays import parse_frames, write_overlays

    frames = parse_frames(args.frames)
    session = session_from_args(args, "overlay")
    out = check_output_dir(Path(args.out), session.inputs)
    check_output_dir(out, [args.poses], what="--out")
    result = write_overlays(session, Path(args.poses), out, trials=args.trial, cameras=args.camera, frames=frames,
                            fmt=args.format, progress=not args.no_progress)
    for note in result.notes:
        print(f"sportspose overlay: note: {note}", file=sys.stderr)
    for (trial, camera), path in result.files.items():
        print(f"{trial} {camera}: {path}")
    if result.files:
        what = "PNG frames" if args.format == "png" else f"codec {result.codec}"
        print(f"{len(result.files)} overlays written, {what}")
    for error in result.errors:
        print(f"sportspose overlay: error: {error}", file=sys.stderr)
    return 2 if result.errors else 0
