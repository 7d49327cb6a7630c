"""Dataset statistics of paper Section 4.2: the API behind ``sportspose stats``.

:func:`compute_stats` takes loaded :class:`~sportspose.qa.datasets.Dataset`
objects and returns a :class:`StatsResult` (tables and CDF points, pure);
:func:`write_stats` writes the files of FORMATS.md ("Statistics outputs").

Kinematics (:mod:`sportspose.qa.kinematics`) use every frame. Local movement
(:mod:`sportspose.qa.local_movement`) is sensitive to the number of poses, so
when datasets are compared each contributes a random subset: ``min(n_poses,
n_valid)`` poses drawn without replacement by ``numpy.random.default_rng(seed)``
(a fresh generator per dataset, so a dataset's numbers do not depend on the
others given). Valid poses are those with shoulders, elbows, wrists, hips,
knees and ankles all present. With ``subsample=False`` every valid pose is
used, and datasets whose numbers of poses differ by more than
``max_size_ratio`` (default 2) are refused: their AUCs would not be
comparable. When subsampling still leaves sizes that differ that much (a
dataset smaller than ``n_poses``), a warning says so and the result keeps it
in ``notes``.
"""
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from tqdm import tqdm

from sportspose.protocols.csvfile import write_csv
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath
from sportspose.qa.stats.local_movement import (
    DEFAULT_N_SIDES,
    PARTS,
    REQUIRED_JOINTS,
    LocalMovement,
    Part,
    local_movement,
)
from sportspose.qa.stats.options import DEFAULT_MAX_SIZE_RATIO, DEFAULT_N_POSES, StatsParams
from sportspose.qa.stats.speed import (
    CDF_LEVELS,
    DEFAULT_CUTOFF_HZ,
    DEFAULT_ORDER,
    cdf_points,
    dataset_kinematics,
    summary,
)

if TYPE_CHECKING:
    from sportspose.qa.stats.datasets import Dataset

KINEMATICS_COLUMNS = ("dataset", "joint", "n_samples", "mean_speed_m_s", "median_speed_m_s", "p95_speed_m_s",
                      "mean_acceleration_m_s2", "median_acceleration_m_s2", "p95_acceleration_m_s2")
LOCAL_MOVEMENT_COLUMNS = ("dataset", "joint", "n_poses", "auc")
CURVE_COLUMNS = ("dataset", "joint", "voxel_side_fraction", "cover_ratio")
OUTPUT_FILES = ("kinematics.csv", "local_movement.csv", "local_movement_curve.csv",
                "speed_cdf.png", "acceleration_cdf.png", "local_movement.png")


@dataclass(frozen=True, eq=False)
class StatsResult:
    """Everything ``write_stats`` writes.

    kinematics, local_movement, local_movement_curve : pandas.DataFrame
        The three tables, columns as FORMATS.md.
    speed_cdf, acceleration_cdf : dict
        ``{dataset: {group: ndarray (len(cdf_levels),)}}``, quantiles in m/s
        and m/s^2 at ``cdf_levels``.
    movement : dict
        ``{dataset: {part: LocalMovement}}``.
    cdf_levels : ndarray
    notes : tuple of str
        Warnings raised while computing (unequal subset sizes).
    """

    kinematics: pd.DataFrame
    local_movement: pd.DataFrame
    local_movement_curve: pd.DataFrame
    speed_cdf: dict
    acceleration_cdf: dict
    movement: dict
    cdf_levels: np.ndarray = field(default_factory=lambda: CDF_LEVELS)
    notes: tuple = ()


def _valid_mask(joints: NDArray[np.float64]) -> NDArray[np.bool_]:
    return np.asarray(np.isfinite(joints[:, REQUIRED_JOINTS]).all(axis=(1, 2)))


def valid_poses(dataset: "Dataset", n_poses: int | None = None, *, seed: int = 0) -> NDArray[np.float64]:
    """The poses of a dataset that local movement can use, pooled over sequences.

    Valid poses have every joint of ``REQUIRED_JOINTS``. With ``n_poses``, a
    random subset of ``min(n_poses, n_valid)`` is drawn without replacement by
    ``numpy.random.default_rng(seed)`` (the same draw as :func:`draw_poses` on
    the pooled valid poses), gathered per sequence so the whole dataset is
    never copied.

    Returns
    -------
    ndarray, shape (n, 17, 3)
        mm, in sequence and frame order.
    """
    masks = [_valid_mask(s.joints) for s in dataset.sequences]
    counts = np.array([m.sum() for m in masks], dtype=np.int64)
    total = int(counts.sum())
    if n_poses is None or total <= n_poses:
        chosen = [s.joints[m] for s, m in zip(dataset.sequences, masks)]
    else:
        picks = np.sort(np.random.default_rng(seed).choice(total, size=int(n_poses), replace=False))
        starts = np.concatenate([[0], np.cumsum(counts)])
        chosen = []
        for k, (seq, mask) in enumerate(zip(dataset.sequences, masks)):
            local = picks[(picks >= starts[k]) & (picks < starts[k + 1])] - starts[k]
            chosen.append(seq.joints[np.flatnonzero(mask)[local]])
    return np.concatenate(chosen, axis=0) if chosen else np.empty((0, 17, 3))


