"""The calibration report: per camera error, views and coverage (table, CSV, text) and two plots.

``calibration_table(result)`` gives one row per camera (views used and
rejected, corners, mean / median / RMS / 95th percentile reprojection error in
px, the share of image cells the corners cover and how far out they reach,
where the intrinsics came from, the frame offset applied, the share of the
image its lens model cannot undistort) and a row ``all``;
``write_calibration_report`` writes it as CSV, as text, and two PNGs:
``<prefix>_cameras.png`` (camera positions and viewing directions around the
capture volume spanned by the board poses used, top view and side view) and
``<prefix>_coverage.png`` (per camera, the used board corners over its image
area and the cells they cover: a poorly covered corner of the image is where
distortion is guessed; shaded red where the fitted lens folds back and cannot
be undistorted).
"""
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from sportspose.protocols.files import StrPath, atomic_path, write_text_atomic
from sportspose.qa.validation.tables import write_csv

if TYPE_CHECKING:  # the calibration and matplotlib are imported where they are used
    from matplotlib.figure import Figure

    from sportspose.pipeline.calibration.board_detection import BoardObservations
    from sportspose.pipeline.calibration.rig import CalibrationResult
    from sportspose.protocols.board import Board

COLUMNS = ("camera", "n_views", "n_rejected", "n_points", "mean_px", "median_px", "rms_px", "p95_px",
           "coverage", "radial_reach", "intrinsics", "frame_offset", "folded")


def calibration_table(result: "CalibrationResult") -> pd.DataFrame:
    """Per-camera reprojection statistics as a DataFrame with :data:`COLUMNS`, then a row ``all``."""
    offsets = result.frame_offsets or (0,) * len(result.stats)
    cover = result.coverage or (None,) * len(result.stats)
    folds = result.folds or (None,) * len(result.stats)
    rows = []
    for s, cov, off, fold in zip(result.stats, cover, offsets, folds):
        rows.append((s.name, s.n_views, s.n_rejected, s.n_points, s.mean_px, s.median_px, s.rms_px, s.p95_px,
                     np.nan if cov is None else cov.fraction, np.nan if cov is None else cov.radial_reach,
                     s.intrinsics, int(off), np.nan if fold is None else fold.fraction))
    e = np.linalg.norm(result.residuals, axis=1)
    views = int(np.unique(result.obs_frame).size)
    rows.append(("all", views, int(sum(s.n_rejected for s in result.stats)), int(e.size), float(e.mean()),
                 float(np.median(e)), float(np.sqrt(np.mean(e * e))), float(np.percentile(e, 95)),
                 np.nan, np.nan, "", 0, np.nan))
    return pd.DataFrame(rows, columns=list(COLUMNS))


# Views listed one by one up to this many per camera (photos); beyond it (video) only the unusual ones.
MAX_VIEW_LINES = 30


def views_text(result: "CalibrationResult", observations: "BoardObservations") -> list[str]:
    """Per camera, each view with a board: its frame (and image file), the detector that found it, and its fate.

    A view is "used", "not kept" (by the view selection), "rejected" (after
    Zhang's first solve its RMS error was far above the other views', given),
    or "refused" (a board was found but its corners did not fit the board: the
    reason). A corner order corrected to the board's is said.
    """
    lines: list[str] = []
    dets, notes = observations.detectors, observations.notes
    if dets is None or notes is None:
        return lines
    zhang = result.zhang or (None,) * observations.n_cams
    for c, name in enumerate(observations.names):
        files = observations.sources[c] if c < len(observations.sources) else ()
        m = result.obs_camera == c
        used = set(np.unique(result.obs_frame[m]).tolist())
        z = zhang[c] if c < len(zhang) else None
        rejected = dict(z.rejected) if z is not None else {}
        median = float(np.median(z.view_rms_px)) if z is not None and z.view_rms_px.size else float("nan")
        parts = []
        for f in range(observations.n_frames):
            if not dets[c, f]:
                continue
            where = f"frame {int(observations.frame_numbers[f])}" + (f" ({files[f]})" if f < len(files) else "")
            found = np.isfinite(observations.points[c, f, :, 0]).any()
            if not found:
                fate = f"refused: {notes[c, f]}"
            elif f in rejected:
                fate = (f"rejected: RMS {rejected[f]:.2f} px after the first solve, far above the others' "
                        f"(median of the views kept {median:.2f} px)")
            else:
                fate = "used" if f in used else "not kept"
                if notes[c, f]:
                    fate += f", {notes[c, f]}"
            parts.append(f"  {where}: {dets[c, f]}, {fate}")
        if len(parts) > MAX_VIEW_LINES:
            # A video has hundreds of views: the plain ones are counted, the others still listed.
            plain = [line for line in parts if line.endswith(", used") or line.endswith(", not kept")]
            by_detector = {d: int((dets[c] == d).sum()) for d in sorted(set(dets[c].tolist()) - {""})}
            parts = [f"  {len(plain)} views found and used or not kept as they are ("
                     + ", ".join(f"{d}: {k}" for d, k in by_detector.items()) + ")"] + [p for p in parts if p not in plain]
        if parts:
            lines.append(f"views of {name} (detector sb = findChessboardCornersSB, classic = findChessboardCorners):"
                         if any(d in ("sb", "classic") for d in dets[c]) else f"views of {name}:")
            lines += parts
    return lines


