"""Keyframed joint-angle scripts of the five sports and the calibration trials.

Each script is a right-handed athlete's movement facing +x: per degree of
freedom (see ``kinematics.DOFS``) a list of ``(time s, angle deg)`` keys.
Feet are scripted by ``{l,r}_foot_pitch``, the sole's pitch to the floor
(0 flat, negative heel up), and the ankle angle follows from the leg.
Between keys the angle follows ``motion.keyframe_curve``: a C2 curve that
passes through the keys without stopping (zero velocity only where the angle
turns or holds, and at the start and end), so a limb is still moving at ball
contact, release or impact, and the whip phases reach realistic peak speeds
(tennis serve: wrist 10-15 m/s just before contact; pitch: wrist ~9 m/s;
soccer kick: ankle 8-15 m/s; paper Fig. 3-4).

``flight`` lists airborne phases (start s, end s, apex height mm); ``event``
is the moment a shorter window is centred on.
"""
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

# The keys of one degree of freedom: (time s, angle deg), by time.
Keys = tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class Script:
    duration: float
    event: float
    keys: MappingProxyType[str, Keys]
    flight: tuple[tuple[float, float, float], ...] = ()   # (start s, end s, apex height mm)
    sway_mm: float = 0.0          # quiet-standing postural sway (static trial)
    extra: dict[str, Any] = field(default_factory=dict)


def _k(*pairs: tuple[float, float]) -> Keys:
    return tuple((float(t), float(v)) for t, v in pairs)


def _both(keys: dict[str, Keys], dof: str, *pairs: tuple[float, float]) -> None:
    keys[f"l_{dof}"] = keys[f"r_{dof}"] = _k(*pairs)


def _tennis() -> Script:
    k: dict[str, Keys] = {}
    k["heading"] = _k((0, -35), (2.6, -35))
    for s in "lr":
        k[f"{s}_knee_flex"] = _k((0, 10), (0.9, 15), (1.25, 55), (1.45, 8), (1.75, 25), (2.2, 15), (2.6, 10))
        k[f"{s}_hip_flex"] = _k((0, 10), (0.9, 12), (1.25, 40), (1.45, 5), (1.75, 25), (2.6, 10))
        k[f"{s}_foot_pitch"] = _k((0, 0), (1.25, 0), (1.45, -30), (1.62, -12), (1.75, 0), (2.6, 0))
    k["pelvis_tilt"] = _k((0, 3), (0.9, 4), (1.25, 14), (1.45, 0), (1.75, 10), (2.6, 3))
    k["trunk_rot"] = _k((0, -20), (1.2, -55), (1.34, -45), (1.58, 20), (2.0, 40), (2.6, 15))
    k["trunk_flex"] = _k((0, 5), (1.2, -25), (1.34, -20), (1.58, 5), (1.7, 40), (2.0, 40), (2.6, 12))
    k["trunk_bend"] = _k((0, 0), (1.2, -20), (1.34, -12), (1.58, 25), (2.6, 0))
    k["neck_flex"] = _k((0, 0), (1.2, -35), (1.56, -25), (2.0, 10), (2.6, 0))
    k["l_shoulder_flex"] = _k((0, 20), (0.6, 30), (1.15, 165), (1.45, 110), (1.8, 20), (2.6, 10))
    k["l_shoulder_abd"] = _k((0, 10), (1.15, 15), (1.8, 20), (2.6, 10))
    k["l_elbow_flex"] = _k((0, 30), (1.15, 5), (1.8, 60), (2.6, 20))
    k["r_shoulder_flex"] = _k((0, 20), (0.6, -20), (1.15, 20), (1.34, 55), (1.58, 160), (1.7, 175), (1.95, 60),
                              (2.6, 15))
    k["r_shoulder_abd"] = _k((0, 15), (0.6, 40), (1.15, 100), (1.34, 95), (1.58, 25), (1.9, -30), (2.6, 10))
    k["r_shoulder_rot"] = _k((0, 0), (1.15, 80), (1.46, 110), (1.58, 10), (1.72, -50), (2.6, 0))
    k["r_elbow_flex"] = _k((0, 30), (0.6, 20), (1.15, 100), (1.34, 105), (1.5, 60), (1.58, 20), (1.7, 8), (1.95, 30),
                           (2.6, 25))
    return Script(2.6, 1.45, MappingProxyType(k), flight=((1.42, 1.72, 90.0),))


