"""Cameras out of time: each camera's 2D tracks moved onto the others' clock.

Convention (FORMATS.md): a camera off by k frames shows, in its frame
``i + k``, the instant of the other cameras' frame ``i`` (k may be fractional).
:func:`shift_tracks` takes camera c's frame ``i + k_c`` as frame ``i``,
interpolating linearly in time between the two frames around a fractional
``i + k_c``; a frame whose source lies outside the recording (or next to a
missing detection) becomes NaN.

Where the offsets come from (:func:`trial_offsets`): the trial's
``camera_frame_offsets`` in session.toml, else the calibration's
``[metadata] frame_offsets``; cameras not listed are off by 0.
"""
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.protocols.errors import InputError

if TYPE_CHECKING:
    from sportspose.pipeline.camera.group import CameraGroup
    from sportspose.protocols.session import Trial

_F = NDArray[np.float64]
SYNC_MODES = ("session", "auto", "off")
# A fractional part this close to 0 or 1 is an integer shift (no interpolation).
_WHOLE = 1e-9


@dataclass(frozen=True)
class AppliedOffsets:
    """The offsets a reader applied to one trial, and what they cost.

    Attributes
    ----------
    cameras : tuple of str
    offsets : ndarray, shape (n_cams,)
        Frames, the convention of ``camera_frame_offsets``.
    source : str
        ``session.toml``, ``calibration.toml``, ``estimated`` or ``none``.
    lost : ndarray of int, shape (n_cams,)
        Per camera, the frames whose source left the recording (now NaN).
    """

    cameras: tuple[str, ...]
    offsets: _F
    source: str
    lost: NDArray[np.int64]

    def describe(self) -> str | None:
        """One line for the log, or None where nothing was shifted."""
        moved = [f"{n} {k:+g}" for n, k in zip(self.cameras, self.offsets) if k]
        if not moved:
            return None
        lost = [f"{n} {int(m)}" for n, m in zip(self.cameras, self.lost) if m]
        tail = f"; frames that left the recording (now missing): {', '.join(lost)}" if lost else ""
        return f"camera time offsets from {self.source} applied (frames): {', '.join(moved)}{tail}"


def shift_tracks(keypoints: ArrayLike, offsets: ArrayLike) -> tuple[_F, NDArray[np.int64]]:
    """Each camera's tracks moved onto the common clock: output frame i is camera c's frame ``i + offsets[c]``.

    Parameters
    ----------
    keypoints : ndarray, shape (n_frames, n_cams, ...)
        Per frame and camera any trailing shape: (17, 3) keypoints with their
        confidence, (n_points, 2) corners. NaN where missing.
    offsets : ndarray, shape (n_cams,)
        Frames (fractional allowed), finite.

    Returns
    -------
    shifted : ndarray, shape (n_frames, n_cams, ...)
        Linear interpolation between frames ``floor(i + k)`` and the next; NaN
        where either of them is missing (a whole frame is copied as it is) or
        outside the recording.
    lost : ndarray of int, shape (n_cams,)
        Output frames per camera whose source lies outside the recording.
    """
    kp = np.asarray(keypoints, dtype=float)
    k = np.asarray(offsets, dtype=float).ravel()
    if kp.ndim < 2 or k.size != kp.shape[1]:
        raise InputError(f"offsets has {k.size} values but keypoints of shape {kp.shape} have "
                         f"{kp.shape[1] if kp.ndim >= 2 else 0} cameras")
    if not np.isfinite(k).all():
        raise InputError(f"offsets {k.tolist()} hold a non-finite value; expected finite frames")
    n = kp.shape[0]
    src = np.arange(n)[:, None] + k[None, :]                  # (n_frames, n_cams) source time
    base = np.floor(src)
    frac = src - base
    whole = (frac < _WHOLE) | (frac > 1.0 - _WHOLE)
    base = np.where(frac > 1.0 - _WHOLE, base + 1.0, base)
    frac = np.where(whole, 0.0, frac)
    nxt = base + np.where(whole, 0.0, 1.0)
    inside = (base >= 0) & (nxt <= n - 1)
    lo = np.clip(base, 0, n - 1).astype(np.intp)
    hi = np.clip(nxt, 0, n - 1).astype(np.intp)
    cams = np.arange(kp.shape[1])[None, :]
    f = frac.reshape(frac.shape + (1,) * (kp.ndim - 2))
    out = (1.0 - f) * kp[lo, cams] + f * kp[hi, cams]
    out[~inside] = np.nan
    return out, (~inside).sum(axis=0).astype(np.int64)


