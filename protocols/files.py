"""Atomic output, kept inside its output folder and away from the inputs.

A file is written under a hidden temporary name beside its final one and moved
into place (``os.replace``), so a reader never sees half a file. The temporary
file is locked while it is written; a run killed mid-write (SIGKILL, power
loss) leaves it behind unlocked, and the next write of the same file removes it.

Output paths come partly from names inside input files (trial names, dataset
names); :func:`output_path` joins them under the output folder and refuses any
that would land outside it, and :func:`check_output_dir` refuses an output
folder that is, holds or lies inside a declared input.
"""
import contextlib
import contextvars
import glob
import os
import stat
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from sportspose.protocols.errors import InputError

try:  # POSIX: an advisory lock tells a live writer's temporary file from a dead one's
    import fcntl
except ImportError:  # pragma: no cover - Windows: stale temporary files are left alone
    fcntl = None  # type: ignore[assignment]  # the module or None, tested before each use

# A path as the file functions take it.
StrPath = str | os.PathLike[str]

_TMP_TAG = ".tmp"


def _real(path: StrPath) -> Path:
    """``path`` with every symbolic link and ``..`` resolved (it need not exist)."""
    return Path(os.path.realpath(Path(path).expanduser()))


def _is_within(path: Path, root: Path) -> bool:
    return path == root or root in path.parents


def _real_target(path: StrPath) -> Path:
    """Where a write to ``path`` lands: its folder resolved, and the last component too if it is a link to a folder."""
    path = Path(path)
    real = _real(path.parent) / path.name
    return _real(real) if real.is_dir() else real


def _check_within(path: StrPath, root: StrPath, what: str = "output") -> None:
    real_root = _real(root)
    real = _real_target(path)
    if not _is_within(real, real_root) or real == real_root:
        raise InputError(f"{what} {path} resolves to {real}, outside the output folder {real_root}; "
                         "refusing to write there")


# Folders of the operating system's devices and kernel views: never an output, whatever the name.
_SYSTEM_FOLDERS = tuple(Path(p) for p in ("/dev", "/proc", "/sys"))

# The output folders of the running command (set by the CLI around each command, :func:`output_roots`).
_ROOTS: contextvars.ContextVar[tuple[Path, ...]] = contextvars.ContextVar("sportspose_output_roots", default=())


def _check_not_system(path: StrPath, what: str) -> None:
    real = _real_target(path)
    for folder in _SYSTEM_FOLDERS:
        if _is_within(real, folder):
            raise InputError(f"{what} {path} resolves to {real}, inside {folder} (devices and kernel files); "
                             "outputs go to ordinary folders")


@contextlib.contextmanager
def output_roots(*roots: StrPath) -> Iterator[None]:
    """Within the block, every atomic write must land inside one of ``roots`` once links are resolved.

    The CLI sets a command's ``--out`` (a folder, or the folder of an output
    file) here, so that a link anywhere on an output path (a subfolder of
    ``--out`` that points elsewhere, ``OUT/poses3d`` -> another folder) is
    refused at the write, for every command and every file it writes.
    Nested calls add roots (``sportspose demo``'s temporary session).
    """
    token = _ROOTS.set(_ROOTS.get() + tuple(_real(r) for r in roots))
    try:
        yield
    finally:
        _ROOTS.reset(token)


def check_output_root(path: StrPath) -> None:
    """InputError unless ``path`` lands inside the active :func:`output_roots` (none active: anywhere) and off /dev."""
    _check_not_system(path, "output")
    roots = _ROOTS.get()
    if not roots:
        return
    real = _real_target(path)
    if not any(_is_within(real, r) and real != r for r in roots):
        raise InputError(f"output {path} resolves to {real}, outside the output folder "
                         f"{' / '.join(map(str, roots))} (a link on the way?); refusing to write there")


