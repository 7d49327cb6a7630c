"""How a 2D detector errs on real footage: the figures the synthetic detector's defaults come from.

Each detection of a trial is compared with a robust consensus: the default
reconstruction of all cameras (before smoothing: the points re-solved over the
cameras that agree with them, :mod:`sportspose.pipeline.reconstruction.path_cost`),
projected into the camera with its lens model. Then, per joint-view with a
detection:

- gross: further than tau sigma from the consensus (tau = 3.72, the outlier
  threshold at significance 0.001; sigma, the trial's robust noise, as the
  path cost estimates it); a swap: gross, and within tau sigma of the
  projection of the joint's left/right twin; any other gross one is an outlier;
- the rest are right; their residual is split into a constant offset per
  camera and joint (its median over the trial's frames) and jitter (what is
  left). The jitter's SD is 1.4826 x its median absolute component; the
  offsets' SD is that of the offsets around their camera's median offset
  (each camera's own median offset is the calibration's error, reported
  apart, not the detector's);
- misses: joint-views without a detection, among the joints the detector
  reports in the trial at all, for the body (12 joints) and the face (nose,
  eyes, ears) apart.

:class:`~sportspose.qa.synth.detector.DetectorErrors`' defaults are these
figures for the real OpenPose detections of Pose2Sim's demo (P2; its module
docstring); ``benchmarks/real_footage.py`` prints them for every real trial.
"""
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.reconstruction.path_cost import outlier_threshold
from sportspose.pipeline.reconstruction.reconstruct import ReconstructionParams, reconstruct_trial
from sportspose.protocols.skeleton import FLIP_PERMUTATION, JOINT_INDEX, N_JOINTS

if TYPE_CHECKING:
    from sportspose.pipeline.camera.group import CameraGroup
    from sportspose.qa.synth.detector import DetectorErrors

_MAD_TO_SD = 1.482602218505602
FACE = tuple(JOINT_INDEX[n] for n in ("nose", "left_eye", "right_eye", "left_ear", "right_ear"))


@dataclass(frozen=True)
class DetectionStats:
    """Figures of a trial's detections against their robust consensus (module docstring).

    Rates are fractions of the joint-views with a detection (misses: of those
    of the joints reported at all); lengths are px, per image axis for SDs.
    """

    n_detections: int
    sigma_px: float
    jitter_px: float
    offset_px: float
    camera_offset_spread_px: float
    gross_rate: float
    swap_rate: float
    outlier_rate: float
    gross_px: tuple[float, float, float]            # 10th, 50th, 90th percentile
    gross_run_frames: float
    body_miss_rate: float
    face_miss_rate: float
    confidence_right: tuple[float, float]           # mean, SD
    confidence_gross: tuple[float, float, float]    # 10th, 50th, 90th percentile


def _runs(mask: ArrayLike) -> float:
    """Mean length of the runs of True along axis 0 of (frames, n) booleans; 0 without any."""
    m = np.asarray(mask, dtype=bool)
    padded = np.vstack([np.zeros((1, m.shape[1]), bool), m, np.zeros((1, m.shape[1]), bool)])
    starts = (padded[1:] & ~padded[:-1]).sum()
    return float(m.sum() / starts) if starts else 0.0


def measure_detections(keypoints: NDArray[np.float64], cameras: "CameraGroup", *, fps: float,
                       significance: float = 0.001) -> DetectionStats:
    """The error figures of one trial's detections.

    Parameters
    ----------
    keypoints : ndarray, shape (n_frames, n_cams, 17, 3)
        Detections (x, y distorted px, confidence; NaN x/y where missed).
    cameras : CameraGroup
        Their calibration, in the keypoints' camera order.
    fps : float
    significance : float
        Of the gross-error threshold.

    Returns
    -------
    DetectionStats
    """
    rec = reconstruct_trial(keypoints, cameras, fps=fps,
                            params=ReconstructionParams(smooth=False, outlier_significance=significance))
    proj = np.swapaxes(cameras.project(rec.unsmoothed), 1, 2)                   # (F, C, J, 2), as keypoints
    det = np.isfinite(keypoints[..., :2]).all(axis=-1) & (keypoints[..., 2] > 0)
    res = proj - keypoints[..., :2]
    dist = np.linalg.norm(res, axis=-1)
    twin = np.linalg.norm(proj[:, :, list(FLIP_PERMUTATION)] - keypoints[..., :2], axis=-1)
    assert rec.noise is not None                 # the default (robust) path cost estimates it
    limit = outlier_threshold(significance) * rec.noise.sigma_px
    scored = det & np.isfinite(dist)
    with np.errstate(invalid="ignore"):
        gross = scored & (dist > limit)
        swap = gross & (twin <= limit)
    right = scored & ~gross
    n = int(scored.sum())
    # Offsets: the median residual of each camera and joint over its right frames (5 or more).
    masked = np.where(right[..., None], res, np.nan)
    enough = right.sum(axis=0) >= 5                                             # (C, J)
    with np.errstate(all="ignore"):
        offset = np.where(enough[..., None], _nanmedian0(masked), np.nan)       # (C, J, 2)
        cam_offset = _nanmedian_axis1(offset)                                   # (C, 2)
    jitter = (res - offset[None])[right & enough[None]]
    spread = (offset - cam_offset[:, None])[enough]
    reported = det.any(axis=(0, 1))                                             # joints reported at all
    face = np.zeros(N_JOINTS, dtype=bool)
    face[list(FACE)] = True
    conf = keypoints[..., 2]
    return DetectionStats(
        n_detections=n, sigma_px=float(rec.noise.sigma_px),
        jitter_px=_robust_sd(jitter), offset_px=_robust_sd(spread),
        camera_offset_spread_px=_robust_sd(cam_offset - np.median(cam_offset, axis=0)),
        gross_rate=float(gross.sum() / n), swap_rate=float(swap.sum() / n),
        outlier_rate=float((gross & ~swap).sum() / n),
        gross_px=tuple(np.quantile(dist[gross], [0.1, 0.5, 0.9]).tolist()) if gross.any() else (np.nan,) * 3,
        gross_run_frames=_runs(gross.reshape(gross.shape[0], -1)),
        body_miss_rate=_miss(det, reported & ~face), face_miss_rate=_miss(det, reported & face),
        confidence_right=(float(conf[right].mean()), float(conf[right].std())),
        confidence_gross=tuple(np.quantile(conf[gross], [0.1, 0.5, 0.9]).tolist()) if gross.any() else (np.nan,) * 3)