def report_text(result: "CalibrationResult", observations: "BoardObservations | None" = None) -> str:
    """The table, the views kept, the chaining tree and the warnings as plain text (what ``calibrate`` prints).

    With ``observations``, also each view's detector and fate (:func:`views_text`).
    """
    table = calibration_table(result)
    lines = [f"reprojection error, px (mean {result.mean_error_px:.3f}; before bundle adjustment "
             f"{result.initial_error_px:.3f}); world: {result.cameras.metadata.get('world', '?')}",
             table.to_string(index=False, float_format=lambda v: f"{v:.3f}", na_rep="")]
    if result.selection is not None:
        lines.append(result.selection.summary(result.cameras.names))
    shifted = [f"{n} {o:+d}" for n, o in zip(result.cameras.names, result.frame_offsets) if o]
    if shifted:
        lines.append("frame offsets applied (camera frame i+offset = the others' frame i): " + ", ".join(shifted))
    flipped = [f"{n} {k}" for n, k in zip(result.cameras.names, result.mirrored_views) if k]
    if flipped:
        lines.append("board found mirrored (seen through its back, or a mirrored image), views: " + ", ".join(flipped))
    if result.spanning_tree:
        lines.append("extrinsics chained along: "
                     + ", ".join(f"{a} -> {b} ({n} shared views)" for a, b, n in result.spanning_tree))
    lines.append(f"bundle adjustment: {'converged' if result.success else 'NOT converged'} ({result.message})")
    if observations is not None:
        lines += views_text(result, observations)
    lines += [f"warning: {w}" for w in result.warnings]
    return "\n".join(lines) + "\n"


def plot_rig(result: "CalibrationResult", path: StrPath, *,
             board: "Board | None" = None) -> None:
    """Camera positions (mm) with viewing directions and the capture volume: top and side views, PNG."""
    fig = rig_figure(result, board=board)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)


def view_titles(world: str) -> tuple[str, str]:
    """Titles of the X, Y and X, Z views for a calibration's ``[metadata] world`` ("floor, ..." or "camera NAME").

    Only a floor world has Z up; a camera's frame has Y down and Z along its
    optical axis, so "top view" would mislead there.
    """
    if world.startswith("floor"):
        return "top view (X, Y), world Z up", "side view (X, Z), world Z up"
    frame = world.removeprefix("camera ").strip() or "the first camera"
    return (f"X, Y plane (world = {frame}'s frame: X right, Y down, Z its optical axis)",
            f"X, Z plane (from above when {frame} looks level)")