def output_path(root: StrPath, *parts: str, what: str = "output") -> Path:
    """``root / parts...``, refused (InputError) unless it stays inside ``root`` once links are resolved.

    Parameters
    ----------
    root : path
        The output folder (``--out``).
    *parts : str
        Components, some of them names read from input files.
    """
    path = Path(root).joinpath(*parts)
    _check_within(path, root, what)
    return path


def check_output_dir(out: StrPath, inputs: Iterable[StrPath | None], *, what: str = "--out") -> Path:
    """Refuse an output folder (or file) that is, holds, or lies inside a declared input.

    Parameters
    ----------
    out : path
        The output folder or file.
    inputs : iterable of path
        Every input the command reads: files, and folders (a session folder)
        that must not receive output either.
    """
    _check_not_system(out, what)
    real_out = _real(out)
    for inp in inputs:
        if inp is None:
            continue
        real_in = _real(inp)
        if real_out == real_in:
            raise InputError(f"{what} {out} is the input {inp}; outputs never replace inputs")
        if _is_within(real_in, real_out):
            raise InputError(f"{what} {out} holds the input {inp}; choose an output folder outside the inputs")
        if Path(inp).is_dir() and _is_within(real_out, real_in):
            raise InputError(f"{what} {out} lies inside the input folder {inp}; inputs are never written to, "
                             "choose an output folder outside it")
    return Path(out)


def check_writable_dir(folder: StrPath, *, what: str = "--out") -> Path:
    """Prove that ``folder`` can be written (a probe file made and removed), before any work is done.

    The probe goes into ``folder``, or into its nearest existing parent when it
    does not exist yet, so that nothing is created here: a read-only or
    impossible ``--out`` is refused in a second, not after the work of minutes.
    """
    folder = Path(folder)
    check_output_root(folder / ".probe")
    probe = folder
    while not probe.exists() and probe.parent != probe:
        probe = probe.parent
    if not probe.is_dir():
        raise InputError(f"{what} {folder} is not writable ({probe} is a file, not a folder); nothing was done")
    try:
        fd, name = tempfile.mkstemp(prefix=".sportspose-probe-", dir=probe)
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        raise InputError(f"{what} {folder} is not writable ({exc.strerror}); nothing was done") from None
    return folder


