"""A synthetic dataset: several subjects recorded with one rig, and the dataset.toml that lists them.

``write_dataset(out, n_subjects=N, seed=s)`` writes ``out/S01`` ... ``out/SNN``,
each a session of :func:`.session_writer.write_session` with

- its own seed (from ``numpy.random.SeedSequence([s, i])``), hence its own body
  (stature around 1750 mm, SD 60 mm, and segment proportions), motions,
  markers and detector errors;
- its own activities: a subset of ``activities`` in their order, of at least
  ``min(2, len(activities))`` of them (every subject does the calibration trials);
- the lab's one rig (seeded by ``s``), as in a real dataset;

and ``out/dataset.toml`` (README: "Datasets") listing them with their names.
"""
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import TypeAlias

import numpy as np

from sportspose.protocols.activities import ACTIVITIES
from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath, write_text_atomic
from sportspose.protocols.tomlfile import toml_string
from sportspose.qa.synth.detector import DetectorErrors
from sportspose.qa.synth.session_writer import write_session

MAX_SUBJECTS = 999

SubjectPlan: TypeAlias = tuple[str, int, tuple[str, ...]]
"""A subject's name, seed and activities."""


def subject_plan(n_subjects: int, *, seed: int = 0, activities: Iterable[str] = ACTIVITIES) -> list[SubjectPlan]:
    """Name, seed and activities of each subject: list of (str, int, tuple of str)."""
    n_subjects = int(n_subjects)
    if not 1 <= n_subjects <= MAX_SUBJECTS:
        raise InputError(f"subjects is {n_subjects} but expected 1 to {MAX_SUBJECTS}")
    acts = tuple(activities)
    if not acts:
        raise InputError("no activities given; a subject needs at least one evaluation activity")
    width = max(2, len(str(n_subjects)))
    plan: list[SubjectPlan] = []
    for i in range(n_subjects):
        ss = np.random.SeedSequence([int(seed), i])
        subject_seed = int(ss.generate_state(1)[0])
        rng = np.random.default_rng(ss)
        k = int(rng.integers(min(2, len(acts)), len(acts) + 1))
        chosen = sorted(rng.choice(len(acts), size=k, replace=False))
        plan.append((f"S{i + 1:0{width}d}", subject_seed, tuple(acts[j] for j in chosen)))
    return plan


def write_dataset(out_dir: StrPath, *, n_subjects: int, seed: int = 0, activities: Iterable[str] = ACTIVITIES,
                  reps: int = 1, n_frames: int | None = None, errors: DetectorErrors = DetectorErrors(),
                  subject_prefix: str | None = None, overwrite: bool = False,
                  progress: Callable[[Sequence[SubjectPlan]], Iterable[SubjectPlan]] | None = None,
                  cameras: int = 7) -> Path:
    """Write ``n_subjects`` synthetic sessions and ``dataset.toml`` into ``out_dir``.

    Parameters
    ----------
    out_dir : path
        Must be empty or absent unless ``overwrite``.
    n_subjects : int
    seed : int
        Seeds the rig and, through :func:`subject_plan`, every subject.
    activities, reps, n_frames, errors, subject_prefix, cameras :
        As :func:`~sportspose.qa.synth.session_writer.write_session` (``cameras``: the one rig's).
    progress : callable, optional
        Wraps the iterable of subjects (e.g. ``tqdm``).

    Returns
    -------
    Path
        ``out_dir/dataset.toml``.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise InputError(f"{out} is not empty; choose an empty folder or pass overwrite=True (--overwrite)")
    plan = subject_plan(n_subjects, seed=seed, activities=activities)
    lines = ["# Synthetic dataset written by `sportspose synth --subjects` (sportspose.qa.synth).",
             f"# seed = {int(seed)}; {len(plan)} subjects recorded with one rig; each session holds its "
             "ground_truth.npz.",
             f"name = {toml_string(f'synthetic lab, seed {int(seed)}')}", ""]
    for name, subject_seed, acts in (progress(plan) if progress else plan):
        write_session(out / name, seed=subject_seed, activities=acts, reps=reps, n_frames=n_frames, errors=errors,
                      subject_prefix=subject_prefix, overwrite=overwrite, subject_name=name, rig_seed=seed,
                      cameras=cameras)
        lines += ["[[session]]", f"name = {toml_string(name)}", f"path = {toml_string(name)}",
                  f"# subject seed {subject_seed}; activities {', '.join(acts)}", ""]
    path = out / "dataset.toml"
    write_text_atomic(path, "\n".join(lines))
    return path
