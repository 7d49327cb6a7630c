"""Local movement of wrists and ankles (paper Section 4.2, Fig. 5-7).

Each pose is moved into a frame fixed to the body, wrists and ankles are
binned in a voxel grid of that frame, and the *cover ratio* (unique voxels /
number of joints) is computed for voxel sides log-spaced from 1 to 1/1000 of
the arm or leg length. The metric (AUC) is the area under that curve divided
by the number of sides n, i.e. the mean cover ratio over the n sides.

Choices the paper leaves open, taken here:

- Local frame, per pose and per side. The x axis runs along the shoulders
  (wrists) or hips (ankles), pointing outward on the joint's own side (for the
  right side: from the left to the right shoulder). The z axis is the trunk
  vector, mid-hip to mid-shoulder, with its x component removed, so z points
  up the trunk and the trunk vector lies in the xz-plane, for both parts. y is
  ``z x x_right`` for both sides (forward/backward is the same on both sides).
- Origin: each wrist is taken relative to its own side's shoulder, each
  ankle to its own side's hip.
- Mirroring: a left joint's x coordinate is measured along the outward axis
  of the left side, i.e. the left joint is reflected onto the right side; a
  left-right mirrored dataset therefore gives identical points.
- Voxel grid: aligned with the local frame, origin at the local origin
  (shoulder / hip), voxel edges at integer multiples of the side: voxel index
  ``floor(p / side)`` per axis.
- Arm length = shoulder-elbow + elbow-wrist, leg length = hip-knee +
  knee-ankle, each the mean over all poses used and both sides (one number
  per dataset and part, so that all its poses share one grid).
- Number of joints: the finite local points (2 per pose where nothing is
  missing). Poses whose shoulder or hip axis, or trunk vector, is degenerate
  (under 1e-6 mm, or trunk parallel to x) give no point.
- n (the number of voxel sides) is not given by the paper: default 50.

Millimetres inside.
"""
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.protocols.skeleton import JOINT_INDEX
from sportspose.qa.stats.options import DEFAULT_N_SIDES

_EPS_MM = 1e-6
Part = Literal["wrist", "ankle"]


def _pair(name: str) -> tuple[int, int]:
    return JOINT_INDEX[f"left_{name}"], JOINT_INDEX[f"right_{name}"]


# part -> (joints spanning the x axis = origins, middle joint, end joint), each (left, right).
PARTS: dict[Part, tuple[tuple[int, int], tuple[int, int], tuple[int, int]]] = {
    "wrist": (_pair("shoulder"), _pair("elbow"), _pair("wrist")),
    "ankle": (_pair("hip"), _pair("knee"), _pair("ankle")),
}
SHOULDERS, HIPS = _pair("shoulder"), _pair("hip")
# Joints a pose needs for both parts: the pool that random subsets are drawn from.
REQUIRED_JOINTS = tuple(sorted({i for part in PARTS.values() for pair in part for i in pair}))


def _unit(v: NDArray[np.float64]) -> NDArray[np.float64]:
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(norm > _EPS_MM, v / norm, np.nan)


def local_points(joints: ArrayLike, part: Part) -> NDArray[np.float64]:
    """Wrists or ankles in the body-fixed frame, left side mirrored onto the right.

    Parameters
    ----------
    joints : ndarray, shape (n_poses, 17, 3)
        COCO-17, mm.
    part : {"wrist", "ankle"}

    Returns
    -------
    ndarray, shape (n_poses, 2, 3)
        Local coordinates (mm) of the left (mirrored) and the right joint; NaN
        where a needed joint is missing or the frame is degenerate.
    """
    if part not in PARTS:
        raise ValueError(f"part must be one of {', '.join(PARTS)}, got {part!r}")
    joints = np.asarray(joints, dtype=float)
    (o_left, o_right), _, (e_left, e_right) = PARTS[part]
    x_right = _unit(joints[:, o_right] - joints[:, o_left])
    trunk = 0.5 * (joints[:, SHOULDERS[0]] + joints[:, SHOULDERS[1]]) \
        - 0.5 * (joints[:, HIPS[0]] + joints[:, HIPS[1]])
    z = _unit(trunk - np.einsum("ni,ni->n", trunk, x_right)[:, None] * x_right)
    y = np.cross(z, x_right)
    # Per side: outward x (mirrors the left), shared y and z.
    axes = np.stack([np.stack([-x_right, y, z], axis=1), np.stack([x_right, y, z], axis=1)], axis=1)
    rel = joints[:, [e_left, e_right]] - joints[:, [o_left, o_right]]
    return np.einsum("nsij,nsj->nsi", axes, rel)


