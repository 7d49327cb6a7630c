"""``sportspose board``: render the calibration board for printing."""
import argparse
import sys
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sportspose.protocols.board import default_board, load_board
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import atomic_path, check_output_dir
from sportspose.qa.cli.options import number

if TYPE_CHECKING:
    from sportspose.qa.cli.options import Subparsers

# Output suffix -> PIL format. Lossless only (JPEG blurs the marker edges); a PDF page has the
# sheet's size at --dpi, so it prints at 100 % without scaling.
FORMATS = {".png": "PNG", ".tif": "TIFF", ".tiff": "TIFF", ".pdf": "PDF"}
_EPOCH_2020 = 1577836800


def add_parser(subparsers: "Subparsers") -> None:
    p = subparsers.add_parser(
        "board", help="render the calibration board (ArUco, ChArUco or chessboard) as a PNG, TIFF or PDF for printing",
        description="Render BOARD.toml (type aruco, charuco or chessboard; default: the paper's six-marker "
                    "ArUco board, 2 x 3 markers of 200 mm on an 800 x 550 mm sheet) at --dpi pixels per inch, "
                    "in the format of --out's suffix (.png, .tif/.tiff, or .pdf with the page at the sheet's "
                    "size). Print at 100 % scale and measure one marker or square. Sheets are at most 5 m per "
                    "side and images at most 250 Mpx.")
    p.add_argument("--board", type=Path, default=None, help="BOARD.toml (default: the built-in six-marker board)")
    p.add_argument("--out", type=Path, required=True, help="output file: .png, .tif, .tiff or .pdf")
    p.add_argument("--dpi", type=number(lo=10, hi=2400, unit="dpi"), default=300.0,
                   help="print resolution, pixels per inch, 10 to 2400 (default 300)")
    p.add_argument("--no-label", action="store_true", help="leave out the caption in the bottom margin")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from PIL import Image

    from sportspose.pipeline.calibration.board_print import board_print_image

    fmt = FORMATS.get(args.out.suffix.lower())
    if fmt is None:
        raise InputError(f"--out {args.out}: suffix {args.out.suffix or '(none)'!r} is not a lossless print format; "
                         f"use one of {', '.join(FORMATS)}")
    if args.board is not None:
        check_output_dir(args.out, [args.board])
    board = load_board(args.board) if args.board is not None else default_board()
    img = board_print_image(board, dpi=args.dpi, label=not args.no_label)
    options: dict[str, Any] = {"dpi": (args.dpi, args.dpi)}
    if fmt == "PDF":  # fixed dates (SOURCE_DATE_EPOCH, as reproducible builds): a rerun writes the same bytes
        stamp = time.gmtime(int(os.environ.get("SOURCE_DATE_EPOCH", _EPOCH_2020)))
        options = {"resolution": args.dpi, "creationDate": stamp, "modDate": stamp, "title": args.out.name}
    if fmt == "TIFF":
        options["compression"] = "tiff_adobe_deflate"
    with atomic_path(args.out) as tmp:
        Image.fromarray(img).save(tmp, format=fmt, **options)
    h, w = img.shape
    print(f"wrote {args.out}: {w} x {h} px at {args.dpi:g} dpi = {board.size_mm[0]:g} x {board.size_mm[1]:g} mm; "
          f"{board.describe()}")
    if board.half_turn_symmetric:
        print(f"warning: this {board.describe()} looks the same turned by 180 deg (inner corners even x even or odd "
              "x odd): fine for one camera's intrinsics, but a rig cannot be calibrated with it; an asymmetric "
              "board (one odd and one even count, e.g. 9 x 6) or a ChArUco board avoids it", file=sys.stderr)
    return 0