def _check_target(path: StrPath) -> None:
    """Refuse to replace anything but a regular file (a device, a FIFO, a folder, a symbolic link)."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    if stat.S_ISREG(st.st_mode):
        return
    kind = ("a folder" if stat.S_ISDIR(st.st_mode) else "a symbolic link" if stat.S_ISLNK(st.st_mode)
            else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode)
            else "a FIFO" if stat.S_ISFIFO(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode)
            else "not a regular file")
    raise InputError(f"{path} exists and is {kind}; outputs only replace regular files")


def _lock(fd: int) -> bool:
    """Exclusive lock on an open file; True if taken (False if another live process holds it)."""
    if fcntl is None:
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False
    return True


def _remove_stale(path: Path) -> None:
    """Remove temporary files of ``path`` left by a killed writer (unlocked); a live writer's stay."""
    if fcntl is None:
        return
    pattern = f".{glob.escape(path.name)}.*{_TMP_TAG}{glob.escape(path.suffix)}"
    for tmp in path.parent.glob(pattern):
        try:
            if not stat.S_ISREG(os.lstat(tmp).st_mode):
                continue
            fd = os.open(tmp, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
        except OSError:
            continue
        try:
            if _lock(fd):
                tmp.unlink(missing_ok=True)
        finally:
            os.close(fd)


@contextlib.contextmanager
def atomic_path(path: StrPath, *, within: StrPath | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path``.

    A failure leaves any previous ``path`` untouched and removes the temporary
    file. The suffix is kept so that writers that look at it (matplotlib's
    savefig, ezc3d, PIL) behave; writers that would add their own (numpy's
    savez adds ``.npz``) must be given an open file instead.

    Parameters
    ----------
    path : path
    within : path, optional
        The output folder; ``path`` must resolve inside it (:func:`output_path`).

    Raises
    ------
    InputError
        ``path`` exists and is not a regular file (``/dev/null``, a folder, a
        FIFO, a symbolic link), or it lies outside ``within``.
    """
    path = Path(path)
    if within is not None:
        _check_within(path, within)
    check_output_root(path)
    _check_target(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale(path)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f"{_TMP_TAG}{path.suffix}", dir=path.parent)
    tmp = Path(name)
    try:
        _lock(fd)
        # mkstemp makes the file 0600; give it the permissions a plain open() would.
        os.chmod(tmp, 0o666 & ~_umask())
        try:
            yield tmp
        except OSError as exc:
            if exc.filename is None:       # ENOSPC, EDQUOT ... raised by write(): name the file
                raise OSError(exc.errno, exc.strerror, str(path)) from exc
            raise
        strays = list(tmp.parent.glob(glob.escape(tmp.name) + ".*"))
        if strays:  # e.g. numpy's savez given a name without .npz: it writes <name>.npz instead
            for stray in strays:
                stray.unlink(missing_ok=True)
            raise RuntimeError(f"the writer of {path} wrote {strays[0].name} beside its temporary file")
        _check_target(path)
        os.replace(tmp, path)
    finally:
        try:
            tmp.unlink(missing_ok=True)
        finally:
            os.close(fd)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text_atomic(path: StrPath, text: str, *, within: StrPath | None = None) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path, within=within) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_bytes_atomic(path: StrPath, data: bytes, *, within: StrPath | None = None) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path, within=within) as tmp:
        tmp.write_bytes(data)


def check_input_file(path: StrPath, what: str) -> Path:
    """``path`` if it is a regular file (links followed); else InputError saying what it is.

    A FIFO, a device (``/dev/zero``), a socket or a folder given as an input
    file is named as such instead of "not found", and never read (a FIFO
    blocks, ``/dev/zero`` never ends).
    """
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InputError(f"{what} not found: {path}") from None
    except OSError as exc:
        raise InputError(f"{what} {path} cannot be read: {exc.strerror}") from None
    if stat.S_ISREG(st.st_mode):
        return path
    kind = ("a folder" if stat.S_ISDIR(st.st_mode)
            else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode)
            else "a FIFO (named pipe)" if stat.S_ISFIFO(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode)
            else "not a regular file")
    raise InputError(f"{what} {path} is {kind}, not a regular file")


def read_input_bytes(path: StrPath, what: str, *, max_bytes: int) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``; InputError names it otherwise (nothing larger is read)."""
    path = check_input_file(path, what)
    size = path.stat().st_size
    if size > max_bytes:
        raise InputError(f"{path}: {size:,} bytes, more than the {max_bytes:,} a {what} may have")
    with open(path, "rb") as f:
        raw = f.read(max_bytes + 1)
    if len(raw) > max_bytes:
        raise InputError(f"{path}: grew beyond the {max_bytes:,} bytes a {what} may have while it was read")
    return raw


def read_utf8(path: StrPath, what: str, *, max_bytes: int, kind: str) -> str:
    """The text of a UTF-8 file (a BOM is dropped); InputError names it if missing, too big or not UTF-8.

    Parameters
    ----------
    what : str
        What the file is to the user ("session file"), for "not found".
    max_bytes : int
        Larger files are refused before they are read.
    kind : str
        The format ("TOML", "JSON"), for the messages.
    """
    path = check_input_file(path, what)
    size = path.stat().st_size
    if size > max_bytes:
        raise InputError(f"{path}: {size / 1e6:.1f} MB, more than the {max_bytes // 2**20} MiB a {what} may have")
    with open(path, "rb") as f:
        raw = f.read(max_bytes + 1)
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: byte 0x{raw[exc.start]:02x} at offset {exc.start} is not UTF-8 text "
                         f"({kind} files are UTF-8; this is binary or another encoding)") from None
