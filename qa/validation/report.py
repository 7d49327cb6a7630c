"""The per-subject QA report: one self-contained HTML file (plots embedded as PNG).

Sections: verdict against configurable thresholds for a rig install, Table 2,
error per joint, error over time, error distributions, Bland-Altman plots,
marker gaps and synchronisation, the joint-protocol fit. Nothing refers to an
external URL, so the file can be archived and opened anywhere.
"""
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sportspose.protocols.activities import activity_label
from sportspose.protocols.files import StrPath, write_text_atomic
from sportspose.protocols.skeleton import JOINT_NAMES
from sportspose.qa.validation.metrics import ALIGNMENTS, frame_means, nan_mean
from sportspose.qa.validation.report_html import escape, img, items, number, page, table
from sportspose.qa.validation.tables import METRICS, TOTAL

if TYPE_CHECKING:  # the workbench imports this module
    import pandas as pd

    from sportspose.qa.validation.protocol_fit import ProtocolFit
    from sportspose.qa.validation.sync import SyncCheck
    from sportspose.qa.validation.thresholds import Thresholds
    from sportspose.qa.validation.workbench import QAScores

BLAND_ALTMAN_JOINTS = ("left_shoulder", "right_wrist", "left_hip", "right_ankle")


@dataclass(frozen=True)
class Check:
    name: str
    value: str
    limit: str
    passed: bool


@dataclass(frozen=True)
class Verdict:
    """The checks against the thresholds, and what could not be scored at all.

    ``status`` is FAIL when a check failed, INCOMPLETE when every check passed
    but ``not_scored`` names a trial, joint or activity left out (the numbers
    then describe less than the session), and PASS only when neither.
    """

    checks: tuple[Check, ...]
    not_scored: tuple[str, ...] = ()

    @property
    def status(self) -> str:
        """PASS, FAIL or INCOMPLETE."""
        if not all(c.passed for c in self.checks):
            return "FAIL"
        return "INCOMPLETE" if self.not_scored else "PASS"

    @property
    def passed(self) -> bool:
        return self.status == "PASS"

    def line(self) -> str:
        """The verdict in one line: the status and what made it."""
        failed = [c.name for c in self.checks if not c.passed]
        missing = f"{len(self.not_scored)} finding(s) of what was not scored" if self.not_scored else ""
        if failed:
            return f"FAIL: {', '.join(failed)}" + (f"; INCOMPLETE too: {missing}" if missing else "")
        if missing:
            return f"INCOMPLETE: every check within its threshold, but {missing}"
        return "PASS: every check within its threshold"


def evaluate_thresholds(per_activity: "pd.DataFrame", fit: "ProtocolFit", syncs: "Sequence[SyncCheck | None]",
                        thresholds: "Thresholds", not_scored: Sequence[str] = ()) -> Verdict:
    """Checks of a QA run against ``thresholds``; a NaN value fails its check.

    ``not_scored`` (warnings of :mod:`.coverage`) makes a passing verdict INCOMPLETE.
    """
    total = per_activity[per_activity["activity"] == TOTAL].iloc[0]
    checks = []
    for col, limit in zip(METRICS, (thresholds.max_mean_error_mm, thresholds.max_mpjpe_mm,
                                    thresholds.max_pa_mpjpe_mm)):
        v = float(total[col])
        checks.append(Check(f"Total {col}", f"{v:.1f} mm", f"<= {limit:g} mm", bool(v <= limit)))
    rms = np.array([j.fit_rms_mm for j in fit.joints], dtype=float)
    worst = float(np.max(rms)) if np.isfinite(rms).all() else float("nan")
    checks.append(Check("protocol fit RMS (worst joint)", f"{worst:.1f} mm" if np.isfinite(worst) else
                        f"{len(fit.failures)} joint(s) not fitted", f"<= {thresholds.max_fit_rms_mm:g} mm",
                        bool(worst <= thresholds.max_fit_rms_mm)))
    lags = [s.lag for s in syncs if s is not None]
    bad = [s.trial for s in syncs if s is not None and not s.ok]
    worst_lag = max((abs(x) for x in lags if x is not None), default=0)
    checks.append(Check("sync offset (velocity cross-correlation)",
                        f"worst |lag| {worst_lag} frames" + (f"; unchecked or off: {', '.join(bad)}" if bad else ""),
                        f"<= {thresholds.max_sync_lag_frames} frames", not bad))
    return Verdict(tuple(checks), tuple(not_scored))


