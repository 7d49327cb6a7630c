"""A rig check without markers: each camera held out, its detections against the others' reconstruction.

For every trial with 2D keypoints and every camera c: the trial is
reconstructed from the other cameras (the default method, smoothing
included), the joints are projected into c with its lens model, and compared
with c's own detections of confidence >= ``min_confidence`` (0.5). A camera
whose calibration is off (bumped, turned, its intrinsics wrong) lands its
detections away from where the others put the joints, and by the same offset
in every frame: a systematic shift the detector's own errors (random offsets
per joint, jitter, strays) do not make.

Flag, per camera (one trial's points, or the session's pooled): ``outlier``
when its systematic offset, the median held-out residual vector (px), is

- significant: its length exceeds tau = 3.72 standard errors (the 0.001
  outlier threshold of the rest of the pipeline, on a chi-square of 2 degrees
  of freedom), the standard error taken from the spread of the per-joint
  median residuals of each trial (1.2533 x 1.4826 MAD / sqrt(n): the
  trial-joints, not the frames, are the independent samples of a detector's
  offsets), and
- large: more than :data:`NOISE_RATIO` (1.5) times the trial's own robust
  detector noise sigma (px per axis, the noise the reconstruction's path cost
  measures on the trial with every camera). A detector's errors differ from
  joint to joint and frame to frame and average out in the median; a shift
  shared by every joint of a camera, beyond that noise, is the calibration's.
  Judged so, and not only against the other cameras, a rig whose calibration
  fits no camera cannot pass: when at least half the cameras are flagged the
  check says so (:attr:`CameraCheck.misfit`: "the calibration does not fit
  this footage"). Where no noise is measured (another path cost), large is
  more than :data:`OFFSET_RATIO` (2) times the other cameras' median offset.

``out_of_sync`` when the camera's time offset in the trial (the shift of its
detections in time that best fits the others' reconstruction,
:func:`~sportspose.pipeline.reconstruction.time_offsets.estimate_time_offset`,
on top of the offsets applied from session.toml / calibration.toml) is
significant (0.001) and at least half a frame. ``ok`` otherwise. The pooled
row of a camera (trial ``all``) carries the worst flag of its trial rows
(``outlier`` before ``out_of_sync``), else ``outlier`` where the rounds below
flag it, so that rows, summary, console and report agree.

A bad camera also shifts the others' figures a little (it
takes part in their reconstructions where it cannot be told apart as an
outlier), so the session's check goes in rounds: the camera most clearly
flagged is set aside, the others are held out again without it, until no
camera is flagged; the figures of each flagged camera are those of the round
that flagged it, the others' those of the last round.
"""
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, TypeAlias

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.reconstruction.path_cost import outlier_threshold
from sportspose.pipeline.reconstruction.reconstruct import ReconstructionParams, reconstruct_trial
from sportspose.pipeline.reconstruction.sync_estimate import projected_joints
from sportspose.pipeline.reconstruction.time_offsets import OffsetEstimate, estimate_time_offset
from sportspose.protocols.errors import InputError
from sportspose.protocols.skeleton import JOINT_NAMES
from sportspose.qa.validation.thresholds import MIN_CONFIDENCE

if TYPE_CHECKING:
    from sportspose.pipeline.camera.group import CameraGroup

_F = NDArray[np.float64]  # shapes are in the docstrings
Flag: TypeAlias = Literal["ok", "outlier", "out_of_sync"]
CheckedTrial: TypeAlias = "tuple[str, _F, CameraGroup]"
"""A trial to check: name, keypoints (n_frames, n_cams, 17, 3) and its calibration."""

MIN_CAMERAS = 3
OFFSET_RATIO = 2.0
NOISE_RATIO = 1.5
SIGNIFICANCE = 0.001
REFINE_HINT = "try `sportspose calibration refine`"
# A camera's pooled median held-out error above this share of its image diagonal (48 px at 1920 x 1200) is
# named whatever the flags say: a calibrated rig with a 2D pose detector holds 5-30 px (Pose2Sim's real
# 4-camera demo: 19-27 px mean).
HELDOUT_CEILING = 0.025
ALL_TRIALS = "all"
CHECK_COLUMNS = ("camera", "trial", "points", "mean_px", "median_px", "p90_px", "flag",
                 "frame_offset", "frame_offset_se", "offset_px", "offset_u_px", "offset_v_px", "offset_se_px")
