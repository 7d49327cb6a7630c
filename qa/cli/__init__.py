"""The ``sportspose`` command line.

Each subcommand lives in its own module of this package with two functions:
``add_parser(subparsers)`` (which registers the parser and sets ``func``) and
``run(args) -> int``. Bad input (``InputError``, a missing or unreadable file,
an option out of range) is printed as one line on stderr with exit status 2,
never a traceback. Numeric options are typed with :func:`.options.number`.
"""
import argparse
import importlib
import importlib.util
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from sportspose.pipeline.io.native_stderr import VERBOSE_ENV
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import output_roots
from sportspose.qa.cli.options import OneLineParser, UsageError

_FFMPEG_LOGLEVEL = "OPENCV_FFMPEG_LOGLEVEL"

# Order shown in --help.
COMMANDS = ("demo", "synth", "detect", "keypoints", "reconstruct", "qa", "check-cameras", "overlay", "calibrate",
            "calibration", "board", "stats", "batch")


def _version() -> str:
    """The installed distribution's version (importlib.metadata: no import of the package's modules)."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("sportspose")
    except PackageNotFoundError:        # run from a source tree that was never installed
        return "unknown (not installed)"


def build_parser() -> OneLineParser:
    """The ``sportspose`` parser with every subcommand this installation has."""
    parser = OneLineParser(
        prog="sportspose",
        description="Markerless multi-camera 3D pose pipeline and marker-based validation workbench "
                    "(SportsPose). Lengths in mm unless an option says otherwise.")
    parser.add_argument("--verbose", action="store_true",
                        help="let video and image decoders (FFmpeg, libpng, libjpeg) print their own "
                             "messages on stderr (default: silenced; sportspose's error says what is wrong)")
    parser.add_argument("--version", action="version", version=f"sportspose {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        modname = f"{__name__}.{name.replace('-', '_')}_cmd"
        if importlib.util.find_spec(modname) is None:
            continue
        importlib.import_module(modname).add_parser(sub)
    return parser


def _output_roots(args: argparse.Namespace) -> list[str]:
    """The folders this command may write into: ``--out`` (or an output file's folder), ``--poses3d-dir``.

    Every atomic write of the command is then checked to land inside one of
    them (:func:`sportspose.protocols.files.output_roots`), links resolved.
    """
    roots = []
    for attr in ("out", "output", "poses3d_dir"):
        value = getattr(args, attr, None)
        if value is None:
            continue
        path = Path(value)
        is_file = not path.is_dir() and (path.suffix != "" or attr == "output" or path.is_file())
        roots.append(str(path.parent if is_file else path))
    return roots


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command line (``sys.argv[1:]`` by default); the exit status: 0, 1 (a failed check), 2 or 130."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError:
        return 2
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2
    # FFmpeg's level is read by OpenCV when it opens its first video (FFmpeg logs from its own
    # threads too); the variables are set for this command only and then put back.
    saved = {k: os.environ.get(k) for k in (VERBOSE_ENV, _FFMPEG_LOGLEVEL)}
    if args.verbose:
        os.environ[VERBOSE_ENV] = "1"
    elif saved[_FFMPEG_LOGLEVEL] is None:
        os.environ[_FFMPEG_LOGLEVEL] = "-8"     # AV_LOG_QUIET
    try:
        with output_roots(*_output_roots(args)):
            return int(args.func(args) or 0)
    except InputError as exc:
        print(f"sportspose {args.command}: error: {exc}", file=sys.stderr)
    except FileNotFoundError as exc:
        print(f"sportspose {args.command}: error: file or folder not found: {exc.filename or exc}", file=sys.stderr)
    except OSError as exc:  # permissions, a full disk, a file where a folder should be ...
        where = f": {exc.filename}" if exc.filename else ""
        print(f"sportspose {args.command}: error: {exc.strerror or exc}{where}", file=sys.stderr)
    except MemoryError:
        print(f"sportspose {args.command}: error: out of memory (an input larger than this machine can hold)",
              file=sys.stderr)
    except KeyboardInterrupt:
        print(f"sportspose {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
    return 2


if __name__ == "__main__":
    sys.exit(main())
