"""One batch task, run on a Dask worker with the commands' own functions.

:func:`execute` takes a plain dict (the *spec*: step, session, trial, the
paths of the files the earlier tasks wrote, the options, the manifest record
of the last run) and returns the task's manifest record. Everything crossing
to and from the worker is paths and small JSON-able values, never arrays, so
a cluster whose workers share the filesystem runs the same graph.

Each step names the files it will read, the parameters that decide its
result and the files it will write; :func:`execute` skips the work when the
last record covers them (:func:`.manifest.up_to_date`), runs it otherwise,
and hashes what it wrote. Every output is written atomically by the function
the command itself uses (``detect_session``, ``reconstruct_session``,
``run_qa``, ``compute_stats`` + ``write_stats``).

Bad input (:class:`InputError`, an unreadable file) becomes a ``failed``
record with a one-line message; it is not retried. Any other exception
propagates, so that Dask retries the task (``retries=`` on submit).
"""
import json
import os
import time
import warnings
from collections.abc import Callable, Iterable
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeAlias

from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath, output_roots
from sportspose.qa.batch import plan
from sportspose.qa.batch.manifest import Record, input_states, output_states, up_to_date

if TYPE_CHECKING:
    from sportspose.protocols.session import Session, Trial
    from sportspose.qa.validation.thresholds import Thresholds

Spec: TypeAlias = dict[str, Any]
"""A task's spec, JSON-able (keys in :func:`execute`)."""
Summary: TypeAlias = dict[str, Any]


def _json(value: Any) -> Any:
    """``value`` as it reads back from JSON (tuples as lists), so records compare equal across runs."""
    return json.loads(json.dumps(value, sort_keys=True))


def one_line(exc: BaseException | str) -> str:
    """An exception (or a warning's message) as one line: its message, newlines folded."""
    text = str(exc).strip() or type(exc).__name__
    return " ".join(text.split())


class Work:
    """What a step will read and write, and the call that does it (returning a summary dict)."""

    def __init__(self, inputs: Iterable[StrPath], params: Any, outputs: Iterable[Path],
                 run: Callable[[], Summary]) -> None:
        self.inputs, self.params, self.outputs, self.run = list(inputs), _json(params), list(outputs), run


def execute(spec: Spec) -> Record:
    """Run (or skip) one task; the manifest record of what happened.

    Parameters
    ----------
    spec : dict
        ``key``, ``step``, ``session``, ``trial``, ``session_path``, ``out``,
        ``options`` (the batch's settings per step), ``files`` (outputs of the
        tasks it depends on), ``previous`` (the last run's record or None)
        and ``force``.

    Returns
    -------
    dict
        The record of :mod:`.manifest`.
    """
    from sportspose.pipeline.threads import THREADS_ENV

    start = time.perf_counter()
    record: Record = {"step": spec["step"], "session": spec.get("session"), "trial": spec.get("trial")}
    previous: Record | None = spec.get("previous")
    # One task per worker thread: the pipeline's own thread pools would only contend with the
    # other workers (the results do not depend on it).
    os.environ[THREADS_ENV] = "1"
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", UserWarning)
            work = _STEPS[spec["step"]](spec)
            inputs = input_states(work.inputs, (previous or {}).get("inputs"), spec.get("roots"))
            record.update(params=work.params, inputs=inputs)
            if not spec.get("force") and previous is not None and up_to_date(previous, work.params, inputs,
                                                                               spec["out"]):
                record.update(status="done", action="skipped", outputs=previous["outputs"],
                              summary=previous.get("summary", {}), message="")
                record["seconds"] = round(time.perf_counter() - start, 3)
                return record
            missing = [p for p in work.inputs if not Path(p).is_file()]
            if missing:
                raise InputError(f"input not found: {missing[0]}")
            with output_roots(spec["out"]):          # every write of the step lands inside DIR, links resolved
                summary = work.run() or {}
            written = [p for p in work.outputs if Path(p).is_file()]
            record.update(status="done", action="ran", outputs=output_states(spec["out"], written),
                          summary=_json(summary), message="")
        notes = list(dict.fromkeys(one_line(w.message) for w in caught))
        if notes:
            record["summary"]["warnings"] = notes
    except (InputError, OSError) as exc:
        record.update(status="failed", action="ran", outputs={}, summary={}, message=_message(exc))
    record["seconds"] = round(time.perf_counter() - start, 3)
    return record


def _message(exc: OSError | InputError) -> str:
    if isinstance(exc, InputError):
        return one_line(exc)
    if isinstance(exc, FileNotFoundError):
        return f"file or folder not found: {exc.filename or exc}"
    where = f": {exc.filename}" if getattr(exc, "filename", None) else ""
    return f"{exc.strerror or one_line(exc)}{where}"


