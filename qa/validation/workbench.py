"""The validation workbench (paper Sec. 5): one session in, QA tables and report out.

:func:`run_qa` is the two halves: :func:`score_session` (reads the session's
inputs, computes, writes nothing) and :func:`write_outputs` (writes what was
computed); before them it reconstructs the trials that lack ``poses3d``. The
maths lives in :mod:`.c3d`, :mod:`.sync`, :mod:`.protocol_fit`,
:mod:`.metrics` and :mod:`.tables`. Steps:

1. markerless joints per trial: its ``poses3d``, or a reconstruction of its
   ``keypoints2d`` written under ``poses3d_dir`` (by :func:`run_qa`);
2. markers from the C3D (mm, NaN gaps), rate checked (or resampled), cut onto
   the markerless frames with ``marker_frame_offset``;
3. the joint-protocol weights from all calibration trials (Eq. 5);
4. reference joints of every evaluation trial (Eq. 6), errors (Eq. 7), an
   independent check of the offset by cross-correlating joint speeds;
5. where trials have keypoints2d: the rig check and the camera ablation
   (:mod:`.camera_check`, :mod:`.camera_ablation`, judged against the marker
   reference where the evaluation trials have one);
6. :func:`write_outputs`: ``per_activity.csv``, ``per_joint.csv``,
   ``protocol_fit.csv``, the camera files and ``report.html``.
"""
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from tqdm import tqdm

from sportspose.pipeline.io.arrays import load_poses3d
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath, check_output_dir, check_writable_dir, output_path
from sportspose.protocols.markerset import load_markerset
from sportspose.protocols.session import Session, Trial, load_session
from sportspose.qa.validation import coverage, tables
from sportspose.qa.validation.c3d import Markers
from sportspose.qa.validation.metrics import Alignment, all_joint_errors, present
from sportspose.qa.validation.protocol_fit import CalibrationTrial, ProtocolFit, fit_protocol
from sportspose.qa.validation.report import Verdict, evaluate_thresholds, write_report
from sportspose.qa.validation.sync import SyncCheck, apply_offset, check_offset, check_rates, resample_synchronised
from sportspose.qa.validation.thresholds import Thresholds

if TYPE_CHECKING:  # the reconstruction and the rig check are imported where they run
    from sportspose.pipeline.reconstruction.params import ReconstructionParams
    from sportspose.qa.validation.camera_ablation import Ablation
    from sportspose.qa.validation.camera_check import CameraCheck

_F = NDArray[np.float64]


class SyncWarning(UserWarning):
    """The speed cross-correlation disagrees with ``marker_frame_offset``."""


@dataclass(frozen=True, eq=False)
class TrialMarkers:
    """A trial's markers, read and cut onto its markerless frames.

    positions : ndarray, shape (n_marker_frames, n_markers, 3), mm
        At the session's fps (resampled if ``resampled``).
    synced : ndarray, shape (n_frames, n_markers, 3), mm
        ``positions`` shifted by ``offset`` onto the markerless frames, NaN outside.
    offset : int
        Marker frame of markerless frame 0, at the session's fps.
    """

    markers: Markers
    positions: _F
    synced: _F
    offset: int
    resampled: bool


@dataclass(frozen=True, eq=False)
class TrialQA:
    """One trial after synchronisation (and, for evaluation trials, scoring).

    prediction, reference : ndarray, shape (n_frames, 17, 3), mm
        Markerless joints and marker-derived joints (None for calibration trials).
    errors : mapping alignment -> ndarray, shape (n_frames, 17), mm
    marker_gaps : mapping label -> fraction of the synchronised frames missing
    duplicates : mapping label -> the labels it was made unique as
    sync : SyncCheck or None
        The offset check (evaluation trials).
    """

    name: str
    kind: str
    activity: str
    n_frames: int
    marker_file: Path | None
    marker_rate: float
    resampled: bool
    offset: int
    gap_fraction: float
    marker_gaps: Mapping[str, float]
    duplicates: Mapping[str, tuple[str, ...]]
    prediction: _F
    reference: _F | None = None
    errors: Mapping[Alignment, _F] = field(default_factory=dict)
    sync: SyncCheck | None = None
    missing_reference: int = 0
    missing_prediction: int = 0
    scored: int = 0