# Kept in CameraCheck.cameras for the report, not (yet) written to camera_check.csv: the trial's detector
# noise sigma (px) the offset was judged against, and the time offset applied before the check (frames).
EXTRA_COLUMNS = ("noise_px", "frame_offset_applied")
JOINT_COLUMNS = ("camera", "joint", "points", "mean_px", "median_px")
_MEDIAN_SE = 1.2533141373155          # SE of a median = 1.2533 sigma / sqrt(n) for Gaussian samples
_MAD_TO_SD = 1.482602218505602


@dataclass(frozen=True, eq=False)
class HeldOut:
    """One trial's held-out residuals.

    Attributes
    ----------
    trial : str
    cameras : tuple of str
    residuals : ndarray, shape (n_cams, n_frames, 17, 2)
        Projection of the reconstruction without camera c, minus c's detection,
        px; NaN where not scored (no detection of that confidence, no point, or
        the point behind the camera).
    """

    trial: str
    cameras: tuple[str, ...]
    residuals: _F


def heldout_residuals(keypoints: ArrayLike, cameras: "CameraGroup", *, fps: float,
                      params: ReconstructionParams | None = None, min_confidence: float = MIN_CONFIDENCE,
                      source: str | None = None, progress: Callable[[], object] | None = None,
                      held: Sequence[int] | None = None, exclude: Collection[int] = (),
                      projections: dict[int, tuple[_F, _F]] | None = None) -> _F:
    """Each camera's detections against the reconstruction from the other cameras.

    Parameters
    ----------
    keypoints : ndarray, shape (n_frames, n_cams, 17, 3)
    cameras : CameraGroup
        In the keypoints' camera order; at least :data:`MIN_CAMERAS`.
    fps : float
    params : ReconstructionParams, optional
    min_confidence : float
        Detections scored: confidence at least this.
    source : str, optional
        Named in messages.
    progress : callable, optional
        Called once per camera done.
    held : sequence of int, optional
        The cameras to hold out (default: all); the others' rows stay NaN.
    exclude : sequence of int
        Cameras left out of every reconstruction (set aside as flagged).
    projections : dict, optional
        Receives per held-out camera the projections (n_frames, 17, 2) px of
        the others' reconstruction into it, unsmoothed and smoothed (NaN behind
        it or where missing), for its time offset (:func:`trial_time_offsets`).

    Returns
    -------
    ndarray, shape (n_cams, n_frames, 17, 2)
        As :attr:`HeldOut.residuals`.
    """
    kp = np.asarray(keypoints, dtype=float)
    n_cams = kp.shape[1]
    if n_cams < MIN_CAMERAS:
        where = f"{source}: " if source else ""
        raise InputError(f"{where}{n_cams} cameras ({', '.join(cameras.names)}) but the rig check needs at least "
                         f"{MIN_CAMERAS}: with a camera held out, two others must remain to triangulate")
    params = params or ReconstructionParams()
    out = np.full((n_cams,) + kp.shape[:1] + kp.shape[2:3] + (2,), np.nan)
    for c in (range(n_cams) if held is None else held):
        others = [i for i in range(n_cams) if i != c and i not in exclude]
        # The full rig was checked where the trial was read (camera_report.session_trials); a held-out subset
        # that leaves a bad camera among few good ones is what this check is there to show, not to refuse.
        rec = reconstruct_trial(kp[:, others], cameras.subset([cameras.names[i] for i in others]),
                                fps=fps, params=params, source=source, rig_check=False)
        cam = cameras[c]
        det = kp[:, c]
        with np.errstate(invalid="ignore"):
            scored = np.isfinite(det[..., :2]).all(axis=-1) & (det[..., 2] >= min_confidence) & \
                np.isfinite(rec.joints).all(axis=-1) & (cam.depth(rec.joints) > 0)
        out[c] = np.where(scored[..., None], cam.project(rec.joints) - det[..., :2], np.nan)
        if projections is not None:
            projections[c] = (projected_joints(rec.unsmoothed, cam), projected_joints(rec.joints, cam))
        if progress is not None:
            progress()
    return out


