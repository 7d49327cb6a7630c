"""Across subjects: ``DIR/dataset_table.csv`` and ``DIR/dataset_report.html``.

Read from what the batch's tasks wrote: each subject's ``per_activity.csv``
and ``per_joint.csv`` (``sportspose qa``) and ``camera_check.csv``
(``sportspose check-cameras``), and the verdicts the qa tasks returned.

``dataset_table.csv`` (an extension of FORMATS.md's QA outputs) has columns
``row, subject, activity, n_subjects, n_trials, n_frames, mean_error_mm,
mpjpe_mm, pa_mpjpe_mm``: first every subject's Table-2 rows (``row`` =
``subject``, activities then ``Total`` as in its per_activity.csv), then per
activity (``Total`` last) a ``mean`` and an ``sd`` row across subjects
(``subject`` empty; ``n_subjects`` = subjects with a value; ``n_trials``,
``n_frames`` summed). The sd is the sample standard deviation (ddof = 1),
empty for fewer than two subjects. A subject's ``Total`` is its own
unweighted mean over its activities, so the ``Total`` mean is the mean of the
subjects' Totals.

The report is one self-contained HTML file: the verdict and Table-2 rows of
every subject side by side (with a link to each subject's own report), a
figure of the three errors per activity and subject, the worst subjects and
joints (a subject x joint map of the mean error), the camera check per
subject, and everything that failed or was not scored.
"""
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeAlias

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from sportspose.protocols.activities import activity_label
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath, write_text_atomic
from sportspose.protocols.skeleton import JOINT_NAMES
from sportspose.qa.validation.camera_check import ALL_TRIALS
from sportspose.qa.validation.report_html import Html, escape, img, items, link, number, page
from sportspose.qa.validation.report_html import table as html_table
from sportspose.qa.validation.tables import METRICS, PER_ACTIVITY_COLUMNS, PER_JOINT_COLUMNS, TOTAL, write_csv

DATASET_TABLE = "dataset_table.csv"
DATASET_REPORT = "dataset_report.html"
DATASET_FILES = (DATASET_TABLE, DATASET_REPORT)
TABLE_COLUMNS = ("row", "subject", "activity", "n_subjects", "n_trials", "n_frames") + METRICS
CAMERA_CHECK_COLUMNS = ("camera", "trial", "points", "mean_px", "median_px", "p90_px", "flag")
_LABELS = {"mean_error_mm": "Mean error", "mpjpe_mm": "MPJPE", "pa_mpjpe_mm": "PA-MPJPE"}
WORST = 5

_F = NDArray[np.float64]
SessionFiles: TypeAlias = Mapping[str, Any]
"""One session's entry of the report's ``files`` (keys in :func:`write_dataset_outputs`)."""
ReportFiles: TypeAlias = Mapping[str, Any]
"""``title``, ``sessions`` (a list of :data:`SessionFiles`) and ``stats``, as the runner sends them."""


def _read_table(path: Path, columns: Iterable[str]) -> pd.DataFrame:
    """A CSV the batch wrote, checked: the columns expected, numbers where numbers belong."""
    try:
        table = pd.read_csv(path, keep_default_na=True)
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        raise InputError(f"{path}: not a readable CSV ({' '.join(str(exc).split())})") from None
    missing = [c for c in columns if c not in table.columns]
    if missing:
        raise InputError(f"{path}: columns {', '.join(missing)} missing (has {', '.join(map(str, table.columns))})")
    return table


def _numeric(table: pd.DataFrame, columns: Iterable[str], path: Path) -> pd.DataFrame:
    for c in columns:
        values = pd.to_numeric(table[c], errors="coerce")
        if (values.isna() & table[c].notna() & (table[c].astype(str).str.lower() != "nan")).any():
            raise InputError(f"{path}: column {c} holds a value that is not a number")
        if np.isinf(values.to_numpy(dtype=float)).any():
            raise InputError(f"{path}: column {c} holds an infinite value")
        table[c] = values
    return table


