"""Decimation of a time series to the pixel columns it is drawn on, extremes kept.

A line plot of ``n`` samples over ``w`` pixel columns draws, in each column,
a vertical stroke from the smallest to the largest value that falls there,
joined to the columns beside it. Keeping per column the first and last
sample, the minimum and the maximum (M4, Jugel et al., VLDB 2014) draws the
same strokes with at most ``4 w`` points, so a one-frame spike stays visible.
The first NaN of a column is kept as well, so a gap still breaks the line.
"""
import numpy as np
from numpy.typing import ArrayLike, NDArray


def pixel_bins(n_samples: int, n_bins: int) -> NDArray[np.intp]:
    """The pixel column of each sample: equal shares of the samples, in order.

    Returns
    -------
    ndarray of int, shape (n_samples,)
        ``floor(i * n_bins / n_samples)``, non-decreasing, in ``0 .. n_bins - 1``.
    """
    return (np.arange(n_samples, dtype=np.intp) * n_bins) // max(n_samples, 1)


def _ends(bins: NDArray[np.intp]) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Where a run of equal bins starts and where it ends (bins sorted)."""
    change = bins[1:] != bins[:-1]
    return np.r_[True, change], np.r_[change, True]


def decimate_extremes(y: ArrayLike, n_bins: int) -> NDArray[np.intp]:
    """Indices of the samples of ``y`` to draw over ``n_bins`` pixel columns.

    Parameters
    ----------
    y : ndarray, shape (n,)
        Equally spaced samples (frames); NaN is a gap.
    n_bins : int
        Pixel columns the series spans (at least 1).

    Returns
    -------
    ndarray of int, shape (k,)
        Sorted indices: per column of :func:`pixel_bins`, its first and last
        finite sample, its minimum and maximum, and its first NaN. Every index
        when ``n <= 4 * n_bins`` (nothing to gain).
    """
    y = np.asarray(y, dtype=float)
    n = y.shape[0]
    if n_bins < 1:
        raise ValueError(f"n_bins is {n_bins}; expected at least 1")
    if n <= 4 * n_bins:
        return np.arange(n, dtype=np.intp)
    bins = pixel_bins(n, n_bins)
    finite = np.isfinite(y)
    keep = np.zeros(n, dtype=bool)
    gaps = np.flatnonzero(~finite)
    if gaps.size:
        keep[gaps[_ends(bins[gaps])[0]]] = True
    seen = np.flatnonzero(finite)
    if seen.size:
        first, last = _ends(bins[seen])
        keep[seen[first]] = keep[seen[last]] = True
        by_value = seen[np.lexsort((y[seen], bins[seen]))]    # per bin, in increasing value
        lowest, highest = _ends(bins[by_value])
        keep[by_value[lowest]] = keep[by_value[highest]] = True
    return np.flatnonzero(keep)
