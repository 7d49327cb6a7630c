"""2D detection: synchronised videos -> keypoints2d (n_frames, n_cams, 17, 3).

Top-down COCO-17 models on onnxruntime. A detector is any object with
``detect(frames, cameras) -> (n_cams, 17, 3)`` and ``reset()``:

- :class:`~sportspose.pipeline.detection.topdown.TopDownDetector` runs a user's ONNX model (``--model PATH``): HRNet-
  style heatmaps ``(N, 17, h, w)`` or RTMPose-style SimCC vectors
  ``(N, 17, W*k)`` and ``(N, 17, H*k)``, on an affine crop of the person's box.
  The box comes from the previous frame's keypoints of the same camera; when
  the person is lost (or at the first frame) the whole frame is searched.
  The crops of all cameras of a frame go through one inference call.
- :class:`sportspose.pipeline.detection.blazepose.BlazePoseDetector` is the default,
  shipped with mediapipe's wheel and converted from TFLite.

Keypoints are image pixels (OpenCV convention: integer coordinates at pixel
centres) with confidence in [0, 1], NaN x/y where nothing was detected.
"""

from collections.abc import Callable, Mapping, Sequence
import warnings
from contextlib import closing
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.detection.runtime import Device
from sportspose.pipeline.io.arrays import check_every_camera_detected
from sportspose.pipeline.detection.topdown import load_detector
from sportspose.pipeline.detection.video import SyncedVideos, find_camera_videos
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath, check_output_dir, output_path
from sportspose.protocols.skeleton import N_JOINTS


class Detector(Protocol):
    """What :func:`detect_videos` needs of a detector (TopDownDetector and BlazePoseDetector have it)."""

    def detect(self, frames: Sequence[NDArray[np.uint8]], cameras: Sequence[str]) -> ArrayLike:
        """COCO-17 keypoints ``(n_cams, 17, 3)`` of one synchronised frame."""
        ...

    def reset(self) -> None:
        """Forget what was tracked (start of a new trial)."""
        ...


def detect_videos(videos: Mapping[str, StrPath], detector: Detector, *, max_frames: int | None = None,
                  progress: bool = False, decode_thread: bool = True) -> tuple[NDArray[np.float64], float]:
    """Detect every frame of synchronised videos.

    Parameters
    ----------
    videos : dict of str -> path
        One video per camera, in output order.
    detector : Detector
        Any object with ``detect(frames, cameras)`` and ``reset()``.
    max_frames : int, optional
    decode_thread : bool
        Decode the next frames in a thread while the detector runs (default; only
        with a thread budget of 2 or more). The keypoints are the same either way.

    Returns
    -------
    keypoints : ndarray, shape (n_frames, n_cams, 17, 3)
    fps : float
        As the first video's header gives it.
    """
    from tqdm import tqdm

    from sportspose.pipeline.threads import prefetch, thread_budget
    detector.reset()
    threaded = decode_thread and thread_budget() > 1
    with SyncedVideos(videos, max_frames=max_frames, quiet_reads=not threaded) as vids:
        cameras = vids.cameras
        # Grown frame by frame, not allocated from the container's frame count, which a corrupt header inflates.
        rows: list[NDArray[np.float64]] = []
        # The next frames decode in a thread while the model runs on these (one core: in turn).
        with closing(prefetch(vids, depth=2 if threaded else 0)) as frames_in:
            bar = tqdm(frames_in, total=len(vids), desc="detect", unit="frame", disable=not progress or None,
                       leave=False)
            for _, frames in bar:
                rows.append(np.asarray(detector.detect(frames, cameras), dtype=float))
    out = np.stack(rows) if rows else np.full((0, len(cameras), N_JOINTS, 3), np.nan)
    out[..., 2] = np.clip(np.nan_to_num(out[..., 2], nan=0.0), 0.0, 1.0)
    if rows:
        check_every_camera_detected(out, list(cameras), sources=[videos[c] for c in cameras],
                                    why="the model found no person, or returned NaN, in every frame of its video")
    return out, vids.fps


def detect_session(session_path: StrPath, out_dir: StrPath, *, trial: str | None = None,
                   model: StrPath | None = None, max_frames: int | None = None, progress: bool = False,
                   detector: Detector | None = None, warn: Callable[[str], object] | None = None,
                   device: Device = "cpu") -> list[Path]:
    """Run detection on the trials of a session that have ``videos``.

    Writes ``out_dir/<trial>/keypoints2d.npz`` (FORMATS.md "Detection outputs"),
    cameras in calibration order; the session folder is never written to.

    Parameters
    ----------
    session_path : path
        Session folder or its session.toml.
    out_dir : path
        Must lie outside the session folder.
    trial : str, optional
        Only this trial (InputError if it has no videos).
    model : path, optional
        ONNX COCO-17 model; default BlazePose.
    max_frames : int, optional
        Only the first frames of each trial (quick looks).
    detector : Detector, optional
        A ready detector (overrides ``model``).
    warn : callable, optional
        Called with each warning line (a video padded against the
        calibration's size, the time offsets the readers will apply);
        default: Python's ``warnings.warn``.
    device : {"cpu", "auto", "cuda"}
        onnxruntime provider of a detector made here
        (:func:`~sportspose.pipeline.detection.runtime.providers_for`).

    Returns
    -------
    list of Path
        The files written.
    """
    from sportspose.pipeline.camera.group import CameraGroup
    from sportspose.pipeline.detection.video_size import check_video_sizes
    from sportspose.pipeline.io.arrays import save_keypoints2d
    from sportspose.pipeline.reconstruction.time_offsets import session_offsets
    from sportspose.protocols.session import load_session

    if warn is None:
        def warn(line: str) -> None:
            warnings.warn(line, UserWarning, stacklevel=3)
    session = load_session(session_path)
    out = check_output_dir(out_dir, session.protected)
    if trial is not None:
        trials = [session.trial(trial)]
        if trials[0].videos is None:
            raise InputError(f"{session.source}: trial {trial!r} has no 'videos' folder")
    else:
        trials = [t for t in session.trials if t.videos is not None]
        if not trials:
            raise InputError(f"{session.source}: no trial has a 'videos' folder; nothing to detect")
    group = CameraGroup.from_toml(session.require_calibration("detection (the camera names)"))
    cameras = group.names
    # Fail before any work; every trial left has videos (checked above).
    plan = [(t, find_camera_videos(t.videos, cameras)) for t in trials if t.videos is not None]
    sizes = {c.name: c.size for c in group}
    for t, videos in plan:
        for line in check_video_sizes(videos, sizes):
            warn(f"{t.name}: {line}")
        # The time offsets are data for the readers of keypoints2d (reconstruct, check-cameras, qa), which
        # apply them; detection keeps each video's own frames, so that they are applied once. Checked here.
        offsets, origin = session_offsets(t, group, cameras)
        if offsets.any():
            warn(f"{t.name}: camera time offsets from {origin} "
                 f"({', '.join(f'{n} {k:+g}' for n, k in zip(cameras, offsets) if k)}) are applied by the "
                 "readers of its keypoints2d (reconstruct, check-cameras, qa); keypoints2d keeps each video's "
                 "frames")
    if detector is None:
        detector = load_detector(model, device=device)
    written: list[Path] = []
    for t, videos in plan:
        keypoints, _ = detect_videos(videos, detector, max_frames=max_frames, progress=progress)
        path = output_path(out, t.name, "keypoints2d.npz")
        save_keypoints2d(path, keypoints, cameras, fps=session.fps, within=out)
        written.append(path)
    return written