def dataset_table(per_subject: Mapping[str, pd.DataFrame]) -> pd.DataFrame:
    """Table-2 rows per subject, then mean and sd across subjects per activity.

    Parameters
    ----------
    per_subject : dict of str -> pandas.DataFrame
        Each subject's per_activity table (columns of FORMATS.md), in subject order.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`TABLE_COLUMNS`.
    """
    rows: list[dict[str, Any]] = []
    for subject, table in per_subject.items():
        for rec in table.itertuples(index=False):
            rows.append({"row": "subject", "subject": subject, "activity": rec.activity, "n_subjects": 1,
                         "n_trials": int(rec.n_trials), "n_frames": int(rec.n_frames),
                         **{m: float(getattr(rec, m)) for m in METRICS}})
    subjects = pd.DataFrame(rows, columns=list(TABLE_COLUMNS))
    activities = [a for a in dict.fromkeys(subjects["activity"]) if a != TOTAL]
    summary: list[dict[str, Any]] = []
    for activity in activities + ([TOTAL] if (subjects["activity"] == TOTAL).any() else []):
        group = subjects[subjects["activity"] == activity]
        values = {m: group[m].to_numpy(dtype=float) for m in METRICS}
        have = {m: v[np.isfinite(v)] for m, v in values.items()}
        base = {"subject": "", "activity": activity, "n_subjects": int(len(have[METRICS[0]])),
                "n_trials": int(group["n_trials"].sum()), "n_frames": int(group["n_frames"].sum())}
        summary.append({"row": "mean", **base,
                        **{m: float(v.mean()) if len(v) else np.nan for m, v in have.items()}})
        summary.append({"row": "sd", **base,
                        **{m: float(v.std(ddof=1)) if len(v) > 1 else np.nan for m, v in have.items()}})
    return pd.concat([subjects, pd.DataFrame(summary, columns=list(TABLE_COLUMNS))], ignore_index=True)


def joint_errors(per_joint: pd.DataFrame) -> _F:
    """Mean error per joint of one subject, frame-weighted over its trials: ndarray (17,), mm."""
    out = np.full(len(JOINT_NAMES), np.nan)
    for j, name in enumerate(JOINT_NAMES):
        rows = per_joint[per_joint["joint"] == name]
        v, w = rows["mean_error_mm"].to_numpy(dtype=float), rows["n_frames"].to_numpy(dtype=float)
        ok = np.isfinite(v) & (w > 0)
        if ok.any():
            out[j] = float((v[ok] * w[ok]).sum() / w[ok].sum())
    return out


def report_inputs(out: StrPath, files: ReportFiles) -> list[Path]:
    """The files the report reads (for the manifest's hashes)."""
    root = Path(out)
    paths: list[Path] = []
    for s in files["sessions"]:
        if s.get("qa") == "done":
            paths += [root / s["qa_dir"] / "per_activity.csv", root / s["qa_dir"] / "per_joint.csv"]
        if s.get("camera_check") == "done":
            paths.append(root / s["camera_check_dir"] / "camera_check.csv")
    return paths


def write_dataset_outputs(out: StrPath, files: ReportFiles) -> list[Path]:
    """Write dataset_table.csv and dataset_report.html into ``out`` (atomically).

    Parameters
    ----------
    out : path
        The batch's DIR.
    files : dict
        ``title`` and ``sessions``: per session ``name``, ``subject``,
        ``qa`` / ``camera_check`` ("done", "failed" or "none"), their folders
        relative to DIR, the qa ``summary`` (verdict, not_scored) and
        ``failures`` (``[step, trial, message]``); ``stats`` (folder or None).
    """
    root = Path(out)
    per_activity: dict[str, pd.DataFrame] = {}
    per_joint: dict[str, pd.DataFrame] = {}
    cameras: dict[str, pd.DataFrame] = {}
    for s in files["sessions"]:
        if s.get("qa") == "done":
            path = root / s["qa_dir"] / "per_activity.csv"
            per_activity[s["name"]] = _numeric(_read_table(path, PER_ACTIVITY_COLUMNS),
                                               ("n_trials", "n_frames") + METRICS, path)
            path = root / s["qa_dir"] / "per_joint.csv"
            per_joint[s["name"]] = _numeric(_read_table(path, PER_JOINT_COLUMNS), ("n_frames",) + METRICS, path)
        if s.get("camera_check") == "done":
            path = root / s["camera_check_dir"] / "camera_check.csv"
            cameras[s["name"]] = _numeric(_read_table(path, CAMERA_CHECK_COLUMNS),
                                          ("points", "mean_px", "median_px", "p90_px"), path)
    table = dataset_table(per_activity)
    write_csv(table, root / DATASET_TABLE, within=root)
    write_text_atomic(root / DATASET_REPORT, build_dataset_html(files, table, per_joint, cameras), within=root)
    return [root / DATASET_TABLE, root / DATASET_REPORT]


