"""The project's one way of writing a file: atomically, readable by all, for bytes, text, JSON, Parquet and
figures, and a folder of files at once; setting a file aside; and reading the JSON files users edit with
errors that name the file (``tests/test_file_writes.py`` holds every other module of the project to these).

A write goes to a temporary file in the target's folder (created if needed), is flushed and fsynced, gets
mode 0644, and replaces the target with ``os.replace``: a reader sees the old file or the new one, never
half of one. The foundation layer: nothing of the project is imported here (``docs/architecture.md``,
"Layers").
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.figure import Figure

FILE_MODE = 0o644
"""Mode of every written file (``mkstemp``'s 0600 would hide results from the rest of a team)."""
FIGURE_DPI = 120
PNG_COMPRESS_LEVEL = 1
"""zlib level of the PNG figures: 1 encodes a report figure in about 60 % of the default level 6's time for
files about 10 % larger (the figures are flat colours and lines, which compress well at any level)."""


def write_atomic(path: Path | str, write: Callable[[IO[bytes]], object]) -> Path:
    """Write ``path`` through ``write(binary file)``, atomically (see the module docstring); returns ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            os.fchmod(fh.fileno(), FILE_MODE)
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_bytes_atomic(path: Path | str, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    return write_atomic(path, lambda fh: fh.write(data))


def write_text_atomic(path: Path | str, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: Path | str, data: Any, *, indent: int = 2) -> Path:
    """Write ``data`` as indented JSON to ``path`` atomically."""
    return write_text_atomic(path, json.dumps(data, indent=indent))


def write_folder_atomic(folder: Path | str, files: Iterable[tuple[str, bytes]]) -> Path:
    """The folder ``folder`` holding ``files`` (plain names with their bytes), published at once: the files
    are written (as :func:`write_bytes_atomic` writes them) into a temporary folder beside it, which then
    takes its name with ``os.replace``, so a reader sees every file or no folder. A folder already there
    with every file at its size is kept (another process got there first); an incomplete one (left by a
    crash) is replaced. Returns ``folder``."""
    folder, files = Path(folder), tuple(files)

    def complete() -> bool:
        return folder.is_dir() and all((folder / n).is_file() and (folder / n).stat().st_size == len(d)
                                       for n, d in files)

    if complete():
        return folder
    folder.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
    try:
        for name, data in files:
            write_bytes_atomic(staging / name, data)
        try:
            os.replace(staging, folder)
        except OSError:  # a non-empty folder of that name is there: keep it if it is whole
            if not complete():
                shutil.rmtree(folder, ignore_errors=True)
                os.replace(staging, folder)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return folder


def set_aside(path: Path | str, suffix: str) -> Path:
    """Rename the file ``path`` to ``path`` + ``suffix`` (e.g. ``.corrupt``: an unreadable result kept for a
    look, out of the way of the one that replaces it), replacing an older one of that name; returns the new
    path."""
    path = Path(path)
    aside = path.with_name(path.name + suffix)
    os.replace(path, aside)
    return aside


def write_parquet_atomic(path: Path | str, df: pd.DataFrame) -> Path:
    """Write ``df`` (without its index) as Parquet to ``path`` atomically."""
    return write_atomic(path, lambda fh: df.to_parquet(fh, index=False))


def save_figure(fig: Figure, path: Path | str) -> Path:
    """Save a Matplotlib figure as PNG (120 dpi, :data:`PNG_COMPRESS_LEVEL`) to ``path`` atomically."""
    return write_atomic(path, lambda fh: fig.savefig(fh, format="png", dpi=FIGURE_DPI,
                                                     pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL}))


def read_json(path: Path | str, what: str) -> Any:
    """The JSON content of ``path``; ``what`` names the file's role in the errors (e.g. "policy file")."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{what} {path} is a folder, not a file")
    if not path.is_file():
        raise FileNotFoundError(f"{what} {path} does not exist")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{what} {path} is not valid JSON: {exc}") from exc


def ensure_folder(path: Path | str, what: str = "output folder") -> Path:
    """Create the folder ``path`` (and its parents) if needed and check it can be written, before any
    work is done for it: a :class:`ValueError` naming it and the cause otherwise (it exists as a file,
    a parent is a file, no permission, a read-only file system)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{what} {path} exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"cannot create {what} {path}: {exc.strerror or exc}") from exc
    try:  # os.access says yes to root even on a read-only mount: try it
        fd, probe = tempfile.mkstemp(prefix=".write-test.", dir=path)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"cannot write into {what} {path}: {exc.strerror or exc}") from exc
    return path


OWNER_FILE = ".kneecosim-owner"
"""In a temporary folder of the project: the id (and start time) of the process that made it, so that
a later process can remove the folder once its maker is gone (killed with -9, nothing cleaned up)."""


def _process_start(pid: int) -> str:
    """The start time of process ``pid`` (clock ticks since boot, from ``/proc``; "" where unknown)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat[stat.rindex(")") + 2:].split()[19]
    except (OSError, ValueError, IndexError):
        return ""


def mark_owned(folder: Path | str) -> None:
    """Record in ``folder`` that this process made it (see :data:`OWNER_FILE`)."""
    pid = os.getpid()
    (Path(folder) / OWNER_FILE).write_text(f"{pid} {_process_start(pid)}\n")


def _owner_alive(folder: Path) -> bool:
    try:
        pid_text, _, start = (folder / OWNER_FILE).read_text().strip().partition(" ")
        pid = int(pid_text)
    except (OSError, ValueError):
        return True  # no owner recorded (or unreadable): not ours to judge
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return not start or _process_start(pid) in ("", start)  # a reused pid is another process


def remove_stale_folders(parent: Path | str, prefix: str) -> list[Path]:
    """Remove the folders ``parent/prefix*`` marked by :func:`mark_owned` whose process has ended; the
    folders removed."""
    import shutil

    removed = []
    try:
        candidates = [p for p in Path(parent).glob(f"{prefix}*") if p.is_dir()]
    except OSError:
        return removed
    for folder in candidates:
        if (folder / OWNER_FILE).is_file() and not _owner_alive(folder):
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
    return removed


LOCK_FILE = ".kneecosim.lock"
"""In a folder one process writes at a time (a batch folder): the lock file (:func:`locked_folder`)."""
EXIT_BUSY = 75
"""Exit code of a command refused because another process holds its folder's lock (sysexits' EX_TEMPFAIL:
try again later, or pass ``--wait``)."""


class FolderBusy(RuntimeError):
    """Another process holds the folder's lock (:func:`locked_folder`); ``pid`` is its process id if known."""

    def __init__(self, message: str, pid: int | None) -> None:
        super().__init__(message)
        self.pid = pid


def _lock_holder(path: Path) -> int | None:
    try:
        return int(path.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


@contextlib.contextmanager
def locked_folder(folder: Path | str, what: str = "folder", *, wait: bool = False,
                  on_wait: Callable[[int | None], None] | None = None) -> Iterator[Path]:
    """Hold ``folder``'s lock (an exclusive ``flock`` on :data:`LOCK_FILE` in it, created with the folder if
    needed) within the block: one writer at a time. The kernel releases it when the holder ends however it
    ends, so a lock left by a killed process is no lock. Held by another process: a :class:`FolderBusy`
    naming the folder and that process, or (``wait``) block until it is released (``on_wait(pid)`` first).

    A folder this call created is removed again if the block raises before anything but the lock file is in
    it (a refused start leaves nothing behind)."""
    import fcntl

    folder = Path(folder)
    created = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_FILE
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, FILE_MODE)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                pid = _lock_holder(path)
                if not wait:
                    holder = f"process {pid}" if pid is not None else "another process"
                    raise FolderBusy(f"{what} {folder} is in use by {holder} (one writer at a time): wait for it "
                                     "to end, pass --wait, or use another folder", pid) from None
                if on_wait is not None:
                    on_wait(pid)
                    on_wait = None
                fcntl.flock(fd, fcntl.LOCK_EX)
            # The holder before may have removed the file (below) after this process opened it: a lock on a
            # removed file locks nothing, so take the one now at the path.
            try:
                same = os.stat(path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
        except BaseException:
            os.close(fd)
            raise
        if same:
            break
        os.close(fd)
        folder.mkdir(parents=True, exist_ok=True)
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        try:
            yield folder
        except BaseException:
            if created and [p.name for p in folder.iterdir()] == [LOCK_FILE]:
                path.unlink(missing_ok=True)  # under the lock: see the inode check above
                with contextlib.suppress(OSError):
                    folder.rmdir()
            raise
    finally:
        os.close(fd)
