"""Frame synchronisation of marker and markerless streams.

The two systems share a hardware trigger (paper Sec. 5.1): marker frame
``i + marker_frame_offset`` belongs to markerless frame ``i``, and the rates
must match. This module applies the offset, checks or resamples the rate, and
checks the offset independently by cross-correlating joint velocities.
"""
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.reconstruction.biquad import MIN_FRAMES, butterworth_zero_lag
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath

# Rates are equal when they differ by less than this fraction (QTM writes 90.0
# as 89.99999 in float32).
_RATE_RTOL = 1e-4


def check_rates(marker_rate: float, fps: float, *, source: StrPath | None = None, resample: bool = False) -> bool:
    """Raise InputError unless the marker rate matches the markerless rate.

    Parameters
    ----------
    marker_rate, fps : float
        Hz.
    source : str or Path, optional
        The marker file, named in the message.
    resample : bool, keyword-only
        When True a mismatch is allowed (the caller resamples); returns False then.

    Returns
    -------
    bool
        True where the rates match.
    """
    if abs(marker_rate - fps) <= _RATE_RTOL * fps:
        return True
    if resample:
        return False
    where = f"{source}: " if source is not None else ""
    raise InputError(f"{where}marker rate is {marker_rate:g} Hz but the session's markerless fps is "
                     f"{fps:g} Hz; the streams must be frame-synchronised at one rate "
                     f"(or ask for resampling: --resample)")


def resample(positions: ArrayLike, rate: float, new_rate: float, *, start: float = 0.0) -> NDArray[np.float64]:
    """Resample trajectories to another rate by linear interpolation in time.

    A new sample is NaN when either neighbouring old sample is NaN, so gaps
    stay gaps and are never bridged.

    Parameters
    ----------
    positions : ndarray, shape (n_frames, ...)
        Time on axis 0.
    rate, new_rate : float
        Hz. Sample ``k`` of the input is at time ``k / rate``.
    start : float, keyword-only
        Time of the first new sample in input frames (>= 0): new sample ``k``
        is at time ``(start + k * rate / new_rate) / rate``.

    Returns
    -------
    ndarray, shape (n_new, ...)
        ``n_new = floor((n_frames - 1 - start) * new_rate / rate) + 1``.
    """
    positions = np.asarray(positions, dtype=float)
    n = positions.shape[0]
    if n == 0:
        return positions.copy()
    n_new = max(int(np.floor((n - 1 - start) * new_rate / rate + 1e-9)) + 1, 0)
    t = start + np.arange(n_new) * (rate / new_rate)  # in input frames
    lo = np.clip(np.floor(t).astype(int), 0, n - 1)
    hi = np.clip(lo + 1, 0, n - 1)
    frac = (t - lo).reshape((-1,) + (1,) * (positions.ndim - 1))
    # NaN * 0 is NaN, so a gap on either side makes the sample a gap.
    return positions[lo] * (1.0 - frac) + positions[hi] * frac


def resample_synchronised(positions: ArrayLike, rate: float, fps: float,
                          offset: int) -> tuple[NDArray[np.float64], int]:
    """Resample a marker stream to ``fps`` so that an integer offset stays exact.

    ``offset`` counts marker frames at the file's ``rate``: markerless frame 0
    is at marker time ``offset / rate``. Rounding that to a whole frame at
    ``fps`` would shift the streams by up to half a frame (5.6 ms at 90 Hz,
    tens of mm for a fast wrist); instead the new grid starts at the fraction of
    a frame that makes the rounded offset land exactly on that instant.

    Parameters
    ----------
    positions : ndarray, shape (n_marker_frames, ...)
    rate, fps : float
        Marker rate and markerless rate, Hz.
    offset : int
        ``marker_frame_offset`` in marker frames at ``rate``.

    Returns
    -------
    positions : ndarray, shape (n_new, ...)
        At ``fps``; row ``i + new_offset`` is markerless frame ``i``.
    new_offset : int
        The offset in frames at ``fps``.
    """
    exact = offset * fps / rate  # marker time of markerless frame 0, in frames at fps
    new_offset = int(np.floor(exact + 1e-9))
    # New sample k is at marker time (k + exact - new_offset) / fps: the first one
    # within a frame after marker frame 0, and sample new_offset + i on markerless frame i.
    start = max(exact - new_offset, 0.0) * rate / fps  # in input frames
    return resample(positions, rate, fps, start=start), new_offset