@dataclass(frozen=True, eq=False)
class QAScores:
    """Everything :func:`score_session` computed (nothing written yet).

    per_activity, per_joint, protocol_fit : pandas.DataFrame
        The tables of FORMATS.md "QA outputs" (:mod:`.tables`).
    table2 : str
        The Table-2 layout as text.
    warnings : tuple of str
        Findings (sync disagreements, duplicate labels, resampling).
    camera_check, camera_ablation : optional
        The rig check and the ablation, where they ran; ``camera_check_skipped``
        says why not otherwise.
    skipped : tuple of str
        Parts of the QA not run at all, and why.
    """

    session: Session
    fit: ProtocolFit
    evaluation: tuple[TrialQA, ...]
    calibration: tuple[TrialQA, ...]
    per_activity: pd.DataFrame
    per_joint: pd.DataFrame
    protocol_fit: pd.DataFrame
    table2: str
    verdict: Verdict
    thresholds: Thresholds
    warnings: tuple[str, ...] = ()
    camera_check: "CameraCheck | None" = None
    camera_ablation: "Ablation | None" = None
    camera_check_skipped: str | None = None
    skipped: tuple[str, ...] = ()


@dataclass(frozen=True, eq=False, kw_only=True)
class QAResult(QAScores):
    """What :func:`run_qa` computed and where it wrote it.

    files : mapping of str to Path
        The files written, by kind (camera files first, then the tables, ``report`` last).
    """

    out_dir: Path
    files: Mapping[str, Path]


def select_trials(session: Session, trials: Sequence[str] | None = None) -> tuple[list[Trial], list[Trial]]:
    """The calibration trials (all, with markers) and the evaluation trials (``trials``, or all with markers).

    Raises
    ------
    InputError
        No calibration trial with markers, a named trial that is not an
        evaluation trial with markers, or nothing to score.
    """
    calib = [t for t in session.trials_of_kind("calibration") if t.markers is not None]
    if not calib:
        raise InputError(f"{session.source}: no calibration trials with markers; the joint-protocol "
                         f"fit (paper Eq. 5) needs at least one trial of kind 'calibration' with 'markers'")
    if trials:
        evaluation = [session.trial(name) for name in trials]
        wrong = [t.name for t in evaluation if t.kind != "evaluation" or t.markers is None]
        if wrong:
            raise InputError(f"{session.source}: trial {', '.join(wrong)} is not an evaluation trial with markers")
    else:
        evaluation = [t for t in session.trials_of_kind("evaluation") if t.markers is not None]
    if not evaluation:
        raise InputError(f"{session.source}: no evaluation trials with markers to score")
    return calib, evaluation


def run_qa(session: Session | StrPath, out_dir: StrPath, *, thresholds: Thresholds | None = None,
           progress: bool = True, trials: Sequence[str] | None = None, resample_markers: bool = False,
           strip_prefix: bool = True, poses3d_dir: StrPath | None = None, max_lag: int = 10,
           reconstruction_params: "ReconstructionParams | None" = None, camera_check: bool = True) -> QAResult:
    """Validate the markerless results of a session against its markers.

    Parameters
    ----------
    session : Session or path
        A session folder (FORMATS.md) or its session.toml; never modified.
    out_dir : path
        Where the QA files go (created).
    thresholds : Thresholds, optional
        Pass/fail limits of the report (defaults: :class:`Thresholds`).
    progress : bool, keyword-only
        tqdm progress bars on stderr.
    trials : sequence of str, optional
        Evaluation trials to score (default: all); calibration trials are always all used.
    resample_markers : bool, keyword-only
        Resample markers to the session fps when the rates differ (otherwise InputError).
    strip_prefix : bool, keyword-only
        Strip subject prefixes from C3D labels.
    poses3d_dir : path, optional
        Where reconstructions of trials without ``poses3d`` are written
        (default ``out_dir/poses3d``).
    max_lag : int, keyword-only
        Search range of the sync check, frames.
    reconstruction_params : ReconstructionParams, optional
        Passed to the reconstruction of trials without poses3d.
    camera_check : bool, keyword-only
        Run the rig check and the camera ablation on the trials with keypoints2d.

    Returns
    -------
    QAResult
        :func:`score_session`'s results with ``out_dir`` and the ``files``
        written. ``verdict.not_scored`` names every trial, joint and activity
        that could not be scored (:mod:`.coverage`); the verdict is then
        INCOMPLETE or FAIL.
    """
    session = session if isinstance(session, Session) else load_session(session)
    out = check_writable_dir(check_output_dir(out_dir, session.protected))
    # OUT/poses3d is resolved: a link there to another folder is refused, not followed.
    poses_dir = Path(poses3d_dir) if poses3d_dir is not None else output_path(out, "poses3d")
    check_output_dir(poses_dir, session.protected, what="--poses3d-dir")
    calib, evaluation = select_trials(session, trials)
    reconstructed = reconstruct_missing(session, calib + evaluation, poses_dir, progress=progress,
                                        params=reconstruction_params)
    scores = score_session(session, thresholds=thresholds, progress=progress, trials=trials,
                           resample_markers=resample_markers, strip_prefix=strip_prefix, max_lag=max_lag,
                           reconstruction_params=reconstruction_params, camera_check=camera_check,
                           poses3d=reconstructed)
    files = write_outputs(scores, out)
    return QAResult(**{f.name: getattr(scores, f.name) for f in fields(QAScores)}, out_dir=out,
                    files=MappingProxyType(files))


