"""``DIR/batch_manifest.json``: what each task of a batch read, how, and what it wrote.

One record per task key (``reconstruct/S01/tennis_01``)::

    {"step": "reconstruct", "session": "S01", "trial": "tennis_01",
     "status": "done" | "failed", "action": "ran" | "skipped", "message": "...",
     "params": {...},                       # everything but files that decides the result
     "inputs": {"dataset:S01/trials/tennis_01/keypoints2d.npz": {"sha256": ..., "size": ..., "mtime_ns": ...}},
     "outputs": {"sessions/S01/poses3d/tennis_01/poses3d.npz": {"sha256": ..., "size": ...}},
     "summary": {...}, "seconds": 1.2}

A task is skipped when its record says ``done``, its parameters are equal,
every input has the same sha256, and every output is still there. A file
whose size and modification time equal the record's is not read again (its
recorded hash is taken), so a rerun over gigabytes of video costs a ``stat``
per file. Output paths are relative to DIR; inputs are named relative to DIR
(``out:``) or to the dataset's folder (``dataset:``) where they lie inside
them (:func:`input_key`), so that the two can move together.

The runner rewrites the file atomically after every finished task, so a run
killed at any moment loses at most the tasks that were running.
"""
import hashlib
import json
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, TypeAlias

from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath, write_text_atomic

# JSON objects as json.loads gives them (their keys are in the module docstring).
Record: TypeAlias = dict[str, Any]
"""One task's record."""
State: TypeAlias = dict[str, Any]
"""One file's ``{"sha256", "size", "mtime_ns"}`` (outputs: no ``mtime_ns``)."""

MANIFEST = "batch_manifest.json"
VERSION = 1
_CHUNK = 1 << 20


def sha256_file(path: StrPath) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(_CHUNK), b""):
            h.update(block)
    return h.hexdigest()


def file_state(path: StrPath, previous: Mapping[str, Any] | None = None) -> State:
    """``{"sha256", "size", "mtime_ns"}`` of a file; the hash of ``previous`` is reused if size and mtime match."""
    st = os.stat(path)
    if previous and previous.get("size") == st.st_size and previous.get("mtime_ns") == st.st_mtime_ns \
            and isinstance(previous.get("sha256"), str):
        return dict(previous)
    return {"sha256": sha256_file(path), "size": st.st_size, "mtime_ns": st.st_mtime_ns}


def input_key(path: StrPath, roots: Mapping[str, StrPath]) -> str:
    """A manifest's name for an input: ``out:<rel>`` under DIR, ``dataset:<rel>`` under the dataset, else absolute.

    Relative names keep the manifest valid when DATASET and DIR are moved or
    copied together (``shutil.copytree`` / ``cp -a`` keep the mtimes too).
    """
    real = Path(path).resolve()
    for label in ("out", "dataset"):
        root = roots.get(label)
        if root is not None and Path(root) in real.parents:
            return f"{label}:{real.relative_to(root).as_posix()}"
    return str(real)


def input_states(paths: Iterable[StrPath], previous: Mapping[str, State | None] | None = None,
                 roots: Mapping[str, StrPath] | None = None) -> dict[str, State | None]:
    """States of the input files, keyed by :func:`input_key` (missing files: ``None``)."""
    previous, roots = previous or {}, roots or {}
    out: dict[str, State | None] = {}
    for p in paths:
        key = input_key(p, roots)
        try:
            out[key] = file_state(p, previous.get(key))
        except FileNotFoundError:
            out[key] = None
    return out


def output_states(out_root: StrPath, paths: Iterable[StrPath]) -> dict[str, State]:
    """``{relative path: {"sha256", "size"}}`` of the outputs written under ``out_root``."""
    root = Path(out_root)
    return {Path(p).relative_to(root).as_posix(): {"sha256": sha256_file(p), "size": os.path.getsize(p)}
            for p in paths}


def up_to_date(record: Record | None, params: Any, inputs: Mapping[str, State | None], out_root: StrPath) -> bool:
    """True if ``record`` (of an earlier run) covers these parameters and inputs and its outputs exist."""
    if not record or record.get("status") != "done" or record.get("params") != params:
        return False
    old = record.get("inputs") or {}
    if set(old) != set(inputs):
        return False
    # a missing input (None) is never up to date
    if any(v is None or old[k] is None or old[k].get("sha256") != v["sha256"] for k, v in inputs.items()):
        return False
    outputs = record.get("outputs") or {}
    return bool(outputs) and all((Path(out_root) / rel).is_file() for rel in outputs)


def load_manifest(out_root: StrPath) -> dict[str, Record]:
    """The records of ``out_root/batch_manifest.json`` by task key ({} if there is none)."""
    path = Path(out_root) / MANIFEST
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not a batch manifest ({exc}); remove it or pass --force") from None
    if not isinstance(data, dict) or data.get("version") != VERSION or not isinstance(data.get("tasks"), dict):
        raise InputError(f"{path}: not a version-{VERSION} batch manifest; remove it or pass --force")
    return {k: v for k, v in data["tasks"].items() if isinstance(k, str) and _well_formed(v)}


def _is_state(value: object, keys: Iterable[str]) -> bool:
    return isinstance(value, dict) and isinstance(value.get("sha256"), str) and all(
        isinstance(value.get(k), int) and not isinstance(value.get(k), bool) for k in keys)


def _inside(rel: str) -> bool:
    parts = Path(rel).parts
    return bool(parts) and not Path(rel).is_absolute() and ".." not in parts


def _well_formed(record: object) -> bool:
    """A record this module could have written; any other (a hand-edited or hostile file) is ignored,
    so that its task runs again: outputs are plain paths inside DIR, states have their types."""
    if not isinstance(record, dict) or record.get("status") not in ("done", "failed"):
        return False
    inputs, outputs = record.get("inputs"), record.get("outputs")
    if not isinstance(record.get("params"), dict) or not isinstance(inputs, dict) or not isinstance(outputs, dict):
        return False
    if not all(v is None or _is_state(v, ("size", "mtime_ns")) for v in inputs.values()):
        return False
    return all(isinstance(k, str) and _inside(k) and _is_state(v, ("size",)) for k, v in outputs.items()) \
        and isinstance(record.get("summary", {}), dict)


def write_manifest(out_root: StrPath, dataset: StrPath, tasks: Mapping[str, Record]) -> None:
    """Write the manifest atomically; ``tasks`` maps key -> record (kept in the given order)."""
    text = json.dumps({"version": VERSION, "dataset": str(dataset), "tasks": tasks}, indent=1, sort_keys=False)
    write_text_atomic(Path(out_root) / MANIFEST, text + "\n", within=out_root)
