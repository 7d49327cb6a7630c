"""The rig check and the camera ablation as files: CSV tables, plots, and a section of report.html.

``sportspose check-cameras`` writes them alone (its own report.html holds the
section); ``sportspose qa`` adds the section to its report. Figures are built
on a bare matplotlib ``Figure`` (no pyplot state), as the other report plots.
"""
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from sportspose.protocols.files import StrPath, atomic_path, write_text_atomic
from sportspose.qa.validation.camera_ablation import HELDOUT
from sportspose.qa.validation.camera_check import ALL_TRIALS, CHECK_COLUMNS, NOISE_RATIO, OFFSET_RATIO, SIGNIFICANCE
from sportspose.qa.validation.report_html import escape, img, items, number, page, table
from sportspose.qa.validation.tables import write_csv

if TYPE_CHECKING:  # matplotlib and the reconstruction are imported where they are used
    from matplotlib.figure import Figure

    from sportspose.pipeline.camera.group import CameraGroup
    from sportspose.pipeline.reconstruction.params import ReconstructionParams
    from sportspose.protocols.session import Session
    from sportspose.qa.validation.camera_ablation import Ablation
    from sportspose.qa.validation.camera_check import CameraCheck, CheckedTrial

References = Mapping[str, tuple[NDArray[np.float64], str]]
"""Trial -> (reference joints (n_frames, 17, 3) mm, activity): what the ablation is judged against."""

_FLAG_COLOUR = {"ok": "#1f77b4", "outlier": "#d62728", "out_of_sync": "#ff7f0e"}
_METRIC_LABEL = {HELDOUT: "held-out error (px)", "total_mean_error_mm": "Table-2 Total mean error (mm)"}


def _png(fig: "Figure") -> bytes:
    from sportspose.qa.validation.plots import png_bytes as png   # matplotlib: imported when a figure is drawn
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


