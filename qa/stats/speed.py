"""Speed and acceleration of wrists, ankles and hips (paper Section 4.2, Fig. 3-4).

Per sequence, at that sequence's frame rate:

1. Smooth the 3D joints as the pipeline does: the zero-lag Butterworth filter
   of :func:`sportspose.pipeline.filtering.butterworth_filter`, 6 Hz, 4th order
   overall (2nd order forward and backward); NaN gaps are bridged for
   filtering and put back. ``cutoff_hz=None`` skips smoothing. Every dataset
   is filtered alike, including the pipeline's own output (poses3d.npz from
   ``sportspose reconstruct``, session trials reconstructed in memory), which
   was smoothed once already: the second zero-lag pass scales a component of
   frequency f by 1 / (1 + (f / 6 Hz)^4) again (0.1 % at 1 Hz, 6 % at 3 Hz),
   a small price for comparing datasets under one rule.
2. Central differences at the rate ``fps`` (np.gradient's interior stencil):
   velocity ``v[t] = (x[t+1] - x[t-1]) * fps / 2`` and acceleration
   ``a[t] = (x[t+1] - 2 x[t] + x[t-1]) * fps**2``. A sample exists only where
   ``x[t-1]``, ``x[t]`` and ``x[t+1]`` all do: NaN at the first and last frame
   and beside any gap (no one-sided differences at the edges).
3. Speed and acceleration are the norms of those vectors. Left and right
   joints of a group are pooled.

Millimetres and seconds inside; the summary tables are in m/s and m/s^2.
"""
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.pipeline.reconstruction.filtering import butterworth_filter, lowest_cutoff, min_filter_length
from sportspose.protocols.errors import InputError
from sportspose.protocols.skeleton import JOINT_INDEX
from sportspose.qa.stats.options import DEFAULT_CUTOFF_HZ

if TYPE_CHECKING:
    from sportspose.qa.stats.datasets import Dataset

DEFAULT_ORDER = 4

# Joint group -> (left, right) COCO-17 indices, the order of the output tables.
JOINT_GROUPS = {
    group: (JOINT_INDEX[f"left_{group}"], JOINT_INDEX[f"right_{group}"])
    for group in ("wrist", "ankle", "hip")
}
CDF_LEVELS = np.linspace(0.0, 1.0, 1001)