def draw_poses(poses: NDArray[np.float64], n_poses: int, *, seed: int) -> NDArray[np.float64]:
    """``min(n_poses, len(poses))`` poses drawn without replacement, seeded, in their original order.

    Parameters
    ----------
    poses : ndarray, shape (n, 17, 3)
    n_poses : int
    seed : int

    Returns
    -------
    ndarray, shape (min(n_poses, n), 17, 3)
    """
    if len(poses) <= n_poses:
        return poses
    return poses[np.sort(np.random.default_rng(seed).choice(len(poses), size=n_poses, replace=False))]


def sequence_movement(dataset: "Dataset", *, n_sides: int = DEFAULT_N_SIDES) -> dict[str, dict[str, LocalMovement]]:
    """Local movement of each sequence on its own, every pose (the paper's Fig. 6).

    Returns
    -------
    dict
        ``{sequence name: {part: LocalMovement}}``, for
        :func:`sportspose.qa.stats_plots.plot_local_movement`.
    """
    out: dict[str, dict[str, LocalMovement]] = {}
    for seq in dataset.sequences:
        poses = seq.joints[_valid_mask(seq.joints)]
        out[seq.name] = {part: local_movement(poses, part, n_sides=n_sides) for part in PARTS}
    return out


def _check_sizes(sizes: dict[str, int], ratio: float, *, subsample: bool) -> str | None:
    named = sorted(sizes.items(), key=lambda kv: kv[1])
    (small, n_small), (big, n_big) = named[0], named[-1]
    if n_big <= ratio * max(n_small, 1) and n_small > 0:
        return None
    msg = (f"local movement depends on the number of poses, and datasets {small!r} ({n_small} poses) and "
           f"{big!r} ({n_big} poses) differ by more than {ratio:g}x")
    if n_small == 0:
        return (f"{msg}: {small!r} has no pose with shoulders, elbows, wrists, hips, knees and ankles all "
                "present, so it has no local movement")
    # Subsets of equal size need n_poses no larger than the smallest dataset.
    equal = f"--n-poses {n_small} (n_poses={n_small})"
    if not subsample:
        raise InputError(f"{msg}; compare random subsets of equal size instead: drop --no-subsample "
                         f"(subsample=False) and pass {equal}, or compare datasets of similar size")
    return (f"{msg} even after subsampling (a dataset has fewer poses than n_poses); their AUCs are not "
            f"comparable: pass {equal} for subsets of equal size")