def _pitch() -> Script:
    k: dict[str, Keys] = {}
    k["heading"] = _k((0, -75), (1.2, -85), (1.7, -25), (2.0, 5), (2.8, 10))
    k["l_hip_flex"] = _k((0, 5), (0.5, 10), (0.95, 90), (1.2, 60), (1.6, 45), (1.9, 35), (2.3, 20), (2.8, 10))
    k["l_knee_flex"] = _k((0, 5), (0.95, 95), (1.2, 60), (1.6, 30), (1.9, 40), (2.3, 30), (2.8, 10))
    k["l_hip_abd"] = _k((0, 3), (1.2, 15), (1.6, 10), (2.8, 3))
    # the pivot foot stays as the hips close, the stride foot lands pointing at the plate and the hips open over it
    k["r_hip_rot"] = _k((0, 0), (1.2, -10), (1.6, 35), (2.8, 35))
    k["l_hip_rot"] = _k((0, 0), (1.2, 0), (1.6, 30), (1.7, 15), (2.0, -15), (2.8, -20))
    k["r_hip_flex"] = _k((0, 5), (0.95, 20), (1.2, 20), (1.6, -25), (1.9, -15), (2.3, 30), (2.8, 10))
    k["r_knee_flex"] = _k((0, 5), (0.95, 25), (1.3, 35), (1.6, 15), (1.9, 40), (2.3, 70), (2.8, 15))
    k["r_foot_pitch"] = _k((0, 0), (1.6, -20), (2.3, -30), (2.8, 0))
    k["trunk_rot"] = _k((0, 0), (1.2, -20), (1.6, -40), (1.85, 30), (2.1, 40), (2.8, 20))
    k["trunk_flex"] = _k((0, 0), (1.2, -10), (1.7, -10), (1.95, 40), (2.3, 45), (2.8, 20))
    k["trunk_bend"] = _k((0, 0), (1.6, 15), (1.95, -20), (2.8, 0))
    k["r_shoulder_flex"] = _k((0, 30), (0.95, 40), (1.3, -30), (1.6, 10), (1.85, 20), (1.98, 120), (2.3, 60), (2.8, 15))
    k["r_shoulder_abd"] = _k((0, 15), (0.95, 20), (1.3, 70), (1.6, 95), (1.85, 95), (1.98, 80), (2.3, -20), (2.8, 10))
    k["r_shoulder_rot"] = _k((0, 0), (0.95, 0), (1.3, 40), (1.6, 120), (1.85, 165), (1.98, 0), (2.3, -30), (2.8, 0))
    k["r_elbow_flex"] = _k((0, 90), (0.95, 100), (1.3, 40), (1.6, 90), (1.85, 100), (1.98, 20), (2.3, 35), (2.8, 30))
    k["l_shoulder_flex"] = _k((0, 30), (0.95, 40), (1.3, 60), (1.6, 80), (1.95, 30), (2.3, 0), (2.8, 10))
    k["l_shoulder_abd"] = _k((0, 15), (1.3, 60), (1.6, 40), (2.0, 30), (2.8, 10))
    k["l_elbow_flex"] = _k((0, 90), (1.3, 40), (1.6, 70), (2.0, 100), (2.8, 30))
    return Script(2.8, 1.9, MappingProxyType(k))


