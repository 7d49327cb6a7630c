"""The rig check and the camera ablation as files: CSV tables, plots, and a section of report.html.

``sportspose check-cameras`` writes them alone (its own report.html holds the
section); ``sportspose qa`` adds the section to its report. Figures are built
on a bare matplotlib ``Figure`` (no pyplot state), as the other report plots.
"""
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from sportspose.protocols.files import StrPath, atomic_path, write_text_atomic
from sportspose.qa.validation.camera_ablation import HELDOUT
from sportspose.qa.validation.camera_check import ALL_TRIALS, OFFSET_RATIO, SIGNIFICANCE
from sportspose.qa.validation.report_html import escape, img, items, number, page, table
from sportspose.qa.validation.tables import write_csv

if TYPE_CHECKING:  # matplotlib and the reconstruction are imported where they are used
    from matplotlib.figure import Figure

    from sportspose.pipeline.reconstruction.params import ReconstructionParams
    from sportspose.protocols.session import Session
    from sportspose.qa.validation.camera_ablation import Ablation
    from sportspose.qa.validation.camera_check import CameraCheck, CheckedTrial

References = Mapping[str, tuple[NDArray[np.float64], str]]
"""Trial -> (reference joints (n_frames, 17, 3) mm, activity): what the ablation is judged against."""

_FLAG_COLOUR = {"ok": "#1f77b4", "outlier": "#d62728"}
_METRIC_LABEL = {HELDOUT: "held-out error (px)", "total_mean_error_mm": "Table-2 Total mean error (mm)"}


def _png(fig: "Figure") -> bytes:
    from sportspose.qa.validation.plots import _png as png   # matplotlib: imported when a figure is drawn
    return png(fig)


def camera_bars(check: "CameraCheck") -> bytes:
    """PNG: per camera, the held-out error (median, with the 90th percentile) and the offset, flagged in red."""
    from matplotlib.figure import Figure

    pooled = check.cameras[check.cameras["trial"] == ALL_TRIALS]
    fig = Figure(figsize=(11, 3.4))
    ax = fig.add_subplot()
    x = np.arange(len(pooled))
    colours = [_FLAG_COLOUR[f] for f in pooled["flag"]]
    med = pooled["median_px"].to_numpy(float)
    p90 = pooled["p90_px"].to_numpy(float)
    ax.bar(x - 0.2, np.nan_to_num(med), 0.4, color=colours, label="median held-out error")
    ax.errorbar(x - 0.2, np.nan_to_num(med), yerr=[np.zeros_like(med), np.nan_to_num(p90 - med)], fmt="none",
                ecolor="k", capsize=3, lw=1, label="90th percentile")
    ax.bar(x + 0.2, np.nan_to_num(pooled["offset_px"].to_numpy(float)), 0.4, color=colours, alpha=0.45,
           hatch="//", label="systematic offset (median residual vector)")
    ax.set_xticks(x, pooled["camera"])
    ax.set_ylabel("px")
    top = np.nanmax(np.r_[p90, med, 1.0]) if np.isfinite(np.r_[p90, med]).any() else 1.0
    ax.set_ylim(0, 1.3 * top)                # room for the legend above the bars
    ax.set_title("Each camera held out: its detections against the other cameras' reconstruction "
                 "(red: flagged)", fontsize="small")
    ax.legend(fontsize="small", ncols=3)
    ax.grid(axis="y", alpha=0.3)
    return _png(fig)


def camera_joint_bars(check: "CameraCheck") -> bytes:
    """PNG: one bar chart per camera, the median held-out error per joint."""
    from matplotlib.figure import Figure

    cams = list(dict.fromkeys(check.joints["camera"]))
    cols = min(4, len(cams))
    rows = int(np.ceil(len(cams) / cols))
    fig = Figure(figsize=(11, 2.4 * rows + 0.4))
    axes = fig.subplots(rows, cols, squeeze=False, sharey=True)
    flags = dict(check.cameras.loc[check.cameras["trial"] == ALL_TRIALS, ["camera", "flag"]].itertuples(index=False))
    for ax, cam in zip(axes.ravel(), cams):
        t = check.joints[check.joints["camera"] == cam]
        ax.bar(np.arange(len(t)), np.nan_to_num(t["median_px"].to_numpy(float)), color=_FLAG_COLOUR[flags[cam]])
        ax.set_xticks(np.arange(len(t)), [j.replace("left_", "L ").replace("right_", "R ") for j in t["joint"]],
                      rotation=90, fontsize="x-small")
        ax.set_title(f"{cam} ({flags[cam]})", fontsize="small")
        ax.grid(axis="y", alpha=0.3)
    for ax in axes.ravel()[len(cams):]:
        ax.set_visible(False)
    for ax in axes[:, 0]:
        ax.set_ylabel("median px")
    fig.tight_layout()
    return _png(fig)


