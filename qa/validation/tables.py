"""QA tables (FORMATS.md "QA outputs"): per activity (Table 2), per joint, protocol fit.

Built as pandas DataFrames from per-trial joint errors; written as CSV
atomically. The ``Total`` row of the activity table is the unweighted mean of
the activity rows, as in Table 2 of the paper.
"""
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from sportspose.protocols.activities import ACTIVITIES, activity_label
from sportspose.protocols.csvfile import DEFAULT_FLOAT_FORMAT, write_csv as write_rows
from sportspose.protocols.files import StrPath
from sportspose.protocols.skeleton import JOINT_NAMES
from sportspose.qa.validation.metrics import ALIGNMENTS, METRIC_COLUMNS, Alignment, frame_means, nan_mean
from sportspose.qa.validation.protocol_fit import ProtocolFit

PER_ACTIVITY_COLUMNS = ("activity", "n_trials", "n_frames", "mean_error_mm", "mpjpe_mm", "pa_mpjpe_mm")
PER_JOINT_COLUMNS = ("trial", "activity", "joint", "n_frames", "mean_error_mm", "mpjpe_mm", "pa_mpjpe_mm")
# FORMATS.md's columns, then optional ones (an extension: new columns at the end).
PROTOCOL_FIT_COLUMNS = ("joint", "m1", "m2", "m3", "w1", "w2", "w3", "fit_rms_mm", "n_frames",
                        "loto_rms_mm", "choice", "failure")
METRICS = tuple(METRIC_COLUMNS[a] for a in ALIGNMENTS)
TOTAL = "Total"


@dataclass(frozen=True, eq=False)
class TrialErrors:
    """Joint errors of one evaluation trial.

    errors : dict alignment -> ndarray, shape (n_frames, 17), mm, NaN where not scored
    """

    trial: str
    activity: str
    errors: dict[Alignment, NDArray[np.float64]]


def activity_order(activities: Iterable[str]) -> list[str]:
    """The paper's Table-2 order for its activities, then others as they come."""
    seen = list(dict.fromkeys(activities))
    known = [a for a in ACTIVITIES if a in seen]
    return known + [a for a in seen if a not in ACTIVITIES]


def per_activity_table(trials: Sequence[TrialErrors], *, unscored: Iterable[str] = ()) -> pd.DataFrame:
    """Table 2: one row per activity (frames of its trials pooled), then ``Total``.

    Parameters
    ----------
    trials : sequence of TrialErrors
    unscored : iterable of str, keyword-only
        Activities of evaluation trials that could not be scored at all (no
        markers): each is a row of 0 trials, 0 frames and NaN errors, so that the
        table shows it and ``Total`` visibly averages fewer rows.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`PER_ACTIVITY_COLUMNS`.
    """
    rows = []
    for activity in activity_order([t.activity for t in trials] + list(unscored)):
        group = [t for t in trials if t.activity == activity]
        row = {"activity": activity, "n_trials": len(group)}
        for a in ALIGNMENTS:
            per_frame = np.concatenate([frame_means(t.errors[a]) for t in group] or [np.empty(0)])
            row[METRIC_COLUMNS[a]] = nan_mean(per_frame)
            if a == "none":
                row["n_frames"] = int(np.isfinite(per_frame).sum())
        rows.append(row)
    table = pd.DataFrame(rows, columns=list(PER_ACTIVITY_COLUMNS))
    total = {"activity": TOTAL, "n_trials": int(table["n_trials"].sum()),
             "n_frames": int(table["n_frames"].sum())}
    for col in METRICS:
        total[col] = nan_mean(table[col].to_numpy(dtype=float))
    table = pd.concat([table, pd.DataFrame([total])], ignore_index=True)
    return table.astype({"n_trials": int, "n_frames": int})[list(PER_ACTIVITY_COLUMNS)]


def per_joint_table(trials: Iterable[TrialErrors]) -> pd.DataFrame:
    """One row per trial and joint: frames scored and the three mean errors.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`PER_JOINT_COLUMNS`; ``n_frames`` counts frames where the
        joint has a (non-aligned) error.
    """
    frames = []
    for t in trials:
        part = {"trial": t.trial, "activity": t.activity, "joint": list(JOINT_NAMES),
                "n_frames": np.isfinite(t.errors["none"]).sum(axis=0)}
        for a in ALIGNMENTS:
            part[METRIC_COLUMNS[a]] = nan_mean(t.errors[a], axis=0)
        frames.append(pd.DataFrame(part))
    if not frames:
        return pd.DataFrame(columns=list(PER_JOINT_COLUMNS))
    return pd.concat(frames, ignore_index=True)[list(PER_JOINT_COLUMNS)]


def protocol_fit_table(fit: ProtocolFit) -> pd.DataFrame:
    """One row per joint of a :class:`~sportspose.qa.protocol_fit.ProtocolFit`."""
    rows = []
    for jf in fit.joints:
        tri = tuple(jf.triplet or ()) + (None,) * (3 - len(jf.triplet or ()))
        rows.append({"joint": jf.joint, "m1": tri[0] or "", "m2": tri[1] or "", "m3": tri[2] or "",
                     "w1": jf.w[0], "w2": jf.w[1], "w3": jf.w[2], "fit_rms_mm": jf.fit_rms_mm,
                     "n_frames": jf.n_frames, "loto_rms_mm": jf.loto_rms_mm, "choice": jf.choice,
                     "failure": jf.reason or ""})
    return pd.DataFrame(rows, columns=list(PROTOCOL_FIT_COLUMNS))


def write_csv(table: pd.DataFrame, path: StrPath, *, float_format: str | None = DEFAULT_FLOAT_FORMAT,
              within: StrPath | None = None) -> Path:
    """Write a DataFrame (its columns, no index) with the one CSV writer, atomically.

    FORMATS.md "CSV conventions": a missing number (NaN) is an empty field;
    floats with 4 decimals (0.1 um in mm) unless ``float_format`` says otherwise
    (None: the shortest text that reads back the same float).
    """
    return write_rows(path, [str(c) for c in table.columns], table.itertuples(index=False, name=None),
                      float_format=float_format, within=within)


def format_table2(per_activity: pd.DataFrame) -> str:
    """The Table-2 layout as text: Sequence, Mean error, MPJPE, PA-MPJPE (mm)."""
    head = ("Sequence", "Mean error", "MPJPE", "PA-MPJPE")
    rows = []
    for rec in per_activity.itertuples(index=False):
        label = TOTAL if rec.activity == TOTAL else activity_label(rec.activity)
        unscored = rec.activity != TOTAL and rec.n_frames == 0
        rows.append((label,) + tuple("not scored" if unscored else _fmt(getattr(rec, c)) for c in METRICS))
    width = max(len(head[0]), *(len(r[0]) for r in rows)) if rows else len(head[0])
    cols = [max(len(head[i]), *(len(r[i]) for r in rows)) if rows else len(head[i]) for i in range(1, 4)]
    line = lambda r: "  ".join([r[0].ljust(width)] + [r[i].rjust(cols[i - 1]) for i in range(1, 4)])  # noqa: E731
    rule = "-" * len(line(head))
    body = [line(r) for r in rows]
    if len(body) > 1:
        body.insert(len(body) - 1, rule)
    return "\n".join([line(head), rule, *body, "All errors in mm."])


def _fmt(value: float) -> str:
    return "n/a" if not np.isfinite(value) else f"{value:.1f}"