def camera_stats(residuals: _F, trials: ArrayLike | None = None) -> dict[str, float]:
    """Error and offset figures of one camera's held-out residuals.

    Parameters
    ----------
    residuals : ndarray, shape (n_frames, 17, 2)
        NaN where not scored (several trials' frames may be stacked).
    trials : ndarray of int, shape (n_frames,), optional
        Which trial each frame belongs to (the per-trial-joint medians are the
        samples of the offset's standard error); default: one trial.

    Returns
    -------
    dict
        points, mean_px, median_px, p90_px (of the residual lengths), offset_u_px,
        offset_v_px (the median residual vector), offset_px (its length) and
        offset_se_px (its standard error per axis, from the per-trial-joint medians).
    """
    ok = np.all(np.isfinite(residuals), axis=-1)
    err = np.linalg.norm(residuals[ok], axis=-1)
    stats: dict[str, float] = {"points": int(ok.sum()), "mean_px": np.nan, "median_px": np.nan, "p90_px": np.nan,
             "offset_px": np.nan, "offset_u_px": np.nan, "offset_v_px": np.nan, "offset_se_px": np.nan}
    if not err.size:
        return stats
    offset = np.median(residuals[ok], axis=0)
    index = np.zeros(residuals.shape[0], dtype=int) if trials is None else np.asarray(trials)
    medians = [np.median(residuals[(index == t) & ok[:, j], j], axis=0)
               for t in np.unique(index) for j in range(residuals.shape[1])          # trials x 17 joints
               if ((index == t) & ok[:, j]).sum() >= 3]
    se = np.nan
    if len(medians) >= 3:
        samples = np.array(medians)
        spread = _MAD_TO_SD * np.median(np.abs(samples - np.median(samples, axis=0)), axis=0)   # per axis
        se = float(_MEDIAN_SE * np.sqrt(np.mean(spread ** 2)) / np.sqrt(len(samples)))
    stats.update(mean_px=float(err.mean()), median_px=float(np.median(err)), p90_px=float(np.quantile(err, 0.9)),
                 offset_px=float(np.linalg.norm(offset)), offset_u_px=float(offset[0]),
                 offset_v_px=float(offset[1]), offset_se_px=se)
    return stats


def flag_cameras(offsets: ArrayLike, standard_errors: ArrayLike, *, noise: float | None = None,
                 ratio: float = OFFSET_RATIO, noise_ratio: float = NOISE_RATIO,
                 significance: float = SIGNIFICANCE) -> list[Flag]:
    """``outlier`` / ``ok`` per camera by the rule of the module docstring.

    Parameters
    ----------
    offsets, standard_errors : sequence of float, length n_cams
        Offset length and its standard error per axis, px (NaN: not scored).
    noise : float, optional
        The trial's detector noise sigma, px per axis: an offset beyond
        ``noise_ratio`` times it is large. None or NaN (no noise measured):
        large is more than ``ratio`` times the other cameras' median.

    Returns
    -------
    list of str
    """
    offset = np.asarray(offsets, dtype=float)
    se = np.asarray(standard_errors, dtype=float)
    tau = outlier_threshold(significance)
    flags: list[Flag] = []
    for c in range(offset.size):
        others = np.delete(offset, c)
        others = others[np.isfinite(others)]
        if not np.isfinite(offset[c]) or not np.isfinite(se[c]):
            flags.append("ok")
            continue
        significant = offset[c] > tau * se[c]
        if noise is not None and np.isfinite(noise):
            large = offset[c] > noise_ratio * noise          # beyond what the detector makes
        else:                                                 # no noise measured: against the others alone
            large = bool(others.size) and offset[c] > ratio * np.median(others)
        flags.append("outlier" if significant and large else "ok")
    return flags