def central_differences(x: ArrayLike, fps: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Velocity and acceleration by central differences along axis 0.

    Parameters
    ----------
    x : ndarray, shape (n_frames, ..., 3)
        Positions, any unit.
    fps : float
        Sampling rate, Hz.

    Returns
    -------
    velocity, acceleration : ndarray, shape (n_frames, ..., 3)
        Unit per second and per second squared. NaN at the first and last
        frame and wherever a frame of the stencil (t-1, t, t+1) is missing.
    """
    x = np.asarray(x, dtype=float)
    velocity = np.full_like(x, np.nan)
    acceleration = np.full_like(x, np.nan)
    if x.shape[0] >= 3:
        prev, here, nxt = x[:-2], x[1:-1], x[2:]
        # A velocity sample needs its own frame too, so both quantities share frames.
        velocity[1:-1] = np.where(np.isnan(here), np.nan, (nxt - prev) * (0.5 * fps))
        acceleration[1:-1] = (nxt - 2.0 * here + prev) * fps ** 2
    return velocity, acceleration


def smooth_joints(joints: ArrayLike, fps: float, *, cutoff_hz: float | None = DEFAULT_CUTOFF_HZ,
                  order: int = DEFAULT_ORDER, source: str | None = None) -> NDArray[np.float64]:
    """The pipeline's smoothing (Butterworth ``cutoff_hz``, ``order`` overall) along time.

    Parameters
    ----------
    joints : ndarray, shape (n_frames, n_joints, 3)
    fps : float
    cutoff_hz : float or None
        None returns the joints unchanged.

    Returns
    -------
    ndarray, shape (n_frames, n_joints, 3)
    """
    joints = np.asarray(joints, dtype=float)
    if cutoff_hz is None:
        return joints
    try:
        lowest = lowest_cutoff(joints.shape[0], fs=fps, order=order)
        if joints.shape[0] >= min_filter_length(order=order) and cutoff_hz < lowest:
            raise InputError(f"cutoff {cutoff_hz:g} Hz is below {lowest:.4g} Hz, the lowest frequency a "
                             f"{joints.shape[0]}-frame series at {fps:g} Hz holds (one cycle over it and the "
                             f"filter's padding); give a cutoff of at least {lowest:.4g} Hz")
        return butterworth_filter(joints, cutoff_hz, fs=fps, order=order, axis=0)
    except InputError as exc:
        where = f"{source}: " if source is not None else ""
        raise InputError(f"{where}{exc}") from None


def speed_acceleration(joints: ArrayLike, fps: float, *, cutoff_hz: float | None = DEFAULT_CUTOFF_HZ,
                       order: int = DEFAULT_ORDER, source: str | None = None,
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Speed and acceleration magnitude of every joint of one sequence.

    Parameters
    ----------
    joints : ndarray, shape (n_frames, n_joints, 3)
        mm.
    fps : float
        Hz.
    cutoff_hz : float or None
        Smoothing before differentiation (None: none).

    Returns
    -------
    speed : ndarray, shape (n_frames, n_joints)
        mm/s, NaN where undefined (see :func:`central_differences`).
    acceleration : ndarray, shape (n_frames, n_joints)
        mm/s^2.
    """
    smoothed = smooth_joints(joints, fps, cutoff_hz=cutoff_hz, order=order, source=source)
    velocity, acceleration = central_differences(smoothed, fps)
    return np.linalg.norm(velocity, axis=-1), np.linalg.norm(acceleration, axis=-1)


@dataclass(frozen=True, eq=False)
class KinematicSamples:
    """Pooled samples of one joint group of one dataset.

    speed : ndarray, shape (n_samples,)
        m/s, finite only.
    acceleration : ndarray, shape (n_samples,)
        m/s^2, finite only, the same frames as ``speed``.
    """

    speed: NDArray[np.float64]
    acceleration: NDArray[np.float64]

    @property
    def n_samples(self) -> int:
        return self.speed.size


def dataset_kinematics(dataset: "Dataset", *, cutoff_hz: float | None = DEFAULT_CUTOFF_HZ,
                       order: int = DEFAULT_ORDER) -> dict[str, KinematicSamples]:
    """Speed and acceleration samples per joint group, pooled over sequences and sides.

    Parameters
    ----------
    dataset : sportspose.qa.datasets.Dataset

    Returns
    -------
    dict
        ``{"wrist" | "ankle" | "hip": KinematicSamples}`` in m/s and m/s^2.
    """
    speeds: dict[str, list[NDArray[np.float64]]] = {g: [] for g in JOINT_GROUPS}
    accels: dict[str, list[NDArray[np.float64]]] = {g: [] for g in JOINT_GROUPS}
    for seq in dataset.sequences:
        idx = [i for pair in JOINT_GROUPS.values() for i in pair]
        speed, accel = speed_acceleration(seq.joints[:, idx], seq.fps, cutoff_hz=cutoff_hz, order=order,
                                          source=f"dataset {dataset.name!r}, sequence {seq.name!r}")
        for k, group in enumerate(JOINT_GROUPS):
            s, a = speed[:, 2 * k:2 * k + 2].ravel(), accel[:, 2 * k:2 * k + 2].ravel()
            keep = np.isfinite(s) & np.isfinite(a)
            speeds[group].append(s[keep] / 1000.0)
            accels[group].append(a[keep] / 1000.0)
    return {g: KinematicSamples(np.concatenate(speeds[g]) if speeds[g] else np.empty(0),
                                np.concatenate(accels[g]) if accels[g] else np.empty(0))
            for g in JOINT_GROUPS}


def summary(values: ArrayLike) -> tuple[float, float, float]:
    """Mean, median and 95th percentile of finite samples; NaN for none.

    Parameters
    ----------
    values : ndarray, shape (n,)

    Returns
    -------
    tuple of float
        (mean, median, p95).
    """
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return (np.nan, np.nan, np.nan)
    return (float(values.mean()), float(np.median(values)), float(np.percentile(values, 95)))


def cdf_points(values: ArrayLike, levels: NDArray[np.float64] = CDF_LEVELS) -> NDArray[np.float64]:
    """Quantiles of ``values`` at ``levels``: the empirical CDF as (x, level) points.

    Parameters
    ----------
    values : ndarray, shape (n,)
    levels : ndarray, shape (k,)
        Cumulative probabilities in [0, 1].

    Returns
    -------
    ndarray, shape (k,)
        NaN everywhere when ``values`` is empty.
    """
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return np.full(len(levels), np.nan)
    return np.quantile(values, levels)
