"""``calibration compare``'s outputs: compare.csv, board_scores.csv, compare.txt and the distortion plot.

The numbers are :mod:`sportspose.pipeline.calibration.compare`'s; this module
lays them out (FORMATS.md, "Calibration refine and compare").
"""
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sportspose.protocols.csvfile import csv_text
from sportspose.protocols.files import StrPath, atomic_path, write_text_atomic

if TYPE_CHECKING:
    from sportspose.pipeline.calibration.compare import BoardScore, Comparison

COMPARE_COLUMNS = ("camera", "focal_diff_pct", "principal_point_diff_px", "distortion_diff_mean_px",
                   "distortion_diff_max_px", "rotation_diff_deg", "centre_diff_mm")
SCORE_COLUMNS = ("calibration", "board_geometry_median_mm", "heldout_median_px")


def compare_csv(comparison: "Comparison") -> str:
    """compare.csv: one row per camera, :data:`COMPARE_COLUMNS` (the CSV convention of protocols.csvfile)."""
    return csv_text(COMPARE_COLUMNS, [[c.name] + [getattr(c, k) for k in COMPARE_COLUMNS[1:]]
                                      for c in comparison.cameras])


def scores_csv(scores: Mapping[str, "BoardScore"]) -> str:
    """board_scores.csv: one row per calibration (its label), :data:`SCORE_COLUMNS`."""
    return csv_text(SCORE_COLUMNS, [[label, s.board_geometry_median_mm, s.heldout_median_px]
                                    for label, s in scores.items()])


def summary_text(comparison: "Comparison", labels: tuple[str, str],
                 scores: Mapping[str, "BoardScore"] | None = None) -> str:
    """A reader's summary: what differs most, each camera, the pairs, and the board scores."""
    a, b = labels
    cams = comparison.cameras
    lines = [f"calibration compare: A = {a}, B = {b} ({len(cams)} cameras, matched by {comparison.matched_by})",
             f"B's world mapped onto A's by a similarity (scale {comparison.scale:.4f}); differences are B - A.", ""]
    head = f"{'camera':<12} {'focal %':>8} {'pp px':>7} {'dist mean':>9} {'dist max':>9} {'rot deg':>8} {'centre mm':>10}"
    lines.append(head)
    for c in cams:
        lines.append(f"{c.name:<12} {c.focal_diff_pct:>+8.2f} {c.principal_point_diff_px:>7.1f} "
                     f"{c.distortion_diff_mean_px:>9.2f} {c.distortion_diff_max_px:>9.2f} "
                     f"{c.rotation_diff_deg:>8.2f} {c.centre_diff_mm:>10.1f}")
    if comparison.pairs:
        lines += ["", "relative rotation of each camera pair, B against A (no alignment needed), deg:"]
        lines += [f"  {i} - {j}: {d:.2f}" for i, j, d in comparison.pairs]
    if cams:
        worst = max(cams, key=lambda c: c.rotation_diff_deg)
        pair = max(comparison.pairs, key=lambda p: p[2]) if comparison.pairs else None
        lines += ["", f"largest rotation difference: {worst.name} {worst.rotation_diff_deg:.2f} deg"
                  + (f"; largest relative rotation difference: {pair[0]} - {pair[1]} {pair[2]:.2f} deg" if pair else "")]
    if scores:
        lines += ["", "judged on the board footage without a reference (each calibration with its own frame offsets):"]
        for label, s in scores.items():
            offs = ", ".join(f"{k} {v:+d}" for k, v in s.frame_offsets.items() if v) or "none"
            lines.append(f"  {label}: board corner-pair distance error median {s.board_geometry_median_mm:.3f} mm "
                         f"({s.n_pairs} pairs), held-out camera error median {s.heldout_median_px:.3f} px "
                         f"({s.n_heldout} corners); frame offsets {s.offsets_from}: {offs}")
        held = {k: v.heldout_median_px for k, v in scores.items() if np.isfinite(v.heldout_median_px)}
        if held:
            lines.append(f"  lower is better on both; the held-out error favours {min(held, key=held.__getitem__)}")
        else:
            geo = {k: v.board_geometry_median_mm for k, v in scores.items()}
            lines.append(f"  lower is better; the board geometry favours {min(geo, key=geo.__getitem__)} "
                         "(no held-out error with 2 cameras)")
    return "\n".join(lines) + "\n"


def plot_distortion_difference(comparison: "Comparison", path: StrPath) -> None:
    """PNG: per camera, the displacement between the two lenses over the image (px), one panel each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [c.name for c in comparison.cameras]
    n = max(1, len(names))
    cols = min(n, 4)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols, 3.2 * rows), squeeze=False)
    for k, ax in enumerate(axes.ravel()):
        if k >= len(names):
            ax.axis("off")
            continue
        name = names[k]
        xs, ys = comparison.grids[name]
        field = comparison.fields[name]
        finite = field[np.isfinite(field)]
        top = float(np.percentile(finite, 99)) if finite.size else 1.0
        im = ax.imshow(field, extent=(xs[0], xs[-1], ys[-1], ys[0]), cmap="magma", vmin=0.0, vmax=max(top, 1e-3))
        c = comparison.cameras[k]
        ax.set_title(f"{name}: mean {c.distortion_diff_mean_px:.2f}, max {c.distortion_diff_max_px:.1f} px",
                     fontsize=9)
        ax.set_xlabel("x (px)")
        ax.set_ylabel("y (px)")
        fig.colorbar(im, ax=ax, label="px", shrink=0.8)
    fig.suptitle("distortion difference (B's lens against A's, through A's pinhole)", fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)


def write_comparison(out: Path, comparison: "Comparison", labels: tuple[str, str],
                     scores: Mapping[str, "BoardScore"] | None = None) -> dict[str, Path]:
    """Write ``out/compare.csv``, ``out/compare.txt``, ``out/distortion_diff.png`` (+ ``board_scores.csv``)."""
    paths = {"csv": out / "compare.csv", "txt": out / "compare.txt", "png": out / "distortion_diff.png"}
    write_text_atomic(paths["csv"], compare_csv(comparison))
    write_text_atomic(paths["txt"], summary_text(comparison, labels, scores))
    plot_distortion_difference(comparison, paths["png"])
    if scores:
        paths["scores"] = out / "board_scores.csv"
        write_text_atomic(paths["scores"], scores_csv(scores))
    return paths