def _volleyball() -> Script:
    k: dict[str, Keys] = {}
    k["r_hip_flex"] = _k((0, 5), (0.35, 35), (0.7, -10), (1.05, 30), (1.3, 45), (1.45, -5), (1.9, 20),
                         (2.3, 50), (2.6, 30), (2.8, 10))
    k["r_knee_flex"] = _k((0, 5), (0.2, 40), (0.35, 15), (0.7, 10), (0.95, 50), (1.05, 20), (1.3, 70),
                          (1.45, 10), (1.9, 40), (2.3, 60), (2.6, 30), (2.8, 10))
    k["l_hip_flex"] = _k((0, 5), (0.35, -15), (0.7, 35), (1.05, 10), (1.3, 60), (1.45, -5), (1.9, 25),
                         (2.3, 50), (2.6, 30), (2.8, 10))
    k["l_knee_flex"] = _k((0, 5), (0.35, 20), (0.55, 45), (0.7, 15), (1.05, 20), (1.3, 75), (1.45, 10),
                          (1.9, 40), (2.3, 65), (2.6, 30), (2.8, 10))
    _both(k, "foot_pitch", (0, 0), (1.3, 0), (1.45, -35), (1.75, -30), (2.1, -12), (2.25, 0), (2.8, 0))
    k["pelvis_tilt"] = _k((0, 5), (1.05, 8), (1.3, 22), (1.5, 0), (1.95, 5), (2.3, 20), (2.8, 3))
    k["trunk_flex"] = _k((0, 8), (1.05, 18), (1.3, 28), (1.5, 8), (1.75, -15), (1.98, 35), (2.3, 20), (2.8, 8))
    k["trunk_rot"] = _k((0, 0), (1.6, 0), (1.8, -35), (1.97, 25), (2.8, 0))
    k["neck_flex"] = _k((0, 0), (1.3, 10), (1.6, -30), (2.0, -10), (2.8, 0))
    k["r_shoulder_flex"] = _k((0, 10), (0.7, -10), (1.05, -35), (1.22, -50), (1.55, 150), (1.78, 140), (1.98, 170),
                              (2.25, 50), (2.8, 10))
    k["r_shoulder_abd"] = _k((0, 10), (1.55, 20), (1.78, 60), (1.98, 30), (2.25, 10))
    k["r_shoulder_rot"] = _k((0, 0), (1.55, 20), (1.78, 130), (1.98, 0), (2.25, -20), (2.8, 0))
    k["r_elbow_flex"] = _k((0, 20), (1.55, 20), (1.78, 120), (1.98, 10), (2.25, 30), (2.8, 20))
    k["l_shoulder_flex"] = _k((0, 10), (0.7, -10), (1.05, -35), (1.22, -50), (1.55, 150), (1.8, 150), (2.0, 60),
                              (2.3, 20), (2.8, 10))
    k["l_elbow_flex"] = _k((0, 20), (1.5, 20), (1.97, 60), (2.8, 20))
    return Script(2.8, 1.85, MappingProxyType(k), flight=((1.45, 2.12, 420.0),))


def _jump() -> Script:
    k: dict[str, Keys] = {}
    _both(k, "hip_flex", (0, 5), (0.4, 5), (0.85, 80), (1.1, -5), (1.45, 10), (1.75, 70), (2.1, 15), (2.4, 5))
    _both(k, "knee_flex", (0, 5), (0.4, 5), (0.85, 90), (1.1, 0), (1.35, 20), (1.5, 10), (1.75, 80), (2.1, 15), (2.4, 5))
    _both(k, "foot_pitch", (0, 0), (0.85, 0), (1.1, -35), (1.4, -25), (1.58, -12), (1.72, 0), (2.4, 0))
    k["pelvis_tilt"] = _k((0, 0), (0.4, 0), (0.85, 25), (1.1, -3), (1.45, 0), (1.75, 22), (2.1, 3), (2.4, 0))
    k["trunk_flex"] = _k((0, 5), (0.85, 25), (1.1, 5), (1.5, 5), (1.75, 20), (2.1, 8), (2.4, 5))
    _both(k, "shoulder_flex", (0, 10), (0.4, 10), (0.8, -45), (1.2, 150), (1.45, 140), (1.75, 30), (2.1, 10), (2.4, 10))
    _both(k, "elbow_flex", (0, 15), (0.85, 10), (1.15, 15), (1.75, 40), (2.4, 15))
    # Legs straight ahead: an abducted thigh tilts the knee axis, so a deep knee bend would turn the foot.
    _both(k, "hip_abd", (0, 0), (2.4, 0))
    return Script(2.4, 1.2, MappingProxyType(k), flight=((1.08, 1.62, 330.0),))