def _session(spec: Spec) -> "Session":
    from sportspose.protocols.session import load_session

    return load_session(spec["session_path"])


def _detect(spec: Spec) -> Work:
    from sportspose.pipeline.camera.group import CameraGroup
    from sportspose.pipeline.detection.detect import detect_session
    from sportspose.pipeline.detection.video import find_camera_videos

    session = _session(spec)
    trial = session.trial(spec["trial"])
    opts = spec["options"]["detect"]
    source = session.source
    assert source is not None           # load_session sets it
    if trial.videos is None:            # planned with videos; the session.toml changed since
        raise InputError(f"{session.source}: trial {trial.name!r} has no 'videos' folder")
    # the same refusals and messages as the functions the steps call (detect_session, reconstruct_session ...)
    calibration = session.require_calibration("detection (the camera names)")
    cameras = CameraGroup.from_toml(calibration).names
    videos = find_camera_videos(trial.videos, cameras)
    model = opts.get("model")
    out = plan.keypoints2d_output(spec["out"], spec["session"], trial.name).parents[1]

    def run() -> Summary:
        (path,) = detect_session(source, out, trial=trial.name, model=model,
                                 max_frames=opts.get("max_frames"))
        return {"keypoints2d": str(path)}

    inputs = [calibration, *videos.values()] + ([model] if model else [])
    params = {"trial": trial.name, "fps": session.fps, "cameras": list(cameras), "videos": list(videos),
              "model": "blazepose" if model is None else "onnx", "max_frames": opts.get("max_frames")}
    return Work(inputs, params, [out / trial.name / "keypoints2d.npz"], run)


def effective_keypoints2d(spec: Spec, trial: "Trial") -> Path:
    """The keypoints2d a trial's reconstruction reads: this batch's detection, else the session's.

    A trial that only gives videos takes an earlier batch's detection under
    DIR if there is one (``--steps reconstruct`` after a run of ``detect``).
    """
    given = (spec.get("files") or {}).get("keypoints2d")
    if given:
        return Path(given)
    if trial.keypoints2d is not None:
        return trial.keypoints2d
    earlier = plan.keypoints2d_output(spec["out"], spec["session"], trial.name)
    if earlier.is_file():
        return earlier
    raise InputError(f"trial {trial.name} gives only videos and has no detection in {earlier.parents[1]}; "
                     "run the batch with the detect step (--steps detect,reconstruct,...)")


def _reconstruct(spec: Spec) -> Work:
    from sportspose.pipeline.reconstruction.reconstruct import ReconstructionParams, reconstruct_session

    session = _session(spec)
    trial = session.trial(spec["trial"])
    keypoints = effective_keypoints2d(spec, trial)
    session = session.with_trial_files(keypoints2d={trial.name: keypoints})
    params = ReconstructionParams(**spec["options"]["reconstruct"])
    calibration = session.require_calibration("reconstructing trials from keypoints2d")
    out = plan.poses3d_output(spec["out"], spec["session"], trial.name).parents[1]

    def run() -> Summary:
        findings: list[str] = []
        reconstruct_session(session, out, trials=[trial.name], params=params, progress=False, log=findings.append)
        return {"findings": findings}

    return Work([keypoints, calibration], {"trial": trial.name, "fps": session.fps,
                                                   "reconstruction": json.loads(params.to_json())},
                [out / trial.name / "poses3d.npz"], run)


def _qa(spec: Spec) -> Work:
    from sportspose.qa.validation.thresholds import Thresholds
    from sportspose.qa.validation.workbench import run_qa

    session = _session(spec)
    opts = dict(spec["options"]["qa"])
    thresholds = Thresholds(**opts.pop("thresholds", {}))
    poses = dict((spec.get("files") or {}).get("poses3d", {}))
    session = session.with_trial_files(poses3d=poses)
    used = [t for t in session.trials if t.markers is not None and t.kind in ("calibration", "evaluation")]
    out = plan.qa_dir(spec["out"], spec["session"])
    inputs = [session.source] + ([session.markerset] if session.markerset else [])
    for t in used:
        inputs.append(t.markers)
        inputs += [t.poses3d] if t.poses3d is not None else [t.keypoints2d, session.calibration]
    if opts.get("camera_check"):          # qa's own rig check reads every trial's keypoints2d
        inputs += [session.calibration] + [t.keypoints2d for t in session.trials]
    read = [p for p in dict.fromkeys(inputs) if p is not None]
    outputs = [out / name for name in ("per_activity.csv", "per_joint.csv", "protocol_fit.csv", "report.html")]

    def run() -> Summary:
        result = run_qa(session, out, thresholds=thresholds, progress=False, **opts)
        outputs.extend(Path(p) for p in result.files.values() if Path(p) not in outputs)
        outputs.extend(p for p in sorted((out / "poses3d").rglob("poses3d.npz")) if p not in outputs)
        v = result.verdict
        return {"subject": session.subject, "verdict": v.status, "line": v.line(),
                "not_scored": list(v.not_scored), "notes": list(result.warnings)}

    return Work(read, {"qa": spec["options"]["qa"], "poses3d": sorted(poses)}, outputs, run)