def ablation_plot(ablation: "Ablation") -> bytes:
    """PNG: the error of every rig against its number of cameras, best and worst joined."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 3.6), layout="constrained")      # laid out when drawn: the x-label stays inside
    ax = fig.add_subplot()
    rigs = ablation.rigs
    ax.scatter(rigs["cameras"], rigs["value"], s=10, color="#999999", alpha=0.6, label="every rig")
    for which, colour in (("best", "#2ca02c"), ("worst", "#d62728")):
        t = ablation.table[ablation.table["which"] == which]
        ax.plot(t["cameras"], t["value"], "o-", color=colour, label=f"{which} rig")
    ax.set_xlabel("cameras in the rig")
    ax.set_ylabel(_METRIC_LABEL[ablation.metric])
    ax.set_xticks(sorted(set(rigs["cameras"])))
    ax.set_title("Camera ablation: how many cameras this rig needs", fontsize="small")
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3)
    return _png(fig)


def write_files(check: "CameraCheck", ablation: "Ablation | None", out_dir: StrPath) -> dict[str, Path]:
    """camera_check.csv, camera_check_joints.csv, camera_ablation.csv and camera_ablation.png in ``out_dir``."""
    out_dir = Path(out_dir)
    files = {"camera_check": write_csv(check.cameras, out_dir / "camera_check.csv"),
             "camera_check_joints": write_csv(check.joints, out_dir / "camera_check_joints.csv")}
    if ablation is not None:
        files["camera_ablation"] = write_csv(ablation.table, out_dir / "camera_ablation.csv")
        with atomic_path(out_dir / "camera_ablation.png") as tmp:
            tmp.write_bytes(ablation_plot(ablation))
        files["camera_ablation_plot"] = out_dir / "camera_ablation.png"
    return files


def section_html(check: "CameraCheck | None", ablation: "Ablation | None", *, not_run: str | None = None) -> str:
    """The report section: the rule, the pooled table, the bar charts, the ablation."""
    parts = ["<h2>Cameras: held-out check and ablation</h2>"]
    if check is None:
        parts.append(f'<p class="note">Not run: {escape(not_run or "no trial with keypoints2d")}.</p>')
        return "\n".join(parts)
    flagged = check.flagged
    verdict = (f'<div class="verdict fail">flagged: {escape(", ".join(flagged))}</div>' if flagged
               else '<div class="verdict pass">no camera flagged</div>')
    parts.append(verdict)
    parts.append(
        '<p class="note">Each camera held out in turn: every trial reconstructed from the other cameras '
        f"(the default method), projected into it and compared with its own detections of confidence &ge; "
        f"{check.min_confidence:g}. A camera is flagged when its systematic offset (the median residual "
        f"vector) is significant at {SIGNIFICANCE:g} (3.72 standard errors, from the spread of its per-joint "
        f"offsets) and more than {OFFSET_RATIO:g} times the median offset of the other cameras; the others are "
        "then checked again without the flagged camera.</p>")
    pooled = check.cameras[check.cameras["trial"] == ALL_TRIALS]
    parts.append(table(("camera", "points", "mean px", "median px", "p90 px", "offset px", "offset (u, v) px",
                         "flag"),
                        [(r.camera, r.points, number(r.mean_px), number(r.median_px), number(r.p90_px), number(r.offset_px),
                          f"({number(r.offset_u_px)}, {number(r.offset_v_px)})", r.flag)
                         for r in pooled.itertuples(index=False)],
                        row_classes=["bad" if f == "outlier" else "" for f in pooled["flag"]]))
    parts.append(img(camera_bars(check), "held-out error per camera"))
    parts.append(img(camera_joint_bars(check), "held-out error per joint, one chart per camera"))
    if check.notes:
        parts.append(items(check.notes))
    if ablation is not None and not ablation.table.empty:
        parts.append("<h3>Camera ablation</h3>")
        parts.append(f'<p class="note">For each number of cameras, the best and worst rig by '
                     f"{escape(_METRIC_LABEL[ablation.metric])}, from the candidates already triangulated "
                     "(no refinement per rig).</p>")
        parts.append(table(("cameras", "which", "rig", _METRIC_LABEL[ablation.metric]),
                            [(r.cameras, r.which, r.rig, number(r.value, 2))
                             for r in ablation.table.itertuples(index=False)]))
        parts.append(img(ablation_plot(ablation), "camera ablation"))
        if ablation.notes:
            parts.append(items(ablation.notes))
    return "\n".join(parts)


def write_report(check: "CameraCheck", ablation: "Ablation | None", path: StrPath, *, title: str, intro: str = "",
                 extra: str = "") -> Path:
    """A report.html of the camera section alone (``sportspose check-cameras``), ``intro`` HTML above it and
    ``extra`` HTML (the worst-frame gallery) below."""
    write_text_atomic(path, page(title, f"<h1>{escape(title)}</h1>\n{intro}{section_html(check, ablation)}{extra}"))
    return Path(path)


def session_trials(session: "Session", *, trials: Sequence[str] | None = None) -> "list[CheckedTrial]":
    """(name, keypoints, cameras) of a session's trials with keypoints2d (``trials``: only those), and the fps."""
    from sportspose.pipeline.camera.group import CameraGroup
    from sportspose.pipeline.io.arrays import load_keypoints2d
    from sportspose.protocols.errors import InputError

    chosen = [session.trial(t) for t in trials] if trials else [t for t in session.trials if t.keypoints2d]
    lacking = [t.name for t in chosen if t.keypoints2d is None]
    if lacking:
        raise InputError(f"{session.source}: trials {', '.join(lacking)} have no keypoints2d to check the cameras on")
    if not chosen:
        raise InputError(f"{session.source}: no trial has keypoints2d to check the cameras on")
    calibration = CameraGroup.from_toml(session.require_calibration("the rig check"))
    out = []
    for t in chosen:
        assert t.keypoints2d is not None                    # lacking ones refused above
        kp = load_keypoints2d(t.keypoints2d)
        out.append((t.name, kp.keypoints, calibration.subset(kp.cameras, source=t.keypoints2d)))
    return out