def score_session(session: Session, *, thresholds: Thresholds | None = None, progress: bool = True,
                  trials: Sequence[str] | None = None, resample_markers: bool = False, strip_prefix: bool = True,
                  max_lag: int = 10, reconstruction_params: "ReconstructionParams | None" = None,
                  camera_check: bool = True, poses3d: Mapping[str, StrPath] | None = None) -> QAScores:
    """Score a session against its markers; reads its inputs and writes nothing.

    Parameters
    ----------
    session : Session
    thresholds, trials, resample_markers, strip_prefix, max_lag, reconstruction_params, camera_check
        As :func:`run_qa`.
    progress : bool, keyword-only
    poses3d : mapping of str to path, optional
        The poses3d.npz of trials whose session entry gives none (their
        reconstructions, as :func:`reconstruct_missing` returns them).

    Returns
    -------
    QAScores
        Evaluation trials without markers (when ``trials`` is not given) are
        not scored and say so in ``verdict.not_scored``, with an activity row
        of no trials where none of an activity's trials could be scored.

    Raises
    ------
    InputError
        A trial that is needed and has no markerless joints; any bad input.
    """
    thresholds = thresholds or Thresholds()
    markerset = load_markerset(session.markerset) if session.markerset is not None else None
    calib, evaluation = select_trials(session, trials)
    # Never dropped without a word: each is a "not scored" finding (coverage.unmarked_gaps).
    unmarked = [] if trials else [t for t in session.trials_of_kind("evaluation") if t.markers is None]
    needed = calib + evaluation
    predictions = _markerless(session, needed, poses3d or {})

    notes: list[str] = []
    loaded: dict[str, TrialMarkers] = {}
    for trial in tqdm(needed, desc="markers", unit="trial", disable=not progress or None, leave=False):
        loaded[trial.name] = _load_markers(trial, session.fps, len(predictions[trial.name]),
                                           strip_prefix=strip_prefix, resample_markers=resample_markers,
                                           notes=notes)

    fit = fit_protocol(
        [CalibrationTrial(t.name, loaded[t.name].synced, loaded[t.name].markers.labels,
                          predictions[t.name]) for t in calib],
        triplets=markerset.triplets if markerset else None,
        candidates=markerset.markers if markerset else None)
    for jf in fit.failures:
        if jf.missing_marker is not None:
            trial = next(t for t in calib if jf.missing_marker not in loaded[t.name].markers.labels)
            where = f", {markerset.source}" if markerset is not None else ""
            raise InputError(f"{trial.markers}: marker {jf.missing_marker!r} of the {jf.joint} triplet "
                             f"({', '.join(m or '?' for m in jf.triplet or ())}{where}) is not in the file")
    not_scored = coverage.fit_gaps(fit)
    for t in unmarked:
        not_scored += coverage.unmarked_gaps(t.name, t.activity, _frames_of(t), session.source)
    for t in needed:
        info = loaded[t.name]
        not_scored += coverage.overlap_gaps(t.name, t.kind, len(predictions[t.name]), source=t.markers,
                                            n_marker_frames=len(info.positions), offset=info.offset,
                                            synced=info.synced)
    for t in calib:
        info = loaded[t.name]
        not_scored += coverage.calibration_gaps(t.name, info.synced, predictions[t.name],
                                                n_marker_frames=len(info.positions), offset=info.offset)

    calib_qa = tuple(_trial_qa(t, loaded[t.name], predictions[t.name]) for t in calib)
    eval_list = []
    for trial in tqdm(evaluation, desc="scoring", unit="trial", disable=not progress or None, leave=False):
        info = loaded[trial.name]
        labels, src = info.markers.labels, trial.markers
        reference = fit.map(info.synced, labels, source=src)
        prediction = predictions[trial.name]
        errors = all_joint_errors(prediction, reference)
        full_reference = fit.map(info.positions, labels, source=src)
        sync = check_offset(trial.name, full_reference, prediction, offset=info.offset, fps=session.fps,
                            max_lag=max_lag, tolerance=thresholds.max_sync_lag_frames)
        if not sync.ok:
            msg = sync.describe()
            notes.append(msg)
            if sync.lag is not None:
                warnings.warn(msg, SyncWarning, stacklevel=2)
        eval_list.append(_trial_qa(trial, info, prediction, reference=reference, errors=errors, sync=sync))
        not_scored += coverage.evaluation_gaps(trial.name, trial.activity, reference, prediction, info.synced,
                                               labels, fit, n_marker_frames=len(info.positions),
                                               offset=info.offset)
    eval_qa = tuple(eval_list)

    errs = [tables.TrialErrors(t.name, t.activity, dict(t.errors)) for t in eval_qa]
    per_activity = tables.per_activity_table(errs, unscored=[t.activity for t in unmarked])
    per_joint = tables.per_joint_table(errs)
    protocol_table = tables.protocol_fit_table(fit)
    not_scored += coverage.total_gaps(per_activity, tables.TOTAL)
    verdict = evaluate_thresholds(per_activity, fit, [t.sync for t in eval_qa], thresholds, not_scored)

    cameras: tuple[CameraCheck, Ablation | None] | None = None
    skipped: str | None = "not asked for (camera_check=False)"
    parts_skipped = []
    if session.calibration is None:
        parts_skipped.append("reconstruction: session.toml gives no calibration, so every trial's poses3d "
                             "(reconstructed elsewhere) is scored as given")
        if camera_check:
            skipped = ("session.toml gives no calibration: the rig check and the camera ablation need the "
                       "cameras")
            parts_skipped.append(f"camera check: {skipped}")
    elif camera_check:
        cameras, skipped = _camera_check(session, eval_qa, reconstruction_params, progress)
    return QAScores(session, fit, eval_qa, calib_qa, per_activity, per_joint, protocol_table,
                    tables.format_table2(per_activity), verdict, thresholds, tuple(notes),
                    camera_check=cameras[0] if cameras else None, camera_ablation=cameras[1] if cameras else None,
                    camera_check_skipped=skipped, skipped=tuple(parts_skipped))