# ---------------------------------------------------------------- HTML


def _errors_figure(table: pd.DataFrame, subjects: Sequence[str]) -> bytes:
    """Grouped bars: per activity (and Total) one bar per subject, a panel per metric."""
    from matplotlib.figure import Figure

    from sportspose.qa.validation.plots import png_bytes as _png

    rows = table[table["row"] == "subject"]
    activities = list(dict.fromkeys(rows["activity"]))
    fig = Figure(figsize=(11, 3.4 * len(METRICS)))
    x = np.arange(len(activities))
    width = 0.8 / max(len(subjects), 1)
    for k, metric in enumerate(METRICS):
        ax = fig.add_subplot(len(METRICS), 1, k + 1)
        for i, subject in enumerate(subjects):
            mine = rows[rows["subject"] == subject].set_index("activity")[metric]
            ax.bar(x + (i - (len(subjects) - 1) / 2) * width,
                   [mine.get(a, np.nan) for a in activities], width, label=subject)
        means = table[(table["row"] == "mean")].set_index("activity")[metric]
        sds = table[(table["row"] == "sd")].set_index("activity")[metric]
        ax.errorbar(x, [means.get(a, np.nan) for a in activities], yerr=np.nan_to_num(
            [sds.get(a, np.nan) for a in activities]), fmt="k_", markersize=18, capsize=4, label="mean ± sd")
        ax.set_xticks(x, [a if a == TOTAL else activity_label(a) for a in activities])
        ax.set_ylabel(f"{_LABELS[metric]} (mm)")
        ax.grid(axis="y", alpha=0.3)
        if k == 0:
            ax.set_title("Table 2 per subject")
            ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return _png(fig)


