"""The rig check and the camera ablation as files: CSV tables, plots, and a section of report.html.

``sportspose check-cameras`` writes them alone (its own report.html holds the
section); ``sportspose qa`` adds the section to its report. Figures are built
on a bare matplotlib ``Figure`` (no pyplot state), as the other report plots.
"""
import html

import numpy as np

from sportspose.protocols.files import atomic_path, write_text_atomic
from sportspose.qa.validation.camera_ablation import HELDOUT
from sportspose.qa.validation.camera_check import ALL_TRIALS, OFFSET_RATIO, SIGNIFICANCE
from sportspose.qa.validation.report import _CSS, _f, _img, _table
from sportspose.qa.validation.tables import write_csv

_FLAG_COLOUR = {"ok": "#1f77b4", "outlier": "#d62728"}
_METRIC_LABEL = {HELDOUT: "held-out error (px)", "total_mean_error_mm": "Table-2 Total mean error (mm)"}


def _png(fig):
    from sportspose.qa.validation.plots import _png as png   # matplotlib: imported when a figure is drawn
    return png(fig)


def camera_bars(check):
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


def camera_joint_bars(check):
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


def ablation_plot(ablation):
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


def write_files(check, ablation, out_dir):
    """camera_check.csv, camera_check_joints.csv, camera_ablation.csv and camera_ablation.png in ``out_dir``."""
    files = {"camera_check": write_csv(check.cameras, out_dir / "camera_check.csv"),
             "camera_check_joints": write_csv(check.joints, out_dir / "camera_check_joints.csv")}
    if ablation is not None:
        files["camera_ablation"] = write_csv(ablation.table, out_dir / "camera_ablation.csv")
        with atomic_path(out_dir / "camera_ablation.png") as tmp:
            tmp.write_bytes(ablation_plot(ablation))
        files["camera_ablation_plot"] = out_dir / "camera_ablation.png"
    return files


def section_html(check, ablation, *, not_run=None):
    """The report section: the rule, the pooled table, the bar charts, the ablation."""
    parts = ["<h2>Cameras: held-out check and ablation</h2>"]
    if check is None:
        parts.append(f'<p class="note">Not run: {html.escape(not_run or "no trial with keypoints2d")}.</p>')
        return "\n".join(parts)
    flagged = check.flagged
    verdict = (f'<div class="verdict fail">flagged: {html.escape(", ".join(flagged))}</div>' if flagged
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
    parts.append(_table(("camera", "points", "mean px", "median px", "p90 px", "offset px", "offset (u, v) px",
                         "flag"),
                        [(r.camera, r.points, _f(r.mean_px), _f(r.median_px), _f(r.p90_px), _f(r.offset_px),
                          f"({_f(r.offset_u_px)}, {_f(r.offset_v_px)})", r.flag)
                         for r in pooled.itertuples(index=False)],
                        classes=["bad" if f == "outlier" else "" for f in pooled["flag"]]))
    parts.append(_img(camera_bars(check), "held-out error per camera"))
    parts.append(_img(camera_joint_bars(check), "held-out error per joint, one chart per camera"))
    if check.notes:
        parts.append("<ul class=\"notes\">" + "".join(f"<li>{html.escape(n)}</li>" for n in check.notes) + "</ul>")
    if ablation is not None and not ablation.table.empty:
        parts.append("<h3>Camera ablation</h3>")
        parts.append(f'<p class="note">For each number of cameras, the best and worst rig by '
                     f"{html.escape(_METRIC_LABEL[ablation.metric])}, from the candidates already triangulated "
                     "(no refinement per rig).</p>")
        parts.append(_table(("cameras", "which", "rig", _METRIC_LABEL[ablation.metric]),
                            [(r.cameras, r.which, r.rig, _f(r.value, 2))
                             for r in ablation.table.itertuples(index=False)]))
        parts.append(_img(ablation_plot(ablation), "camera ablation"))
        if ablation.notes:
            parts.append("<ul class=\"notes\">" + "".join(f"<li>{html.escape(n)}</li>" for n in ablation.notes)
                         + "</ul>")
    return "\n".join(parts)


def write_report(check, ablation, path, *, title, intro="", extra=""):
    """A report.html of the camera section alone (``sportspose check-cameras``), ``intro`` HTML above it and
    ``extra`` HTML (the worst-frame gallery) below."""
    body = intro + section_html(check, ablation) + extra
    text = (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
            f"<style>{_CSS}</style></head><body>\n<h1>{html.escape(title)}</h1>\n{body}\n</body></html>\n")
    write_text_atomic(path, text)
    return path


def session_trials(session, *, trials=None):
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
        kp = load_keypoints2d(t.keypoints2d)
        out.append((t.name, kp.keypoints, calibration.subset(kp.cameras, source=t.keypoints2d)))
    return out


def run_camera_check(session, out_dir, *, trials=None, params=None, references=None, min_confidence=None,
                     ablation=True, progress=True):
    """The rig check and the ablation of a session, with their files (CSV, plot) in ``out_dir``.

    Parameters
    ----------
    session : Session
    out_dir : path
    trials : sequence of str, optional
        Only these trials (default: every trial with keypoints2d).
    params : ReconstructionParams, optional
    references : dict, optional
        Trial -> (reference joints, activity): the ablation is judged against
        them (Table-2 Total mean error); default: held-out error.
    min_confidence : float, optional
    ablation : bool
        Run the ablation too.
    progress : bool

    Returns
    -------
    check : CameraCheck
    ablation : Ablation or None
    files : dict of str to Path
    """
    from pathlib import Path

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
    return check, result, write_files(check, result, Path(out_dir))


def check_session_cameras(session, out_dir, *, trials=None, min_confidence=None, ablation=True, progress=True):
    """Everything ``sportspose check-cameras`` writes: :func:`run_camera_check`'s files and report.html.

    The command and ``sportspose batch`` both call this. Returns ``(check, ablation, files)``.
    """
    from pathlib import Path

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