def write_report(result: "QAScores", path: StrPath, *, session_label: str | None = None) -> Path:
    """Write ``report.html`` of :func:`~sportspose.qa.validation.workbench.score_session`'s results atomically.

    ``session_label`` names the session in place of its path (a folder that does not outlive the run).
    """
    write_text_atomic(path, build_html(result, session_label=session_label, report_dir=Path(path).parent))
    return Path(path)


def build_html(result: "QAScores", *, session_label: str | None = None, report_dir: StrPath | None = None) -> str:
    """The report as one HTML string (see module docstring for its sections); ``session_label`` as
    :func:`write_report`'s, ``report_dir`` the folder it goes to (the gallery links the overlays there)."""
    from sportspose.qa.validation import plots  # matplotlib: imported when a report is built, not at CLI start-up

    s = result.session
    ev = result.evaluation
    parts = [f"<h1>Markerless QA report: subject {escape(s.subject)}</h1>",
             f'<p class="note">Session {escape(session_label or s.source)}; markerless rate {s.fps:g} Hz; '
             f"{len(result.calibration)} calibration and {len(ev)} evaluation trials. All errors in mm.</p>"]

    skipped = result.skipped
    if skipped:
        parts.append(items(skipped, cls="notes skipped", prefix="skipped: "))
    v = result.verdict
    cls = {"PASS": "pass", "FAIL": "fail", "INCOMPLETE": "incomplete"}[v.status]
    parts.append(f'<h2>Verdict</h2><div class="verdict {cls}">{escape(v.line())}</div>')
    parts.append(table(("check", "value", "threshold", "result"),
                       [(c.name, c.value, c.limit, "pass" if c.passed else "FAIL") for c in v.checks],
                       row_classes=["" if c.passed else "bad" for c in v.checks]))
    if v.not_scored:
        parts.append('<h3 id="not-scored">Not scored</h3><p class="note">The numbers below leave these out; '
                     "the verdict cannot be PASS while any remains.</p>" +
                     items(v.not_scored, cls="notes not-scored", prefix="warning: "))

    rows, classes = [], []
    for rec in result.per_activity.itertuples(index=False):
        label = TOTAL if rec.activity == TOTAL else activity_label(rec.activity)
        unscored = rec.activity != TOTAL and rec.n_frames == 0
        rows.append((label, rec.n_trials, rec.n_frames,
                     *(("not scored" if unscored else number(getattr(rec, c))) for c in METRICS)))
        classes.append("total" if rec.activity == TOTAL else "bad" if unscored else "")
    parts.append("<h2>Quality assessment (Table 2 layout)</h2>")
    parts.append(table(("Sequence", "trials", "frames", "Mean error", "MPJPE", "PA-MPJPE"), rows, row_classes=classes))
    parts.append('<p class="note">Per frame over the joints present in both skeletons, then averaged over the '
                 "frames of the activity's trials; Total is the unweighted mean of the activity rows.</p>")

    per_joint = {a: nan_mean(np.concatenate([t.errors[a] for t in ev]), axis=0) for a in ALIGNMENTS}
    parts.append("<h2>Error per joint</h2>" + img(plots.joint_bars(per_joint), "error per joint"))
    parts.append("<h2>Error over time</h2>" + img(
        plots.error_over_time([(t.name, {a: frame_means(t.errors[a]) for a in ALIGNMENTS}) for t in ev],
                              fps=s.fps), "error over time per trial"))
    from sportspose.qa.validation.gallery import marker_section
    from sportspose.qa.validation.view3d import qa_section
    parts.append(marker_section(s, ev, report_dir=None if report_dir is None else Path(report_dir)))
    parts.append(qa_section(result))
    pooled = {a: np.concatenate([frame_means(t.errors[a]) for t in ev]) for a in ALIGNMENTS}
    parts.append("<h2>Error distributions</h2>" + img(plots.error_distributions(pooled), "error distributions"))
    pred = np.concatenate([t.prediction for t in ev])
    ref = np.concatenate([t.reference for t in ev])
    parts.append("<h2>Bland-Altman (vertical coordinate)</h2>" + img(
        plots.bland_altman(pred, ref, BLAND_ALTMAN_JOINTS), "Bland-Altman plots"))

    parts.append("<h2>Marker gaps and synchronisation</h2>")
    all_trials = list(result.calibration) + list(ev)
    sync_rows = []
    for t in all_trials:
        worst = sorted(t.marker_gaps.items(), key=lambda kv: -kv[1])[:3]
        worst_txt = ", ".join(f"{k} {100 * g:.0f}%" for k, g in worst if g > 0) or "none"
        lag = "" if t.sync is None else ("n/a" if t.sync.lag is None else f"{t.sync.lag:+d}")
        scored = "" if t.reference is None else f"{t.scored} / {t.missing_reference} / {t.missing_prediction}"
        sync_rows.append((t.name, t.kind, t.n_frames, f"{t.marker_rate:g}" + (" (resampled)" if t.resampled else ""),
                          t.offset, lag, f"{100 * t.gap_fraction:.1f}%", worst_txt, scored))
    parts.append(table(("trial", "kind", "frames", "marker rate (Hz)", "offset", "xcorr lag (frames)",
                        "marker gaps", "worst markers", "joint-frames scored / no reference / no markerless"),
                       sync_rows, row_classes=["bad" if (t.sync is not None and not t.sync.ok) else "" for t in all_trials]))
    parts.append('<p class="note">Gaps (NaN) are left out of every metric: a joint-frame is scored only where the '
                 "markers of its triplet and the markerless joint are both present. The lag is the shift (in frames) "
                 "that best aligns marker-derived and markerless joint velocities beyond marker_frame_offset; 0 confirms "
                 "the offset.</p>")
    labels = list(dict.fromkeys(lab for t in all_trials for lab in t.marker_gaps))
    gaps = np.array([[t.marker_gaps.get(lab, np.nan) for lab in labels] for t in all_trials])
    if labels:
        parts.append(img(plots.marker_gaps([t.name for t in all_trials], labels, gaps), "marker gaps"))
    if result.warnings:
        parts.append("<h3>Findings</h3>" + items(result.warnings))

    parts.append("<h2>Joint-protocol fit</h2>")
    parts.append(f'<p class="note">Weights w of Eq. (5) fitted over all frames of the calibration trials '
                 f"{escape(', '.join(result.fit.trials))}; fit RMS and leave-one-trial-out RMS of the 3D "
                 "residual.</p>")
    fit_rows = []
    for jf in result.fit.joints:
        tri = ", ".join(m or "?" for m in (jf.triplet or ()))
        fit_rows.append((jf.joint, tri, jf.choice, *(number(x, 1) for x in jf.w), number(jf.fit_rms_mm),
                         number(jf.loto_rms_mm), jf.n_frames, jf.reason or "ok"))
    parts.append(table(("joint", "M1, M2, M3", "choice", "w1", "w2", "w3", "fit RMS", "LOTO RMS", "frames",
                        "status"), fit_rows, row_classes=["" if j.ok else "bad" for j in result.fit.joints]))
    parts.append(img(plots.protocol_fit_bars(JOINT_NAMES, [j.fit_rms_mm for j in result.fit.joints],
                                             [j.loto_rms_mm for j in result.fit.joints]), "protocol fit"))

    from sportspose.qa.validation.camera_report import section_html   # the rig check (imports this module)
    parts.append(section_html(result.camera_check, result.camera_ablation, not_run=result.camera_check_skipped))

    return page(f"QA report {s.subject}", "\n".join(parts))
