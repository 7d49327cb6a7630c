"""The COCO-17 skeleton: joint names and order, bones, left/right pairs, mid-hip.

Joint order is COCO's (and SportsPose's, whose detector was trained on COCO).
"""
import numpy as np
from numpy.typing import ArrayLike, NDArray

JOINT_NAMES = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle",
)
N_JOINTS = len(JOINT_NAMES)
JOINT_INDEX = {name: i for i, name in enumerate(JOINT_NAMES)}

LEFT_HIP = JOINT_INDEX["left_hip"]
RIGHT_HIP = JOINT_INDEX["right_hip"]

# Bones as drawn by COCO's skeleton (0-based), plus nothing invented.
BONES = (
    (15, 13), (13, 11), (16, 14), (14, 12), (11, 12),
    (5, 11), (6, 12), (5, 6), (5, 7), (6, 8), (7, 9), (8, 10),
    (1, 2), (0, 1), (0, 2), (1, 3), (2, 4), (3, 5), (4, 6),
)

LEFT_RIGHT_PAIRS = ((1, 2), (3, 4), (5, 6), (7, 8), (9, 10), (11, 12), (13, 14), (15, 16))


def _flip_permutation() -> tuple[int, ...]:
    perm = list(range(N_JOINTS))
    for left, right in LEFT_RIGHT_PAIRS:
        perm[left], perm[right] = right, left
    return tuple(perm)


# joints[..., FLIP_PERMUTATION, :] swaps every left joint with its right twin.
FLIP_PERMUTATION = _flip_permutation()


def joint_index(name: str) -> int:
    """Index of a COCO-17 joint by name; InputError-free ValueError names the choices."""
    try:
        return JOINT_INDEX[name]
    except KeyError:
        raise ValueError(f"unknown joint {name!r}; COCO-17 joints are {', '.join(JOINT_NAMES)}") from None


def mid_hip(points: ArrayLike) -> NDArray[np.float64]:
    """Mid-hip, the mean of the left and right hip.

    Parameters
    ----------
    points : ndarray, shape (..., 17, 3)

    Returns
    -------
    ndarray, shape (..., 3)
        NaN where either hip is missing.
    """
    arr = np.asarray(points, dtype=np.float64)
    out: NDArray[np.float64] = 0.5 * (arr[..., LEFT_HIP, :] + arr[..., RIGHT_HIP, :])
    return out
