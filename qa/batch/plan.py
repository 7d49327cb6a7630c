"""The task graph of a batch: which tasks, their keys, files and dependencies.

Per trial: ``detect`` (trials with videos) and ``reconstruct`` (trials with
keypoints2d or videos). Per session: ``qa`` (sessions with markers) and
``check-cameras``, each after that session's trials (check-cameras leaves out
a trial whose detection or reconstruction failed, and says so). Once: ``stats`` after
every reconstruction, and ``report`` (``dataset_table.csv``,
``dataset_report.html``) after everything else.

Output layout under DIR::

    sessions/<session>/keypoints2d/<trial>/keypoints2d.npz   detect
    sessions/<session>/poses3d/<trial>/poses3d.npz           reconstruct
    sessions/<session>/qa/                                   qa (per_activity.csv ... report.html)
    sessions/<session>/camera_check/                         check-cameras
    stats/                                                   stats (kinematics.csv ... PNGs)
    dataset_table.csv, dataset_report.html                   report
    batch_manifest.json, batch_errors.csv                    the runner
"""
from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Final, Literal, TypeAlias, get_args

from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath
from sportspose.protocols.session import Session

if TYPE_CHECKING:
    from sportspose.qa.batch.dataset import BatchDataset

Step: TypeAlias = Literal["detect", "reconstruct", "qa", "check-cameras", "stats"]
TaskStep: TypeAlias = Step | Literal["report"]
STEPS: tuple[Step, ...] = get_args(Step)
REPORT: Final = "report"
SESSIONS = "sessions"


@dataclass(frozen=True)
class Task:
    """One node of the graph; ``deps`` are the keys it waits for."""

    key: str
    step: TaskStep
    session: str | None = None
    trial: str | None = None
    deps: tuple[str, ...] = ()


def session_dir(out: StrPath, session: str) -> Path:
    """``DIR/sessions/<session>``; the files of each step lie below it (the module docstring)."""
    return Path(out) / SESSIONS / session


def keypoints2d_output(out: StrPath, session: str, trial: str) -> Path:
    return session_dir(out, session) / "keypoints2d" / trial / "keypoints2d.npz"


def poses3d_output(out: StrPath, session: str, trial: str) -> Path:
    return session_dir(out, session) / "poses3d" / trial / "poses3d.npz"


def qa_dir(out: StrPath, session: str) -> Path:
    return session_dir(out, session) / "qa"


def camera_check_dir(out: StrPath, session: str) -> Path:
    return session_dir(out, session) / "camera_check"


def stats_dir(out: StrPath) -> Path:
    return Path(out) / "stats"


def parse_steps(text: str, available: Collection[str] = STEPS) -> tuple[Step, ...]:
    """``"detect,reconstruct"`` -> the steps in graph order; InputError names an unknown one."""
    given = [s.strip() for s in str(text).split(",") if s.strip()]
    unknown = [s for s in given if s not in STEPS]
    if unknown or not given:
        raise InputError(f"--steps {text!r}: {'unknown step ' + repr(unknown[0]) if unknown else 'no step'}; "
                         f"expected a comma-separated list of {', '.join(STEPS)}")
    missing = [s for s in given if s not in available]
    if missing:
        raise InputError(f"--steps: step {missing[0]!r} is not available in this installation")
    return tuple(s for s in STEPS if s in given)


def has_markers(session: Session) -> bool:
    """True if a calibration or evaluation trial of ``session`` has markers (qa has something to score)."""
    return any(t.markers is not None and t.kind in ("calibration", "evaluation") for t in session.trials)


def plan_tasks(dataset: "BatchDataset", steps: Collection[str]) -> list[Task]:
    """The tasks of ``steps`` over the loaded sessions of ``dataset``, dependencies before dependents.

    Sessions whose session.toml failed to load get no tasks (the runner records them).
    """
    tasks: list[Task] = []
    recon_keys: list[str] = []
    session_keys: list[str] = []
    for entry in dataset.sessions:
        s = entry.session
        if s is None:
            continue
        trial_keys: list[str] = []
        for t in s.trials:
            deps: tuple[str, ...] = ()
            if "detect" in steps and t.videos is not None:
                key = f"detect/{entry.name}/{t.name}"
                tasks.append(Task(key, "detect", entry.name, t.name))
                trial_keys.append(key)
                deps = (key,)
            if "reconstruct" in steps and (t.keypoints2d is not None or t.videos is not None):
                key = f"reconstruct/{entry.name}/{t.name}"
                tasks.append(Task(key, "reconstruct", entry.name, t.name, deps))
                trial_keys.append(key)
                recon_keys.append(key)
        if "qa" in steps and has_markers(s):
            key = f"qa/{entry.name}"
            tasks.append(Task(key, "qa", entry.name, deps=tuple(trial_keys)))
            session_keys.append(key)
        if "check-cameras" in steps:
            key = f"check-cameras/{entry.name}"
            # after the trials too: a trial whose detection or reconstruction failed is left out of the check
            tasks.append(Task(key, "check-cameras", entry.name, deps=tuple(trial_keys)))
            session_keys.append(key)
    if "stats" in steps and recon_keys:
        tasks.append(Task("stats", "stats", deps=tuple(recon_keys)))
        session_keys.append("stats")
    if "qa" in steps or "check-cameras" in steps:
        tasks.append(Task(REPORT, REPORT, deps=tuple(session_keys)))
    return tasks
