"""Rotations: batched Rodrigues vectors <-> matrices and their derivatives (as ``cv2.Rodrigues``, vectorised)."""
import numpy as np
from numpy.typing import ArrayLike, NDArray


def skew(v: ArrayLike) -> NDArray[np.float64]:
    """Cross-product matrices: ``skew(v) @ w == np.cross(v, w)``.

    Parameters
    ----------
    v : ndarray, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2)


def rodrigues_to_matrix(rvec: ArrayLike) -> NDArray[np.float64]:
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
    K = skew(rvec / safe[..., 0])  # of the unit axes
    eye = np.broadcast_to(np.eye(3), K.shape)
    R = eye + np.sin(safe) * K + (1 - np.cos(safe)) * (K @ K)
    return np.where(small, eye, R)


def rodrigues_with_jacobian(rvec: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Rotation matrices and their derivatives by the Rodrigues vector.

    Parameters
    ----------
    rvec : ndarray, shape (n, 3)

    Returns
    -------
    R : ndarray, shape (n, 3, 3)
    dR : ndarray, shape (n, 3, 3, 3)
        ``dR[:, k] = d R / d rvec[k]`` (Gallego & Yezzi 2015, eq. 9; ``skew(e_k)``
        at 0), as the Jacobian of ``cv2.Rodrigues`` reshaped to (3, 3, 3).
    """
    rvec = np.asarray(rvec, dtype=float)
    R = rodrigues_to_matrix(rvec)
    eye = np.eye(3)
    th2 = np.sum(rvec * rvec, axis=1)
    small = th2 < 1e-16
    safe = np.where(small, 1.0, th2)
    ImR = eye - R                                                           # (n, 3, 3)
    v = np.cross(rvec[:, None, :], np.swapaxes(ImR, -1, -2))                # r x ((I - R) e_k), (n, k, 3)
    dR = (rvec[:, :, None, None] * skew(rvec)[:, None] + skew(v)) / safe[:, None, None, None]
    dR = dR @ R[:, None]
    return R, np.where(small[:, None, None, None], skew(eye), dR)


def matrix_to_rodrigues(R: ArrayLike) -> NDArray[np.float64]:
    """Rodrigues vectors from rotation matrices, shape (..., 3, 3) -> (..., 3)."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, dtype=float)
    flat = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec()
    return flat.reshape(R.shape[:-2] + (3,))


def rotation_angle_deg(R: ArrayLike) -> NDArray[np.float64]:
    """Rotation angle of each rotation matrix, degrees, shape (..., 3, 3) -> (...).

    From the rotation vector, not the arccos of the trace: exact near 0 as well.
    """
    return np.degrees(np.linalg.norm(matrix_to_rodrigues(R), axis=-1))
