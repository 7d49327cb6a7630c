"""Small dense linear algebra shared by the hot paths: a closed-form batched symmetric 3x3 solve."""
import numpy as np
from numpy.typing import NDArray

_F = NDArray[np.float64]  # one entry per system, shape (...)


def solve_symmetric3(m00: _F, m01: _F, m02: _F, m11: _F, m12: _F, m22: _F, b0: _F, b1: _F, b2: _F, *,
                     rcond: float = 1e-9, out: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """Closed-form solve of batched symmetric 3x3 systems M x = b (adjugate / det).

    Each argument is an array of the same (broadcastable) shape (...): the six
    upper-triangle entries of M and the three entries of b. Far faster than
    ``np.linalg.solve`` on millions of tiny systems.

    Parameters
    ----------
    out : ndarray, shape (..., 3), optional
        Written in place of a new array.

    Returns
    -------
    ndarray, shape (..., 3)
        NaN where M is degenerate: |det M| <= rcond * (trace M / 3)^3.
    """
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    c11 = m00 * m22 - m02 * m02
    c12 = m01 * m02 - m00 * m12
    c22 = m00 * m11 - m01 * m01
    det = m00 * c00 + m01 * c01 + m02 * c02
    scale = (m00 + m11 + m22) / 3.0
    good = np.abs(det) > rcond * np.abs(scale) ** 3
    inv = np.where(good, 1.0 / np.where(good, det, 1.0), np.nan)
    rows = ((c00, c01, c02), (c01, c11, c12), (c02, c12, c22))
    if out is None:
        return np.stack([(a * b0 + b * b1 + c * b2) * inv for a, b, c in rows], axis=-1)
    for k, (a, b, c) in enumerate(rows):
        np.multiply(a * b0 + b * b1 + c * b2, inv, out=out[..., k])
    return out