def write_outputs(scores: QAScores, out_dir: StrPath) -> dict[str, Path]:
    """Write what :func:`score_session` computed into ``out_dir`` (created), each file atomically.

    Returns
    -------
    dict of str to Path
        The camera files (where the rig check ran), ``per_activity``,
        ``per_joint``, ``protocol_fit`` and ``report``, in that order.
    """
    from sportspose.qa.validation.camera_report import write_files as write_camera_files

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    if scores.camera_check is not None:
        files.update(write_camera_files(scores.camera_check, scores.camera_ablation, out))
    files["per_activity"] = tables.write_csv(scores.per_activity, out / "per_activity.csv")
    files["per_joint"] = tables.write_csv(scores.per_joint, out / "per_joint.csv")
    files["protocol_fit"] = tables.write_csv(scores.protocol_fit, out / "protocol_fit.csv")
    files["report"] = write_report(scores, out / "report.html")
    return files


def _camera_check(session: Session, evaluation: Sequence[TrialQA], params: "ReconstructionParams | None",
                  progress: bool) -> "tuple[tuple[CameraCheck, Ablation | None] | None, str | None]":
    """The rig check and the ablation (against the markers) of the trials with keypoints2d, or why not."""
    from sportspose.qa.validation.camera_report import camera_scores

    with_2d = [t.name for t in session.trials if t.keypoints2d is not None]
    if not with_2d:
        return None, "no trial has keypoints2d"
    references = {t.name: (t.reference, t.activity) for t in evaluation
                  if t.name in with_2d and t.reference is not None}
    try:
        check, ablation = camera_scores(session, trials=with_2d, params=params, references=references or None,
                                        progress=progress)
    except InputError as exc:
        return None, str(exc)
    return (check, ablation), None


def reconstruct_missing(session: Session, trials: Sequence[Trial], poses3d_dir: Path, *, progress: bool,
                        params: "ReconstructionParams | None") -> dict[str, Path]:
    """Reconstruct the ``trials`` that give keypoints2d but no poses3d into ``poses3d_dir``.

    Returns
    -------
    dict of str to Path
        The poses3d.npz written, by trial name (empty when every trial has poses3d).
    """
    for t in trials:
        if t.poses3d is None and t.keypoints2d is None:
            raise InputError(f"{session.source}: trial {t.name} gives neither poses3d nor keypoints2d; "
                             f"run 'sportspose detect' first")
    missing = [t.name for t in trials if t.poses3d is None]
    if not missing:
        return {}
    try:
        from sportspose.pipeline.reconstruction.reconstruct import reconstruct_session
    except ImportError as exc:
        raise InputError(f"trials {', '.join(missing)} give no poses3d and the reconstruction "
                         f"pipeline is not available ({exc})") from None
    return reconstruct_session(session, poses3d_dir, trials=missing, params=params, progress=progress)