def _miss(det: NDArray[np.bool_], joints: NDArray[np.bool_]) -> float:
    return float((~det[:, :, joints]).mean()) if joints.any() else 0.0


def _robust_sd(values: ArrayLike) -> float:
    values = np.asarray(values, dtype=float)
    return float(_MAD_TO_SD * np.median(np.abs(values))) if values.size else 0.0


def _nanmedian0(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """Median over axis 0 ignoring NaN, NaN where a column has none (no warning)."""
    has = np.isfinite(a).any(axis=0)
    out = np.full(a.shape[1:], np.nan)
    if has.any():
        out[has] = np.nanmedian(a[:, has], axis=0)
    return out


def _nanmedian_axis1(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """Median over axis 1 of (C, J, 2) ignoring NaN; 0 where a camera has none."""
    out = np.zeros((a.shape[0], a.shape[2]))
    for c in range(a.shape[0]):             # a few cameras
        ok = np.isfinite(a[c]).all(axis=-1)
        if ok.any():
            out[c] = np.median(a[c][ok], axis=0)
    return out


def simulated_stats(errors: "DetectorErrors", rig: "CameraGroup", *, fps: float, seed: int = 0, n_frames: int = 600,
                    activity: str = "range_of_motion") -> DetectionStats:
    """:func:`measure_detections` of the synthetic detector ``errors`` on ``rig`` (a synthetic trial's detections)."""
    from sportspose.qa.synth.trial import synth_trial   # the synthetic lab builds on this module's neighbours

    trial = synth_trial(activity, seed=seed, rig=rig, errors=errors, fps=fps, n_frames=n_frames)
    return measure_detections(trial.keypoints2d, trial.rig, fps=fps)


def fit_detector(target: DetectionStats, rig: "CameraGroup", *, fps: float, start: "DetectorErrors | None" = None,
                 rounds: int = 4, seed: int = 0) -> tuple["DetectorErrors", DetectionStats]:
    """Detector settings whose simulated detections, measured the same way, give ``target``'s figures.

    The measurement is biased (the consensus absorbs part of each camera's
    offset and jitter, more so with few cameras; stray and occluded points add
    to the gross count), so the settings are not the measured figures but the
    ones that reproduce them on the same rig: a fixed-point iteration that scales
    the jitter, the offsets and the gross-error rates by target / simulated and
    shifts the miss rates by target - simulated.

    Parameters
    ----------
    target : DetectionStats
        Measured on real detections.
    rig : CameraGroup
        The real trial's cameras.
    fps : float
    start : DetectorErrors, optional
        First settings (default: the measured figures themselves).
    rounds : int
    seed : int

    Returns
    -------
    errors : DetectorErrors
    simulated : DetectionStats
        Of the last settings.
    """
    from sportspose.qa.synth.detector import DetectorErrors

    lo, hi = target.confidence_right[0] - 3.75 * target.confidence_right[1], \
        target.confidence_right[0] + 1.875 * target.confidence_right[1]   # Beta(4, 2): mean 2/3, SD 0.178 of (lo, hi)
    errors = start or DetectorErrors(
        pixel_sigma=target.jitter_px, bias_sigma=target.offset_px, visible_confidence=(max(lo, 0.0), min(hi, 1.0)),
        swap_rate=target.swap_rate, outlier_rate=target.outlier_rate,
        outlier_error_px=(target.gross_px[0], target.gross_px[2]),
        swap_confidence=(target.confidence_gross[0], target.confidence_gross[2]),
        outlier_confidence=(target.confidence_gross[0], target.confidence_gross[2]),
        miss_rate=target.body_miss_rate, face_miss_rate=target.face_miss_rate)
    sim = simulated_stats(errors, rig, fps=fps, seed=seed)
    for _ in range(int(rounds)):
        # face_miss_rate None (a start such as DetectorErrors.harsh()) means the face misses at miss_rate
        face_miss = errors.miss_rate if errors.face_miss_rate is None else errors.face_miss_rate
        errors = errors.replace(
            pixel_sigma=errors.pixel_sigma * target.jitter_px / max(sim.jitter_px, 1e-6),
            bias_sigma=errors.bias_sigma * target.offset_px / max(sim.offset_px, 1e-6),
            outlier_rate=min(max(errors.outlier_rate * target.gross_rate / max(sim.gross_rate, 1e-6), 0.0), 0.4),
            miss_rate=min(max(errors.miss_rate + target.body_miss_rate - sim.body_miss_rate, 0.0), 0.4),
            face_miss_rate=min(max(face_miss + target.face_miss_rate - sim.face_miss_rate, 0.0), 0.4))
        sim = simulated_stats(errors, rig, fps=fps, seed=seed)
    return errors, sim
