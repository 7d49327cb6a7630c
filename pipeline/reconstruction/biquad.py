"""The zero-lag 4th-order Butterworth of :mod:`.filtering` in numpy alone.

``import scipy.signal`` takes about a second (it loads all of scipy.signal's
submodules), and the QA of poses3d needs only this one filter (the sync
check smooths both streams before it cross-correlates them). Here the filter
is computed as scipy computes it, step for step:

- design: ``butter(2, cutoff, fs=fs)``, the bilinear transform with
  pre-warping, in closed form for one second-order section;
- ``sosfiltfilt`` with its defaults: odd extension by ``padlen = 9`` samples
  at each end, the forward pass started from ``sosfilt_zi`` times the first
  sample, the backward pass from ``sosfilt_zi`` times the last output.

Each pass is the recurrence of the transposed direct form II,
``s[k+1] = A s[k] + B x[k]``, ``y[k] = b0 x[k] + s[k][0]``, solved without a
loop over frames: in the eigenbasis of ``A`` (its two poles) it is two
first-order recurrences, each an inclusive scan by recursive doubling
(``log2(n)`` vectorised steps). The filter is stable (poles inside the unit
circle), so the doubled powers only shrink. Tests check it against scipy.
"""
import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.protocols.errors import InputError

#: Samples of odd extension at each end, as ``sosfiltfilt``'s default for one
#: second-order section: ``3 * (2 * 1 + 1)``.
PADLEN = 9
#: Fewest frames the filter takes (``sosfiltfilt`` needs more than ``padlen``).
MIN_FRAMES = PADLEN + 1


