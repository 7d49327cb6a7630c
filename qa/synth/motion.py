"""From an activity script to segment poses over time: angles, feet on the floor, placement.

The pelvis (root) is not scripted in space. Its height puts the lowest sole
point on the floor (z = 0), plus the scripted flight phases; its horizontal
path keeps the supporting foot where it is, so steps, strides and pivots move
the body as legs do. The whole movement is then turned to a seeded heading
and centred in the 2 x 2 m volume. Every step is smooth (C2).
"""
from dataclasses import dataclass

import numpy as np

from sportspose.pipeline.filtering import butterworth_filter

from .activities import SCRIPTS
from .kinematics import DOFS, NEUTRAL, _rot, forward_kinematics, to_world

_FLOOR_CUTOFF_HZ = 8.0      # smooths the switch of the supporting sole point
_CONTACT_TAU_MM = 15.0      # soft choice of the supporting point by height


@dataclass(frozen=True, eq=False)
class Motion:
    """Segment poses of one trial.

    times : ndarray, shape (n_frames,)
        Seconds on the script's clock.
    rotations : ndarray, shape (n_frames, n_segments, 3, 3)
        Segment frame -> world.
    origins : ndarray, shape (n_frames, n_segments, 3)
        mm, world.
    angles : dict str -> ndarray (n_frames,)
        Joint angles, degrees.
    """

    times: np.ndarray
    rotations: np.ndarray
    origins: np.ndarray
    angles: dict


def minimum_jerk(times, values, t):
    """Quintic blend through keys: C2, zero velocity and acceleration at each key.

    Parameters
    ----------
    times, values : ndarray, shape (n_keys,)
        Increasing key times.
    t : ndarray, shape (n,)

    Returns
    -------
    ndarray, shape (n,)
        Held at the first / last value outside the keys.
    """
    times, values, t = (np.asarray(a, float) for a in (times, values, t))
    if times.size == 1:
        return np.full(t.shape, values[0])
    i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, times.size - 2)
    u = np.clip((t - times[i]) / (times[i + 1] - times[i]), 0.0, 1.0)
    s = u ** 3 * (10.0 + u * (-15.0 + 6.0 * u))
    return values[i] + (values[i + 1] - values[i]) * s


def _flight_profile(t, flights):
    """Height above the stance (mm) and airborne weight in [0, 1], both C2."""
    height = np.zeros_like(t)
    air = np.zeros_like(t)
    for t0, t1, h in flights:
        u = (t - 0.5 * (t0 + t1)) / (0.5 * (t1 - t0))
        b = np.where(np.abs(u) < 1, (1 - u * u) ** 3, 0.0)
        height += h * b
        air = np.maximum(air, b)
    return height, air


def _smooth_noise(rng, shape, *, fps, cutoff_hz):
    """Low-passed Gaussian noise with unit RMS along axis 0."""
    x = butterworth_filter(rng.normal(size=shape), cutoff_hz, fs=fps)
    rms = np.sqrt(np.mean(x * x, axis=0, keepdims=True))
    return x / np.maximum(rms, 1e-12)


def build_motion(subject, activity, times, *, fps, rng, time_scale=1.0, heading=None, centre=None):
    """Segment poses for ``activity`` sampled at ``times`` (s, on the script clock).

    Parameters
    ----------
    subject : Subject
    activity : str
        A key of ``SCRIPTS``.
    times : ndarray, shape (n_frames,)
    fps : float
    rng : numpy.random.Generator
        Draws amplitude variation, sway, heading and centre (when not given).
    time_scale : float
        The script runs this much slower (>1) or faster (<1).
    heading : float, optional
        Degrees about z for the whole movement; default drawn uniformly.
    centre : (float, float), optional
        Mid-range of the pelvis path, mm; default drawn near the origin.

    Returns
    -------
    Motion
    """
    script = SCRIPTS[activity]
    t = np.asarray(times, float)
    n = t.size
    angles = {}
    for dof in DOFS:
        keys = script.keys.get(dof)
        if keys is None:
            angles[dof] = np.full(n, NEUTRAL.get(dof, 0.0))
            continue
        kt = np.array([k[0] for k in keys]) * time_scale
        kv = np.array([k[1] for k in keys])
        # Each repetition differs a little in amplitude, as a real athlete's do.
        kv = kv[0] + (kv - kv[0]) * (1.0 + rng.normal(0.0, 0.05))
        angles[dof] = minimum_jerk(kt, kv, t)
    for side in "lr":
        # A scripted foot pitch sets the ankle: the sole's pitch is the sum of the
        # sagittal angles down the leg (pelvis tilt - hip + knee - ankle = -pitch).
        keys = script.keys.get(f"{side}_foot_pitch", ((0.0, 0.0),))
        pitch = minimum_jerk(np.array([k[0] for k in keys]) * time_scale, np.array([k[1] for k in keys]), t)
        angles[f"{side}_ankle_flex"] = (angles["pelvis_tilt"] - angles[f"{side}_hip_flex"]
                                        + angles[f"{side}_knee_flex"] + pitch)
    sway = np.zeros((n, 3))
    if script.sway_mm > 0:
        sway[:, :2] = script.sway_mm / np.sqrt(2) * _smooth_noise(rng, (n, 2), fps=fps, cutoff_hz=0.5)
        for dof in ("trunk_flex", "trunk_bend", "neck_rot"):
            angles[dof] = angles[dof] + 0.15 * _smooth_noise(rng, (n,), fps=fps, cutoff_hz=0.6)

    R, O = forward_kinematics(subject, angles, np.zeros((n, 3)))
    contact = to_world(R, O, subject.contact_segments, subject.contact_local)    # (n, 4, 3)
    flights = tuple((a * time_scale, b * time_scale, h) for a, b, h in script.flight)
    lift, air = _flight_profile(t, flights)
    floor = butterworth_filter(contact[..., 2].min(axis=1), _FLOOR_CUTOFF_HZ, fs=fps)
    z = -floor + lift

    # Keep the supporting sole point still: the root moves against its velocity.
    rel = contact[..., 2] - contact[..., 2].min(axis=1, keepdims=True)
    w = np.exp(-rel / _CONTACT_TAU_MM)
    w /= w.sum(axis=1, keepdims=True)
    vel = np.gradient(contact[..., :2], 1.0 / fps, axis=0)
    support = (1.0 - air)[:, None] * np.einsum("fc,fcd->fd", w, vel)
    xy = -np.cumsum(support, axis=0) / fps
    xy = butterworth_filter(xy, _FLOOR_CUTOFF_HZ, fs=fps) * script.travel_scale
    root = np.column_stack([xy, z]) + sway

    heading = rng.uniform(0.0, 360.0) if heading is None else float(heading)
    if centre is None:
        centre = np.clip(rng.normal(0.0, 80.0, 2), -150.0, 150.0)
    Rg = _rot("z", np.array([np.deg2rad(heading)]))[0]
    O = (O + root[:, None, :]) @ Rg.T
    R = Rg @ R
    pelvis = O[:, 0, :2]
    shift = np.asarray(centre, float) - 0.5 * (pelvis.min(axis=0) + pelvis.max(axis=0))
    O[..., :2] += shift
    return Motion(times=t, rotations=R, origins=O, angles=angles)
