"""Figures of the QA report, rendered with matplotlib to PNG bytes.

Figures are built with ``matplotlib.figure.Figure`` (no pyplot state, no
display needed). Each function takes plain arrays and returns PNG bytes, 90 dpi
(11 inches are 990 pixels, the report's column).

Drawn for speed (a 27-trial subject's report took 8 s, most of it here):
margins are set in inches rather than found by ``tight_layout`` and
``bbox_inches="tight"`` (each a further layout pass over every text); the
time series are decimated to the pixel columns drawn, extremes kept
(:mod:`.decimate`); the error-over-time panels are one figure drawn again per
trial with new data (ticks and texts are made once) and stacked; histograms
are one polygon each and the Bland-Altman points one marker path.
"""
import io
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import ArrayLike, NDArray
from PIL import Image

from sportspose.protocols.skeleton import JOINT_NAMES
from sportspose.qa.validation.decimate import decimate_extremes
from sportspose.qa.validation.metrics import ALIGNMENTS, Alignment, nan_mean

_LABELS = {"none": "Mean error", "hip": "MPJPE", "procrustes": "PA-MPJPE"}
_COLORS = {"none": "#1f77b4", "hip": "#ff7f0e", "procrustes": "#2ca02c"}
_DPI = 90
_WIDTH = 11.0                      # inches
_PANEL_HEIGHT = 1.9                # inches per trial of error_over_time

Series = Mapping[Alignment, NDArray[np.float64]]


