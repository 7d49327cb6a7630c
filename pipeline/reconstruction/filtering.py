"""Zero-lag Butterworth smoothing, the biomechanics convention.

"4th order, 6 Hz" in biomechanics (Winter) means a 2nd-order low-pass run
forward and backward: zero phase lag, 4th order overall, and a -6 dB (not
-3 dB) point at the cutoff. We follow it: ``butter(order // 2, cutoff, fs=fs)``
as second-order sections through ``sosfiltfilt`` along axis 0 (time).

Gaps (NaN) are bridged by linear interpolation for filtering and put back
afterwards (leading and trailing gaps are held at the nearest sample while
filtering, then restored to NaN). :func:`fill_short_gaps` fills the interior
gaps of at most a given length for good, as the reconstruction does before
smoothing.
"""
import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.protocols.errors import InputError

# Series worked together: the gap bridging's dozen temporaries then stay near this many float64
# values whatever the trial's length (memory bounded by design, the result the same: each series
# is filtered on its own).
_CHUNK_VALUES = 2**17


def _column_chunks(n_frames: int, n_series: int) -> list[slice]:
    step = max(1, _CHUNK_VALUES // max(n_frames, 1))
    return [slice(c0, min(c0 + step, n_series)) for c0 in range(0, n_series, step)]


def butterworth_sos(cutoff_hz: float, *, fs: float, order: int = 4) -> NDArray[np.float64]:
    """Second-order sections of the single-pass filter whose forward-backward run has ``order``."""
    if order % 2 or order < 2:
        raise ValueError(f"order is the overall order of the zero-lag filter and must be even, got {order}")
    if not 0 < cutoff_hz < fs / 2:
        raise InputError(f"cutoff {cutoff_hz} Hz must lie between 0 and the Nyquist frequency {fs / 2} Hz (fs={fs})")
    from scipy.signal import butter  # scipy.signal takes ~0.5 s to import: not at CLI start-up

    with np.errstate(divide="ignore", invalid="ignore"):     # a gain of 0/0 far below any realisable cutoff
        return butter(order // 2, cutoff_hz, btype="low", fs=fs, output="sos")


def min_filter_length(*, order: int = 4) -> int:
    """Fewest frames the zero-lag filter of this overall order can filter.

    ``sosfiltfilt`` pads each end by its default ``padlen = 3 * (2 * len(sos) + 1
    - n)``, where n counts the first-order sections (zero ``b2`` and ``a2``),
    and needs more frames than that. The sections are the design's own (their
    number does not depend on the cutoff): order 4, one 2nd-order section,
    needs 10 frames.
    """
    return _sosfiltfilt_min_length(butterworth_sos(0.25, fs=1.0, order=order))


def lowest_cutoff(n_frames: int, *, fs: float, order: int = 4) -> float:
    """The lowest cutoff (Hz) a series of ``n_frames`` can realise: one cycle over it and ``sosfiltfilt``'s padding.

    ``sosfiltfilt`` extends the series by ``padlen`` reflected frames at each end
    (:func:`min_filter_length` - 1); below one cycle over that length a cutoff
    means nothing, and far below it the design is numerically singular
    (scipy's ``lfilter_zi``: ``LinAlgError`` at 1e-8 Hz).
    """
    padlen = min_filter_length(order=order) - 1
    return fs / (n_frames + 2 * padlen)


def _sosfiltfilt_min_length(sos: NDArray[np.float64]) -> int:
    first_order = min(int(np.sum(sos[:, 2] == 0)), int(np.sum(sos[:, 5] == 0)))
    return 3 * (2 * sos.shape[0] + 1 - first_order) + 1


def butterworth_filter(x: ArrayLike, cutoff_hz: float, *, fs: float, order: int = 4, axis: int = 0) -> NDArray[np.float64]:
    """Zero-lag low-pass filter along ``axis``, NaN gaps bridged and restored.

    Parameters
    ----------
    x : ndarray, shape (n_frames, ...)
        Any trailing shape; each series is filtered on its own.
    cutoff_hz : float
    fs : float
        Sampling rate, Hz.
    order : int
        Overall order of the forward-backward filter (even).

    Returns
    -------
    ndarray, same shape as ``x``
        NaN where ``x`` is NaN. Fewer frames than the filter needs raise
        InputError. A cutoff below :func:`lowest_cutoff` is the caller's to
        refuse where the user chose it (the reconstruction, ``stats``); here
        it filters, and only a numerically singular design raises.
    """
    x = np.asarray(x, dtype=float)
    sos = butterworth_sos(cutoff_hz, fs=fs, order=order)
    moved = np.moveaxis(x, axis, 0)
    n = moved.shape[0]
    need = _sosfiltfilt_min_length(sos)
    if n < need:
        raise InputError(f"a segment of {n} frames is too short to filter (needs at least {need})")
    flat = moved.reshape(n, -1)
    out = np.full(flat.shape, np.nan)
    from scipy.signal import sosfiltfilt

    for cols in _column_chunks(n, flat.shape[1]):
        part = flat[:, cols]
        finite = np.isfinite(part)
        some = np.flatnonzero(finite.any(axis=0))
        if some.size:
            try:
                filtered = sosfiltfilt(sos, bridge_gaps(part[:, some]), axis=0)
            except np.linalg.LinAlgError:    # the initial conditions of a design far below what n frames hold
                raise InputError(f"cutoff {cutoff_hz:g} Hz at {fs:g} Hz is numerically singular; a {n}-frame series "
                                 f"needs at least {lowest_cutoff(n, fs=fs, order=order):.4g} Hz") from None
            out[:, cols.start + some] = np.where(finite[:, some], filtered, np.nan)
    return np.moveaxis(out.reshape(moved.shape), 0, axis)


def bridge_gaps(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """Fill NaN runs along axis 0: linear between neighbours, constant at the ends.

    Parameters
    ----------
    x : ndarray, shape (n_frames, n_series)

    Returns
    -------
    ndarray, shape (n_frames, n_series)
        All-NaN series stay NaN.
    """
    n = x.shape[0]
    finite = np.isfinite(x)
    t = np.arange(n)[:, None]
    prev = np.maximum.accumulate(np.where(finite, t, -1), axis=0)
    nxt = np.minimum.accumulate(np.where(finite, t, n)[::-1], axis=0)[::-1]
    cols = np.broadcast_to(np.arange(x.shape[1]), x.shape)
    has_prev, has_next = prev >= 0, nxt < n
    x_prev = np.where(has_prev, x[np.clip(prev, 0, n - 1), cols], np.nan)
    x_next = np.where(has_next, x[np.clip(nxt, 0, n - 1), cols], np.nan)
    span = np.maximum(np.where(has_prev & has_next, nxt - prev, 1), 1)
    frac = np.where(has_prev & has_next, (t - prev) / span, 0.0)
    out = np.where(has_prev, x_prev + frac * np.where(has_next, x_next - x_prev, 0.0), x_next)
    return np.where(finite, x, out)


def short_gaps(missing: ArrayLike, max_gap: int) -> NDArray[np.bool_]:
    """Interior runs of missing samples of at most ``max_gap`` frames.

    Parameters
    ----------
    missing : ndarray of bool, shape (n_frames, ...)
        Each series along axis 0 on its own.
    max_gap : int

    Returns
    -------
    ndarray of bool, same shape
        True inside a run that has a present sample before and after it and at
        most ``max_gap`` frames; runs at the start or end never are.
    """
    missing = np.asarray(missing, dtype=bool)
    flat = missing.reshape(missing.shape[0], -1)
    n = flat.shape[0]
    t = np.arange(n)[:, None]
    prev = np.maximum.accumulate(np.where(~flat, t, -1), axis=0)
    nxt = np.minimum.accumulate(np.where(~flat, t, n)[::-1], axis=0)[::-1]
    interior = (prev >= 0) & (nxt < n)
    return (flat & interior & (nxt - prev - 1 <= max_gap)).reshape(missing.shape)


def fill_short_gaps(x: ArrayLike, max_gap: int) -> NDArray[np.float64]:
    """Linear interpolation across interior NaN gaps of at most ``max_gap`` frames.

    Parameters
    ----------
    x : ndarray, shape (n_frames, ...)
        Each series along axis 0 on its own.
    max_gap : int

    Returns
    -------
    ndarray, same shape
        Longer gaps and the leading and trailing NaN stay NaN.
    """
    x = np.asarray(x, dtype=float)
    flat = x.reshape(x.shape[0], -1)
    out = flat.copy()
    for cols in _column_chunks(flat.shape[0], flat.shape[1]):
        part = flat[:, cols]
        fill = short_gaps(~np.isfinite(part), max_gap)
        if fill.any():
            out[:, cols] = np.where(fill, bridge_gaps(part), part)
    return out.reshape(x.shape)
