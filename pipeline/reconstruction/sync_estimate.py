"""A trial's camera time offsets estimated from its 2D keypoints (``reconstruct --sync auto``).

Each camera is held out in turn: the trial is reconstructed from the others,
projected into it, and :func:`~.time_offsets.estimate_time_offset` finds the
shift of its detections that fits that projection best. Only offsets that are
significant and at least half a frame are applied, the clearest camera first,
and the cameras are held out again with it applied (one camera out of time
also bends the others' estimates a little, through their reconstructions).
"""
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.camera.group import CameraGroup
from sportspose.pipeline.camera.model import Camera
from sportspose.pipeline.reconstruction.params import ReconstructionParams
from sportspose.pipeline.reconstruction.time_offsets import OffsetEstimate, estimate_time_offset, shift_tracks

MIN_CONFIDENCE = 0.5


def heldout_offsets(keypoints: ArrayLike, cameras: CameraGroup, *, fps: float,
                    params: ReconstructionParams | None = None, min_confidence: float = MIN_CONFIDENCE,
                    exclude: Sequence[int] = ()) -> list[OffsetEstimate]:
    """Each camera's offset against the reconstruction from the other cameras.

    Parameters
    ----------
    keypoints : ndarray, shape (n_frames, n_cams, 17, 3)
        On the common clock so far (offsets already applied).
    cameras : CameraGroup
        In the keypoints' camera order, at least 3.
    fps : float
    params : ReconstructionParams, optional
    min_confidence : float
        Detections of the held-out camera used: confidence at least this.
    exclude : sequence of int
        Cameras left out of every reconstruction.

    Returns
    -------
    list of OffsetEstimate, one per camera (the residual offset on top of what was applied).
    """
    from sportspose.pipeline.reconstruction.reconstruct import reconstruct_trial

    kp = np.asarray(keypoints, dtype=float)
    n_cams = kp.shape[1]
    out = []
    for c in range(n_cams):
        others = [i for i in range(n_cams) if i != c and i not in exclude]
        rec = reconstruct_trial(kp[:, others], cameras.subset([cameras.names[i] for i in others]), fps=fps,
                                params=params)
        out.append(offset_of_camera(rec.unsmoothed, kp[:, c], cameras[c], smooth=rec.joints,
                                    min_confidence=min_confidence))
    return out


def offset_of_camera(joints: ArrayLike, keypoints: ArrayLike, camera: Camera, *, smooth: ArrayLike | None = None,
                     min_confidence: float = MIN_CONFIDENCE) -> OffsetEstimate:
    """One camera's offset against joints reconstructed without it.

    Parameters
    ----------
    joints : ndarray, shape (n_frames, 17, 3)
        mm, NaN where missing: best the unsmoothed reconstruction.
    smooth : ndarray, shape (n_frames, 17, 3), optional
        The smoothed reconstruction, whose projected velocity is the regressor
        (:func:`~.time_offsets.estimate_time_offset`).
    keypoints : ndarray, shape (n_frames, 17, 3)
        The camera's detections.
    camera : Camera
    """
    det = np.asarray(keypoints, dtype=float)
    with np.errstate(invalid="ignore"):
        scored = np.isfinite(det[..., :2]).all(axis=-1) & (det[..., 2] >= min_confidence)
    S = None if smooth is None else projected_joints(smooth, camera)
    return estimate_time_offset(projected_joints(joints, camera), np.where(scored[..., None], det[..., :2], np.nan),
                                smooth=S)


def projected_joints(joints: ArrayLike, camera: Camera) -> NDArray[np.float64]:
    """Pixels (n_frames, 17, 2) of joints (n_frames, 17, 3) mm in front of the camera; NaN elsewhere."""
    X = np.asarray(joints, dtype=float)
    with np.errstate(invalid="ignore"):
        front = np.isfinite(X).all(axis=-1) & (camera.depth(X) > 0)
    return np.where(front[..., None], camera.project(X), np.nan)


def estimate_trial_offsets(keypoints: ArrayLike, cameras: CameraGroup, start: ArrayLike, *, fps: float,
                           params: ReconstructionParams | None = None, min_confidence: float = MIN_CONFIDENCE,
                           rounds: int = 3) -> tuple[NDArray[np.float64], list[OffsetEstimate]]:
    """The offsets to apply to a trial: ``start`` plus what the held-out estimates find, in rounds.

    Parameters
    ----------
    keypoints : ndarray, shape (n_frames, n_cams, 17, 3)
        As recorded (nothing applied).
    cameras : CameraGroup
    start : ndarray, shape (n_cams,)
        The offsets to start from (session.toml / calibration.toml, or zeros).

    Returns
    -------
    offsets : ndarray, shape (n_cams,)
        Frames, the convention of ``camera_frame_offsets``.
    estimates : list of OffsetEstimate
        Of the last round, each camera's remaining offset on top of ``offsets``.
    """
    kp = np.asarray(keypoints, dtype=float)
    total = np.asarray(start, dtype=float).copy()
    estimates: list[OffsetEstimate] = []
    for _ in range(rounds):
        shifted, _ = shift_tracks(kp, total) if total.any() else (kp, None)
        estimates = heldout_offsets(shifted, cameras, fps=fps, params=params, min_confidence=min_confidence)
        moved = [c for c, e in enumerate(estimates) if e.significant()]
        if not moved:
            break
        # The clearest camera first: the others' estimates are bent by it until it is fixed.
        z = [abs(estimates[c].offset) / estimates[c].se for c in moved]
        c = moved[int(np.argmax(z))]
        total[c] += estimates[c].offset
    return total, estimates