def _stats(spec: Spec) -> Work:
    from sportspose.qa.stats.compute import OUTPUT_FILES, compute_stats, write_stats
    from sportspose.qa.stats.datasets import poses3d_dataset

    files = spec.get("files") or {}
    named = [(name, [(trial, Path(p)) for trial, p in trials]) for name, trials in files.get("datasets", [])]
    named = [(name, trials) for name, trials in named if trials]
    if not named:
        raise InputError("not run: no trial was reconstructed")
    opts = spec["options"]["stats"]
    out = plan.stats_dir(spec["out"])

    def run() -> Summary:
        datasets = [poses3d_dataset(name, sorted(trials)) for name, trials in named]
        result = compute_stats(datasets, progress=False, **opts)
        write_stats(result, out)
        left_out = sorted(files.get("failed", ()))
        return {"datasets": [n for n, _ in named], "left_out": left_out, "notes": list(result.notes)}

    inputs = [p for _, trials in named for _, p in trials]
    params = {"stats": opts, "datasets": [[n, [t for t, _ in trials]] for n, trials in named]}
    return Work(inputs, params, [out / f for f in OUTPUT_FILES], run)


def _report(spec: Spec) -> Work:
    from sportspose.qa.batch.dataset_report import DATASET_FILES, report_inputs, write_dataset_outputs

    files = spec["files"]
    out = Path(spec["out"])

    def run() -> Summary:
        write_dataset_outputs(out, files)
        return {}

    return Work(report_inputs(out, files), {"files": files}, [out / f for f in DATASET_FILES], run)


def _check_cameras(spec: Spec) -> Work:
    from sportspose.qa.validation.camera_report import check_session_cameras

    session = _session(spec)
    files = spec.get("files") or {}
    failed = set(files.get("failed", ()))
    session = session.with_trial_files(keypoints2d=files.get("keypoints2d", {}))
    trials = [t for t in session.trials if t.keypoints2d is not None and t.name not in failed]
    if not trials:
        raise InputError(f"{session.source}: no trial has keypoints2d to check the cameras on"
                         + (f" (the detection of {', '.join(sorted(failed))} failed)" if failed else ""))
    opts = spec["options"]["check-cameras"]
    out = plan.camera_check_dir(spec["out"], spec["session"])
    names = [t.name for t in trials]
    outputs = [out / f for f in ("camera_check.csv", "camera_check_joints.csv", "report.html")]

    def run() -> Summary:
        # every trial with keypoints2d, as the command does; named only when some are left out
        check, _, written = check_session_cameras(session, out, trials=names if failed else None, progress=False,
                                                  **opts)
        outputs.extend(p for p in written.values() if p not in outputs)
        return {"flagged": list(check.flagged), "left_out": sorted(failed), "notes": list(check.notes)}

    calibration = session.require_calibration("the rig check")
    inputs = [calibration] + [t.keypoints2d for t in trials if t.keypoints2d is not None]   # all of them
    return Work(inputs, {"check": opts, "trials": names}, outputs, run)


def available_steps() -> tuple[plan.Step, ...]:
    """The steps of :data:`.plan.STEPS` (each has its command in this installation)."""
    return plan.STEPS


_STEPS: dict[str, Callable[[Spec], Work]] = {
    "detect": _detect, "reconstruct": _reconstruct, "qa": _qa, "check-cameras": _check_cameras, "stats": _stats,
    plan.REPORT: _report}


def qa_options(*, thresholds: "Thresholds | None" = None, resample_markers: bool = False, strip_prefix: bool = True,
               max_lag: int = 10, camera_check: bool = True) -> dict[str, Any]:
    """The ``qa`` options of a batch, as the spec carries them (``camera_check``: ``qa``'s own rig check)."""
    from sportspose.qa.validation.thresholds import Thresholds

    return {"thresholds": asdict(thresholds or Thresholds()), "resample_markers": bool(resample_markers),
            "strip_prefix": bool(strip_prefix), "max_lag": int(max_lag), "camera_check": bool(camera_check)}
