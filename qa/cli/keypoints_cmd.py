"""sportspose keypoints import: OpenPose or COCO-results JSON -> keypoints2d.npz."""
import argparse
from collections.abc import Iterable
from typing import TYPE_CHECKING

from sportspose.protocols.errors import InputError
from sportspose.protocols.files import check_output_dir
from sportspose.protocols.session import MAX_FPS
from sportspose.qa.cli.options import number, option

if TYPE_CHECKING:
    from sportspose.pipeline.detection.import_2d import Layout
    from sportspose.qa.cli.options import Subparsers

_FORMATS = ("openpose", "coco")


def add_parser(subparsers: "Subparsers") -> None:
    p = subparsers.add_parser(
        "keypoints", help="import 2D keypoints of other tools into keypoints2d.npz",
        description="2D keypoint files of other tools, mapped to COCO-17 and written as keypoints2d.npz "
                    "(FORMATS.md): x, y in distorted image pixels, confidence in [0, 1], NaN where "
                    "nothing was detected.")
    actions = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    imp = actions.add_parser(
        "import", help="OpenPose JSON folders or COCO keypoint-results JSON, one per camera",
        description="Import one input per camera, given as CAMERA=PATH (camera names as in "
                    "calibration.toml). OpenPose: PATH is a --write_json folder of per-frame "
                    "*_keypoints.json files (frames in file-name order). COCO: PATH is a results file "
                    "(a list of {image_id, keypoints, score}); frame i is image FIRST_IMAGE_ID + i. "
                    "Where a frame holds several people, the most confident one is kept, or with "
                    "--person N the N-th of each file (JSON associated across cameras, as Pose2Sim's).")
    imp.add_argument("inputs", nargs="+", metavar="CAMERA=PATH", help="one per camera, in the order wanted")
    imp.add_argument("--from", dest="fmt", choices=_FORMATS, required=True, help="input format")
    option(imp, "--layout", choices=("BODY_25", "BODY_25B", "COCO", "COCO-17"), default=None,
                help="keypoint layout of the model (default: inferred, or COCO-17)",
                doc="keypoint layout of the model (OpenPose: needed for 25-point files, inferred "
                 "for 18 and 17; COCO results: default COCO-17)")
    option(imp, "--person", type=number(lo=0, integer=True), default=None, metavar="N",
                help="OpenPose: keep the N-th person of each file (default: most confident)",
                doc="OpenPose: keep the N-th person (0-based) of each file's 'people', for JSON "
                 "associated across cameras (default: the most confident person)")
    option(imp, "--people", choices=("best", "all"), default="best",
           help="'all' also keeps every person of each file as the key 'people'",
           doc="'all': also write every person of each file (OpenPose and COCO results) as keypoints2d.npz's "
               "optional key 'people', shape (frames, cams, max_people, 17, 3), NaN-padded, for "
               "`reconstruct --person` to associate across views; 'keypoints' stays the chosen person")
    imp.add_argument("--first-image-id", type=number(lo=0, integer=True), default=0, metavar="N",
                     help="COCO results: image id of frame 0 (default 0)")
    imp.add_argument("--fps", type=number(lo=0, lo_open=True, hi=MAX_FPS, unit="Hz"), default=None, metavar="HZ",
                     help="frame rate stored in the file, Hz (optional; the session's fps governs)")
    imp.add_argument("--out", required=True, metavar="FILE", help="keypoints2d.npz to write")
    p.set_defaults(func=run)


def _pairs(inputs: Iterable[str]) -> dict[str, str]:
    pairs: dict[str, str] = {}
    for item in inputs:
        cam, sep, path = item.partition("=")
        if not sep or not cam or not path:
            raise InputError(f"input {item!r} is not CAMERA=PATH")
        if cam in pairs:
            raise InputError(f"camera {cam!r} is given twice")
        pairs[cam] = path
    return pairs


def run(args: argparse.Namespace) -> int:
    from sportspose.pipeline.detection.import_2d import (load_coco_results, load_coco_results_people,
                                                         load_openpose, load_openpose_people)
    from sportspose.pipeline.io.arrays import save_keypoints2d

    pairs = _pairs(args.inputs)
    check_output_dir(args.out, pairs.values())
    keep_all = getattr(args, "people", "best") == "all"
    if keep_all and args.person is not None:
        raise InputError("--person and --people all exclude each other (all keeps every person)")
    people = None
    if args.fmt == "openpose":
        if keep_all:
            keypoints, people, cameras = load_openpose_people(pairs, layout=args.layout)
        else:
            keypoints, cameras = load_openpose(pairs, layout=args.layout, person=args.person)
    else:
        if args.person is not None:
            raise InputError("--person applies to OpenPose JSON only")
        coco_layout: Layout = args.layout or "COCO-17"
        if keep_all:
            keypoints, people, cameras = load_coco_results_people(pairs, layout=coco_layout,
                                                                  first_image_id=args.first_image_id)
        else:
            keypoints, cameras = load_coco_results(pairs, layout=coco_layout, first_image_id=args.first_image_id)
    save_keypoints2d(args.out, keypoints, cameras, fps=args.fps, people=people)
    n_frames, n_cams = keypoints.shape[:2]
    extra = f", every person kept (up to {people.shape[2]} per view)" if people is not None else ""
    print(f"wrote {args.out}: {n_frames} frames x {n_cams} cameras ({', '.join(cameras)}) x 17 joints{extra}")
    return 0
