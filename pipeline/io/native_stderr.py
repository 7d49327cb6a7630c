"""Silence what C libraries print on the process's stderr (FFmpeg, libpng, libjpeg) unless asked.

A corrupt video or image makes OpenCV's decoders write lines such as
``moov atom not found`` or ``libpng error: IDAT: CRC error`` straight to file
descriptor 2, above the one-line error sportspose gives for the same file.
:func:`quiet_native_stderr` points descriptor 2 at ``/dev/null`` around such a
call; ``sportspose --verbose`` (environment ``SPORTSPOSE_VERBOSE=1``) keeps it.
FFmpeg also logs from its decoding threads, so the CLI sets its log level
(``OPENCV_FFMPEG_LOGLEVEL``) before the first video is opened as well.
"""
import contextlib
import os
import sys
from collections.abc import Iterator

VERBOSE_ENV = "SPORTSPOSE_VERBOSE"


def verbose() -> bool:
    """True when native libraries may print (``SPORTSPOSE_VERBOSE`` set and not 0)."""
    return os.environ.get(VERBOSE_ENV, "") not in ("", "0")


@contextlib.contextmanager
def quiet_native_stderr() -> Iterator[None]:
    """Discard writes to file descriptor 2 within the block (Python's own stderr is flushed first)."""
    if verbose():
        yield
        return
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):  # no descriptor 2 (embedded interpreters)
        yield
        return
    try:
        null = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(null, 2)
        finally:
            os.close(null)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
