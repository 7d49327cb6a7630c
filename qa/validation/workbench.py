"""The validation workbench (paper Sec. 5): one session in, QA tables and report out.

:func:`run_qa` is the edge where files are read and written; the maths lives in
:mod:`.c3d`, :mod:`.sync`, :mod:`.protocol_fit`, :mod:`.metrics` and
:mod:`.tables`. Steps:

1. markerless joints per trial: its ``poses3d``, or a reconstruction of its
   ``keypoints2d`` written under ``poses3d_dir``;
2. markers from the C3D (mm, NaN gaps), rate checked (or resampled), cut onto
   the markerless frames with ``marker_frame_offset``;
3. the joint-protocol weights from all calibration trials (Eq. 5);
4. reference joints of every evaluation trial (Eq. 6), errors (Eq. 7), an
   independent check of the offset by cross-correlating joint speeds;
5. ``per_activity.csv``, ``per_joint.csv``, ``protocol_fit.csv``, ``report.html``;
6. where trials have keypoints2d: the rig check and the camera ablation
   (:mod:`.camera_check`, :mod:`.camera_ablation`, judged against the marker
   reference where the evaluation trials have one), their CSV files and a
   section of the report.
"""
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from sportspose.pipeline.io.arrays import load_poses3d
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import check_output_dir, check_writable_dir, output_path
from sportspose.protocols.markerset import load_markerset
from sportspose.protocols.session import Session, load_session
from sportspose.qa.validation import coverage, tables
from sportspose.qa.validation.c3d import Markers
from sportspose.qa.validation.metrics import all_joint_errors, present
from sportspose.qa.validation.protocol_fit import CalibrationTrial, fit_protocol
from sportspose.qa.validation.report import evaluate_thresholds, write_report
from sportspose.qa.validation.thresholds import Thresholds
from sportspose.qa.validation.sync import apply_offset, check_offset, check_rates, resample_synchronised


class SyncWarning(UserWarning):
    """The speed cross-correlation disagrees with ``marker_frame_offset``."""


@dataclass(frozen=True, eq=False)
class TrialQA:
    """One trial after synchronisation (and, for evaluation trials, scoring).

    prediction, reference : ndarray, shape (n_frames, 17, 3), mm
        Markerless joints and marker-derived joints (None for calibration trials).
    errors : dict alignment -> ndarray, shape (n_frames, 17), mm
    marker_gaps : dict label -> fraction of the synchronised frames missing
    """

    name: str
    kind: str
    activity: str
    n_frames: int
    marker_file: Path
    marker_rate: float
    resampled: bool
    offset: int
    gap_fraction: float
    marker_gaps: dict
    duplicates: dict
    prediction: np.ndarray
    reference: np.ndarray | None = None
    errors: dict = field(default_factory=dict)
    sync: object = None
    missing_reference: int = 0
    missing_prediction: int = 0
    scored: int = 0


@dataclass(frozen=True, eq=False)
class QAResult:
    """Everything :func:`run_qa` computed and wrote."""

    session: Session
    out_dir: Path
    fit: object
    evaluation: tuple
    calibration: tuple
    per_activity: object
    per_joint: object
    protocol_fit: object
    table2: str
    verdict: object
    thresholds: Thresholds
    warnings: tuple = ()
    files: dict = field(default_factory=dict)
    camera_check: object = None
    camera_ablation: object = None
    camera_check_skipped: str | None = None
    skipped: tuple = ()


