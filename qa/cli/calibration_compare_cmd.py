"""``sportspose calibration compare A B --out DIR``: two calibrations of one rig, side by side and judged.

Registered under ``calibration`` (:mod:`~sportspose.qa.cli.calibration_cmd`);
the numbers are :mod:`sportspose.pipeline.calibration.compare`'s, the files
:mod:`sportspose.qa.validation.calibration_compare`'s.
"""
import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sportspose.protocols.errors import InputError
from sportspose.protocols.files import check_output_dir
from sportspose.qa.cli.options import number, option

if TYPE_CHECKING:
    from sportspose.qa.cli.options import Subparsers


def add_parser(sub: "Subparsers") -> None:
    c = sub.add_parser(
        "compare", help="compare two calibrations of one rig (and judge each on board footage)",
        description="Read calibrations A and B (any format `calibration convert` reads; cameras matched by name, "
                    "or by order when they share none) and write DIR/compare.csv (per camera: focal and "
                    "principal-point differences, the lens difference as a displacement field over the image, "
                    "rotation and centre differences after the similarity that best maps B's world onto A's), "
                    "DIR/compare.txt (the same and the alignment-free relative rotation of every camera pair) "
                    "and DIR/distortion_diff.png. With --board-footage (one video or image folder per camera, "
                    "named as the cameras) and --board, also DIR/board_scores.csv: each calibration judged "
                    "without a reference, by the board's corner-pair distances triangulated back (median error, "
                    "mm) and each camera held out (median error, px), each with its own frame offsets "
                    "([metadata] frame_offsets, else estimated per camera).")
    c.add_argument("a", type=Path, metavar="A", help="first calibration (the reference frame of the comparison)")
    c.add_argument("b", type=Path, metavar="B", help="second calibration")
    c.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder (created)")
    option(c, "--board-footage", type=Path, nargs="+", default=None, metavar="INPUT",
           help="board recordings, one per camera (as `calibrate` takes them)",
           doc="board recordings, one video file or image folder per camera, named as the cameras (as "
               "`calibrate` takes them): each calibration is then judged on them (DIR/board_scores.csv)")
    option(c, "--board-corners", type=Path, default=None, metavar="FILE.npz",
           help="board corners already detected, instead of --board-footage",
           doc="board corners already detected, instead of --board-footage: an .npz with 'points' "
               "(n_cams, n_frames, n_points, 2) px, NaN where unseen, and 'names' (n_cams,) camera names")
    c.add_argument("--board", type=Path, default=None, metavar="BOARD.toml",
                   help="the board in the footage (default: the built-in six-marker ArUco board)")
    c.add_argument("--every", type=number(lo=1, hi=100_000, integer=True), default=1, metavar="K",
                   help="detect the board in every K-th frame of the footage (default 1)")
    c.add_argument("--max-frame-offset", type=number(lo=0, hi=100, integer=True), default=2, metavar="N",
                   help="frame offsets tried per camera where a calibration gives none (default 2)")
    c.add_argument("--no-progress", action="store_true", help="no progress bars")
    c.set_defaults(func=run)


def _load(path: Path) -> Any:
    from sportspose.pipeline.camera.importers import load_calibration

    return load_calibration(path)


def run(args: argparse.Namespace) -> int:
    from sportspose.pipeline.calibration.compare import board_score, compare_calibrations, metadata_offsets
    from sportspose.qa.validation.calibration_compare import summary_text, write_comparison

    footage = list(args.board_footage or [])
    corners = args.board_corners
    if footage and corners is not None:
        raise InputError("give --board-footage or --board-corners, not both")
    if args.board is not None and not footage and corners is None:
        raise InputError("--board is given without --board-footage: the board scores need the footage")
    inputs = [args.a, args.b, *footage] + [p for p in (args.board, corners) if p is not None]
    out = check_output_dir(args.out, inputs)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file; expected a folder")
    a, b = _load(args.a), _load(args.b)
    comparison = compare_calibrations(a, b)
    scores = None
    if footage or corners is not None:
        from sportspose.pipeline.calibration.board_detection import detect_inputs
        from sportspose.protocols.board import default_board, load_board

        board = load_board(args.board) if args.board is not None else default_board()
        if corners is not None:
            points, names = read_corners(corners, board.n_points)
        else:
            obs = detect_inputs(footage, board, every=args.every, progress=not args.no_progress)
            points, names = obs.points, list(obs.names)
        scores = {}
        for label, group in ((args.a.name, a), (args.b.name, b)):
            if label in scores:
                label = f"{label} (B)"
            offsets = metadata_offsets(group)
            if offsets is not None and args.every != 1:
                offsets = {k: v / args.every for k, v in offsets.items()}
            scores[label] = board_score(group, points, names, board, offsets=offsets,
                                        max_offset=args.max_frame_offset)
    out.mkdir(parents=True, exist_ok=True)
    paths = write_comparison(out, comparison, (str(args.a), str(args.b)), scores)
    print(summary_text(comparison, (str(args.a), str(args.b)), scores), end="")
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


def read_corners(path: Path, n_points: int) -> tuple[Any, list[str]]:
    """``points`` (n_cams, n_frames, n_points, 2) and ``names`` of a corners .npz, checked (never unpickled)."""
    import numpy as np

    from sportspose.pipeline.io.npz import TEXT, NpzReader

    with NpzReader(path, "board corners file") as npz:
        shape, _ = npz.header("points")
        if len(shape) != 4 or shape[2:] != (n_points, 2):
            raise InputError(f"{path}: key 'points' has shape {shape} but the board has {n_points} corners: "
                             f"expected (n_cams, n_frames, {n_points}, 2)")
        points = np.asarray(npz.read("points"), dtype=float)
        names = [str(n) for n in npz.read("names", TEXT).ravel()]
    if len(names) != shape[0]:
        raise InputError(f"{path}: key 'names' has {len(names)} names but 'points' has {shape[0]} cameras")
    if np.isinf(points).any() or (np.abs(points[np.isfinite(points)]) > 1e5).any():
        raise InputError(f"{path}: key 'points' holds an infinite value or one beyond 100000 px")
    if len(set(names)) != len(names):
        raise InputError(f"{path}: key 'names' names a camera twice ({', '.join(names)})")
    return points, names