def trial_noise(keypoints: ArrayLike, cameras: "CameraGroup", *, fps: float,
                params: ReconstructionParams | None = None, source: str | None = None) -> float:
    """The trial's robust detector noise sigma (px per axis), as the reconstruction's path cost measures it.

    Parameters
    ----------
    keypoints : ndarray, shape (n_frames, n_cams, 17, 3)
    cameras : CameraGroup

    Returns
    -------
    float
        NaN where the path cost measures none (another method or path cost).
    """
    rec = reconstruct_trial(keypoints, cameras, fps=fps, params=params or ReconstructionParams(), source=source)
    return float(rec.noise.sigma_px) if rec.noise is not None else float("nan")


def trial_time_offsets(projections: Mapping[int, tuple[_F, _F]], keypoints: ArrayLike, *,
                       min_confidence: float = MIN_CONFIDENCE) -> list[OffsetEstimate]:
    """Each camera's time offset in one trial, against the others' reconstruction held out from it.

    Parameters
    ----------
    projections : mapping of int to (ndarray, ndarray)
        Per camera, :func:`heldout_residuals`'s projections (unsmoothed,
        smoothed), each (n_frames, 17, 2) px.
    keypoints : ndarray, shape (n_frames, n_cams, 17, 3)
        The detections they are compared with.

    Returns
    -------
    list of OffsetEstimate
        Per camera the shift of its detections on top of the keypoints' clock
        (an estimate of nothing, NaN, for a camera without projections).
    """
    kp = np.asarray(keypoints, dtype=float)
    out = []
    for c in range(kp.shape[1]):
        if c not in projections:
            out.append(OffsetEstimate(np.nan, np.nan, 0))
            continue
        raw, smooth = projections[c]
        with np.errstate(invalid="ignore"):
            scored = np.isfinite(kp[:, c, :, :2]).all(axis=-1) & (kp[:, c, :, 2] >= min_confidence)
        out.append(estimate_time_offset(raw, np.where(scored[..., None], kp[:, c, :, :2], np.nan), smooth=smooth))
    return out


def pooled_time_offset(estimates: Sequence[OffsetEstimate], applied: ArrayLike) -> tuple[float, float]:
    """The inverse-variance mean of one camera's offsets over trials (applied + estimated) and its SE; NaN where none."""
    a = np.asarray(applied, dtype=float)
    known = [(a[i] + e.offset, e.se) for i, e in enumerate(estimates) if e.known and e.se > 0]
    if not known:
        return float("nan"), float("nan")
    k, se = np.array(known).T
    w = 1.0 / se ** 2
    return float((w * k).sum() / w.sum()), float(1.0 / np.sqrt(w.sum()))


