"""Drive a batch on a ``distributed`` cluster: submit, collect, record, resume.

The client walks the graph of :mod:`.plan`: a task is submitted to Dask as
soon as the tasks it depends on have finished, with their outputs' paths in
its spec, so a failed trial never takes its session's qa or the dataset's
statistics down with it: they run on what there is, or are recorded as not
run, with the reason. Each finished task's record goes into
``DIR/batch_manifest.json`` at once (atomically), so a run killed at any
point loses at most the tasks that were running; the next run skips what is
recorded as done and redoes the rest.

Faults: a task whose input is bad is recorded as failed (no retry); a task
that raises anything else is retried ``RETRIES`` times (``retries=`` on
submit); a task whose worker process dies (killed, out of memory, a crash in
native code) is rescheduled by the scheduler on another worker up to
``ALLOWED_WORKER_DEATHS`` times (``distributed.scheduler.allowed-failures``,
set on the LocalCluster; a running cluster uses its own setting) and then
recorded as failed. ``DIR/batch_errors.csv`` lists every failure of the run,
one line each: ``session, trial, step, message``.
"""
import contextlib
import importlib.util
import logging
import uuid
import warnings
from collections.abc import Callable, Collection, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sportspose.protocols.csvfile import write_csv
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath, check_output_dir, output_path
from sportspose.qa.batch import plan
from sportspose.qa.batch.dataset import BatchDataset, load_batch_dataset
from sportspose.qa.batch.manifest import MANIFEST, Record, load_manifest, write_manifest
from sportspose.qa.batch.tasks import Spec, available_steps, execute, one_line, qa_options

if TYPE_CHECKING:
    from dask.typing import Key
    from distributed import Client, Future, as_completed
    from tqdm import tqdm

    from sportspose.pipeline.reconstruction.reconstruct import ReconstructionParams

ERRORS = "batch_errors.csv"
ERROR_COLUMNS = ("session", "trial", "step", "message")
RETRIES = 1
ALLOWED_WORKER_DEATHS = 3
SCHEDULER_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class BatchOptions:
    """The settings of each step (defaults: the commands' own)."""

    model: str | None = None
    max_frames: int | None = None
    reconstruction: "ReconstructionParams | None" = None
    qa: dict[str, Any] = field(default_factory=qa_options)
    stats: dict[str, Any] = field(default_factory=dict)
    check_cameras: dict[str, Any] = field(default_factory=dict)

    def per_step(self, steps: Collection[str] = ()) -> dict[str, dict[str, Any]]:
        """Options per step; with a check-cameras step, qa leaves the rig check to it (run once per session)."""
        from dataclasses import asdict

        from sportspose.pipeline.reconstruction.reconstruct import ReconstructionParams
        from sportspose.qa.stats.compute import DEFAULT_N_POSES
        from sportspose.qa.stats.local_movement import DEFAULT_N_SIDES
        from sportspose.qa.stats.speed import DEFAULT_CUTOFF_HZ

        stats: dict[str, Any] = {"n_poses": DEFAULT_N_POSES, "seed": 0, "subsample": True, "n_sides": DEFAULT_N_SIDES,
                 "cutoff_hz": DEFAULT_CUTOFF_HZ}
        stats.update(self.stats)
        check: dict[str, Any] = {"min_confidence": None, "ablation": True}
        check.update(self.check_cameras)
        qa = dict(self.qa, camera_check=False) if "check-cameras" in steps else dict(self.qa)
        return {"detect": {"model": str(Path(self.model).resolve()) if self.model else None,
                           "max_frames": self.max_frames},
                "reconstruct": asdict(self.reconstruction or ReconstructionParams()),
                "qa": qa, "check-cameras": check, "stats": stats}


@dataclass
class BatchResult:
    """What a run did: every task's record (this run's), counts and failures."""

    out: Path
    records: dict[str, Record]
    failures: list[tuple[str, str, str, str]]
    """``(session, trial, step, message)``, the rows of batch_errors.csv."""
    counts: dict[str, int]

    @property
    def exit_code(self) -> int:
        """1 if anything failed, else 0."""
        return 1 if self.failures else 0