def _heatmap(values: _F, rows: Sequence[str], cols: Sequence[str], *, title: str, unit: str,
             flagged: NDArray[np.bool_] | None = None) -> bytes:
    """A subject x column map of ``values`` (rows x cols), numbers written in the cells."""
    from matplotlib.figure import Figure

    from sportspose.qa.validation.plots import png_bytes as _png

    fig = Figure(figsize=(max(6.0, 0.55 * len(cols) + 2.5), 0.45 * len(rows) + 2.2))
    ax = fig.add_subplot()
    finite = values[np.isfinite(values)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    im = ax.imshow(np.ma.masked_invalid(values), aspect="auto", cmap="viridis", vmin=lo, vmax=max(hi, lo + 1e-9))
    ax.set_xticks(np.arange(len(cols)), [c.replace("_", " ") for c in cols], rotation=45, ha="right")
    ax.set_yticks(np.arange(len(rows)), rows)
    for i in range(len(rows)):
        for j in range(len(cols)):
            if np.isfinite(values[i, j]):
                bad = flagged is not None and flagged[i, j]
                light = values[i, j] > lo + 0.6 * (hi - lo)      # viridis turns yellow: dark text
                ax.text(j, i, f"{values[i, j]:.0f}" + ("!" if bad else ""), ha="center", va="center", fontsize=7,
                        color="red" if bad else ("black" if light else "white"),
                        fontweight="bold" if bad else "normal")
    fig.colorbar(im, ax=ax, label=unit)
    ax.set_title(title)
    return _png(fig)


def build_dataset_html(files: ReportFiles, table: pd.DataFrame, per_joint: Mapping[str, pd.DataFrame],
                       cameras: Mapping[str, pd.DataFrame]) -> str:
    """The dataset report as one HTML string (sections in the module docstring)."""
    sessions = files["sessions"]
    scored = [s for s in sessions if s["name"] in set(table["subject"])]
    names = [s["name"] for s in scored]
    title = files.get("title") or "dataset"
    parts = [f"<h1>Dataset report: {escape(title)}</h1>",
             f'<p class="note">{len(sessions)} sessions; {len(scored)} scored by qa. All errors in mm; links open each '
             "subject's own QA report.</p>"]

    # Subjects side by side.
    parts.append("<h2>Subjects side by side (Table 2 layout)</h2>")
    header: list[str] = ["", *(_link(s) for s in scored), "mean", "sd"]
    verdict_row = ["verdict", *(_verdict(s) for s in scored), "", ""]
    verdict_cls = [None, *(_verdict_class(s) for s in scored), None, None]
    body: list[list[str]] = [verdict_row]
    body_cls: list[list[str | None] | None] = [verdict_cls]
    row_cls = [""]
    subj = table[table["row"] == "subject"]
    activities = list(dict.fromkeys(subj["activity"]))
    for activity in activities:
        for metric in METRICS:
            label = (TOTAL if activity == TOTAL else activity_label(activity)) + f" · {_LABELS[metric]}"
            cells = [label]
            for name in names:
                v = subj[(subj["subject"] == name) & (subj["activity"] == activity)][metric]
                cells.append(number(float(v.iloc[0])) if len(v) else "—")
            for stat in ("mean", "sd"):
                v = table[(table["row"] == stat) & (table["activity"] == activity)][metric]
                cells.append(number(float(v.iloc[0])) if len(v) else "—")
            body.append(cells)
            body_cls.append(None)
            row_cls.append("total" if activity == TOTAL else "")
    if scored:
        parts.append(html_table(header, body, cell_classes=body_cls, row_classes=row_cls))
        parts.append('<p class="note">Each subject\'s Total is the unweighted mean of its activity rows; mean and '
                     "sd (sample, ddof = 1) are across the subjects that have the activity. Same numbers in "
                     f"{DATASET_TABLE}.</p>")
        parts.append(img(_errors_figure(table, names), "errors per activity and subject"))
    else:
        parts.append('<p class="note">No subject was scored by qa.</p>')

    # Worst subjects and joints.
    parts.append("<h2>Worst subjects and joints</h2>")
    totals = subj[subj["activity"] == TOTAL].set_index("subject")
    ranked = sorted(names, key=lambda n: -np.nan_to_num(totals.loc[n, "mean_error_mm"], nan=np.inf)
                    if n in totals.index else 0.0)
    rows = [(_link(next(s for s in scored if s["name"] == n)), number(totals.loc[n, "mean_error_mm"]),
             number(totals.loc[n, "mpjpe_mm"]), number(totals.loc[n, "pa_mpjpe_mm"]),
             _worst_joint(per_joint.get(n))) for n in ranked[:WORST] if n in totals.index]
    if rows:
        parts.append(html_table(("subject (worst first)", "Total mean error", "MPJPE", "PA-MPJPE", "worst joint"), rows))
    elif not per_joint:
        parts.append('<p class="note">Nothing to rank: no subject was scored by qa (see "Failed or not scored" '
                     "below).</p>")
    if per_joint:
        grid = np.array([joint_errors(per_joint[n]) for n in names if n in per_joint])
        labels = [n for n in names if n in per_joint]
        mean_joint = np.array([np.nanmean(c) if np.isfinite(c).any() else np.nan for c in grid.T])
        order = [j for j in np.argsort(-np.nan_to_num(mean_joint, nan=-np.inf)) if np.isfinite(mean_joint[j])]
        jrows: list[tuple[str, str, str, str]] = []
        for j in order[:WORST]:
            col = grid[:, j]
            k = int(np.nanargmax(col))
            jrows.append((JOINT_NAMES[j].replace("_", " "), number(mean_joint[j]),
                          number(float(np.nanstd(col, ddof=1))) if np.isfinite(col).sum() > 1 else "n/a",
                          f"{labels[k]} ({number(col[k])})"))
        parts.append(html_table(("joint (worst first)", "mean error across subjects", "sd", "worst subject"), jrows))
        parts.append(img(_heatmap(grid, labels, list(JOINT_NAMES), title="Mean error per subject and joint",
                                   unit="mean error (mm)"), "mean error per subject and joint"))

    # Camera check.
    parts.append("<h2>Camera check per subject</h2>")
    parts.append(_camera_section(sessions, cameras))

    # Failures and what was not scored.
    parts.append("<h2>Failed or not scored</h2>")
    failed: list[str] = []
    for s in sessions:
        for step, trial, message in s.get("failures", []):
            where = f"{s['name']}" + (f" / {trial}" if trial else "")
            failed.append(f"{where}: {step} failed: {message}")
        if s.get("qa") == "none":
            failed.append(f"{s['name']}: no trial with markers; not scored by qa")
        for w in (s.get("summary") or {}).get("not_scored", []):
            failed.append(f"{s['name']}: not scored: {w}")
    parts.append(items(failed, cls="failures") if failed else
                 '<p class="note">Every task succeeded and qa scored everything.</p>')
    if files.get("stats"):
        stats = files["stats"]
        parts.append('<p class="note">Dataset statistics (paper Sec. 4.2): '
                     f'{link(f"{stats}/kinematics.csv", "kinematics.csv")}, '
                     f'{link(f"{stats}/speed_cdf.png", "speed CDF")}, '
                     f'{link(f"{stats}/local_movement.png", "local movement")}.</p>')
    return page(f"Dataset report {title}", "\n".join(parts))


def _link(s: SessionFiles) -> Html | str:
    """The session's name, linked to its own QA report where qa ran (raw text otherwise)."""
    if s.get("qa") != "done":
        return str(s["name"])
    return link(f"{s['qa_dir']}/report.html", s["name"])


def _verdict(s: SessionFiles) -> str:
    v = (s.get("summary") or {}).get("verdict")
    return v if isinstance(v, str) and v else "—"


def _verdict_class(s: SessionFiles) -> str | None:
    v = (s.get("summary") or {}).get("verdict")
    return {"PASS": "pass", "FAIL": "fail", "INCOMPLETE": "incomplete"}.get(v) if isinstance(v, str) else None


def _worst_joint(per_joint: pd.DataFrame | None) -> str:
    if per_joint is None:
        return "n/a"
    errs = joint_errors(per_joint)
    if not np.isfinite(errs).any():
        return "n/a"
    j = int(np.nanargmax(errs))
    return f"{JOINT_NAMES[j].replace('_', ' ')} ({number(errs[j])})"


def _camera_section(sessions: Sequence[SessionFiles], cameras: Mapping[str, pd.DataFrame]) -> str:
    if not cameras:
        ran = [s for s in sessions if s.get("camera_check") not in (None, "none")]
        why = "failed for every session (see below)" if ran else "was not run (the check-cameras step)"
        return f'<p class="note">The camera check {why}.</p>'
    names = [s["name"] for s in sessions if s["name"] in cameras]
    cams = list(dict.fromkeys(c for n in names for c in cameras[n]["camera"].astype(str)))
    mean = np.full((len(names), len(cams)), np.nan)
    flagged = np.zeros_like(mean, dtype=bool)
    for i, n in enumerate(names):
        t = cameras[n]
        pooled = t[t["trial"].astype(str) == ALL_TRIALS]
        t = pooled if len(pooled) else t            # check-cameras pools every trial in rows of its own
        for j, c in enumerate(cams):
            rows = t[t["camera"].astype(str) == c]
            w, v = rows["points"].to_numpy(dtype=float), rows["mean_px"].to_numpy(dtype=float)
            ok = np.isfinite(v) & (w > 0)
            if ok.any():
                mean[i, j] = float((v[ok] * w[ok]).sum() / w[ok].sum())
            flagged[i, j] = bool((rows["flag"].astype(str) == "outlier").any())
    dirs = {s["name"]: s.get("camera_check_dir") for s in sessions}

    def subject(n: str) -> Html | str:
        report = dirs.get(n) and f"{dirs[n]}/report.html"
        return link(report, n) if report else n

    rows = [[subject(n), *(number(mean[i, j], 2) + (" outlier" if flagged[i, j] else "") for j in range(len(cams)))]
            for i, n in enumerate(names)]
    classes = [[None, *("bad" if flagged[i, j] else None for j in range(len(cams)))] for i in range(len(names))]
    text: str = html_table(["subject", *cams], rows, cell_classes=classes)
    text += ('<p class="note">Mean held-out reprojection error (px) of each camera over every trial, each '
             "reconstructed without it (camera_check.csv); a camera that check-cameras flags is marked "
             "outlier.</p>")
    return text + img(_heatmap(mean, names, cams, title="Held-out reprojection error per subject and camera",
                                unit="mean px", flagged=flagged), "camera check per subject")
