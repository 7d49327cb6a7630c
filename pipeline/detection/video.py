"""Synchronised videos of one trial, read in lockstep with OpenCV.

A trial's ``videos`` folder holds one ``<camera>.<ext>`` per camera of the
calibration (FORMATS.md). The rig is hardware-synchronised, so frame ``i`` of
every file is the same instant; the files must therefore have the same number
of frames, which is checked before anything is decoded and again while reading.
"""
import contextlib
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Self, cast

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.protocols.errors import InputError
from sportspose.pipeline.io.native_stderr import quiet_native_stderr
from sportspose.protocols.files import StrPath, atomic_path, check_input_file

VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".mpg", ".mpeg", ".webm", ".wmv")


def find_camera_videos(folder: StrPath, cameras: Iterable[str]) -> dict[str, Path]:
    """Map each camera name to its video file ``folder/<camera>.<ext>``.

    Raises InputError naming the folder and the cameras without a video, or a
    camera with several candidate files.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"videos folder not found: {folder}")
    files = [p for p in sorted(folder.iterdir()) if p.is_file() and p.suffix.lower() in VIDEO_EXTENSIONS]
    paths: dict[str, Path] = {}
    missing: list[str] = []
    for cam in cameras:
        hits = [p for p in files if p.stem == cam]
        if not hits:
            missing.append(cam)
        elif len(hits) > 1:
            raise InputError(f"{folder}: camera {cam} has several videos: {', '.join(p.name for p in hits)}")
        else:
            paths[cam] = hits[0]
    if missing:
        have = ", ".join(p.name for p in files) or "no video files"
        raise InputError(f"{folder}: no video for camera(s) {', '.join(missing)} (found {have}; "
                         f"expected <camera>.<ext> with ext one of {', '.join(VIDEO_EXTENSIONS)})")
    return paths


def _open(path: StrPath) -> cv2.VideoCapture:
    path = Path(path)
    check_input_file(path, "video")                   # missing, or a FIFO / device named as such
    with quiet_native_stderr():
        cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        cap.release()
        raise InputError(f"{path}: video could not be opened (unknown format or corrupt file)")
    return cap


def video_info(path: StrPath) -> tuple[int, float, tuple[int, int]]:
    """``(n_frames, fps, (width, height))`` of a video as its container reports them."""
    cap = _open(path)
    try:
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        if n <= 0 or size[0] <= 0:
            with quiet_native_stderr():
                ok, _ = cap.read()
            if not ok:
                raise InputError(f"{path}: video has no readable frames")
    finally:
        cap.release()
    return n, fps, size


class SyncedVideos:
    """Several videos read frame by frame in lockstep.

    Parameters
    ----------
    paths : dict of str -> path, or sequence of paths
        One video per camera, in camera order (names are the file stems when a
        sequence is given).
    max_frames : int, optional
        Stop after this many frames.
    quiet_reads : bool
        Point descriptor 2 at /dev/null around each frame's read (default). Off where the
        frames are read in a thread beside other work (detection's decode thread): the
        redirect is process-wide and would swallow that work's stderr (its progress bar);
        FFmpeg's own log level (set by the CLI) still keeps the decoder quiet.

    Iterating yields ``(index, frames)`` with ``frames`` a list of RGB uint8
    arrays, shape (H_c, W_c, 3), one per camera. ``len()`` is the number of
    frames that will be yielded. Use as a context manager to release files.
    """

    def __init__(self, paths: Mapping[str, StrPath] | Iterable[StrPath], *, max_frames: int | None = None,
                 quiet_reads: bool = True) -> None:
        if not isinstance(paths, dict):
            paths = {Path(p).stem: p for p in paths}
        if not paths:
            raise InputError("no videos given")
        self.cameras = tuple(paths)
        self.paths = tuple(Path(p) for p in paths.values())
        infos = [video_info(p) for p in self.paths]
        counts = {cam: info[0] for cam, info in zip(self.cameras, infos)}
        if len(set(counts.values())) > 1:
            listing = ", ".join(f"{cam} ({p.name}): {n}" for (cam, n), p in zip(counts.items(), self.paths))
            raise InputError(f"cameras have different frame counts; synchronised videos must have "
                             f"the same number of frames: {listing}")
        self.n_frames = next(iter(counts.values()))
        if max_frames is not None:
            self.n_frames = min(self.n_frames, int(max_frames))
        self.fps = infos[0][1]
        self.sizes = tuple(info[2] for info in infos)
        self._caps: list[cv2.VideoCapture] | None = None
        self.quiet_reads = bool(quiet_reads)

    def __len__(self) -> int:
        return self.n_frames

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for cap in self._caps or ():
            cap.release()
        self._caps = None

    def __iter__(self) -> Iterator[tuple[int, list[NDArray[np.uint8]]]]:
        self.close()
        self._caps = [_open(p) for p in self.paths]
        try:
            for index in range(self.n_frames):
                frames = []
                for cam, path, cap in zip(self.cameras, self.paths, self._caps):
                    with quiet_native_stderr() if self.quiet_reads else contextlib.nullcontext():
                        ok, bgr = cap.read()
                    if not ok:
                        raise InputError(f"{path}: camera {cam} ended at frame {index} although its "
                                         f"header gives {self.n_frames} frames")
                    frames.append(cast(NDArray[np.uint8], cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)))
                yield index, frames
        finally:
            self.close()


def write_video(path: StrPath, frames: ArrayLike, *, fps: float = 30.0, codec: str = "mp4v") -> None:
    """Write RGB frames ``(n, H, W, 3)`` uint8 to a video file atomically (tests, demos)."""
    frames = np.asarray(frames, dtype=np.uint8)
    h, w = frames.shape[1:3]
    with atomic_path(path) as tmp:
        out = cv2.VideoWriter(str(tmp), cv2.VideoWriter.fourcc(*codec), float(fps), (w, h))
        if not out.isOpened():
            raise InputError(f"{path}: cannot write video with codec {codec}")
        try:
            for f in frames:
                out.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
        finally:
            out.release()