def run_batch(dataset: StrPath, out: StrPath, *, steps: Iterable[plan.Step] | None = None, workers: int | None = None,
              scheduler: str | None = None, client: "Client | None" = None, force: bool = False,
              options: BatchOptions | None = None, progress: bool = True,
              echo: Callable[[str], object] = print) -> BatchResult:
    """Run ``steps`` over every session of ``dataset`` on Dask; write DIR's files.

    Parameters
    ----------
    dataset : path
        A folder of session folders, or a dataset.toml (:mod:`.dataset`).
    out : path
        DIR; may not be, hold or lie inside a session (or any file it declares).
    steps : sequence of str, optional
        Among :data:`.plan.STEPS`; default every step this installation has.
    workers : int, optional
        Worker processes of the LocalCluster (default: one per CPU).
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``) instead of a LocalCluster.
    client : distributed.Client, optional
        A connected client to use as it is (tests, notebooks).
    force : bool
        Redo every task, whatever the manifest says.
    options : BatchOptions, optional
    echo : callable
        Prints the dashboard address and the closing summary lines.

    Returns
    -------
    BatchResult
    """
    ds = load_batch_dataset(dataset)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} exists and is not a folder")
    options = options or BatchOptions()
    if options.model is not None and not Path(options.model).is_file():
        raise InputError(f"--model {options.model}: file not found")
    check_output_dir(out, ds.inputs + ((Path(options.model),) if options.model else ()))
    for s in ds.sessions:          # DIR/sessions/<name>: a link there leading elsewhere is refused up front
        output_path(out, *plan.session_dir(out, s.name).relative_to(out).parts, "x", what="session output folder")
    chosen = tuple(steps) if steps is not None else available_steps()
    tasks = plan.plan_tasks(ds, chosen)
    try:
        manifest = load_manifest(out)
    except InputError:
        if not force:
            raise
        manifest = {}                              # --force: an unreadable manifest is replaced
    out.mkdir(parents=True, exist_ok=True)
    out = out.resolve()
    driver = _Driver(ds, out, tasks, manifest, options, steps=chosen, force=force)
    with _connect(client, scheduler, workers, echo) as dask_client:
        driver.run(dask_client, progress=progress)
    result = BatchResult(out, driver.records, driver.failures, driver.counts)
    c = result.counts
    echo(f"batch: {len(tasks)} tasks: {c['ran']} ran, {c['skipped']} skipped, {c['failed']} failed; "
         f"{out / MANIFEST}")
    if result.failures:
        echo(f"batch: {len(result.failures)} failures, one line each in {out / ERRORS}")
    report = out / "dataset_report.html"
    if plan.REPORT in driver.records and driver.records[plan.REPORT]["status"] == "done":
        echo(f"report: {report}")
    return result


@contextlib.contextmanager
def _connect(client: "Client | None", scheduler: str | None, workers: int | None,
             echo: Callable[[str], object]) -> Iterator["Client"]:
    if client is not None:
        yield client
        return
    import dask
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            remote = Client(scheduler, timeout=SCHEDULER_TIMEOUT_S)
        except (OSError, ValueError, TypeError) as exc:
            raise InputError(f"--scheduler {scheduler}: no Dask scheduler answered within {SCHEDULER_TIMEOUT_S:g} s "
                             f"({one_line(exc)}); start one (`dask scheduler`, workers with `dask worker "
                             f"{scheduler}`) or leave --scheduler out to run on this machine") from None
        try:
            echo(f"Dask scheduler {scheduler}, {len(remote.scheduler_info().get('workers', {}))} workers; "
                 f"dashboard {remote.dashboard_link}")
            yield remote
        finally:
            remote.close()
        return
    has_bokeh = importlib.util.find_spec("bokeh") is not None
    with dask.config.set({"distributed.scheduler.allowed-failures": ALLOWED_WORKER_DEATHS}), \
            warnings.catch_warnings():
        # 8787 taken (another cluster): distributed serves the dashboard on a free port and says so
        warnings.filterwarnings("ignore", message="Port 8787 is already in use")
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=":8787" if has_bokeh else None, silence_logs=logging.ERROR)
    try:
        local = Client(cluster)
        try:
            n = len(cluster.workers)
            if has_bokeh:
                echo(f"Dask LocalCluster of {n} worker processes; dashboard {cluster.dashboard_link}")
            else:
                echo(f"Dask LocalCluster of {n} worker processes; dashboard off (bokeh is not installed: "
                     "pip install 'bokeh>=3.1')")
            yield local
        finally:
            local.close()
    finally:
        cluster.close()


