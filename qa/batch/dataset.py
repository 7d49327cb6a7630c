"""A dataset for ``sportspose batch``: its sessions, by name.

DATASET is either

- a ``dataset.toml`` (or a folder holding one)::

      name = "SportsPose indoor"        # optional title of the dataset report
      [[session]]
      path = "S01"                      # session folder (or its session.toml), relative to dataset.toml
      name = "S01"                      # optional; default: the session folder's name

- or a folder of session folders: each immediate subfolder with a
  ``session.toml`` is a session named after the subfolder (sorted by name).

Session names name output folders (``DIR/sessions/<name>/``), so they must be
plain names and distinct (also ignoring case, for case-insensitive disks).
A session whose session.toml cannot be read is kept with its error: the batch
records it and runs the others.
"""
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from sportspose.protocols.errors import InputError, check_plain_name, check_text, name_key
from sportspose.protocols.files import StrPath
from sportspose.protocols.session import Session, load_session
from sportspose.protocols.tomlfile import get_key, read_toml

DATASET_FILE = "dataset.toml"


@dataclass(frozen=True)
class DatasetSession:
    """One session of a dataset.

    ``session`` is the loaded :class:`~sportspose.protocols.session.Session`,
    or None with ``error`` saying why its session.toml could not be used.
    """

    name: str
    path: Path
    session: Session | None = None
    error: str | None = None

    @property
    def inputs(self) -> tuple[Path, ...]:
        """The folder and every file the session declares (outputs may not touch them)."""
        if self.session is None:
            return (self.path,)
        return (self.session.root,) + self.session.inputs


@dataclass(frozen=True)
class BatchDataset:
    """The sessions of DATASET, in order; ``source`` is dataset.toml or the folder."""

    source: Path
    title: str
    sessions: tuple[DatasetSession, ...]

    @property
    def inputs(self) -> tuple[Path, ...]:
        """dataset.toml (if one) and every session's inputs."""
        return ((self.source,) if self.source.is_file() else ()) + tuple(
            p for s in self.sessions for p in s.inputs)


def load_batch_dataset(path: StrPath) -> BatchDataset:
    """Find and load the sessions of DATASET (a folder of session folders or a dataset.toml).

    Raises
    ------
    InputError
        DATASET is missing, is itself a session folder, holds no session, or
        two sessions share a name.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"DATASET not found: {path}")
    if path.is_dir() and (path / DATASET_FILE).is_file():
        path = path / DATASET_FILE
    if path.is_file():
        if path.name == "session.toml":
            raise InputError(f"{path} is one session; DATASET is a folder of session folders or a {DATASET_FILE} "
                             "that lists them")
        title, entries = _read_dataset_toml(path)
    else:
        if (path / "session.toml").is_file():
            raise InputError(f"{path} is a session folder (it holds session.toml); DATASET is a folder of session "
                             f"folders or a {DATASET_FILE} that lists them")
        title = path.resolve().name
        entries = [(sub.name, sub) for sub in sorted(path.iterdir()) if (sub / "session.toml").is_file()]
        if not entries:
            seen = sorted(p.name for p in path.iterdir())[:8]
            raise InputError(f"DATASET {path} holds no session: no subfolder has a session.toml "
                             f"(found {', '.join(seen) if seen else 'nothing'}); or give a {DATASET_FILE}")
    _check_names(entries, path)
    return BatchDataset(source=path.resolve() if path.is_file() else path, title=title,
                        sessions=tuple(_load(name, folder) for name, folder in entries))


def _read_dataset_toml(source: Path) -> tuple[str, list[tuple[str, Path]]]:
    data = read_toml(source, "dataset file")
    title = check_text("key 'name'", get_key(data, "name", str, source=source, default=source.parent.resolve().name),
                       source=source, max_length=200)
    raw = get_key(data, "session", list, source=source, default=[])
    if not raw:
        raise InputError(f"{source}: holds no session: add [[session]] tables with path = \"<session folder>\"")
    entries: list[tuple[str, Path]] = []
    for i, item in enumerate(raw):
        where = f"session[{i}]"
        if not isinstance(item, dict):
            raise InputError(f"{source}: '{where}' is not a table")
        rel = check_text(f"key '{where}.path'", get_key(item, "path", str, source=source, where=where),
                         source=source, max_length=4096)
        if not rel.strip():
            raise InputError(f"{source}: key '{where}.path' is an empty path")
        folder = source.parent / rel
        if folder.name == "session.toml":
            folder = folder.parent
        name = get_key(item, "name", str, source=source, where=where, default=folder.resolve().name)
        entries.append((check_plain_name(f"{where}.name", name, source=source), folder))
    return title, entries


def _check_names(entries: Iterable[tuple[str, Path]], source: Path) -> None:
    seen: dict[str, tuple[str, Path]] = {}
    folders: dict[Path, tuple[str, Path]] = {}
    for name, folder in entries:
        check_plain_name("session name", name, source=source)
        real = folder.resolve()
        if real in folders:          # one subject counted twice: n 2, sd 0
            other_name, other = folders[real]
            raise InputError(f"{source}: sessions {other_name!r} ({other}) and {name!r} ({folder}) are the same "
                             f"folder {real}; list each session once")
        folders[real] = (name, folder)
        key = name_key(name)
        if key in seen:
            other_name, other = seen[key]
            raise InputError(f"{source}: two sessions are named {name!r}" +
                             (f" and {other_name!r}" if other_name != name else "") +
                             f" ({other} and {folder}); give each a distinct name (dataset.toml: name = ...)")
        seen[key] = (name, folder)


def _load(name: str, folder: Path) -> DatasetSession:
    try:
        return DatasetSession(name=name, path=Path(folder).resolve(), session=load_session(folder))
    except InputError as exc:
        return DatasetSession(name=name, path=Path(folder).resolve(), error=str(exc))