def trial_offsets(cameras: Sequence[str], trial_table: Mapping[str, float] | None,
                  calibration_table: Mapping[str, float], *, calibration_cameras: Sequence[str] | None = None,
                  source: object = None) -> tuple[_F, str]:
    """The offset of each camera of a trial, and where it came from.

    Parameters
    ----------
    cameras : sequence of str
        The trial's cameras, in its keypoints' order.
    trial_table : mapping or None
        session.toml's ``camera_frame_offsets`` of the trial (None: not given).
        It wins over the calibration's as a whole: cameras it does not list are off by 0.
    calibration_table : mapping
        calibration.toml's ``[metadata] frame_offsets``.
    calibration_cameras : sequence of str, optional
        Every camera of the calibration (default ``cameras``): a trial table
        naming another camera is refused.
    source : object, optional
        Named in messages (session.toml).

    Returns
    -------
    offsets : ndarray, shape (n_cams,)
    origin : str
        ``session.toml``, ``calibration.toml`` or ``none``.
    """
    known = list(calibration_cameras) if calibration_cameras is not None else list(cameras)
    if trial_table is not None:
        unknown = [n for n in trial_table if n not in known]
        if unknown:
            where = f"{source}: " if source is not None else ""
            raise InputError(f"{where}camera_frame_offsets names cameras {', '.join(unknown)}, which the "
                             f"calibration lacks (it has {', '.join(known)})")
        table, origin = trial_table, "session.toml"
    else:
        table, origin = calibration_table, "calibration.toml"
    offsets = np.array([float(table.get(n, 0.0)) for n in cameras])
    return offsets, origin if offsets.any() else "none"


def check_offsets_fit(offsets: ArrayLike, cameras: Sequence[str], n_frames: int, *, source: object = None) -> None:
    """InputError naming a camera whose offset leaves it fewer than 2 frames of the recording."""
    k = np.asarray(offsets, dtype=float)
    bad = [f"{n} ({v:+g} frames)" for n, v in zip(cameras, k) if abs(v) > n_frames - 2]
    if bad:
        where = f"{source}: " if source is not None else ""
        raise InputError(f"{where}camera time offsets {', '.join(bad)} leave no frame of the recording of "
                         f"{n_frames} frames in common with the others")


def apply_offsets(keypoints: ArrayLike, cameras: Sequence[str], offsets: ArrayLike, origin: str, *,
                  source: object = None) -> tuple[_F, AppliedOffsets]:
    """:func:`shift_tracks` of a trial's keypoints after :func:`check_offsets_fit`, with the record of it.

    Parameters
    ----------
    keypoints : ndarray, shape (n_frames, n_cams, 17, 3)
    cameras : sequence of str, length n_cams
    offsets : ndarray, shape (n_cams,)
    origin : str
        Where the offsets came from, for the record.

    Returns
    -------
    keypoints : ndarray, shape (n_frames, n_cams, 17, 3)
        The input itself where every offset is 0.
    applied : AppliedOffsets
    """
    kp = np.asarray(keypoints, dtype=float)
    k = np.asarray(offsets, dtype=float)
    if not k.any():
        return kp, AppliedOffsets(tuple(cameras), np.zeros(len(cameras)), "none", np.zeros(len(cameras), np.int64))
    check_offsets_fit(k, cameras, kp.shape[0], source=source)
    shifted, lost = shift_tracks(kp, k)
    return shifted, AppliedOffsets(tuple(cameras), k.copy(), origin, lost)


# -- estimating an offset from the tracks ------------------------------------
MAX_SEARCH = 10           # frames either way the coarse search tries
MAX_SE = 0.5              # frames: a standard error above this cannot tell the offset (the motion is too slow)
MIN_POINTS = 30           # joint-frames an estimate needs
BLOCK_FRAMES = 8          # the track is cut into blocks of this many frames for the standard error
MIN_CLUSTERS = 6          # blocks the standard error needs (at least 48 frames)
MIN_SPEED_PX = 1.0        # px per frame (RMS) the joints must move across the image to tell an offset
MODEL_PX = 0.5            # px of error that may follow the motion (a floor under the standard error)
SYNC_SIGNIFICANCE_Z = 3.29  # two-sided 0.001 of a normal: the offset is significant beyond z standard errors
OUT_OF_SYNC_FRAMES = 0.5  # and out of sync when at least this far off
_MAD_TO_SD = 1.482602218505602