def _markerless(session: Session, trials: Sequence[Trial], reconstructed: Mapping[str, StrPath]) -> dict[str, _F]:
    """Markerless joints per trial name, (n_frames, 17, 3) mm: its poses3d, else its reconstruction."""
    out = {}
    for t in trials:
        path = t.poses3d if t.poses3d is not None else reconstructed.get(t.name)
        if path is None:
            if t.keypoints2d is None:
                raise InputError(f"{session.source}: trial {t.name} gives neither poses3d nor keypoints2d; "
                                 f"run 'sportspose detect' first")
            raise InputError(f"{session.source}: trial {t.name} gives no poses3d; reconstruct it first "
                             f"(run_qa does, or 'sportspose reconstruct')")
        out[t.name] = _load_poses(path, session.fps)
    return out


def _frames_of(trial: Trial) -> int | None:
    """Markerless frames of a trial that is not scored, read from its poses3d or keypoints2d (None if neither reads)."""
    from sportspose.pipeline.io.arrays import load_keypoints2d

    try:
        if trial.poses3d is not None:
            return len(load_poses3d(trial.poses3d).joints)
        if trial.keypoints2d is not None:
            return len(load_keypoints2d(trial.keypoints2d).keypoints)
    except InputError:
        return None
    return None


def _load_poses(path: StrPath, fps: float) -> _F:
    poses = load_poses3d(path)
    if poses.fps is not None and abs(poses.fps - fps) > 1e-4 * fps:
        raise InputError(f"{path}: fps is {poses.fps:g} Hz but the session's fps is {fps:g} Hz")
    return poses.joints


def _load_markers(trial: Trial, fps: float, n_frames: int, *, strip_prefix: bool, resample_markers: bool,
                  notes: list[str]) -> TrialMarkers:
    assert trial.markers is not None                       # chosen for having them (select_trials)
    markers = Markers.from_c3d(trial.markers, strip_prefix=strip_prefix)
    positions, offset, resampled = markers.positions, trial.marker_frame_offset, False
    if markers.duplicates:
        renamed = "; ".join(f"{k} -> {', '.join(v)}" for k, v in markers.duplicates.items())
        notes.append(f"{trial.name}: duplicate marker labels made unique ({renamed})")
    if not check_rates(markers.rate, fps, source=trial.markers, resample=resample_markers):
        # The offset counts marker frames at the file's rate; the new grid keeps it exact.
        positions, offset = resample_synchronised(positions, markers.rate, fps, trial.marker_frame_offset)
        resampled = True
        notes.append(f"{trial.name}: markers resampled from {markers.rate:g} Hz to {fps:g} Hz; "
                     f"marker_frame_offset {trial.marker_frame_offset} becomes {offset}")
    synced = apply_offset(positions, n_frames, offset)
    return TrialMarkers(markers, positions, synced, offset, resampled)


def _trial_qa(trial: Trial, info: TrialMarkers, prediction: _F, *, reference: _F | None = None,
              errors: Mapping[Alignment, _F] | None = None, sync: SyncCheck | None = None) -> TrialQA:
    seen = present(info.synced)  # (F, M)
    n = seen.shape[0]
    gaps = dict(zip(info.markers.labels, ((1.0 - seen.mean(axis=0)) if n else np.zeros(seen.shape[1])).tolist()))
    common = (trial.name, trial.kind, trial.activity, n, trial.markers, info.markers.rate, info.resampled,
              info.offset, float(1.0 - seen.mean()) if seen.size else 0.0, gaps, dict(info.markers.duplicates),
              prediction)
    if reference is None:
        return TrialQA(*common)
    ref_ok, pred_ok = present(reference), present(prediction)
    return TrialQA(*common, reference=reference, errors=dict(errors or {}), sync=sync,
                   missing_reference=int((~ref_ok).sum()), missing_prediction=int((~pred_ok).sum()),
                   scored=int((ref_ok & pred_ok).sum()))


__all__ = ["QAResult", "QAScores", "SyncWarning", "Thresholds", "TrialMarkers", "TrialQA", "reconstruct_missing",
           "run_qa", "score_session", "select_trials", "write_outputs"]
