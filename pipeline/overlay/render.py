"""One camera's overlay streamed to a file: frames decoded, drawn and encoded one at a time.

Memory stays flat whatever the video's length: one decoded frame is held at a
time. The MP4 is H.264 (``avc1``) where this OpenCV's FFmpeg can encode it,
else MPEG-4 Part 2 (``mp4v``, which every OpenCV wheel writes); the codec is
returned so that the command can name it. Outputs are written atomically (a
temporary file beside the target, renamed when complete).
"""
from collections.abc import Callable
from functools import lru_cache
import tempfile
from pathlib import Path
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from sportspose.pipeline.io.native_stderr import quiet_native_stderr
from sportspose.pipeline.overlay.draw import Style, Tracks, draw_frame, grey_canvas, header_text
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath, atomic_path, write_bytes_atomic

FORMATS = ("mp4", "png")
CODECS = ("avc1", "mp4v")          # in order of preference


@lru_cache(maxsize=1)
def mp4_codec() -> str:
    """``avc1`` if OpenCV's FFmpeg opens an H.264 writer here, else ``mp4v``."""
    with tempfile.TemporaryDirectory() as tmp:
        for codec in CODECS:
            path = str(Path(tmp) / f"probe_{codec}.mp4")
            with quiet_native_stderr():
                writer = cv2.VideoWriter(path, cv2.VideoWriter.fourcc(*codec), 30.0, (64, 64))
                ok = writer.isOpened()
                if ok:
                    writer.write(np.zeros((64, 64, 3), np.uint8))
                writer.release()
            if ok and Path(path).stat().st_size > 0:
                return codec
    raise InputError("OpenCV cannot write MP4 video here (neither avc1 nor mp4v opens); "
                     "write PNG frames with --format png")


class VideoFrames:
    """The frames ``start..stop-1`` of a video, BGR, decoded one at a time (a context manager)."""

    def __init__(self, path: StrPath, start: int, stop: int) -> None:
        self.path = Path(path)
        self.start, self.stop = start, stop
        with quiet_native_stderr():
            self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            self._cap.release()
            raise InputError(f"{self.path}: video could not be opened (unknown format or corrupt file)")

    def __enter__(self) -> "VideoFrames":
        return self

    def __exit__(self, *exc: object) -> None:
        self._cap.release()

    def __iter__(self):  # type: ignore[no-untyped-def]
        with quiet_native_stderr():
            for i in range(self.start):           # grab() skips without decoding to pixels
                if not self._cap.grab():
                    raise InputError(f"{self.path}: could not be decoded at frame {i} (before --frames' "
                                     f"start {self.start})")
        for i in range(self.start, self.stop):
            with quiet_native_stderr():
                ok, bgr = self._cap.read()
            if not ok or bgr is None:
                raise InputError(f"{self.path}: could not be decoded at frame {i} of {self.stop}")
            yield i, bgr


def render_camera(out: StrPath, tracks: Tracks, style: Style, *, frames: range, fps: float, fmt: str = "mp4",
                  source: StrPath | None = None, label: str = "", n_total: int | None = None,
                  progress: Callable[[int], object] | None = None) -> str:
    """Write the overlay of ``frames`` of one camera.

    Parameters
    ----------
    out : path
        ``<camera>.mp4`` (fmt ``mp4``) or a folder that receives ``frame_NNNNNN.png`` (fmt ``png``).
    tracks : Tracks
        For every frame of the recording (indexed by video frame).
    style : Style
        For the frames' size (``style.width`` x ``style.height``).
    frames : range
        Video frames to write (step 1).
    fps : float
        The output's frame rate (the source's) and the clock of the header.
    fmt : {"mp4", "png"}
    source : path, optional
        The camera's video; None: a grey canvas of the style's size.
    label : str
        Start of the header line (trial and camera).
    n_total : int, optional
        Frames of the recording, for the header (default ``tracks.n_frames``).
    progress : callable, optional
        Called with 1 after each frame.

    Returns
    -------
    str
        The codec (``avc1`` or ``mp4v``), or ``png``.

    Raises
    ------
    InputError
        The source cannot be opened or decoded, or a frame's size is not the style's.
    """
    if fmt not in FORMATS:
        raise ValueError(f"format {fmt!r}; expected one of {', '.join(FORMATS)}")
    n_total = tracks.n_frames if n_total is None else n_total
    size = (style.width, style.height)

    def drawn():  # type: ignore[no-untyped-def]
        if source is None:
            canvas = grey_canvas(*size)
            for i in frames:
                yield i, draw_frame(canvas.copy(), tracks, i, style, header=header_text(i, n_total, fps, label))
            return
        with VideoFrames(source, frames.start, frames.stop) as video:
            for i, bgr in video:
                if (bgr.shape[1], bgr.shape[0]) != size:
                    raise InputError(f"{source}: frame {i} is {bgr.shape[1]} x {bgr.shape[0]} px but its first "
                                     f"frames were {size[0]} x {size[1]} px")
                yield i, draw_frame(bgr, tracks, i, style, header=header_text(i, n_total, fps, label))

    out = Path(out)
    if fmt == "png":
        out.mkdir(parents=True, exist_ok=True)
        for i, image in drawn():
            ok, buf = cv2.imencode(".png", image)
            if not ok:
                raise InputError(f"{out}: frame {i} could not be encoded as PNG")
            write_bytes_atomic(out / f"frame_{i:06d}.png", buf.tobytes())
            if progress is not None:
                progress(1)
        return "png"
    codec = mp4_codec()
    with atomic_path(out) as tmp:
        with quiet_native_stderr():
            writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter.fourcc(*codec), float(fps), size)
        if not writer.isOpened():
            raise InputError(f"{out}: cannot write a {size[0]} x {size[1]} video with codec {codec}")
        try:
            for _, image in drawn():
                writer.write(image)
                if progress is not None:
                    progress(1)
        finally:
            writer.release()
    return codec


def read_frame(path: StrPath, index: int) -> NDArray[np.uint8]:
    """Frame ``index`` of a video, BGR (for thumbnails).

    FFmpeg seeks to the keyframe before it and decodes forward, so a frame
    late in a long video costs no more than one group of pictures; where the
    container does not honour the seek (the position read back is not
    ``index``), the frames before it are skipped undecoded instead.
    """
    path = Path(path)
    with quiet_native_stderr():
        cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise InputError(f"{path}: video could not be opened (unknown format or corrupt file)")
        with quiet_native_stderr():
            if index > 0 and cap.set(cv2.CAP_PROP_POS_FRAMES, float(index)) \
                    and int(round(cap.get(cv2.CAP_PROP_POS_FRAMES))) == index:
                ok, bgr = cap.read()
                if ok and bgr is not None:
                    return cast(NDArray[np.uint8], bgr)
    finally:
        cap.release()
    with VideoFrames(path, index, index + 1) as video:
        for _, bgr in video:
            return cast(NDArray[np.uint8], bgr)
    raise InputError(f"{path}: no frame {index}")
