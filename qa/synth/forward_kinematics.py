"""Forward kinematics of the synthetic skeleton: joint angles -> segment poses.

Angles are anatomical and in degrees, one array over time per degree of
freedom (``DOFS``); left and right limbs use the same sign conventions, so
equal values give a symmetric pose (the right side mirrors the left).

- pelvis: ``heading`` (about world z, counter-clockwise seen from above),
  ``pelvis_tilt`` (anterior tilt), ``pelvis_list`` (left side up).
- thorax relative to pelvis: ``trunk_rot`` (to the left), ``trunk_flex``
  (forward), ``trunk_bend`` (to the left). head: ``neck_rot``, ``neck_flex``.
- ``{l,r}_shoulder_flex`` (arm forward), ``_abd`` (arm sideways out),
  ``_rot`` (external rotation), ``{l,r}_elbow_flex``.
- ``{l,r}_hip_flex``, ``_abd``, ``_rot`` (external), ``{l,r}_knee_flex``,
  ``{l,r}_ankle_flex`` (dorsiflexion; negative is plantarflexion).

Rotations compose as intrinsic sequences (z, then y, then x for the trunk;
flexion, abduction, axial rotation for the ball joints).
"""
from collections.abc import Mapping
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.qa.synth.body import PARENTS, SEGMENT_INDEX, SEGMENTS, Subject

_F = NDArray[np.float64]  # shapes are in the docstrings

DOFS = ("heading", "pelvis_tilt", "pelvis_list", "trunk_rot", "trunk_flex", "trunk_bend",
        "neck_rot", "neck_flex") + tuple(
    f"{s}_{d}" for s in "lr" for d in ("shoulder_flex", "shoulder_abd", "shoulder_rot", "elbow_flex",
                                       "hip_flex", "hip_abd", "hip_rot", "knee_flex", "ankle_flex"))

# Relaxed standing: arms slightly away from the body, joints slightly flexed.
NEUTRAL = {"l_shoulder_abd": 8.0, "r_shoulder_abd": 8.0, "l_elbow_flex": 12.0, "r_elbow_flex": 12.0,
           "l_knee_flex": 4.0, "r_knee_flex": 4.0, "l_hip_flex": 3.0, "r_hip_flex": 3.0,
           "l_hip_abd": 3.0, "r_hip_abd": 3.0, "l_ankle_flex": 1.0, "r_ankle_flex": 1.0}


def rotation(axis: Literal["x", "y", "z"], angle: _F) -> _F:
    """Elemental rotation matrices, angle (n,) rad -> (n, 3, 3)."""
    c, s = np.cos(angle), np.sin(angle)
    one, zero = np.ones_like(angle), np.zeros_like(angle)
    if axis == "x":
        rows = [[one, zero, zero], [zero, c, -s], [zero, s, c]]
    elif axis == "y":
        rows = [[c, zero, s], [zero, one, zero], [-s, zero, c]]
    else:
        rows = [[c, -s, zero], [s, c, zero], [zero, zero, one]]
    return np.moveaxis(np.array(rows), (0, 1), (-2, -1))


def _chain(*factors: _F) -> _F:
    out = factors[0]
    for f in factors[1:]:
        out = out @ f
    return out


def relative_rotations(angles: Mapping[str, _F]) -> _F:
    """Rotation of each segment relative to its parent (pelvis: to the world).

    Parameters
    ----------
    angles : mapping str -> ndarray, shape (n_frames,)
        Degrees, keys from ``DOFS`` (missing ones are taken from ``NEUTRAL``
        or zero).

    Returns
    -------
    ndarray, shape (n_frames, n_segments, 3, 3)
    """
    n = len(next(iter(angles.values())))

    def a(name: str) -> _F:
        return np.deg2rad(np.broadcast_to(np.asarray(angles.get(name, NEUTRAL.get(name, 0.0)), float), (n,)))

    R = np.empty((n, len(SEGMENTS), 3, 3))
    R[:, SEGMENT_INDEX["pelvis"]] = _chain(rotation("z", a("heading")), rotation("y", a("pelvis_tilt")),
                                           rotation("x", -a("pelvis_list")))
    R[:, SEGMENT_INDEX["thorax"]] = _chain(rotation("z", a("trunk_rot")), rotation("y", a("trunk_flex")),
                                           rotation("x", -a("trunk_bend")))
    R[:, SEGMENT_INDEX["head"]] = _chain(rotation("z", a("neck_rot")), rotation("y", a("neck_flex")))
    for side, m in (("l", 1.0), ("r", -1.0)):
        # Mirroring y -> -y negates rotations about x and z and keeps those about y.
        R[:, SEGMENT_INDEX[f"{side}_upper_arm"]] = _chain(
            rotation("y", -a(f"{side}_shoulder_flex")), rotation("x", m * a(f"{side}_shoulder_abd")),
            rotation("z", m * a(f"{side}_shoulder_rot")))
        R[:, SEGMENT_INDEX[f"{side}_forearm"]] = rotation("y", -a(f"{side}_elbow_flex"))
        R[:, SEGMENT_INDEX[f"{side}_thigh"]] = _chain(
            rotation("y", -a(f"{side}_hip_flex")), rotation("x", m * a(f"{side}_hip_abd")),
            rotation("z", m * a(f"{side}_hip_rot")))
        R[:, SEGMENT_INDEX[f"{side}_shank"]] = rotation("y", a(f"{side}_knee_flex"))
        R[:, SEGMENT_INDEX[f"{side}_foot"]] = rotation("y", -a(f"{side}_ankle_flex"))
    return R


def forward_kinematics(subject: Subject, angles: Mapping[str, _F],
                       root: ArrayLike) -> tuple[_F, _F]:
    """World pose of every segment.

    Parameters
    ----------
    subject : Subject
    angles : mapping str -> ndarray, shape (n_frames,)
    root : ndarray, shape (n_frames, 3)
        Pelvis origin (mid hip joint centres), mm.

    Returns
    -------
    rotations : ndarray, shape (n_frames, n_segments, 3, 3)
        Segment frame -> world.
    origins : ndarray, shape (n_frames, n_segments, 3)
    """
    rel = relative_rotations(angles)
    n = rel.shape[0]
    R = np.empty_like(rel)
    O = np.empty((n, len(SEGMENTS), 3))
    for s, parent in enumerate(PARENTS):  # segments, not frames: 13 steps
        if parent is None:
            R[:, s] = rel[:, s]
            O[:, s] = root
        else:
            p = SEGMENT_INDEX[parent]
            R[:, s] = R[:, p] @ rel[:, s]
            O[:, s] = O[:, p] + R[:, p] @ subject.segment_offsets[s]
    return R, O


def to_world(rotations: _F, origins: _F, segments: ArrayLike, local: ArrayLike) -> _F:
    """World coordinates of points fixed in segment frames.

    Parameters
    ----------
    rotations : ndarray, shape (n_frames, n_segments, 3, 3)
    origins : ndarray, shape (n_frames, n_segments, 3)
    segments : ndarray of int, shape (n_points,)
    local : ndarray, shape (n_points, 3)

    Returns
    -------
    ndarray, shape (n_frames, n_points, 3)
    """
    segments = np.asarray(segments)
    return np.einsum("fpij,pj->fpi", rotations[:, segments], np.asarray(local, float)) + origins[:, segments]