class _Driver:
    """The client's walk over the graph: readiness, specs, records, the manifest and the error list."""

    _bar: "tqdm"

    def __init__(self, ds: BatchDataset, out: Path, tasks: list[plan.Task], manifest: Mapping[str, Record],
                 options: BatchOptions, *, steps: Collection[str], force: bool) -> None:
        self.ds, self.out, self.tasks, self.force = ds, out, tasks, force
        self.by_key = {t.key: t for t in tasks}
        self.entries = {e.name: e for e in ds.sessions}
        self.manifest = dict(manifest)       # every record, this run's replacing the last run's
        self.previous = manifest
        self.options = options.per_step(steps)
        self.records: dict[str, Record] = {}                     # this run's
        self.failures: list[tuple[str, str, str, str]] = []
        self.counts = {"ran": 0, "skipped": 0, "failed": 0}
        self.token = uuid.uuid4().hex[:8]
        root = ds.source.parent if ds.source.is_file() else ds.source
        self.roots = {"out": str(out), "dataset": str(Path(root).resolve())}
        for e in ds.sessions:
            if e.session is None:
                self.failures.append((e.name, "", "session", e.error or ""))
                self.counts["failed"] += 1

    # ------------------------------------------------------------ the walk
    def run(self, client: "Client", *, progress: bool) -> None:
        from distributed import as_completed
        from tqdm import tqdm

        bar = tqdm(total=len(self.tasks), desc="batch", unit="task", disable=not progress or None)
        self._bar = bar
        self._postfix()
        waiting = list(self.tasks)
        futures: dict[Key, plan.Task] = {}
        ac = as_completed()
        try:
            waiting = self._submit_ready(client, waiting, futures, ac)
            self._save()
            for fut in ac:
                task = futures.pop(fut.key)
                self._finish(task, self._collect(task, fut))
                waiting = self._submit_ready(client, waiting, futures, ac)
            if waiting:  # cannot happen with a graph in dependency order; say so rather than hang
                raise RuntimeError(f"tasks left waiting: {', '.join(t.key for t in waiting)}")
        finally:
            bar.close()
            for fut in futures:
                with contextlib.suppress(Exception):
                    client.cancel(fut)
            self._save()

    def _submit_ready(self, client: "Client", waiting: list[plan.Task], futures: dict["Key", plan.Task],
                      ac: "as_completed") -> list[plan.Task]:
        still: list[plan.Task] = []
        for task in waiting:
            if not all(d in self.records for d in task.deps):
                still.append(task)
                continue
            spec_or_record = self._spec(task)
            if "status" in spec_or_record:                 # not run: an earlier step failed
                self._finish(task, spec_or_record)
                continue
            fut = client.submit(execute, spec_or_record, key=f"{task.key}#{self.token}", retries=RETRIES,
                                pure=False, priority=self._priority(task))
            futures[fut.key] = task
            ac.add(fut)
        if len(still) < len(waiting) and still:
            return self._submit_ready(client, still, futures, ac)   # tasks finished without a worker
        return still

    def _priority(self, task: plan.Task) -> int:
        """Dask priority (higher first): a session's or the dataset's task as soon as it is ready (the
        others wait for it), then the trials largest input first, so a long trial does not start last
        and leave the other workers idle at the end."""
        if task.trial is None:
            return 1 << 62
        entry = self.entries.get(task.session or "")
        trial = None if entry is None or entry.session is None else entry.session.trial(task.trial)
        path = None if trial is None else (trial.keypoints2d if task.step == "reconstruct" and trial.keypoints2d
                                           else trial.videos)
        try:
            if path is None:
                return 0
            return sum(f.stat().st_size for f in path.iterdir()) if path.is_dir() else path.stat().st_size
        except OSError:
            return 0            # the task itself reports the unreadable input

    def _collect(self, task: plan.Task, fut: "Future[Record]") -> Record:
        if fut.status == "finished":
            return fut.result()
        exc = fut.exception()
        if type(exc).__name__ == "KilledWorker":
            msg = (f"the worker running it died {ALLOWED_WORKER_DEATHS + 1} times (killed, out of memory, or a "
                   "crash in native code); it was rescheduled each time")
        else:
            msg = f"{type(exc).__name__}: {one_line(exc)} (after {RETRIES + 1} attempts)"
        return self._not_run(task, msg, action="ran")

    def _finish(self, task: plan.Task, record: Record) -> None:
        self.records[task.key] = record
        self.manifest[task.key] = record
        if record["status"] == "failed":
            self.counts["failed"] += 1
            self.failures.append((task.session or "", task.trial or "", task.step, record["message"]))
        else:
            self.counts["skipped" if record["action"] == "skipped" else "ran"] += 1
        self._save()
        self._bar.update(1)
        self._postfix()

    def _postfix(self) -> None:
        c = self.counts
        self._bar.set_postfix_str(f"done={c['ran']} skipped={c['skipped']} failed={c['failed']}", refresh=False)

    def _save(self) -> None:
        write_manifest(self.out, self.ds.source, self.manifest)
        write_csv(self.out / ERRORS, ERROR_COLUMNS, self.failures, within=self.out)

    # ------------------------------------------------------------ specs
    @staticmethod
    def _not_run(task: plan.Task, message: str, *, action: str = "not-run") -> Record:
        return {"step": task.step, "session": task.session, "trial": task.trial, "status": "failed",
                "action": action, "message": message, "params": {}, "inputs": {}, "outputs": {}, "summary": {}}

    def _outputs(self, key: str) -> list[str] | None:
        rec = self.records.get(key)
        if rec is None or rec["status"] != "done":
            return None
        return [str(self.out / rel) for rel in rec["outputs"]]

    def _failed_trials(self, session: str | None) -> list[str]:
        return sorted({r["trial"] for k, r in self.records.items()
                       if r["session"] == session and r["trial"] and r["status"] == "failed"})

    def _spec(self, task: plan.Task) -> Spec | Record:
        # Tasks of a session are planned only for sessions that loaded (plan_tasks).
        entry = self.entries.get(task.session) if task.session is not None else None
        session = entry.session if entry is not None else None
        files: dict[str, Any] = {}
        spec: Spec = {"key": task.key, "step": task.step, "session": task.session, "trial": task.trial,
                      "session_path": str(session.source) if session is not None else None, "out": str(self.out),
                      "options": self.options, "force": self.force, "roots": self.roots,
                      "previous": None if self.force else self.previous.get(task.key), "files": files}
        if task.step == "reconstruct" and task.deps:
            outs = self._outputs(task.deps[0])
            if outs is None:
                return self._not_run(task, f"not run: detect of {task.trial} failed")
            files["keypoints2d"] = outs[0]
        elif task.step == "qa":
            assert session is not None
            needed = {t.name for t in session.trials
                      if t.markers is not None and t.kind in ("calibration", "evaluation")}
            failed = sorted(needed & set(self._failed_trials(task.session)))
            if failed:
                return self._not_run(task, f"not run: the earlier steps of trial(s) {', '.join(failed)} failed")
            files["poses3d"] = {self.by_key[d].trial: outs[0] for d in task.deps
                                if d.startswith("reconstruct/") and (outs := self._outputs(d))}
        elif task.step == "check-cameras":
            files["keypoints2d"] = {self.by_key[d].trial: outs[0] for d in task.deps
                                    if d.startswith("detect/") and (outs := self._outputs(d))}
            files["failed"] = self._failed_trials(task.session)
        elif task.step == "stats":
            datasets: dict[str | None, list[list[str | None]]] = {}
            failed = []
            for d in task.deps:
                t = self.by_key[d]
                outs = self._outputs(d)
                if outs:
                    datasets.setdefault(t.session, []).append([t.trial, outs[0]])
                else:
                    failed.append(f"{t.session}/{t.trial}")
            spec["files"] = {"datasets": [[s, trials] for s, trials in datasets.items()], "failed": failed}
        elif task.step == plan.REPORT:
            spec["files"] = self._report_files()
        return spec

    def _report_files(self) -> dict[str, Any]:
        sessions: list[dict[str, Any]] = []
        for e in self.ds.sessions:
            failures = [[step, trial, msg] for s, trial, step, msg in self.failures if s == e.name]
            item: dict[str, Any] = {"name": e.name, "subject": e.session.subject if e.session else "",
                                    "failures": failures, "qa_dir": plan.qa_dir(".", e.name).as_posix(),
                                    "camera_check_dir": plan.camera_check_dir(".", e.name).as_posix()}
            for step, label in (("qa", "qa"), ("check-cameras", "camera_check")):
                rec = self.records.get(f"{step}/{e.name}")
                item[label] = "none" if rec is None else rec["status"]
                if step == "qa" and rec is not None:
                    item["summary"] = rec.get("summary", {})
            if item["camera_check"] == "none" and item["qa"] == "done" \
                    and (self.out / item["qa_dir"] / "camera_check.csv").is_file():
                item["camera_check"], item["camera_check_dir"] = "done", item["qa_dir"]   # qa's own rig check
            sessions.append(item)
        stats = self.records.get("stats")
        return {"title": self.ds.title, "sessions": sessions,
                "stats": "stats" if stats is not None and stats["status"] == "done" else None}
