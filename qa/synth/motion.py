"""From an activity script to segment poses over time: angles, feet on the floor, placement.

The pelvis (root) is not scripted in space. Its height puts the lowest sole
point on the floor (z = 0; a soft minimum, so it never sinks and hovers at
most 1.4 mm), plus the scripted flight phases; its horizontal path cancels
the step of the sole points on the floor, so a supporting heel or toe stays
exactly where it is and steps, strides and pivots move the body as legs do.
The whole movement is then turned to a seeded heading and centred in the
2 x 2 m volume.
"""
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.reconstruction.filtering import butterworth_filter
from sportspose.qa.synth.activities import SCRIPTS, Keys
from sportspose.qa.synth.body import Subject
from sportspose.qa.synth.forward_kinematics import DOFS, NEUTRAL, rotation, forward_kinematics, to_world

_F = NDArray[np.float64]  # shapes are in the docstrings

_FLOOR_SOFTNESS_MM = 1.0    # soft minimum of the sole heights: C-infinity, never below the floor
_STANCE_MM = (0.5, 4.0)     # a sole point fully supports below the first height, not above the second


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

    times: NDArray[np.float64]
    rotations: NDArray[np.float64]
    origins: NDArray[np.float64]
    angles: dict[str, NDArray[np.float64]]


def _minmod(a: _F, b: _F) -> _F:
    """The smaller of two numbers of one sign, else 0 (shape-preserving slope limiter)."""
    return np.where(a * b > 0, np.sign(a) * np.minimum(np.abs(a), np.abs(b)), 0.0)