def _soccer() -> Script:
    k: dict[str, Keys] = {}
    k["heading"] = _k((0, -25), (1.2, -20), (1.65, 0), (2.4, 0))
    k["r_hip_flex"] = _k((0, 5), (0.35, 35), (0.7, -10), (1.05, -20), (1.35, -35), (1.62, 60), (1.9, 70),
                         (2.2, 20), (2.4, 10))
    k["r_knee_flex"] = _k((0, 5), (0.2, 40), (0.35, 10), (0.7, 15), (1.05, 40), (1.35, 110), (1.52, 85),
                          (1.62, 15), (1.9, 30), (2.2, 20), (2.4, 10))
    k["l_hip_flex"] = _k((0, 5), (0.35, -15), (0.7, 30), (1.05, 35), (1.35, 15), (1.65, 5), (2.2, 10), (2.4, 5))
    k["l_knee_flex"] = _k((0, 5), (0.35, 20), (0.55, 45), (0.7, 20), (1.05, 25), (1.35, 30), (1.65, 25), (2.2, 15),
                          (2.4, 10))
    k["r_foot_pitch"] = _k((0, 0), (1.35, -30), (1.65, -35), (2.0, -10), (2.4, 0))
    k["r_hip_abd"] = _k((0, 3), (1.35, 10), (1.52, 14), (1.65, 0), (2.4, 3))
    k["l_hip_rot"] = _k((0, 0), (1.2, -5), (1.65, -25), (2.4, -25))    # the planted foot stays, the pelvis turns over it
    k["l_hip_abd"] = _k((0, 3), (1.05, 10), (2.4, 3))
    k["trunk_flex"] = _k((0, 10), (1.05, 5), (1.35, -10), (1.65, 20), (1.9, 10), (2.4, 5))
    k["trunk_bend"] = _k((0, 0), (1.05, 15), (1.4, 20), (1.8, 5), (2.4, 0))
    k["trunk_rot"] = _k((0, 0), (1.3, -15), (1.65, 20), (2.4, 0))
    k["neck_flex"] = _k((0, 20), (1.65, 30), (2.4, 10))
    k["l_shoulder_abd"] = _k((0, 10), (1.05, 60), (1.4, 80), (1.8, 40), (2.4, 10))
    k["l_shoulder_flex"] = _k((0, 10), (1.4, 30), (1.8, 10), (2.4, 10))
    k["r_shoulder_abd"] = _k((0, 10), (1.05, 40), (1.4, 30), (1.8, 50), (2.4, 10))
    k["r_shoulder_flex"] = _k((0, 10), (1.4, -20), (1.7, 40), (2.4, 10))
    _both(k, "elbow_flex", (0, 30), (2.4, 30))
    return Script(2.4, 1.6, MappingProxyType(k))


def _static() -> Script:
    k: dict[str, Keys] = {}
    _both(k, "shoulder_abd", (0, 88), (2.0, 88))
    _both(k, "elbow_flex", (0, 3), (2.0, 3))
    _both(k, "hip_abd", (0, 5), (2.0, 5))
    return Script(2.0, 1.0, MappingProxyType(k), sway_mm=3.0)


def _range_of_motion() -> Script:
    # Slow, controlled: arm abduction, squat with arms forward, trunk rotation.
    k: dict[str, Keys] = {}
    _both(k, "shoulder_abd", (0, 10), (0.3, 10), (1.9, 100), (3.5, 10), (5.0, 5), (6.6, 5), (10.0, 10))
    _both(k, "shoulder_flex", (0, 0), (3.5, 0), (5.0, 80), (6.6, 0), (10.0, 0))
    _both(k, "elbow_flex", (0, 10), (2.0, 5), (3.5, 10), (10.0, 10))
    _both(k, "hip_flex", (0, 3), (3.5, 3), (5.0, 80), (6.6, 3), (10.0, 3))
    _both(k, "knee_flex", (0, 4), (3.5, 4), (5.0, 95), (6.6, 4), (10.0, 4))
    _both(k, "hip_abd", (0, 0), (10.0, 0))
    k["pelvis_tilt"] = _k((0, 0), (3.5, 0), (5.0, 25), (6.6, 0), (10.0, 0))
    k["trunk_flex"] = _k((0, 0), (3.5, 0), (5.0, 15), (6.6, 0), (10.0, 0))
    k["trunk_rot"] = _k((0, 0), (6.6, 0), (7.6, 35), (9.0, -35), (10.0, 0))
    return Script(10.0, 1.9, MappingProxyType(k))


SCRIPTS = MappingProxyType({
    "tennis": _tennis(), "baseball_pitch": _pitch(), "volleyball": _volleyball(), "jump": _jump(),
    "soccer": _soccer(), "static": _static(), "range_of_motion": _range_of_motion(),
})