def apply_offset(positions: ArrayLike, n_frames: int, offset: int) -> NDArray[np.float64]:
    """Cut (and NaN-pad) a marker stream onto the markerless frames.

    Parameters
    ----------
    positions : ndarray, shape (n_marker_frames, ...)
    n_frames : int
        Number of markerless frames.
    offset : int
        Marker frame that matches markerless frame 0 (may be negative).

    Returns
    -------
    ndarray, shape (n_frames, ...)
        Row ``i`` is marker frame ``i + offset``; NaN where that frame does not exist.
    """
    positions = np.asarray(positions, dtype=float)
    out = np.full((n_frames,) + positions.shape[1:], np.nan)
    src = np.arange(n_frames) + int(offset)
    ok = (src >= 0) & (src < positions.shape[0])
    out[ok] = positions[src[ok]]
    return out


@dataclass(frozen=True)
class SyncCheck:
    """Result of the cross-correlation check of one trial.

    ``lag`` is in frames: marker frame ``i + offset + lag`` matches markerless
    frame ``i`` best, so 0 means the stated offset is confirmed. ``ok`` is False
    when ``|lag|`` exceeds the tolerance; ``lag`` is None when too few frames
    overlap to tell, with ``reason`` saying why.
    """

    trial: str
    offset: int
    lag: int | None
    correlation: float
    tolerance: int
    n_frames: int
    reason: str | None = None

    @property
    def ok(self) -> bool:
        return self.lag is not None and abs(self.lag) <= self.tolerance

    def describe(self) -> str:
        if self.lag is None:
            return f"{self.trial}: sync not checked ({self.reason})"
        verdict = "confirmed" if self.ok else "DISAGREES"
        return (f"{self.trial}: marker_frame_offset {self.offset}, velocity cross-correlation best at "
                f"lag {self.lag:+d} frames (r = {self.correlation:.2f}) - {verdict}")


def joint_velocity(points: ArrayLike) -> NDArray[np.float64]:
    """Velocity of every joint between consecutive frames, one channel per joint and axis.

    Signed velocity components rather than speed magnitudes: they change sign
    with the direction of motion, which sharpens the correlation peak for slow,
    smooth movements whose speed profile alone is flat.

    Parameters
    ----------
    points : ndarray, shape (n_frames, n_joints, 3)

    Returns
    -------
    ndarray, shape (n_frames - 1, n_joints * 3)
        Length units per frame; NaN where the joint is missing in either frame.
    """
    points = np.asarray(points, dtype=float)
    # Explicit width: with one frame there are no rows, and reshape(0, -1) cannot infer it.
    return np.diff(points, axis=0).reshape(max(points.shape[0] - 1, 0), int(np.prod(points.shape[1:])))