@dataclass(frozen=True)
class OffsetEstimate:
    """One camera's time offset against the others, from its tracks.

    ``offset`` (frames) is NaN where the motion is too slow to tell (``se``
    above :data:`MAX_SE`, the joints slower than :data:`MIN_SPEED_PX` across
    the image, or fewer than :data:`MIN_POINTS` points); ``cost`` holds the
    median residual (px) at each integer shift in ``shifts``; ``speed_px``
    the joints' speed across the image, px per frame, weighted by the motion.
    """

    offset: float
    se: float
    points: int
    shifts: tuple[int, ...] = ()
    cost: tuple[float, ...] = ()
    speed_px: float = float("nan")

    @property
    def known(self) -> bool:
        return bool(np.isfinite(self.offset))

    def significant(self, *, z: float = SYNC_SIGNIFICANCE_Z, frames: float = OUT_OF_SYNC_FRAMES) -> bool:
        """Off by at least ``frames`` and by more than ``z`` standard errors."""
        return self.known and abs(self.offset) >= frames and abs(self.offset) > z * self.se


def _demeaned(a: _F, w: _F) -> _F:
    """``a`` (n_frames, n_joints, 2) minus its weighted mean per joint (the joint's systematic offset)."""
    sw = w.sum(axis=0)
    mean = np.where(sw[:, None] > 0, (w[..., None] * a).sum(axis=0) / np.where(sw > 0, sw, 1.0)[:, None], 0.0)
    return a - mean