def _margins(fig: Figure, *, left: float = 0.75, right: float = 0.2, top: float = 0.35, bottom: float = 0.5,
             wspace: float | None = None) -> None:
    """Subplot margins in inches (the figure's size fixes the fractions)."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=left / w, right=1 - right / w, top=1 - top / h, bottom=bottom / h, wspace=wspace)


def _rgb(canvas: FigureCanvasAgg) -> NDArray[np.uint8]:
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def _encode(rgb: NDArray[np.uint8]) -> bytes:
    """PNG bytes of an (h, w, 3) image; the same pixels give the same bytes."""
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="png", dpi=(_DPI, _DPI), compress_level=3)   # 6: 3 % smaller, 50 % slower
    return buf.getvalue()


def png_bytes(fig: Figure) -> bytes:
    """The figure as the bytes of a PNG file (the reports embed it; shared by every page's plots)."""
    return _encode(_rgb(FigureCanvasAgg(fig)))


def _figure(height: float) -> Figure:
    return Figure(figsize=(_WIDTH, height), dpi=_DPI)


def joint_bars(per_joint: Mapping[Alignment, ArrayLike]) -> bytes:
    """Grouped bars of the error per joint.

    Parameters
    ----------
    per_joint : dict alignment -> ndarray, shape (17,), mm
    """
    fig = _figure(3.8)
    ax = fig.add_subplot()
    _margins(fig, bottom=1.15)
    x = np.arange(len(JOINT_NAMES))
    width = 0.8 / len(ALIGNMENTS)
    for i, a in enumerate(ALIGNMENTS):
        ax.bar(x + (i - 1) * width, np.nan_to_num(np.asarray(per_joint[a], dtype=float)), width, label=_LABELS[a],
               color=_COLORS[a])
    ax.set_xticks(x, [n.replace("_", " ") for n in JOINT_NAMES], rotation=45, ha="right")
    ax.set_ylabel("error (mm)")
    ax.set_title("Error per joint, all evaluation trials")
    ax.legend(ncols=3, fontsize="small")
    ax.grid(axis="y", alpha=0.3)
    return png_bytes(fig)


def _pin_ylabel(ax: Axes) -> None:
    """A fixed place for the y label (a title given ``y=`` is fixed too).

    Otherwise every draw measures the tick labels to keep them clear of the
    label and the title: a third of the time of a redrawn panel.
    """
    ax.yaxis.set_label_coords(-0.05, 0.5)


def _axes_columns(fig: Figure, ax: Axes) -> int:
    """Pixel columns of an axes once drawn."""
    return max(int(round(ax.get_position().width * fig.get_size_inches()[0] * _DPI)), 1)


_MISSING_COLOUR = "#999999"


def error_over_time(trials: Sequence[tuple[str, Series]], *, fps: float) -> bytes:
    """Per-frame error of each trial, one panel per trial, stacked in one image.

    Each series is decimated to the panel's pixel columns (per column its
    first, last, lowest and highest value: what a line over all frames draws).

    Parameters
    ----------
    trials : sequence of (name, dict alignment -> ndarray shape (n_frames,))
    fps : float, keyword-only
        Hz, for the time axis.
    """
    fig = _figure(_PANEL_HEIGHT)
    ax = fig.add_subplot()
    _margins(fig, top=0.3, bottom=0.3)
    canvas = FigureCanvasAgg(fig)
    lines = {a: ax.plot([], [], lw=1, color=_COLORS[a], label=_LABELS[a])[0] for a in ALIGNMENTS}
    ax.set_ylabel("mm")
    _pin_ylabel(ax)
    ax.grid(alpha=0.3)
    columns = _axes_columns(fig, ax)
    from matplotlib.patches import Patch

    missing_patch = Patch(color=_MISSING_COLOUR, alpha=0.35, label="missing frame (not scored)")
    strips = []
    rows = list(trials) or [("no evaluation trials", {a: np.array([], dtype=float) for a in ALIGNMENTS})]
    for i, (name, series) in enumerate(rows):
        any_finite = False
        for a in ALIGNMENTS:
            y = np.asarray(series[a], dtype=float)
            keep = decimate_extremes(y, columns)
            lines[a].set_data(keep / fps, y[keep])
            any_finite |= bool(np.isfinite(y).any())
        # a gap in the lines is a frame no alignment could score: shaded, so that it reads as missing
        gaps = ~np.isfinite(np.stack([np.asarray(series[a], dtype=float) for a in ALIGNMENTS])).any(axis=0)
        shade = None
        if gaps.any():
            t = np.arange(gaps.size) / fps
            shade = ax.fill_between(t, 0, 1, where=gaps, step="mid", transform=ax.get_xaxis_transform(),
                                    color=_MISSING_COLOUR, alpha=0.35, linewidth=0)
        ax.relim()
        if any_finite:
            ax.autoscale_view()
        else:
            ax.set_xlim(0, max(max(len(series[a]) for a in ALIGNMENTS) - 1, 1) / fps)
            ax.set_ylim(0, 1)
        ax.set_title(name, fontsize="small", loc="left", y=1.0)
        legend = (ax.legend(handles=[*lines.values(), missing_patch], ncols=4, fontsize="small", loc="upper right")
                  if i == 0 else None)
        if i == len(rows) - 1:          # the last panel is taller by the axis label under it
            fig.set_size_inches(_WIDTH, _PANEL_HEIGHT + 0.25)
            _margins(fig, top=0.3, bottom=0.55)
            ax.set_xlabel("time (s)")
        strips.append(_rgb(canvas))
        if legend is not None:
            legend.remove()
        if shade is not None:
            shade.remove()
    return _encode(np.concatenate(strips))


def error_distributions(pooled: Mapping[Alignment, ArrayLike]) -> bytes:
    """Histograms of the per-frame errors.

    Parameters
    ----------
    pooled : dict alignment -> ndarray, shape (n,), mm (NaN ignored)
    """
    fig = _figure(3.2)
    axes = fig.subplots(1, len(ALIGNMENTS))
    _margins(fig, left=0.7, top=0.35, bottom=0.55, wspace=0.25)
    for ax, a in zip(axes, ALIGNMENTS):
        values = np.asarray(pooled[a], dtype=float)
        v = values[np.isfinite(values)]
        if v.size:
            ax.hist(v, bins=40, color=_COLORS[a], alpha=0.85, histtype="stepfilled")
            ax.axvline(float(v.mean()), color="k", lw=1, ls="--")
            ax.set_title(f"{_LABELS[a]}: mean {v.mean():.1f}, median {np.median(v):.1f} mm", fontsize="small")
        else:
            ax.set_title(f"{_LABELS[a]}: no frames", fontsize="small")
        ax.set_xlabel("per-frame error (mm)")
    axes[0].set_ylabel("frames")
    return png_bytes(fig)


def bland_altman(prediction: ArrayLike, reference: ArrayLike, joints: Sequence[str], *, axis: int = 2) -> bytes:
    """Bland-Altman plots of one coordinate for a few joints.

    Parameters
    ----------
    prediction, reference : ndarray, shape (n_frames, 17, 3), mm
        Frames of all evaluation trials stacked.
    joints : sequence of str
        COCO-17 joint names, one panel each.
    axis : int, keyword-only
        Coordinate compared (2: vertical, Z up).
    """
    prediction, reference = np.asarray(prediction, dtype=float), np.asarray(reference, dtype=float)
    fig = _figure(3.2)
    axes = fig.subplots(1, len(joints), squeeze=False)[0]
    _margins(fig, left=0.85, top=0.35, bottom=0.55, wspace=0.3)
    name = "XYZ"[axis]
    for ax, joint in zip(axes, joints):
        j = JOINT_NAMES.index(joint)
        p, r = prediction[:, j, axis], reference[:, j, axis]
        ok = np.isfinite(p) & np.isfinite(r)
        mean, diff = 0.5 * (p[ok] + r[ok]), p[ok] - r[ok]
        # One marker path for all points (a scatter's collection draws each point on its own).
        ax.plot(mean, diff, ls="none", marker="o", ms=1.8, mew=0, alpha=0.4, color="#1f77b4")
        if diff.size > 1:
            bias, sd = float(diff.mean()), float(diff.std(ddof=1))
            for y, ls in ((bias, "-"), (bias + 1.96 * sd, "--"), (bias - 1.96 * sd, "--")):
                ax.axhline(y, color="k", lw=1, ls=ls)
            ax.set_title(f"{joint.replace('_', ' ')}: bias {bias:+.1f}, LoA +/-{1.96 * sd:.1f} mm",
                         fontsize="small")
        else:
            ax.set_title(f"{joint.replace('_', ' ')}: too few frames", fontsize="small")
        ax.set_xlabel(f"mean of the two {name} (mm)")
    axes[0].set_ylabel(f"markerless - marker {name} (mm)")
    return png_bytes(fig)


def marker_gaps(trial_names: Sequence[str], labels: Sequence[str], gaps: ArrayLike) -> bytes:
    """Heat map of the gap fraction of each marker in each trial.

    Parameters
    ----------
    trial_names : sequence of str, length n_trials
    labels : sequence of str, length n_markers
    gaps : ndarray, shape (n_trials, n_markers)
        Fraction of frames missing, NaN where the trial lacks the marker.
    """
    gaps = np.asarray(gaps, dtype=float)
    fig = _figure(0.45 * len(trial_names) + 1.6)
    ax = fig.add_subplot()
    longest = max((len(t) for t in trial_names), default=4)
    tallest = max((len(lab) for lab in labels), default=4)
    # Room for the names beside and the labels under the map: about 0.075 in per small / x-small character.
    _margins(fig, left=0.3 + 0.075 * longest, right=1.0, top=0.35, bottom=0.25 + 0.065 * tallest)
    img = ax.imshow(np.ma.masked_invalid(gaps), aspect="auto", vmin=0, vmax=gap_colour_limit(gaps), cmap="Reds")
    ax.set_yticks(np.arange(len(trial_names)), list(trial_names), fontsize="small")
    ax.set_xticks(np.arange(len(labels)), list(labels), rotation=90, fontsize="x-small")
    ax.set_title("Marker gaps (blank: marker absent from the trial)", fontsize="small")
    fig.colorbar(img, ax=ax, fraction=0.02).set_label("fraction of frames missing", fontsize="small")
    return png_bytes(fig)


def gap_colour_limit(gaps: ArrayLike) -> float:
    """Top of the gap colour scale: the largest gap fraction rounded up to 5 %, at least 5 %.

    A fixed 0..1 scale leaves the usual few-percent gaps nearly white.
    """
    gaps = np.asarray(gaps, dtype=float)
    top = float(gaps[np.isfinite(gaps)].max()) if np.isfinite(gaps).any() else 0.0
    return float(min(1.0, max(0.05, np.ceil(top * 20 - 1e-9) / 20)))


def protocol_fit_bars(joints: Sequence[str], fit_rms: ArrayLike, loto_rms: ArrayLike) -> bytes:
    """Fit RMS and leave-one-trial-out RMS per joint (mm)."""
    fit_rms, loto_rms = np.asarray(fit_rms, dtype=float), np.asarray(loto_rms, dtype=float)
    fig = _figure(3.4)
    ax = fig.add_subplot()
    _margins(fig, bottom=1.15)
    x = np.arange(len(joints))
    ax.bar(x - 0.2, np.nan_to_num(fit_rms), 0.4, label="fit RMS")
    ax.bar(x + 0.2, np.nan_to_num(loto_rms), 0.4, label="leave-one-trial-out RMS")
    ax.set_xticks(x, [n.replace("_", " ") for n in joints], rotation=45, ha="right")
    ax.set_ylabel("mm")
    ax.set_title(f"Joint-protocol fit residuals (mean fit RMS {nan_mean(fit_rms):.1f} mm)")
    ax.legend(fontsize="small")
    ax.grid(axis="y", alpha=0.3)
    return png_bytes(fig)