def compute_stats(datasets: Sequence["Dataset"], *, n_poses: int = DEFAULT_N_POSES, seed: int = 0,
                  subsample: bool = True, n_sides: int = DEFAULT_N_SIDES, cutoff_hz: float = DEFAULT_CUTOFF_HZ,
                  order: int = DEFAULT_ORDER, max_size_ratio: float = DEFAULT_MAX_SIZE_RATIO,
                  progress: bool = False) -> StatsResult:
    """Speed/acceleration statistics and local movement of each dataset.

    Parameters
    ----------
    datasets : sequence of Dataset
        Distinct names.
    n_poses : int
        Poses per dataset for local movement when subsampling (paper: 50,000).
    seed : int
        Seed of the subset draw.
    subsample : bool
        False uses every valid pose (refused for datasets of very different size).
    n_sides : int
        Number of voxel sides, log-spaced from 1 to 1/1000 of the limb length.
    cutoff_hz : float or None
        Butterworth smoothing before differentiation (pipeline default 6 Hz).
    order : int
        Overall order of the zero-lag filter (pipeline default 4).
    max_size_ratio : float
        Largest ratio of pose counts between datasets that counts as comparable.
    progress : bool
        Show a tqdm bar on stderr.

    Returns
    -------
    StatsResult
    """
    datasets = list(datasets)
    if not datasets:
        raise InputError("no datasets given")
    names = [d.name for d in datasets]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise InputError(f"dataset name {dupes[0]!r} is given twice; name the inputs apart (--name)")
    StatsParams(n_poses=n_poses, seed=seed, subsample=subsample, n_sides=n_sides,     # InputError naming a bad one
                cutoff_hz=0.0 if cutoff_hz is None else cutoff_hz)
    if not max_size_ratio >= 1:
        raise InputError(f"max_size_ratio must be >= 1, got {max_size_ratio}")

    pools = {d.name: valid_poses(d, int(n_poses) if subsample else None, seed=seed) for d in datasets}
    notes = []
    if len(datasets) > 1:
        note = _check_sizes({n: len(p) for n, p in pools.items()}, max_size_ratio, subsample=subsample)
        if note:
            warnings.warn(note, stacklevel=2)
            notes.append(note)

    kin_rows: list[tuple[object, ...]] = []
    lm_rows: list[tuple[object, ...]] = []
    curve_rows: list[tuple[object, ...]] = []
    speed_cdf: dict[str, dict[str, NDArray[np.float64]]] = {}
    accel_cdf: dict[str, dict[str, NDArray[np.float64]]] = {}
    movement: dict[str, dict[Part, LocalMovement]] = {}
    for d in tqdm(datasets, desc="statistics", unit="dataset", disable=not progress or None):
        samples = dataset_kinematics(d, cutoff_hz=cutoff_hz, order=order)
        empty = [group for group, s in samples.items() if s.n_samples == 0]
        if len(empty) == len(samples):
            raise InputError(f"dataset {d.name!r}: none of its {d.n_frames} frames gives a wrist, ankle or hip "
                             "position in consecutive frames (all missing?): every table would hold n_samples 0")
        if empty:
            note = f"dataset {d.name!r}: no {', '.join(empty)} samples (missing in every frame)"
            warnings.warn(note, stacklevel=2)
            notes.append(note)
        speed_cdf[d.name], accel_cdf[d.name] = {}, {}
        for group, s in samples.items():
            kin_rows.append((d.name, group, s.n_samples, *summary(s.speed), *summary(s.acceleration)))
            speed_cdf[d.name][group] = cdf_points(s.speed)
            accel_cdf[d.name][group] = cdf_points(s.acceleration)
        movement[d.name] = {part: local_movement(pools[d.name], part, n_sides=n_sides) for part in PARTS}
        for part, lm in movement[d.name].items():
            lm_rows.append((d.name, part, lm.n_poses, lm.auc))
            curve_rows.extend((d.name, part, float(f), float(c)) for f, c in zip(lm.fractions, lm.cover_ratio))
    return StatsResult(
        kinematics=pd.DataFrame(kin_rows, columns=KINEMATICS_COLUMNS),
        local_movement=pd.DataFrame(lm_rows, columns=LOCAL_MOVEMENT_COLUMNS),
        local_movement_curve=pd.DataFrame(curve_rows, columns=CURVE_COLUMNS),
        speed_cdf=speed_cdf, acceleration_cdf=accel_cdf, movement=movement, notes=tuple(notes))


def write_stats(result: StatsResult, out_dir: StrPath) -> list[Path]:
    """Write the tables and plots of FORMATS.md into ``out_dir`` (atomically, each file).

    Returns
    -------
    list of Path
        The files written, in the order of ``OUTPUT_FILES``.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    for name, table in (("kinematics.csv", result.kinematics), ("local_movement.csv", result.local_movement),
                        ("local_movement_curve.csv", result.local_movement_curve)):
        write_csv(out / name, list(table.columns), table.itertuples(index=False, name=None), float_format=None)
    from sportspose.qa.stats.plots import plot_cdfs, plot_local_movement  # matplotlib: not at CLI start-up

    means: dict[str, dict[str, tuple[float, float]]] = {}
    for row in result.kinematics.itertuples(index=False):
        means.setdefault(row.dataset, {})[row.joint] = (row.mean_speed_m_s, row.mean_acceleration_m_s2)
    plot_cdfs(result.speed_cdf, {d: {g: v[0] for g, v in m.items()} for d, m in means.items()},
              result.cdf_levels, out / "speed_cdf.png", quantity="speed", unit="m/s")
    plot_cdfs(result.acceleration_cdf, {d: {g: v[1] for g, v in m.items()} for d, m in means.items()},
              result.cdf_levels, out / "acceleration_cdf.png", quantity="acceleration", unit="m/s²")
    plot_local_movement(result.movement, out / "local_movement.png")
    return [out / f for f in OUTPUT_FILES]


def write_sequence_movement(dataset: "Dataset", out_dir: StrPath, *, n_sides: int = DEFAULT_N_SIDES) -> Path:
    """The paper's Fig. 6 for one dataset: local movement of each of its sequences.

    Writes ``out_dir/local_movement_sequences_<dataset>.png`` (an extension of
    FORMATS.md's outputs) and returns its path.
    """
    from sportspose.qa.stats.plots import plot_local_movement

    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in dataset.name)
    path = Path(out_dir) / f"local_movement_sequences_{safe}.png"
    plot_local_movement(sequence_movement(dataset, n_sides=n_sides), path)
    return path