def estimate_time_offset(projected: ArrayLike, detected: ArrayLike, *, smooth: ArrayLike | None = None,
                         max_offset: int = MAX_SEARCH, iterations: int = 20) -> OffsetEstimate:
    """The shift s (frames) of a camera's detections that best fits the others' reconstruction.

    The model: ``detected[i + s] = projected[i] + b_j + noise``, with ``b_j`` a
    constant per joint (the detector's and the calibration's systematic
    offsets, which a time shift cannot make). A coarse search over whole
    shifts (median residual) is refined by Gauss-Newton on the track's
    velocity, with Huber weights (1.345 robust sigmas). The standard error is
    a delete-one-block jackknife over blocks of :data:`BLOCK_FRAMES` frames
    (all joints of a block together): errors correlated in time (detector
    drift, the others' smoothed reconstruction) or across the joints of the
    view (a camera's shake) widen it, as they should.

    Parameters
    ----------
    projected : ndarray, shape (n_frames, n_joints, 2)
        The reconstruction from the other cameras projected into this one, px,
        on their clock; NaN where there is none. Smooth in time.
    detected : ndarray, shape (n_frames, n_joints, 2)
        This camera's detections on the same frames (offsets already applied
        included), px; NaN where not scored.
    smooth : ndarray, shape (n_frames, n_joints, 2), optional
        The same projection of the smoothed reconstruction, whose velocity is
        the regressor; ``projected`` is then best the unsmoothed one. (A
        low-pass filter's error follows the motion's curvature, which in a
        short trial correlates with its velocity and would pass for an offset.)
        Default: ``projected`` gives both.
    max_offset : int
        Whole shifts -max_offset .. max_offset are searched.

    Returns
    -------
    OffsetEstimate
        ``offset`` is s: detected frame ``i + s`` shows projected frame ``i``
        (the convention of ``camera_frame_offsets``, on top of what was applied).
    """
    Q = np.asarray(projected, dtype=float)
    D = np.asarray(detected, dtype=float)
    if Q.shape != D.shape or Q.ndim != 3 or Q.shape[-1] != 2:
        raise InputError(f"projected has shape {Q.shape} and detected {D.shape}; expected both (n_frames, n_joints, 2)")
    S = Q if smooth is None else np.asarray(smooth, dtype=float)
    if S.shape != Q.shape:
        raise InputError(f"smooth has shape {S.shape} but projected {Q.shape}")
    n = Q.shape[0]
    max_offset = int(min(max_offset, max(n - 3, 0)))
    velocity = np.gradient(S, axis=0) if n >= 2 else np.full_like(Q, np.nan)

    def residual(s: float) -> tuple[_F, _F]:
        # Q(u - s): the projection moved onto the detections' clock, and its velocity there.
        moved, _ = shift_tracks(np.stack([Q, velocity], axis=1), np.array([-s, -s]))
        return moved[:, 0] - D, moved[:, 1]

    shifts = tuple(range(-max_offset, max_offset + 1))
    cost: list[float] = []
    for whole_shift in shifts:   # a few whole shifts, each vectorised over frames and joints
        r, _ = residual(float(whole_shift))
        ok = np.asarray(np.isfinite(r).all(axis=-1))
        cost.append(float(np.median(np.linalg.norm(_demeaned(np.where(ok[..., None], r, 0.0), ok.astype(float))[ok],
                                                   axis=-1))) if ok.sum() >= MIN_POINTS else np.nan)
    c = np.asarray(cost)
    if not np.isfinite(c).any():
        return OffsetEstimate(np.nan, np.nan, 0, shifts, tuple(cost))
    s: float = float(shifts[int(np.nanargmin(c))])
    # Clusters for the standard error: blocks of BLOCK_FRAMES frames, all joints together (errors are
    # correlated in time, the others' smoothed reconstruction and a detector's drift, and across the joints
    # of one view, a camera's shake).
    cluster = np.broadcast_to((np.arange(n) // BLOCK_FRAMES)[:, None], Q.shape[:2])
    se, points = np.nan, 0
    w_prev = None
    for _ in range(iterations):
        r, g = residual(s)
        ok = np.asarray(np.isfinite(r).all(axis=-1) & np.isfinite(g).all(axis=-1))
        points = int(ok.sum())
        if points < MIN_POINTS:
            return OffsetEstimate(np.nan, np.nan, points, shifts, tuple(cost))
        r0, g0 = np.where(ok[..., None], r, 0.0), np.where(ok[..., None], g, 0.0)
        w = ok.astype(float) if w_prev is None else np.where(ok, w_prev, 0.0)
        rt, gt = _demeaned(r0, w), _demeaned(g0, w)
        a_k = np.bincount(cluster.ravel(), (w[..., None] * rt * gt).sum(axis=-1).ravel(), minlength=cluster.max() + 1)
        b_k = np.bincount(cluster.ravel(), (w[..., None] * gt * gt).sum(axis=-1).ravel(), minlength=cluster.max() + 1)
        gg = float(b_k.sum())
        if not gg > 0:
            return OffsetEstimate(np.nan, np.nan, points, shifts, tuple(cost))
        delta = float(a_k.sum()) / gg
        e = np.where(ok[..., None], rt - delta * gt, np.nan)
        sigma = _MAD_TO_SD * float(np.nanmedian(np.abs(e[ok])))
        norm = np.linalg.norm(np.nan_to_num(e), axis=-1)
        huber = 1.345 * sigma * np.sqrt(2.0)
        w_prev = np.where(norm <= huber, 1.0, huber / np.maximum(norm, 1e-12))
        # Delete-one-cluster jackknife of the step (a ratio of sums over clusters).
        used = b_k > 0
        k = int(used.sum())
        if k >= MIN_CLUSTERS:
            rest = (a_k.sum() - a_k[used]) / np.maximum(gg - b_k[used], 1e-300)
            se = float(np.sqrt((k - 1) / k * ((rest - rest.mean()) ** 2).sum()))
        else:
            se = np.nan
        step = float(np.clip(delta, -1.0, 1.0))            # one frame at most per step: the model is linear locally
        s = float(np.clip(s + step, -max_offset, max_offset))
        if abs(step) < 1e-4:
            break
    # How fast the joints move across this image, px per frame, weighted by the motion itself (sum |v|^2 /
    # sum |v|: still frames, which tell nothing, do not dilute it). An error of MODEL_PX that follows the
    # motion (a detector lagging, the smoothing) shifts the estimate by up to MODEL_PX / speed frames: a
    # floor under the standard error; below MIN_SPEED_PX no offset can be told at all.
    moving = float((w * np.linalg.norm(gt, axis=-1)).sum())
    speed = gg / moving if moving > 0 else 0.0
    se = float(np.hypot(se, MODEL_PX / speed)) if speed > 0 else np.inf
    if not (np.isfinite(se) and se <= MAX_SE and speed >= MIN_SPEED_PX):
        return OffsetEstimate(np.nan, se, points, shifts, tuple(cost), speed)
    return OffsetEstimate(s, se, points, shifts, tuple(cost), speed)


def session_offsets(trial: "Trial", calibration: "CameraGroup", cameras: Sequence[str]) -> tuple[_F, str]:
    """:func:`trial_offsets` of a session's trial: its ``camera_frame_offsets``, else the calibration's.

    Parameters
    ----------
    trial : Trial
    calibration : CameraGroup
        The whole calibration (the trial's table may name only its cameras).
    cameras : sequence of str
        The trial's keypoints' cameras, in order.
    """
    table = None if trial.camera_frame_offsets is None else dict(trial.camera_frame_offsets)
    return trial_offsets(cameras, table, calibration.frame_offsets, calibration_cameras=calibration.names,
                         source=f"trial {trial.name}")