def time_offset_plot(check: "CameraCheck") -> bytes:
    """PNG: per camera, the held-out error against a shift of its detections in time, one line per trial.

    The x axis is the camera's whole offset (frames, the convention of
    ``camera_frame_offsets``: what was applied plus the shift tried); the dot
    with its bar is the sub-frame estimate and its standard error.
    """
    from matplotlib.figure import Figure

    names = list(dict.fromkeys(check.cameras["camera"]))
    trials = [t for t in dict.fromkeys(check.cameras["trial"]) if t != ALL_TRIALS]
    flags = dict(check.cameras.loc[check.cameras["trial"] == ALL_TRIALS, ["camera", "flag"]].itertuples(index=False))
    rows = check.cameras.set_index(["trial", "camera"])
    cols = min(4, len(names))
    n_rows = int(np.ceil(len(names) / cols))
    fig = Figure(figsize=(11, 2.5 * n_rows + 0.5))
    axes = fig.subplots(n_rows, cols, squeeze=False, sharey=False)
    colours = [f"C{i % 10}" for i in range(len(trials))]
    for ax, cam in zip(axes.ravel(), names):
        for trial, colour in zip(trials, colours):
            e = check.time_offsets.get((trial, cam))
            if e is None or not e.shifts:
                continue
            base = float(np.nan_to_num(rows.loc[(trial, cam), "frame_offset_applied"]))
            x = base + np.asarray(e.shifts, dtype=float)
            cost = np.asarray(e.cost, dtype=float)
            ax.plot(x, cost, "-", color=colour, lw=1, label=trial)
            if e.known and np.isfinite(cost).any():
                ok = np.isfinite(cost)
                y = np.interp(base + e.offset, x[ok], cost[ok])
                ax.errorbar([base + e.offset], [y], xerr=[e.se], fmt="o", color=colour, ms=4, capsize=2)
        flag = str(flags.get(cam, "ok"))
        ax.set_title(f"{cam} ({flag})", fontsize="small", color=_FLAG_COLOUR[flag])
        ax.set_xlabel("offset (frames)", fontsize="x-small")
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(names):]:
        ax.set_visible(False)
    for ax in axes[:, 0]:
        ax.set_ylabel("median held-out px", fontsize="x-small")
    if trials:
        axes.ravel()[0].legend(fontsize="xx-small")
    fig.suptitle("Each camera's detections shifted in time against the others' reconstruction "
                 "(per-joint offsets removed); dot: the sub-frame estimate +- its standard error", fontsize="small")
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
    files = {"camera_check": write_csv(check.cameras[list(CHECK_COLUMNS)], out_dir / "camera_check.csv"),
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
    parts.append(f'<div class="verdict {"pass" if check.passed else "fail"}">{escape(check.verdict)}</div>')
    parts.append(
        '<p class="note">Each camera held out in turn: every trial reconstructed from the other cameras '
        f"(the default method), projected into it and compared with its own detections of confidence &ge; "
        f"{check.min_confidence:g}. A camera is flagged when its systematic offset (the median residual "
        f"vector) is significant at {SIGNIFICANCE:g} (3.72 standard errors, from the spread of its per-joint "
        f"offsets) and more than {NOISE_RATIO:g} times the trial's own detector noise (its robust sigma, px per "
        f"axis; where none is measured, more than {OFFSET_RATIO:g} times the other cameras' median offset); the "
        "others are then checked again without the flagged camera. With half the cameras or more flagged, the "
        "calibration does not fit this footage. A camera is <em>out_of_sync</em> when its detections fit the "
        "others best shifted in time by half a frame or more (significant at 0.001), beyond the offsets "
        "session.toml or calibration.toml give (applied first); <em>frame offset</em> is its whole offset in "
        "frames (its frame i + k shows the others' frame i), empty where the motion is too slow to tell.</p>")
    pooled = check.cameras[check.cameras["trial"] == ALL_TRIALS]
    parts.append(table(("camera", "points", "mean px", "median px", "p90 px", "offset px", "offset (u, v) px",
                        "frame offset", "flag"),
                       [(r.camera, r.points, number(r.mean_px), number(r.median_px), number(r.p90_px),
                         number(r.offset_px), f"({number(r.offset_u_px)}, {number(r.offset_v_px)})", _frames(r),
                         r.flag) for r in pooled.itertuples(index=False)],
                       row_classes=["" if f == "ok" else "bad" for f in pooled["flag"]]))
    per_trial = check.cameras[check.cameras["trial"] != ALL_TRIALS]
    parts.append("<h3>Per trial</h3>")
    parts.append(table(("trial", "camera", "points", "median px", "offset px", "detector noise px", "frame offset",
                        "flag"),
                       [(r.trial, r.camera, r.points, number(r.median_px), number(r.offset_px), number(r.noise_px),
                         _frames(r), r.flag) for r in per_trial.itertuples(index=False)],
                       row_classes=["" if f == "ok" else "bad" for f in per_trial["flag"]]))
    parts.append(img(camera_bars(check), "held-out error per camera"))
    parts.append("<h3>Time offsets</h3>")
    parts.append(img(time_offset_plot(check), "held-out error against a time offset, per camera"))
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


def _frames(row: Any) -> str:
    """A row's frame offset with its standard error, or empty."""
    if not np.isfinite(row.frame_offset):
        return ""
    return f"{row.frame_offset:+.2f} \u00b1 {row.frame_offset_se:.2f}"


def write_report(check: "CameraCheck", ablation: "Ablation | None", path: StrPath, *, title: str, intro: str = "",
                 extra: str = "") -> Path:
    """A report.html of the camera section alone (``sportspose check-cameras``), ``intro`` HTML above it and
    ``extra`` HTML (the worst-frame gallery) below."""
    write_text_atomic(path, page(title, f"<h1>{escape(title)}</h1>\n{intro}{section_html(check, ablation)}{extra}"))
    return Path(path)


def chosen_person(people: NDArray[np.float64], cameras: "CameraGroup", *, fps: float,
                  trial: str) -> NDArray[np.float64]:
    """The keypoints (n_frames, n_cams, 17, 3) of the person ``reconstruct --person auto`` keeps (default settings)."""
    from sportspose.pipeline.reconstruction.association import select_people
    from sportspose.pipeline.reconstruction.params import ReconstructionParams
    p = ReconstructionParams()
    found = select_people(people, cameras, fps=fps, person="auto", min_track=p.min_track,
                          max_px=p.association_px, max_gap=p.max_gap_frames, trial=trial)
    return found.keypoints[found.chosen]


def session_trials(session: "Session", *, trials: Sequence[str] | None = None,
                   applied: dict[str, NDArray[np.float64]] | None = None,
                   log: Callable[[str], object] | None = None) -> "list[CheckedTrial]":
    """(name, keypoints, cameras) of a session's trials with keypoints2d (``trials``: only those), on the common clock.

    Each trial's keypoints have the camera time offsets of session.toml (else
    calibration.toml) applied (:func:`~sportspose.pipeline.reconstruction.time_offsets.session_offsets`);
    ``applied``, a dict, receives them per trial (ndarray (n_cams,)), and
    ``log`` is called with the line saying what was shifted, and with a line
    per video (where the trial has ``videos``) padded against the calibration's
    image size; a video of any other size is refused (InputError, both sizes).
    """
    from sportspose.pipeline.camera.group import CameraGroup
    from sportspose.pipeline.detection.video import find_camera_videos
    from sportspose.pipeline.detection.video_size import check_video_sizes
    from sportspose.pipeline.io.arrays import load_keypoints2d
    from sportspose.pipeline.reconstruction.time_offsets import apply_offsets, session_offsets
    from sportspose.protocols.errors import InputError

    chosen = [session.trial(t) for t in trials] if trials else [t for t in session.trials if t.keypoints2d]
    lacking = [t.name for t in chosen if t.keypoints2d is None]
    if lacking:
        raise InputError(f"{session.source}: trials {', '.join(lacking)} have no keypoints2d to check the cameras on")
    if not chosen:
        raise InputError(f"{session.source}: no trial has keypoints2d to check the cameras on")
    calibration = CameraGroup.from_toml(session.require_calibration("the rig check"))
    from sportspose.pipeline.reconstruction.rig_check import check_rig

    out = []
    for t in chosen:
        assert t.keypoints2d is not None                    # lacking ones refused above
        kp = load_keypoints2d(t.keypoints2d)
        cams = calibration.subset(kp.cameras, source=t.keypoints2d)
        check_rig(kp.keypoints, cams, source=t.keypoints2d)      # an impossible rig: named before the work
        single = kp.keypoints
        if kp.people is not None:       # several people per view: the one reconstruct --person auto keeps
            single = chosen_person(kp.people, cams, fps=session.fps, trial=t.name)
            if log is not None:
                log(f"{t.name}: the cameras are checked on the person reconstruct --person auto keeps")
        if t.videos is not None and Path(t.videos).is_dir():
            # The footage the keypoints came from, where the session has it: at the calibrated size?
            videos: dict[str, Path] = {}
            for name in cams.names:
                try:
                    videos.update(find_camera_videos(t.videos, [name]))
                except InputError:
                    pass                                  # videos are optional here; detect names the missing
            for line in check_video_sizes(videos, {c.name: c.size for c in cams}):
                if log is not None:
                    log(f"{t.name}: {line}")
        offsets, origin = session_offsets(t, calibration, cams.names)
        keypoints, record = apply_offsets(single, cams.names, offsets, origin, source=f"trial {t.name}")
        if applied is not None:
            applied[t.name] = record.offsets
        if log is not None and record.describe():
            log(f"{t.name}: {record.describe()}")
        out.append((t.name, keypoints, cams))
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
    applied: dict[str, NDArray[np.float64]] = {}
    shifted: list[str] = []
    data = session_trials(session, trials=trials, applied=applied, log=shifted.append)
    check = check_trials(data, fps=session.fps, params=params, min_confidence=min_confidence, progress=progress,
                         applied=applied)
    if shifted:
        check = replace(check, notes=tuple(shifted) + check.notes)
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