def run_qa(session, out_dir, *, thresholds=None, progress=True, trials=None, resample_markers=False,
           strip_prefix=True, poses3d_dir=None, max_lag=10, reconstruction_params=None, camera_check=True):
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
    reconstruction_params : optional
        Passed to the reconstruction of trials without poses3d.
    camera_check : bool, keyword-only
        Run the rig check and the camera ablation on the trials with keypoints2d.

    Returns
    -------
    QAResult
        ``verdict.not_scored`` names every trial, joint and activity that
        could not be scored (:mod:`.coverage`); the verdict is then INCOMPLETE
        or FAIL.
    """
    session = session if isinstance(session, Session) else load_session(session)
    out_dir = check_writable_dir(check_output_dir(out_dir, session.protected))
    thresholds = thresholds or Thresholds()
    # OUT/poses3d is resolved: a link there to another folder is refused, not followed.
    poses3d_dir = Path(poses3d_dir) if poses3d_dir is not None else output_path(out_dir, "poses3d")
    check_output_dir(poses3d_dir, session.protected, what="--poses3d-dir")
    markerset = load_markerset(session.markerset) if session.markerset is not None else None

    calib = [t for t in session.trials_of_kind("calibration") if t.markers is not None]
    if not calib:
        raise InputError(f"{session.source}: no calibration trials with markers; the joint-protocol "
                         f"fit (paper Eq. 5) needs at least one trial of kind 'calibration' with 'markers'")
    if trials:
        evaluation = [session.trial(name) for name in trials]
        wrong = [t.name for t in evaluation if t.kind != "evaluation" or t.markers is None]
        if wrong:
            raise InputError(f"{session.source}: trial {', '.join(wrong)} is not an evaluation trial with markers")
        unmarked = []
    else:
        evaluation = [t for t in session.trials_of_kind("evaluation") if t.markers is not None]
        unmarked = [t for t in session.trials_of_kind("evaluation") if t.markers is None]
    if not evaluation:
        raise InputError(f"{session.source}: no evaluation trials with markers to score")

    needed = calib + evaluation
    predictions = _markerless(session, needed, poses3d_dir, progress=progress, params=reconstruction_params)

    notes = []
    loaded = {}
    for trial in tqdm(needed, desc="markers", unit="trial", disable=not progress or None, leave=False):
        loaded[trial.name] = _load_markers(trial, session.fps, len(predictions[trial.name]),
                                           strip_prefix=strip_prefix, resample_markers=resample_markers,
                                           notes=notes)

    fit = fit_protocol(
        [CalibrationTrial(t.name, loaded[t.name]["synced"], loaded[t.name]["markers"].labels,
                          predictions[t.name]) for t in calib],
        triplets=markerset.triplets if markerset else None,
        candidates=markerset.markers if markerset else None)
    for jf in fit.failures:
        if jf.missing_marker is not None:
            trial = next(t for t in calib if jf.missing_marker not in loaded[t.name]["markers"].labels)
            raise InputError(f"{trial.markers}: marker {jf.missing_marker!r} of the {jf.joint} triplet "
                             f"({', '.join(jf.triplet)}, {markerset.source}) is not in the file")
    not_scored = coverage.fit_gaps(fit)
    for t in unmarked:
        not_scored += coverage.unmarked_gaps(t.name, t.activity, _frames_of(t), session.source)
    for t in needed:
        info = loaded[t.name]
        not_scored += coverage.overlap_gaps(t.name, t.kind, len(predictions[t.name]), source=t.markers,
                                            n_marker_frames=len(info["positions"]), offset=info["offset"],
                                            synced=info["synced"])
    for t in calib:
        info = loaded[t.name]
        not_scored += coverage.calibration_gaps(t.name, info["synced"], predictions[t.name],
                                                n_marker_frames=len(info["positions"]), offset=info["offset"])

    calib_qa = tuple(_trial_qa(t, loaded[t.name], predictions[t.name]) for t in calib)
    eval_qa = []
    for trial in tqdm(evaluation, desc="scoring", unit="trial", disable=not progress or None, leave=False):
        info = loaded[trial.name]
        labels, src = info["markers"].labels, trial.markers
        reference = fit.map(info["synced"], labels, source=src)
        prediction = predictions[trial.name]
        errors = all_joint_errors(prediction, reference)
        full_reference = fit.map(info["positions"], labels, source=src)
        sync = check_offset(trial.name, full_reference, prediction, offset=info["offset"], fps=session.fps, max_lag=max_lag,
                            tolerance=thresholds.max_sync_lag_frames)
        if not sync.ok:
            msg = sync.describe()
            notes.append(msg)
            if sync.lag is not None:
                warnings.warn(msg, SyncWarning, stacklevel=2)
        eval_qa.append(_trial_qa(trial, info, prediction, reference=reference, errors=errors, sync=sync))
        not_scored += coverage.evaluation_gaps(trial.name, trial.activity, reference, prediction, info["synced"],
                                               labels, fit, n_marker_frames=len(info["positions"]),
                                               offset=info["offset"])
    eval_qa = tuple(eval_qa)

    errs = [tables.TrialErrors(t.name, t.activity, t.errors) for t in eval_qa]
    per_activity = tables.per_activity_table(errs, unscored=[t.activity for t in unmarked])
    per_joint = tables.per_joint_table(errs)
    protocol_table = tables.protocol_fit_table(fit)
    not_scored += coverage.total_gaps(per_activity, tables.TOTAL)
    verdict = evaluate_thresholds(per_activity, fit, [t.sync for t in eval_qa], thresholds, not_scored)

    out_dir.mkdir(parents=True, exist_ok=True)
    cameras, skipped, camera_files = None, "not asked for (camera_check=False)", {}
    parts_skipped = []
    if session.calibration is None:
        parts_skipped.append("reconstruction: session.toml gives no calibration, so every trial's poses3d "
                             "(reconstructed elsewhere) is scored as given")
        if camera_check:
            skipped = ("session.toml gives no calibration: the rig check and the camera ablation need the "
                       "cameras")
            parts_skipped.append(f"camera check: {skipped}")
    elif camera_check:
        cameras, skipped, camera_files = _camera_check(session, out_dir, eval_qa, reconstruction_params, progress)
    result = QAResult(session, out_dir, fit, eval_qa, calib_qa, per_activity, per_joint, protocol_table,
                      tables.format_table2(per_activity), verdict, thresholds, tuple(notes),
                      camera_check=cameras[0] if cameras else None, camera_ablation=cameras[1] if cameras else None,
                      camera_check_skipped=skipped, skipped=tuple(parts_skipped))
    result.files.update(camera_files)

    files = {
        "per_activity": tables.write_csv(per_activity, out_dir / "per_activity.csv"),
        "per_joint": tables.write_csv(per_joint, out_dir / "per_joint.csv"),
        "protocol_fit": tables.write_csv(protocol_table, out_dir / "protocol_fit.csv"),
    }
    files["report"] = write_report(result, out_dir / "report.html")
    result.files.update(files)
    return result


def _camera_check(session, out_dir, evaluation, params, progress):
    """The rig check and the ablation (against the markers) of the trials with keypoints2d, or why not."""
    from sportspose.qa.validation.camera_report import run_camera_check

    with_2d = [t.name for t in session.trials if t.keypoints2d is not None]
    if not with_2d:
        return None, "no trial has keypoints2d", {}
    references = {t.name: (t.reference, t.activity) for t in evaluation if t.name in with_2d}
    try:
        check, ablation, files = run_camera_check(session, out_dir, trials=with_2d, params=params,
                                                  references=references or None, progress=progress)
    except InputError as exc:
        return None, str(exc), {}
    return (check, ablation), None, files


def _markerless(session, trials, poses3d_dir, *, progress, params):
    """Markerless joints per trial name, (n_frames, 17, 3) mm; reconstructs what lacks poses3d."""
    out, missing = {}, []
    for t in trials:
        if t.poses3d is not None:
            out[t.name] = _load_poses(t.poses3d, session.fps)
        elif t.keypoints2d is not None:
            missing.append(t.name)
        else:
            raise InputError(f"{session.source}: trial {t.name} gives neither poses3d nor keypoints2d; "
                             f"run 'sportspose detect' first")
    if missing:
        try:
            from sportspose.pipeline.reconstruction.reconstruct import reconstruct_session
        except ImportError as exc:
            raise InputError(f"trials {', '.join(missing)} give no poses3d and the reconstruction "
                             f"pipeline is not available ({exc})") from None
        paths = reconstruct_session(session, poses3d_dir, trials=missing, params=params, progress=progress)
        for name in missing:
            out[name] = _load_poses(paths[name], session.fps)
    return out


def _frames_of(trial):
    """Markerless frames of a trial that is not scored, read from its poses3d or keypoints2d (None if neither reads)."""
    from sportspose.pipeline.io.arrays import load_keypoints2d

    for path, load, key in ((trial.poses3d, load_poses3d, "joints"), (trial.keypoints2d, load_keypoints2d, "keypoints")):
        if path is not None:
            try:
                return len(getattr(load(path), key))
            except InputError:
                return None
    return None


def _load_poses(path, fps):
    poses = load_poses3d(path)
    if poses.fps is not None and abs(poses.fps - fps) > 1e-4 * fps:
        raise InputError(f"{path}: fps is {poses.fps:g} Hz but the session's fps is {fps:g} Hz")
    return poses.joints


def _load_markers(trial, fps, n_frames, *, strip_prefix, resample_markers, notes):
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
    return {"markers": markers, "positions": positions, "synced": synced, "offset": offset,
            "resampled": resampled}


def _trial_qa(trial, info, prediction, *, reference=None, errors=None, sync=None):
    seen = present(info["synced"])  # (F, M)
    n = seen.shape[0]
    gaps = dict(zip(info["markers"].labels, (1.0 - seen.mean(axis=0)) if n else np.zeros(seen.shape[1])))
    kwargs = {}
    if reference is not None:
        ref_ok, pred_ok = present(reference), present(prediction)
        kwargs = {"reference": reference, "errors": errors, "sync": sync,
                  "missing_reference": int((~ref_ok).sum()), "missing_prediction": int((~pred_ok).sum()),
                  "scored": int((ref_ok & pred_ok).sum())}
    return TrialQA(trial.name, trial.kind, trial.activity, n, trial.markers, info["markers"].rate,
                   info["resampled"], info["offset"], float(1.0 - seen.mean()) if seen.size else 0.0,
                   gaps, dict(info["markers"].duplicates), prediction, **kwargs)


__all__ = ["QAResult", "SyncWarning", "Thresholds", "TrialQA", "run_qa"]
