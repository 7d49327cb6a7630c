"""The calibration report: reprojection error per camera (table, CSV) and a plot of the rig.

``calibration_table(result)`` gives one row per camera (views used, corners,
mean / median / 95th percentile reprojection error in px) and a row ``all``;
``write_calibration_report`` writes it as CSV, as text, and a PNG with the
camera positions and viewing directions around the capture volume (the box
spanned by the board poses used), top view and side view.
"""
from pathlib import Path

import numpy as np
import pandas as pd

from sportspose.protocols.files import atomic_path, write_text_atomic

COLUMNS = ("camera", "n_views", "n_points", "mean_px", "median_px", "p95_px")


def calibration_table(result):
    """Per-camera reprojection statistics as a DataFrame with :data:`COLUMNS`, then a row ``all``."""
    rows = [(s.name, s.n_views, s.n_points, s.mean_px, s.median_px, s.p95_px) for s in result.stats]
    e = np.linalg.norm(result.residuals, axis=1)
    views = int(np.unique(result.obs_frame).size)
    rows.append(("all", views, int(e.size), float(e.mean()), float(np.median(e)), float(np.percentile(e, 95))))
    return pd.DataFrame(rows, columns=list(COLUMNS))


def report_text(result):
    """The table and the chaining tree as plain text (what ``sportspose calibrate`` prints)."""
    table = calibration_table(result)
    lines = [f"reprojection error, px (mean {result.mean_error_px:.3f}; before bundle adjustment "
             f"{result.initial_error_px:.3f}); world: {result.cameras.metadata.get('world', '?')}",
             table.to_string(index=False, float_format=lambda v: f"{v:.3f}"),
             "extrinsics chained along: " + ", ".join(f"{a} -> {b} ({n} shared views)" for a, b, n in result.spanning_tree),
             f"bundle adjustment: {'converged' if result.success else 'NOT converged'} ({result.message})"]
    return "\n".join(lines) + "\n"


def plot_rig(result, path, *, board=None):
    """Camera positions (mm) with viewing directions and the capture volume: top and side views, PNG."""
    fig = rig_figure(result, board=board)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)


def rig_figure(result, *, board=None):
    """The figure of :func:`plot_rig`: axes 0 top view (X, Y), axes 1 side view (X, Z), mm.

    In each view the first collection holds the board origins, the second the
    camera centres (in camera order); each camera has an arrow along its
    optical axis and a label with its name and mean reprojection error.
    """
    # A bare Figure needs no GUI backend and leaves the caller's pyplot state alone.
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    from sportspose.pipeline.camera.rotation import rodrigues_to_matrix

    cams = result.cameras
    C = cams.centers
    axes = np.stack([c.R[2] for c in cams])               # optical axes in world coordinates
    ok = np.isfinite(result.board_translations).all(axis=1)
    origins = result.board_translations[ok]
    if board is not None:
        origins = origins + np.einsum("nij,j->ni", rodrigues_to_matrix(result.board_rotations[ok]), board.center_3d)
    lo, hi = origins.min(axis=0), origins.max(axis=0)
    span = float(np.linalg.norm(C.max(axis=0) - C.min(axis=0)))
    arrow = 0.12 * span
    fig = Figure(figsize=(12, 5.5))
    ax1, ax2 = fig.subplots(1, 2)
    for ax, (i, j), title in ((ax1, (0, 1), "top view (X, Y)"), (ax2, (0, 2), "side view (X, Z)")):
        ax.add_patch(Rectangle((lo[i], lo[j]), hi[i] - lo[i], hi[j] - lo[j], fill=True, alpha=0.12,
                                   color="tab:green", label="capture volume (board poses)"))
        ax.scatter(origins[:, i], origins[:, j], s=6, color="tab:green", alpha=0.5)
        ax.scatter(C[:, i], C[:, j], color="tab:blue", zorder=3)
        for k, cam in enumerate(cams):
            ax.annotate("", xy=(C[k, i] + arrow * axes[k, i], C[k, j] + arrow * axes[k, j]), xytext=(C[k, i], C[k, j]),
                        arrowprops=dict(arrowstyle="->", color="tab:blue"))
            ax.annotate(f"{cam.name}\n{result.stats[k].mean_px:.2f} px", (C[k, i], C[k, j]), fontsize=8,
                        xytext=(4, 4), textcoords="offset points")
        ax.set_xlabel("XYZ"[i] + " (mm)")
        ax.set_ylabel("XYZ"[j] + " (mm)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    ax1.legend(loc="best", fontsize=8)
    fig.suptitle(f"{len(cams)} cameras, mean reprojection error {result.mean_error_px:.3f} px "
                 f"(world: {cams.metadata.get('world', '?')})")
    fig.tight_layout()
    return fig


def report_paths(prefix):
    """``{"csv": <prefix>_report.csv, "txt": <prefix>_report.txt, "png": <prefix>_cameras.png}``."""
    prefix = Path(prefix)
    return {"csv": prefix.with_name(prefix.name + "_report.csv"),
            "txt": prefix.with_name(prefix.name + "_report.txt"),
            "png": prefix.with_name(prefix.name + "_cameras.png")}


def write_calibration_report(result, prefix, *, board=None):
    """Write ``<prefix>_report.csv``, ``<prefix>_report.txt`` and ``<prefix>_cameras.png``.

    Returns
    -------
    dict of str -> Path
    """
    paths = report_paths(prefix)
    write_text_atomic(paths["csv"], calibration_table(result).to_csv(index=False, float_format="%.4f"))
    write_text_atomic(paths["txt"], report_text(result))
    plot_rig(result, paths["png"], board=board)
    return paths