@dataclass(frozen=True, eq=False)
class CameraCheck:
    """The rig check of a session: the tables and what was not scored."""

    heldout: tuple[HeldOut, ...]
    cameras: pd.DataFrame
    joints: pd.DataFrame
    min_confidence: float = MIN_CONFIDENCE
    ratio: float = OFFSET_RATIO
    significance: float = SIGNIFICANCE
    notes: tuple[str, ...] = field(default_factory=tuple)
    time_offsets: Mapping[tuple[str, str], OffsetEstimate] = field(default_factory=dict)
    misfit: bool = False
    noise_ratio: float = NOISE_RATIO
    ceilings_px: tuple[float, ...] = ()          # per camera of ``heldout[0].cameras``: HELDOUT_CEILING x diagonal

    @property
    def flagged(self) -> tuple[str, ...]:
        """Cameras flagged ``outlier`` (their pooled row: in the rounds or in any trial)."""
        pooled = self.cameras[self.cameras["trial"] == ALL_TRIALS]
        return tuple(pooled.loc[pooled["flag"] == "outlier", "camera"])

    @property
    def out_of_sync(self) -> tuple[str, ...]:
        """Cameras flagged ``out_of_sync`` in some trial (and not ``outlier``)."""
        pooled = self.cameras[self.cameras["trial"] == ALL_TRIALS]
        return tuple(pooled.loc[pooled["flag"] == "out_of_sync", "camera"])

    def flagged_trials(self, camera: str) -> tuple[str, ...]:
        """The trials whose row of ``camera`` is flagged (not ``ok``)."""
        t = self.cameras
        return tuple(t.loc[(t["camera"] == camera) & (t["trial"] != ALL_TRIALS) & (t["flag"] != "ok"), "trial"])

    @property
    def passed(self) -> bool:
        """No row flagged, no camera above the held-out ceiling, and the calibration fits the footage."""
        return not self.misfit and bool((self.cameras["flag"] == "ok").all()) and not self.above_ceiling

    @property
    def verdict(self) -> str:
        """One line: what the rig check found (the console's and the report's summary)."""
        if self.misfit:
            return (f"FAIL: the calibration does not fit this footage ({', '.join(self.flagged)} off by more than "
                    f"{self.noise_ratio:g} x the detector noise or far above the others); {REFINE_HINT}")
        parts = []
        if self.flagged:
            parts.append(f"calibration off for {', '.join(self.flagged)} ({REFINE_HINT})")
        if self.out_of_sync:
            parts.append(f"out of time: {', '.join(self.out_of_sync)} (set camera_frame_offsets in session.toml, "
                         "see frame_offset in camera_check.csv, or reconstruct --sync auto)")
        if self.above_ceiling:       # none stands out because all are off: never a PASS
            parts.append(f"held-out error above {HELDOUT_CEILING:.1%} of the image diagonal for "
                         f"{', '.join(self.above_ceiling)} (the calibration or the keypoints do not fit this footage)")
        return "FAIL: " + "; ".join(parts) if parts else "PASS: no camera flagged"

    @property
    def above_ceiling(self) -> dict[str, float]:
        """Cameras (not flagged) whose pooled median held-out error exceeds :data:`HELDOUT_CEILING` of their image.

        The flag compares cameras with each other; when the whole rig is off
        (every camera far from the others' reconstruction) none stands out,
        and "none flagged" would read as a healthy rig.
        """
        pooled = self.cameras[(self.cameras["trial"] == ALL_TRIALS) & (self.cameras["flag"] == "ok")]
        ceiling = dict(zip(self.heldout[0].cameras, self.ceilings_px)) if self.heldout else {}
        return {r.camera: float(r.median_px) for r in pooled.itertuples(index=False)
                if np.isfinite(r.median_px) and r.median_px > ceiling.get(r.camera, np.inf)}

    def flag_line(self) -> str:
        """``flagged: ...`` as the commands print it: never "none" while cameras are above the ceiling."""
        flagged = ", ".join(self.flagged) or "none"
        above = self.above_ceiling
        if not above:
            return f"flagged: {flagged}"
        listed = ", ".join(f"{c} {v:.0f} px" for c, v in above.items())
        return (f"flagged: {flagged}; above the ceiling ({HELDOUT_CEILING:.1%} of the image diagonal) of the median "
                f"held-out error: {listed}: the calibration or the keypoints do not fit this footage")


