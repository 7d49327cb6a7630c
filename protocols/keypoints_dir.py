"""Reading ``sportspose detect``'s output in place of a session's keypoints2d (``--keypoints DIR``).

Detection writes ``DIR/<trial>/keypoints2d.npz`` and leaves the session folder
as it is (FORMATS.md "Detection outputs"); the commands that read 2D keypoints
take that folder with ``--keypoints DIR`` so that no session.toml needs editing.
"""
from pathlib import Path

from sportspose.protocols.errors import InputError
from sportspose.protocols.files import StrPath
from sportspose.protocols.session import Session

KEYPOINTS_FILE = "keypoints2d.npz"


def with_keypoints_dir(session: Session, directory: StrPath) -> tuple[Session, list[str]]:
    """The session with each trial's keypoints2d read from ``directory/<trial>/keypoints2d.npz``.

    Parameters
    ----------
    session : Session
        The loaded session; its folder and session.toml are not touched.
    directory : path
        A folder in detect's output layout.

    Returns
    -------
    session : Session
        A copy whose trials found in ``directory`` read their keypoints2d
        from it; the other trials keep the session's own keypoints2d (if any).
    notes : list of str
        One line per trial not found in ``directory``, saying what it reads
        instead (the session's keypoints2d, or none: left out).

    Raises
    ------
    InputError
        ``directory`` is not a folder, or holds no ``<trial>/keypoints2d.npz``
        for any trial of the session (naming the layout expected).
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise InputError(f"--keypoints {directory}: not a folder (expected the --out of 'sportspose detect', "
                         f"holding <trial>/{KEYPOINTS_FILE})")
    found: dict[str, Path] = {}
    notes: list[str] = []
    for t in session.trials:
        path = directory / t.name / KEYPOINTS_FILE
        if path.is_file():
            found[t.name] = path.resolve()
        elif t.keypoints2d is not None:
            notes.append(f"{t.name}: no {path}; the session's keypoints2d ({t.keypoints2d}) is read")
        elif t.poses3d is None:
            notes.append(f"{t.name}: no {path} and no keypoints2d in the session; left out")
    if not found:
        names = ", ".join(t.name for t in session.trials)
        raise InputError(f"--keypoints {directory}: holds no <trial>/{KEYPOINTS_FILE} for any trial of "
                         f"{session.source} (trials: {names})")
    return session.with_trial_files(keypoints2d=found), notes