def butter2_lowpass(cutoff_hz: float, *, fs: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Coefficients of ``scipy.signal.butter(2, cutoff_hz, fs=fs)``, the single pass.

    Returns
    -------
    b, a : ndarray, shape (3,)
        Numerator and denominator, ``a[0] == 1``.
    """
    if not 0 < cutoff_hz < fs / 2:
        raise InputError(f"cutoff {cutoff_hz} Hz must lie between 0 and the Nyquist frequency {fs / 2} Hz (fs={fs})")
    k = np.tan(np.pi * cutoff_hz / fs)          # pre-warped analog cutoff, in units of 2 fs
    norm = 1.0 / (1.0 + np.sqrt(2.0) * k + k * k)
    b0 = k * k * norm
    b = np.array([b0, 2.0 * b0, b0])
    a = np.array([1.0, 2.0 * (k * k - 1.0) * norm, (1.0 - np.sqrt(2.0) * k + k * k) * norm])
    return b, a


def _state_space(b: NDArray[np.float64], a: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``A`` (2, 2) and ``B`` (2,) of the transposed direct form II, as ``lfilter`` runs it."""
    A = np.array([[-a[1], 1.0], [-a[2], 0.0]])
    B = b[1:] - a[1:] * b[0]
    return A, B


def steady_state(b: NDArray[np.float64], a: NDArray[np.float64]) -> NDArray[np.float64]:
    """The state after a unit step has settled: ``scipy.signal.lfilter_zi(b, a)``, shape (2,)."""
    A, B = _state_space(b, a)
    return np.asarray(np.linalg.solve(np.eye(2) - A, B), dtype=np.float64)


def _scan(v: NDArray[np.complex128], lam: complex) -> NDArray[np.complex128]:
    """``w[k] = sum_{j <= k} lam ** (k - j) * v[j]`` along axis 0.

    Recursive doubling: after the step of span ``d`` each ``w[k]`` holds its
    last ``2 d`` terms. It stops once ``|lam| ** d`` is below double precision:
    older terms can no longer change a sum (``|lam| < 1``, so for the 6 Hz
    filter at 90 Hz that is after 7 steps, whatever the length).
    """
    w = v.copy()
    tmp = np.empty_like(w)
    power = complex(lam)
    span = 1
    n = w.shape[0]
    while span < n and abs(power) > 1e-17:
        np.multiply(w[:-span], power, out=tmp[:n - span])
        w[span:] += tmp[:n - span]
        power *= power
        span *= 2
    return w


def lfilter_from(x: NDArray[np.float64], b: NDArray[np.float64], a: NDArray[np.float64],
                 state: NDArray[np.float64]) -> NDArray[np.float64]:
    """``scipy.signal.lfilter(b, a, x, axis=0, zi=state)[0]`` for a second-order section.

    Parameters
    ----------
    x : ndarray, shape (n, m)
    b, a : ndarray, shape (3,)
    state : ndarray, shape (m, 2)
        Initial state of each series.

    Returns
    -------
    ndarray, shape (n, m)
    """
    A, B = _state_space(b, a)
    lam, V = np.linalg.eig(A)                   # the two poles and their eigenvectors
    V_inv = np.linalg.inv(V)
    # s[k] = sum_{j <= k} A^(k-j) q[j] with q[0] = state, q[k] = B x[k-1]: states of frames 0 .. n-1.
    q = np.empty(x.shape + (2,))
    q[0] = state
    q[1:] = x[:-1, :, None] * B
    # In the eigenbasis the two modes decouple. A complex pair (every Butterworth of order 2) gives
    # conjugate modes of a real input: one of them, doubled, is the real part of both.
    modes, weight = ((0,), 2.0) if lam[0].imag != 0 else ((0, 1), 1.0)
    s0 = sum(weight * (V[0, m] * _scan(q @ V_inv[m], lam[m])).real for m in modes)
    return b[0] * x + s0


def filtfilt(x: ArrayLike, b: NDArray[np.float64], a: NDArray[np.float64]) -> NDArray[np.float64]:
    """Forward-backward run along axis 0, as ``sosfiltfilt`` with its default padding.

    Parameters
    ----------
    x : ndarray, shape (n_frames, m)
        Finite; ``n_frames >= MIN_FRAMES``.

    Returns
    -------
    ndarray, shape (n_frames, m)
    """
    x = np.asarray(x, dtype=float)
    n = x.shape[0]
    if n < MIN_FRAMES:
        raise InputError(f"a segment of {n} frames is too short to filter (needs at least {MIN_FRAMES})")
    ext = np.concatenate([2 * x[:1] - x[PADLEN:0:-1], x, 2 * x[-1:] - x[-2:-PADLEN - 2:-1]])
    zi = steady_state(b, a)
    y = lfilter_from(ext, b, a, ext[0][:, None] * zi)
    y = lfilter_from(y[::-1], b, a, y[-1][:, None] * zi)[::-1]
    return y[PADLEN:-PADLEN]


def butterworth_zero_lag(x: ArrayLike, cutoff_hz: float, *, fs: float) -> NDArray[np.float64]:
    """:func:`.filtering.butterworth_filter` of overall order 4 along axis 0, without scipy.

    NaN gaps are bridged for filtering and restored, as there.

    Parameters
    ----------
    x : ndarray, shape (n_frames, ...)
    cutoff_hz, fs : float
        Hz.

    Returns
    -------
    ndarray, same shape as ``x``
        NaN where ``x`` is NaN. Fewer than ``MIN_FRAMES`` frames raise InputError.
    """
    from sportspose.pipeline.reconstruction.filtering import bridge_gaps   # numpy only at import

    x = np.asarray(x, dtype=float)
    b, a = butter2_lowpass(cutoff_hz, fs=fs)
    n = x.shape[0]
    if n < MIN_FRAMES:
        raise InputError(f"a segment of {n} frames is too short to filter (needs at least {MIN_FRAMES})")
    flat = x.reshape(n, -1)
    finite = np.isfinite(flat)
    some = finite.any(axis=0)
    out = np.full_like(flat, np.nan)
    if some.any():
        out[:, some] = filtfilt(bridge_gaps(flat[:, some]), b, a)
    out[~finite] = np.nan
    return out.reshape(x.shape)