def check_trials(trials: Sequence[CheckedTrial], *, fps: float, params: ReconstructionParams | None = None,
                 min_confidence: float = MIN_CONFIDENCE, progress: bool = False,
                 applied: Mapping[str, ArrayLike] | None = None) -> CameraCheck:
    """The rig check of several trials of one rig, in rounds (module docstring).

    Parameters
    ----------
    trials : sequence of (str, ndarray, CameraGroup)
        Name, keypoints (n_frames, n_cams, 17, 3) and calibration of each trial,
        all with the same cameras in the same order.
    fps : float
    params : ReconstructionParams, optional
    min_confidence : float
    progress : bool
        A progress bar over the reconstructions (stderr).
    applied : mapping of str to ndarray, shape (n_cams,), optional
        Per trial, the time offsets (frames) already applied to its keypoints;
        the estimated ones are added to them in ``frame_offset``.

    Returns
    -------
    CameraCheck
        ``cameras`` (FORMATS.md ``camera_check.csv``: a row per camera and
        trial, then per camera the pooled trials as trial ``all``) and
        ``joints`` (``camera_check_joints.csv``, pooled over trials).
    """
    from tqdm import tqdm

    if not trials:
        raise InputError("no trial with keypoints2d to check the cameras on")
    names = trials[0][2].names
    for name, _, cams in trials:
        if cams.names != names:
            raise InputError(f"trial {name} has cameras {', '.join(cams.names)} but trial {trials[0][0]} has "
                             f"{', '.join(names)}: the rig check compares one rig's cameras")
    n_cams = len(names)
    if n_cams < MIN_CAMERAS:
        raise InputError(f"the session has {n_cams} cameras ({', '.join(names)}) but the rig check needs at least "
                         f"{MIN_CAMERAS}: with a camera held out, two others must remain to triangulate")
    final = {name: np.full((n_cams,) + kp.shape[:1] + (kp.shape[2], 2), np.nan) for name, kp, _ in trials}
    projections: dict[str, dict[int, tuple[_F, _F]]] = {name: {} for name, _, _ in trials}
    trial_index = np.concatenate([np.full(kp.shape[0], i) for i, (_, kp, _) in enumerate(trials)])
    bar = tqdm(total=n_cams * len(trials), desc="camera check", unit="reconstruction", disable=not progress or None,
               leave=False)
    flagged: list[int] = []
    held = list(range(n_cams))
    notes: list[str] = []
    noise = {name: trial_noise(kp, cams, fps=fps, params=params, source=name) for name, kp, cams in trials}
    pooled_noise = float(np.nanmedian(list(noise.values()))) if np.isfinite(list(noise.values())).any() \
        else float("nan")
    try:
        while True:
            for name, kp, cams in trials:
                res = heldout_residuals(kp, cams, fps=fps, params=params, min_confidence=min_confidence,
                                        source=name, held=held, exclude=flagged, progress=bar.update,
                                        projections=projections[name])
                final[name][held] = res[held]
            pooled = np.concatenate([final[name] for name, _, _ in trials], axis=1)
            stats = [camera_stats(pooled[c], trial_index) for c in held]
            flags = flag_cameras([st["offset_px"] for st in stats], [st["offset_se_px"] for st in stats],
                                 noise=pooled_noise)
            out = [i for i, f in enumerate(flags) if f == "outlier"]
            if not out:
                break
            if 2 * (len(flagged) + len(out)) >= n_cams:
                # Half the rig or more is off: no majority left to hold the rest against.
                flagged += [held[i] for i in out]
                break
            z = [stats[i]["offset_px"] / stats[i]["offset_se_px"] for i in out]
            worst = held[out[int(np.argmax(z))]]
            flagged.append(worst)
            held = [c for c in held if c != worst]
            if n_cams - len(flagged) < MIN_CAMERAS:
                notes.append(f"{len(flagged)} cameras flagged; fewer than {MIN_CAMERAS} left to check the rest on")
                break
            bar.total += len(held) * len(trials)
            notes.append(f"camera {names[worst]} flagged: the others were held out again without it")
    finally:
        bar.close()
    zero = np.zeros(n_cams)
    shifts = {name: np.asarray((applied or {}).get(name, zero), dtype=float) for name, _, _ in trials}
    times = {(name, names[c]): e for name, kp, _ in trials
             for c, e in enumerate(trial_time_offsets(projections[name], kp, min_confidence=min_confidence))}
    return _tables(trials, final, trial_index, [names[c] for c in flagged], min_confidence, notes,
                   noise=noise, pooled_noise=pooled_noise, times=times, applied=shifts)