def camera_scores(session: "Session", *, trials: Sequence[str] | None = None,
                  params: "ReconstructionParams | None" = None, references: References | None = None,
                  min_confidence: float | None = None, ablation: bool = True,
                  progress: bool = True) -> "tuple[CameraCheck, Ablation | None]":
    """The rig check and the ablation of a session; reads its keypoints2d and calibration, writes nothing.

    Parameters
    ----------
    session : Session
    trials : sequence of str, optional
        Only these trials (default: every trial with keypoints2d).
    params : ReconstructionParams, optional
    references : mapping, optional
        Trial -> (reference joints (n_frames, 17, 3) mm, activity): the
        ablation is judged against them (Table-2 Total mean error), on those
        trials only; default: held-out error on every trial.
    min_confidence : float, optional
        Default :data:`~.camera_check.MIN_CONFIDENCE`.
    ablation : bool
        Run the ablation too.
    progress : bool

    Returns
    -------
    check : CameraCheck
    ablation : Ablation or None
        None when not asked for, or when no trial has a reference.
    """
    from sportspose.qa.validation.camera_ablation import ablation as run_ablation
    from sportspose.qa.validation.camera_check import MIN_CONFIDENCE, check_trials

    min_confidence = MIN_CONFIDENCE if min_confidence is None else min_confidence
    data = session_trials(session, trials=trials)
    check = check_trials(data, fps=session.fps, params=params, min_confidence=min_confidence, progress=progress)
    result = None
    if ablation:
        judged = data if references is None else [d for d in data if d[0] in references]
        if judged:
            result = run_ablation(judged, fps=session.fps, params=params, references=references,
                                  min_confidence=min_confidence, progress=progress)
    return check, result


def run_camera_check(session: "Session", out_dir: StrPath, *, trials: Sequence[str] | None = None,
                     params: "ReconstructionParams | None" = None, references: References | None = None,
                     min_confidence: float | None = None, ablation: bool = True,
                     progress: bool = True) -> "tuple[CameraCheck, Ablation | None, dict[str, Path]]":
    """:func:`camera_scores` and their files (CSV, plot) in ``out_dir`` (:func:`write_files`).

    Returns
    -------
    check : CameraCheck
    ablation : Ablation or None
    files : dict of str to Path
    """
    check, result = camera_scores(session, trials=trials, params=params, references=references,
                                  min_confidence=min_confidence, ablation=ablation, progress=progress)
    return check, result, write_files(check, result, out_dir)


def check_session_cameras(session: "Session", out_dir: StrPath, *, trials: Sequence[str] | None = None,
                          min_confidence: float | None = None, ablation: bool = True,
                          progress: bool = True) -> "tuple[CameraCheck, Ablation | None, dict[str, Path]]":
    """Everything ``sportspose check-cameras`` writes: :func:`run_camera_check`'s files and report.html.

    The command and ``sportspose batch`` both call this. Returns ``(check, ablation, files)``.
    """
    check, result, files = run_camera_check(session, out_dir, trials=trials, min_confidence=min_confidence,
                                            ablation=ablation, progress=progress)
    from sportspose.pipeline.camera.group import CameraGroup
    from sportspose.qa.validation.camera_intro import intro_html
    from sportspose.qa.validation.gallery import heldout_section

    cameras = CameraGroup.from_toml(session.require_calibration("the rig check")).subset(check.heldout[0].cameras)
    files["report"] = write_report(check, result, Path(out_dir) / "report.html",
                                   title=f"Camera check: subject {session.subject}",
                                   intro=intro_html(session, check, cameras),
                                   extra=heldout_section(session, check, report_dir=Path(out_dir)))
    return check, result, files