def keyframe_curve(times: ArrayLike, values: ArrayLike, t: ArrayLike) -> _F:
    """C2 curve through the keys that does not stop at them (quintic Hermite).

    Velocity at an inner key is the weighted harmonic mean of the two
    neighbouring slopes (Fritsch-Butland, as PCHIP) and zero where the keys
    turn or hold; acceleration is the minmod of the accelerations that the
    two neighbouring cubic Hermite pieces would have there. So a limb keeps
    moving through a key on its way (the wrist at ball contact), turns
    without overshoot at a key that is an extremum, holds flat between equal
    keys, and starts and ends at rest. Values, velocities and accelerations
    are continuous at the keys (C2); between keys the curve stays within the
    two keys' values.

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
    h = np.diff(times)
    d = np.diff(values) / h
    v = np.zeros_like(values)
    w1, w2 = 2.0 * h[1:] + h[:-1], h[1:] + 2.0 * h[:-1]
    same = d[:-1] * d[1:] > 0
    d0, d1 = np.where(same, d[:-1], 1.0), np.where(same, d[1:], 1.0)
    v[1:-1] = np.where(same, (w1 + w2) / (w1 / d0 + w2 / d1), 0.0)
    a = np.zeros_like(values)
    a_end = (-6.0 * d + 2.0 * v[:-1] + 4.0 * v[1:]) / h       # cubic Hermite piece at its right key
    a_start = (6.0 * d - 4.0 * v[:-1] - 2.0 * v[1:]) / h      # ... at its left key
    a[1:-1] = _minmod(a_end[:-1], a_start[1:])
    i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, times.size - 2)
    hi = h[i]
    u = np.clip((t - times[i]) / hi, 0.0, 1.0)
    u2, u3 = u * u, u ** 3
    u4, u5 = u3 * u, u3 * u2
    return ((1.0 - 10.0 * u3 + 15.0 * u4 - 6.0 * u5) * values[i]
            + (10.0 * u3 - 15.0 * u4 + 6.0 * u5) * values[i + 1]
            + hi * ((u - 6.0 * u3 + 8.0 * u4 - 3.0 * u5) * v[i] + (-4.0 * u3 + 7.0 * u4 - 3.0 * u5) * v[i + 1])
            + hi * hi * ((0.5 * u2 - 1.5 * u3 + 1.5 * u4 - 0.5 * u5) * a[i]
                         + (0.5 * u3 - u4 + 0.5 * u5) * a[i + 1]))


def _flight_profile(t: _F, flights: Sequence[tuple[float, float, float]]) -> tuple[_F, _F]:
    """Height above the stance (mm) and airborne weight in [0, 1], both C2."""
    height = np.zeros_like(t)
    air = np.zeros_like(t)
    for t0, t1, h in flights:
        u = (t - 0.5 * (t0 + t1)) / (0.5 * (t1 - t0))
        b = np.where(np.abs(u) < 1, (1 - u * u) ** 3, 0.0)
        height += h * b
        air = np.maximum(air, b)
    return height, air


def _soft_min(z: _F) -> _F:
    """Smooth minimum over axis 1 (mm), never above the minimum.

    ``-s log(sum exp(-z / s))`` lies between ``min - s log(n)`` and ``min``,
    so with it as the floor level the lowest sole point hovers at most
    ``s log(n)`` (1.4 mm) above the floor and never sinks into it.
    """
    lo = z.min(axis=1)
    return lo - _FLOOR_SOFTNESS_MM * np.log(np.exp(-(z - lo[:, None]) / _FLOOR_SOFTNESS_MM).sum(axis=1))


def _pinned_xy(contact: _F, *, lift: _F) -> _F:
    """Horizontal root path that keeps the supporting sole points where they are.

    Parameters
    ----------
    contact : ndarray, shape (n_frames, n_points, 3)
        Sole points with the root at the origin, mm.
    lift : ndarray, shape (n_frames,)
        Scripted flight height, mm.

    Returns
    -------
    ndarray, shape (n_frames, 2)
        Root x, y (mm), starting at 0. Each frame's step cancels the
        height-weighted mean step of the points on the floor, so a single
        supporting point stays exactly in place (heel, then toe in a
        push-off; the new foot after a step). With nothing on the floor
        (flight) the last supported step carries on, as a body in flight does.
    """
    height = contact[..., 2] + (lift - _soft_min(contact[..., 2]))[:, None]
    lo, hi = _STANCE_MM
    x = np.clip((hi - height) / (hi - lo), 0.0, 1.0)
    w = x * x * (3.0 - 2.0 * x)                                        # smoothstep, (n, points)
    w = 0.5 * (w[1:] + w[:-1])
    step = np.diff(contact[..., :2], axis=0)                           # (n-1, points, 2)
    total = w.sum(axis=1)
    supported = total > 1e-9
    root_step = -np.einsum("fp,fpd->fd", w, step) / np.where(supported, total, 1.0)[:, None]
    # flight: repeat the last supported step (none before the first support)
    last = np.maximum.accumulate(np.where(supported, np.arange(supported.size), -1))
    root_step = np.where((last >= 0)[:, None], root_step[np.maximum(last, 0)], 0.0)
    return np.vstack([np.zeros((1, 2)), np.cumsum(root_step, axis=0)])


def smooth_noise(rng: np.random.Generator, shape: tuple[int, ...], *, fps: float, cutoff_hz: float) -> _F:
    """Low-passed Gaussian noise with unit RMS along axis 0."""
    x = butterworth_filter(rng.normal(size=shape), cutoff_hz, fs=fps)
    rms = np.sqrt(np.mean(x * x, axis=0, keepdims=True))
    return x / np.maximum(rms, 1e-12)


def build_motion(subject: Subject, activity: str, times: ArrayLike, *, fps: float, rng: np.random.Generator,
                 time_scale: float = 1.0, heading: float | None = None,
                 centre: Sequence[float] | _F | None = None) -> Motion:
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
    angles: dict[str, NDArray[np.float64]] = {}
    gains: dict[tuple[str, Keys], float] = {}
    for dof in DOFS:
        keys = script.keys.get(dof)
        if keys is None:
            angles[dof] = np.full(n, NEUTRAL.get(dof, 0.0))
            continue
        kt = np.array([k[0] for k in keys]) * time_scale
        kv = np.array([k[1] for k in keys])
        # Each repetition differs a little in amplitude, as a real athlete's do;
        # limbs scripted alike (a jump, a squat) vary alike, or one foot would
        # hover while the other stands.
        gain = gains.setdefault((dof.removeprefix("l_").removeprefix("r_"), keys), 1.0 + rng.normal(0.0, 0.05))
        kv = kv[0] + (kv - kv[0]) * gain
        angles[dof] = keyframe_curve(kt, kv, t)
    if script.sway_mm > 0:
        # Quiet standing sways as an inverted pendulum over the feet: the whole
        # body tilts (the ankles, set from the foot pitch, absorb it forward /
        # back; both hips abduct alike sideways), so the feet stay put.
        tilt = np.rad2deg(script.sway_mm / np.sqrt(2) / subject.lengths["thigh"]
                          * smooth_noise(rng, (n, 2), fps=fps, cutoff_hz=0.5))
        for dof in ("trunk_flex", "trunk_bend", "neck_rot"):
            angles[dof] = angles[dof] + 0.15 * smooth_noise(rng, (n,), fps=fps, cutoff_hz=0.6)
        angles["pelvis_tilt"] = angles["pelvis_tilt"] + tilt[:, 0]
        angles["l_hip_abd"] = angles["l_hip_abd"] + tilt[:, 1]
        angles["r_hip_abd"] = angles["r_hip_abd"] - tilt[:, 1]
    for side in "lr":
        # A scripted foot pitch sets the ankle: the sole's pitch is the sum of the
        # sagittal angles down the leg (pelvis tilt - hip + knee - ankle = -pitch).
        keys = script.keys.get(f"{side}_foot_pitch", ((0.0, 0.0),))
        pitch = keyframe_curve(np.array([k[0] for k in keys]) * time_scale, np.array([k[1] for k in keys]), t)
        angles[f"{side}_ankle_flex"] = (angles["pelvis_tilt"] - angles[f"{side}_hip_flex"]
                                        + angles[f"{side}_knee_flex"] + pitch)

    R, O = forward_kinematics(subject, angles, np.zeros((n, 3)))
    contact = to_world(R, O, subject.contact_segments, subject.contact_local)    # (n, 4, 3)
    flights = tuple((a * time_scale, b * time_scale, h) for a, b, h in script.flight)
    lift, _ = _flight_profile(t, flights)
    root = np.column_stack([_pinned_xy(contact, lift=lift), lift - _soft_min(contact[..., 2])])

    heading = rng.uniform(0.0, 360.0) if heading is None else float(heading)
    if centre is None:
        centre = np.clip(rng.normal(0.0, 80.0, 2), -150.0, 150.0)
    Rg = rotation("z", np.array([np.deg2rad(heading)]))[0]
    O = (O + root[:, None, :]) @ Rg.T
    R = Rg @ R
    pelvis = O[:, 0, :2]
    shift = np.asarray(centre, float) - 0.5 * (pelvis.min(axis=0) + pelvis.max(axis=0))
    O[..., :2] += shift
    return Motion(times=t, rotations=R, origins=O, angles=angles)
