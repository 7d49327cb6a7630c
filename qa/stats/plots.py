"""Plots of the dataset statistics: CDFs (paper Fig. 3-4) and local movement (Fig. 6-7).

Figures are built on :class:`matplotlib.figure.Figure` (no pyplot state, no
GUI backend) and written atomically as PNG.
"""
from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure
from numpy.typing import NDArray

from sportspose.protocols.files import StrPath, atomic_path

if TYPE_CHECKING:
    from sportspose.qa.stats.local_movement import LocalMovement

_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple",
           "tab:brown", "tab:pink", "tab:gray", "tab:olive", "tab:cyan")


def _save(fig: Figure, path: StrPath) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100)


def plot_cdfs(cdfs: Mapping[str, Mapping[str, NDArray[np.float64]]], means: Mapping[str, Mapping[str, float]],
              levels: NDArray[np.float64], path: StrPath, *, quantity: str, unit: str) -> None:
    """One panel per joint group: each dataset's CDF, its mean as a vertical line.

    Parameters
    ----------
    cdfs : dict
        ``{dataset: {group: ndarray (n_levels,)}}``, the quantiles at ``levels``.
    means : dict
        ``{dataset: {group: float}}``.
    levels : ndarray, shape (n_levels,)
        Cumulative probabilities of the quantiles.
    path : Path
        PNG written atomically.
    quantity, unit : str
        Axis label, e.g. "speed", "m/s".
    """
    groups = list(next(iter(cdfs.values()))) if cdfs else []
    fig = Figure(figsize=(4.0 * max(len(groups), 1), 3.6), layout="constrained")
    axes = fig.subplots(1, max(len(groups), 1), squeeze=False)[0]
    for ax, group in zip(axes, groups):
        for k, (name, per_group) in enumerate(cdfs.items()):
            color = _COLORS[k % len(_COLORS)]
            q = per_group[group]
            if np.isfinite(q).any():
                ax.plot(q, levels, color=color, label=name)
            mean = means[name][group]
            if np.isfinite(mean):
                ax.axvline(mean, color=color, linestyle="--", linewidth=1.0)
        ax.set_title(f"{group.capitalize()} {quantity}")
        ax.set_xlabel(f"{quantity.capitalize()} [{unit}]")
        ax.set_ylim(0.0, 1.0)
        ax.set_xlim(left=0.0)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("Cumulative probability")
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(loc="lower right", fontsize="small")
    _save(fig, path)


def plot_local_movement(curves: Mapping[str, Mapping[str, "LocalMovement"]], path: StrPath) -> None:
    """Cover ratio against voxel side, wrists and ankles side by side, AUC in the legend.

    Parameters
    ----------
    curves : dict
        ``{label: {part: LocalMovement}}`` (datasets as in Fig. 7, or single
        sequences as in Fig. 6).
    path : Path
        PNG written atomically.
    """
    parts = list(next(iter(curves.values()))) if curves else []
    fig = Figure(figsize=(4.4 * max(len(parts), 1), 3.6), layout="constrained")
    axes = fig.subplots(1, max(len(parts), 1), squeeze=False)[0]
    limb = {"wrist": "arm", "ankle": "leg"}
    for ax, part in zip(axes, parts):
        for k, (label, per_part) in enumerate(curves.items()):
            lm = per_part[part]
            if np.isfinite(lm.cover_ratio).any():
                ax.plot(lm.fractions, lm.cover_ratio, color=_COLORS[k % len(_COLORS)],
                        label=f"{label} (AUC {lm.auc:.3f})")
        ax.set_xscale("log")
        ax.set_title(f"{part.capitalize()} local movement")
        ax.set_xlabel(f"Voxel side / {limb.get(part, 'limb')} length")
        ax.set_ylim(0.0, 1.02)
        ax.grid(alpha=0.3, which="both")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right", fontsize="small")
    axes[0].set_ylabel("Cover ratio (unique voxels / joints)")
    _save(fig, path)
