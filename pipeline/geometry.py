"""Small batched rotation helpers shared by the camera model and the fits."""
import numpy as np


def rodrigues_to_matrix(rvec):
    """Rotation matrices from Rodrigues (axis-angle) vectors.

    Parameters
    ----------
    rvec : ndarray, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
        Agrees with ``cv2.Rodrigues``.
    """
    rvec = np.asarray(rvec, dtype=float)
    theta = np.linalg.norm(rvec, axis=-1)[..., None, None]
    small = theta < 1e-12
    safe = np.where(small, 1.0, theta)
    k = rvec / safe[..., 0]  # unit axes, shape (..., 3)
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    zero = np.zeros_like(kx)
    K = np.stack([np.stack([zero, -kz, ky], -1), np.stack([kz, zero, -kx], -1), np.stack([-ky, kx, zero], -1)], -2)
    eye = np.broadcast_to(np.eye(3), K.shape)
    R = eye + np.sin(safe) * K + (1 - np.cos(safe)) * (K @ K)
    return np.where(small, eye, R)


def matrix_to_rodrigues(R):
    """Rodrigues vectors from rotation matrices, shape (..., 3, 3) -> (..., 3)."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, dtype=float)
    flat = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec()
    return flat.reshape(R.shape[:-2] + (3,))


def solve_symmetric3(m00, m01, m02, m11, m12, m22, b0, b1, b2, *, rcond=1e-9):
    """Closed-form solve of batched symmetric 3x3 systems M x = b (adjugate / det).

    Each argument is an array of the same (broadcastable) shape (...): the six
    upper-triangle entries of M and the three entries of b. Far faster than
    ``np.linalg.solve`` on millions of tiny systems.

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
    return np.stack([(c00 * b0 + c01 * b1 + c02 * b2) * inv,
                     (c01 * b0 + c11 * b1 + c12 * b2) * inv,
                     (c02 * b0 + c12 * b1 + c22 * b2) * inv], axis=-1)