def cross_correlate_lag(reference: ArrayLike, signal: ArrayLike, *, offset: int = 0, max_lag: int = 10,
                        min_overlap: int = 20) -> tuple[int | None, float]:
    """Lag that best aligns two multichannel signals by normalised cross-correlation.

    Each channel (joint) is centred on its own mean over the overlapping
    samples, then products are pooled over samples and channels; so joints that
    drop in and out (marker gaps) do not make steps in the signal.

    Parameters
    ----------
    reference : ndarray, shape (n_ref, n_channels)
        Marker-derived signal, indexed by marker frame.
    signal : ndarray, shape (n, n_channels)
        Markerless signal; sample ``i`` nominally matches ``reference[i + offset]``.
    offset : int, keyword-only
    max_lag : int, keyword-only
        Lags ``-max_lag .. max_lag`` are tried.
    min_overlap : int, keyword-only
        Fewest samples (frames with at least one channel in both) a lag needs.

    Returns
    -------
    lag : int or None
        None when no lag had ``min_overlap`` samples.
    correlation : float
        Pooled correlation at that lag (NaN when lag is None).
    """
    reference, signal = (np.asarray(x, dtype=float) for x in (reference, signal))
    channels = int(np.prod(signal.shape[1:]))
    reference = reference.reshape(len(reference), channels)  # explicit width: either may have no rows
    signal = signal.reshape(len(signal), channels)
    if len(reference) == 0 or len(signal) == 0:   # a one-frame recording has no velocity
        return None, float("nan")
    # Only lags that leave min_overlap frames inside the reference can score: the work is bounded by the
    # recordings' lengths whatever max_lag says (--max-lag 100000 on a 60-frame trial).
    lo = max(-max_lag, min(min_overlap, len(signal)) - offset - len(signal))
    hi = min(max_lag, len(reference) - min(min_overlap, len(reference)) - offset)
    if lo > hi:
        return None, float("nan")
    lags = np.arange(lo, hi + 1)
    idx = np.arange(signal.shape[0])[None, :] + offset + lags[:, None]  # (L, n)
    inside = (idx >= 0) & (idx < reference.shape[0])
    ref = reference[np.clip(idx, 0, max(reference.shape[0] - 1, 0))]  # (L, n, C)
    ref = np.where(inside[..., None], ref, np.nan)
    sig = np.broadcast_to(signal, ref.shape)
    ok = np.isfinite(ref) & np.isfinite(sig)
    n = ok.sum(axis=1)  # (L, C)
    safe_n = np.maximum(n, 1)
    rm = np.where(ok, ref, 0.0).sum(1) / safe_n
    sm = np.where(ok, sig, 0.0).sum(1) / safe_n
    rc = np.where(ok, ref - rm[:, None], 0.0)
    sc = np.where(ok, sig - sm[:, None], 0.0)
    denom = np.sqrt((rc ** 2).sum((1, 2)) * (sc ** 2).sum((1, 2)))
    frames = ok.any(axis=2).sum(axis=1)
    corr = np.divide((rc * sc).sum((1, 2)), denom, out=np.full(lags.shape, np.nan),
                     where=(denom > 0) & (frames >= min_overlap))
    if not np.isfinite(corr).any():
        return None, float("nan")
    best = int(np.nanargmax(corr))
    return int(lags[best]), float(corr[best])


def check_offset(trial: str, reference_joints: ArrayLike, markerless_joints: ArrayLike, *, offset: int, fps: float,
                 max_lag: int = 10, tolerance: int = 1, min_overlap: int = 20, cutoff_hz: float = 6.0) -> SyncCheck:
    """Check ``marker_frame_offset`` by cross-correlating joint velocities.

    Both streams are low-pass filtered first (zero-lag Butterworth, ``cutoff_hz``)
    so that frame-to-frame jitter of the markerless joints does not swamp the
    velocity; the filter has no lag, so it cannot shift the result. It is the
    reconstruction's filter computed in numpy (:mod:`~sportspose.pipeline.reconstruction.biquad`),
    so the QA of poses3d never imports scipy.signal.

    Parameters
    ----------
    trial : str
    reference_joints : ndarray, shape (n_marker_frames, n_joints, 3)
        Marker-derived joints over the whole marker recording (before the offset is applied).
    markerless_joints : ndarray, shape (n_frames, n_joints, 3)
    offset : int, keyword-only
    fps : float, keyword-only
        Common rate, Hz.
    max_lag, tolerance, min_overlap : int, keyword-only
        Search range, accepted ``|lag|`` and fewest overlapping frames, in frames.
    cutoff_hz : float, keyword-only

    Returns
    -------
    SyncCheck
    """
    ref_vel = joint_velocity(_smooth(reference_joints, cutoff_hz, fps))
    sig_vel = joint_velocity(_smooth(markerless_joints, cutoff_hz, fps))
    lag, corr = cross_correlate_lag(ref_vel, sig_vel, offset=offset, max_lag=max_lag,
                                    min_overlap=min_overlap)
    n = int(np.isfinite(sig_vel).any(axis=-1).sum())
    reason = None if lag is not None else f"fewer than {min_overlap} frames with velocities in both streams"
    return SyncCheck(trial, int(offset), lag, corr, int(tolerance), n, reason)


def _smooth(points: ArrayLike, cutoff_hz: float, fps: float) -> NDArray[np.float64]:
    points = np.asarray(points, dtype=float)
    if points.shape[0] < MIN_FRAMES or cutoff_hz >= fps / 2:
        return points
    try:
        return butterworth_zero_lag(points, cutoff_hz, fs=fps)
    except InputError:  # a gap-free stretch too short to filter: compare unfiltered
        return points