def limb_length(joints: ArrayLike, part: Part) -> float:
    """Mean arm (shoulder-elbow-wrist) or leg (hip-knee-ankle) length over poses and sides.

    Parameters
    ----------
    joints : ndarray, shape (n_poses, 17, 3)
        mm.
    part : {"wrist", "ankle"}

    Returns
    -------
    float
        mm; NaN when no pose has the three joints of a side.
    """
    joints = np.asarray(joints, dtype=float)
    (p_left, p_right), (m_left, m_right), (e_left, e_right) = PARTS[part]
    prox, mid, end = joints[:, [p_left, p_right]], joints[:, [m_left, m_right]], joints[:, [e_left, e_right]]
    lengths = (np.linalg.norm(mid - prox, axis=-1) + np.linalg.norm(end - mid, axis=-1)).ravel()
    lengths = lengths[np.isfinite(lengths)]
    return float(lengths.mean()) if lengths.size else float("nan")


def side_fractions(n_sides: int = DEFAULT_N_SIDES) -> NDArray[np.float64]:
    """Voxel sides as fractions of the limb length: n values log-spaced from 1 down to 1/1000."""
    if int(n_sides) != n_sides or n_sides < 2:
        raise ValueError(f"n_sides must be an integer >= 2, got {n_sides}")
    return np.logspace(0.0, -3.0, int(n_sides))


def count_voxels(points: NDArray[np.float64], side: float) -> int:
    """Number of distinct voxels of side ``side`` (grid origin at 0) holding ``points``.

    Parameters
    ----------
    points : ndarray, shape (n_points, 3)
        Finite coordinates.
    side : float
        Voxel side, the unit of ``points``.

    Returns
    -------
    int
    """
    if len(points) == 0:
        return 0
    idx = np.floor(points / side).astype(np.int64)
    idx -= idx.min(axis=0)
    span = idx.max(axis=0) + 1
    if float(span[0]) * float(span[1]) * float(span[2]) < 2.0 ** 62:
        # One int64 key per voxel; counting distinct keys after a sort is the
        # size of np.unique, and far faster than np.unique's hashing (numpy 2.x).
        key = np.sort((idx[:, 0] * span[1] + idx[:, 1]) * span[2] + idx[:, 2])
        return 1 + int(np.count_nonzero(key[1:] != key[:-1]))
    return int(np.unique(idx, axis=0).shape[0])


def cover_ratio(points: ArrayLike, sides: ArrayLike) -> NDArray[np.float64]:
    """Unique voxels / number of points for each voxel side.

    Parameters
    ----------
    points : ndarray, shape (n_points, 3)
        Rows with any NaN are left out (they are not joints).
    sides : ndarray, shape (n_sides,)
        Voxel sides, the unit of ``points``.

    Returns
    -------
    ndarray, shape (n_sides,)
        In [1 / n_points, 1]; NaN for every side when no point is finite.
    """
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    points = points[np.all(np.isfinite(points), axis=1)]
    sides = np.atleast_1d(np.asarray(sides, dtype=float))
    if points.shape[0] == 0:
        return np.full(sides.shape, np.nan)
    return np.array([count_voxels(points, s) for s in sides]) / points.shape[0]


def area_under_curve(cover: ArrayLike) -> float:
    """The paper's metric: area under the cover-ratio curve divided by n (its mean).

    Parameters
    ----------
    cover : ndarray, shape (n_sides,)

    Returns
    -------
    float
    """
    cover = np.asarray(cover, dtype=float)
    return float(cover.mean()) if cover.size else float("nan")


@dataclass(frozen=True, eq=False)
class LocalMovement:
    """Local movement of one part of one set of poses.

    part : str
    n_poses : int
        Poses the points came from.
    n_joints : int
        Finite local points (the denominator of the cover ratio).
    limb_length_mm : float
    fractions : ndarray, shape (n_sides,)
        Voxel side / limb length, 1 down to 1e-3.
    cover_ratio : ndarray, shape (n_sides,)
    auc : float
    """

    part: Part
    n_poses: int
    n_joints: int
    limb_length_mm: float
    fractions: NDArray[np.float64]
    cover_ratio: NDArray[np.float64]
    auc: float


def local_movement(joints: ArrayLike, part: Part, *, n_sides: int = DEFAULT_N_SIDES) -> LocalMovement:
    """Cover-ratio curve and AUC of wrists or ankles of a set of poses.

    Parameters
    ----------
    joints : ndarray, shape (n_poses, 17, 3)
        COCO-17, mm; pose order does not matter.
    part : {"wrist", "ankle"}
    n_sides : int

    Returns
    -------
    LocalMovement
    """
    joints = np.asarray(joints, dtype=float)
    fractions = side_fractions(n_sides)
    points = local_points(joints, part).reshape(-1, 3)
    n_joints = int(np.isfinite(points).all(axis=1).sum())
    length = limb_length(joints, part)
    if n_joints == 0 or not np.isfinite(length) or length <= 0:
        cover = np.full(fractions.shape, np.nan)
    else:
        cover = cover_ratio(points, fractions * length)
    return LocalMovement(part, joints.shape[0], n_joints, length, fractions, cover,
                         area_under_curve(cover) if n_joints else float("nan"))