def rig_figure(result: "CalibrationResult", *,
               board: "Board | None" = None) -> "Figure":
    """The figure of :func:`plot_rig`: axes 0 the X, Y plane, axes 1 the X, Z plane, mm (titled with the world frame).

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
    span = float(np.linalg.norm(np.vstack([C, origins]).max(axis=0) - np.vstack([C, origins]).min(axis=0)))
    arrow = 0.12 * span
    fig = Figure(figsize=(12, 5.5))
    ax1, ax2 = fig.subplots(1, 2)
    views = view_titles(str(cams.metadata.get("world", "")))
    for ax, (i, j), title in ((ax1, (0, 1), views[0]), (ax2, (0, 2), views[1])):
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
        ax.set_title(title, fontsize="small")
        ax.grid(alpha=0.3)
    ax1.legend(loc="best", fontsize=8)
    fig.suptitle(f"{len(cams)} cameras, mean reprojection error {result.mean_error_px:.3f} px "
                 f"(world: {cams.metadata.get('world', '?')})")
    fig.tight_layout()
    return fig


def report_paths(prefix: StrPath) -> dict[str, Path]:
    """``{"csv": <prefix>_report.csv, "txt": <prefix>_report.txt, "png": <prefix>_cameras.png,
    "coverage": <prefix>_coverage.png}``."""
    prefix = Path(prefix)
    return {"csv": prefix.with_name(prefix.name + "_report.csv"),
            "txt": prefix.with_name(prefix.name + "_report.txt"),
            "png": prefix.with_name(prefix.name + "_cameras.png"),
            "coverage": prefix.with_name(prefix.name + "_coverage.png")}


def plot_coverage(result: "CalibrationResult", path: StrPath) -> None:
    """Per camera: the used board corners over its image, the grid cells they cover and where the lens folds, PNG."""
    from matplotlib.figure import Figure

    from sportspose.pipeline.calibration.views import FOLD_MIN_FRACTION, K3_MIN_FRACTION, K3_MIN_REACH

    cams = result.cameras
    n = len(cams)
    ncols = min(n, 3)
    nrows = -(-n // ncols)
    fig = Figure(figsize=(5.2 * ncols, 3.4 * nrows + 0.6))
    axes = np.atleast_1d(fig.subplots(nrows, ncols)).ravel()
    warned = {w.split(":")[0].removeprefix("camera ") for w in result.warnings if "not to be trusted" in w}
    for k, (ax, cam) in enumerate(zip(axes, cams)):
        w, h = cam.size
        m = result.obs_camera == k
        px = result.observed[m] if result.observed is not None else np.zeros((0, 2))
        cov = result.coverage[k] if result.coverage else None
        if cov is not None:
            ax.imshow(cov.cells > 0, extent=(0, w, h, 0), cmap="Greens", vmin=0, vmax=2.5, alpha=0.6,
                      interpolation="nearest")
            gy, gx = cov.cells.shape
            for x in np.linspace(0, w, gx + 1):
                ax.axvline(x, color="0.8", lw=0.5)
            for y in np.linspace(0, h, gy + 1):
                ax.axhline(y, color="0.8", lw=0.5)
        fold = result.folds[k] if result.folds else None
        if fold is not None and fold.folded.any():
            ax.imshow(np.ma.masked_where(~fold.folded, fold.folded), extent=(0, w, h, 0), cmap="Reds", vmin=0,
                      vmax=1.2, alpha=0.55, interpolation="nearest")
        ax.scatter(px[:, 0], px[:, 1], s=2, color="tab:blue", alpha=0.5, linewidths=0)
        ax.set_xlim(0, w)
        ax.set_ylim(h, 0)
        ax.set_aspect("equal")
        s = result.stats[k]
        title = f"{cam.name}: {s.n_views} views, RMS {s.rms_px:.2f} px"
        if cov is not None:
            title += f"\n{cov.fraction:.0%} of cells, reach {cov.radial_reach:.0%}"
        bad = cam.name in warned
        folded = 0.0 if fold is None else fold.fraction
        if bad:
            title += "  (k3 not to be trusted)"
        if folded > FOLD_MIN_FRACTION:
            title += f"\nred: lens folds, {folded:.0%} of the image not undistortable"
        ax.set_title(title, fontsize=9, color="tab:red" if bad or folded > FOLD_MIN_FRACTION else "black")
        ax.set_xlabel("x (px)")
        ax.set_ylabel("y (px)")
    for ax in axes[n:]:
        ax.set_visible(False)
    fig.suptitle(f"board corners used per camera; green: image cells holding a corner (k3 wants >= "
                 f"{K3_MIN_FRACTION:.0%} of cells and corners out to {K3_MIN_REACH:.0%} of the half-diagonal)",
                 fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)


def write_calibration_report(result: "CalibrationResult", prefix: StrPath, *,
                             board: "Board | None" = None,
                             observations: "BoardObservations | None" = None) -> dict[str, Path]:
    """Write ``<prefix>_report.csv``, ``<prefix>_report.txt``, ``<prefix>_cameras.png`` and ``<prefix>_coverage.png``.

    Returns
    -------
    dict of str -> Path
    """
    paths = report_paths(prefix)
    write_csv(calibration_table(result), paths["csv"])
    write_text_atomic(paths["txt"], report_text(result, observations))
    plot_rig(result, paths["png"], board=board)
    plot_coverage(result, paths["coverage"])
    return paths