def _tables(trials: Sequence[CheckedTrial], final: Mapping[str, _F], trial_index: NDArray[np.int_],
            flagged: Collection[str], min_confidence: float, notes: Sequence[str], *,
            noise: Mapping[str, float], pooled_noise: float, times: Mapping[tuple[str, str], OffsetEstimate],
            applied: Mapping[str, _F]) -> CameraCheck:
    names = trials[0][2].names
    rows: list[dict[str, Any]] = []
    notes = list(notes)
    groups: list[tuple[str, _F, NDArray[np.int_] | None]] = [(name, final[name], None) for name, _, _ in trials]
    groups.append((ALL_TRIALS, np.concatenate([final[name] for name, _, _ in trials], axis=1), trial_index))
    flags: list[Flag]
    worst: dict[str, set[str]] = {n: set() for n in names}
    for trial, res, index in groups:
        stats = [camera_stats(res[c], index) for c in range(len(names))]
        if trial == ALL_TRIALS:
            flags = []
            for name in names:
                # A camera out of time in its trials lands away from the others too: the time says why,
                # unless a trial of its own says its calibration is off.
                seen = worst[name]
                flags.append("outlier" if "outlier" in seen else "out_of_sync" if "out_of_sync" in seen
                             else "outlier" if name in flagged else "ok")
        else:
            flags = flag_cameras([st["offset_px"] for st in stats], [st["offset_se_px"] for st in stats],
                                 noise=noise[trial])
            # A camera out of time also lands away from the others; the time offset says why.
            flags = ["out_of_sync" if times[(trial, n)].significant() else f for n, f in zip(names, flags)]
        for c, (name, st, flag) in enumerate(zip(names, stats, flags)):
            if trial == ALL_TRIALS:
                k, k_se = pooled_time_offset([times[(t, name)] for t, _, _ in trials],
                                             [applied[t][c] for t, _, _ in trials])
                sigma, shift = pooled_noise, np.nan
            else:
                e = times[(trial, name)]
                k, k_se = (applied[trial][c] + e.offset, e.se) if e.known else (np.nan, np.nan)
                sigma, shift = noise[trial], applied[trial][c]
                worst[name].add(flag)
            rows.append({"camera": name, "trial": trial, **st, "flag": flag, "frame_offset": k,
                         "frame_offset_se": k_se, "noise_px": sigma, "frame_offset_applied": shift})
            if st["points"] == 0 and trial != ALL_TRIALS:
                notes.append(f"{trial}: camera {name} has no detection of confidence >= {min_confidence:g} "
                             "with a reconstructed point: not scored")
    pooled = groups[-1][1]
    joint_rows: list[dict[str, Any]] = []
    for c, name in enumerate(names):
        for j, joint in enumerate(JOINT_NAMES):
            r = pooled[c, :, j]
            ok = np.isfinite(r).all(axis=-1)
            err = np.linalg.norm(r[ok], axis=-1)
            joint_rows.append({"camera": name, "joint": joint, "points": int(ok.sum()),
                               "mean_px": float(err.mean()) if err.size else np.nan,
                               "median_px": float(np.median(err)) if err.size else np.nan})
    table = pd.DataFrame(rows, columns=list(CHECK_COLUMNS + EXTRA_COLUMNS))
    pooled_rows = table[table["trial"] == ALL_TRIALS]
    off = tuple(pooled_rows.loc[pooled_rows["flag"] == "outlier", "camera"])
    misfit = 2 * len(off) >= len(names)
    for r in pooled_rows.itertuples(index=False):
        where = [t for t in table.loc[(table["camera"] == r.camera) & (table["trial"] != ALL_TRIALS)
                                      & (table["flag"] == r.flag), "trial"]]
        if r.flag == "outlier":
            notes.append(f"camera {r.camera}: systematic offset {r.offset_px:.1f} px (detector noise "
                         f"{pooled_noise:.1f} px){' in ' + ', '.join(where) if where else ''}: its calibration "
                         f"does not fit this footage; {REFINE_HINT}")
        elif r.flag == "out_of_sync":
            lines = [f"{t} {applied[t][names.index(r.camera)] + times[(t, r.camera)].offset:+.2f} "
                     f"+- {times[(t, r.camera)].se:.2f}" for t in where]
            notes.append(f"camera {r.camera}: out of time by (frames, its frame i + k shows the others' frame i) "
                         f"{'; '.join(lines)}: set camera_frame_offsets in session.toml or reconstruct --sync auto")
    if misfit:
        notes.insert(0, f"the calibration does not fit this footage: {len(off)} of {len(names)} cameras "
                        f"({', '.join(off)}) are off; {REFINE_HINT}")
    heldouts = tuple(HeldOut(name, names, final[name]) for name, _, _ in trials)
    ceilings = tuple(HELDOUT_CEILING * float(np.hypot(*cam.size)) for cam in trials[0][2])
    return CameraCheck(heldouts, table, pd.DataFrame(joint_rows, columns=list(JOINT_COLUMNS)), min_confidence,
                       notes=tuple(notes), time_offsets=dict(times), misfit=misfit, ceilings_px=ceilings)
