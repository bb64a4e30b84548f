"""The extraction cache of FMU files: each FMU file checked (FMI 2.0 co-simulation, a binary for this platform)
and extracted to a temporary folder (``kneecosim-<stem>-*``) shared by the holders of the same unchanged file in
this process; the last one's :func:`release_fmu` removes it. A batch's worker keeps its run's FMUs extracted
between jobs (:func:`keep_extracted`).

A process killed with -9 cleans nothing: each folder names its process (:func:`kneecosim.files.mark_owned`), and
the next process to extract an FMU removes the folders of processes that have ended. The component that holds an
extraction while it is open: :class:`kneecosim.cosim.fmu_component.FMUComponent`.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
import threading
import zipfile
from dataclasses import dataclass
from pathlib import Path

from fmpy.model_description import ModelDescription, read_model_description

from kneecosim.files import mark_owned, remove_stale_folders
from kneecosim.fmus.locations import PLATFORM, binary_entry


@dataclass
class Extraction:
    """One extraction folder of an FMU file and the components using it (counted under the lock)."""

    key: tuple[str, int, int, int]
    directory: Path
    model_description: ModelDescription
    pid: int
    users: int = 0


# Reentrant, and releases made inside the section are deferred: a component's release runs from a weakref finalizer,
# which the garbage collector may run on this very thread while acquire_fmu holds the lock (an allocation there can
# collect a dropped component). A plain lock deadlocks that thread; a release applied at once could free the folder
# acquire_fmu has just found.
_unpack_lock = threading.RLock()
_in_section = threading.local()
_deferred: list[Extraction] = []
_unpacked: dict[tuple[str, int, int, int], Extraction] = {}
_descriptions: dict[tuple[str, int, int], ModelDescription] = {}
"""Checked model descriptions by (path, size, mtime): a file re-extracted later is not re-checked."""


def _remove_folder(u: Extraction) -> None:
    # a forked child inherits the registry but must not delete its parent's folders
    if os.getpid() == u.pid:
        shutil.rmtree(u.directory, ignore_errors=True)


def _cleanup_unpacked() -> None:
    """At interpreter exit: remove every folder this process extracted and still holds."""
    with _unpack_lock:
        for u in _unpacked.values():
            _remove_folder(u)
        _unpacked.clear()


atexit.register(_cleanup_unpacked)


EXTRACTION_PREFIX = "kneecosim-"
_swept: set[int] = set()


def _sweep_stale_once() -> None:
    """Once per process, before its first extraction: remove the extraction folders (and batch snapshots)
    of processes that ended without cleaning up (killed with -9), told by their owner file."""
    if os.getpid() in _swept:
        return
    _swept.add(os.getpid())
    remove_stale_folders(tempfile.gettempdir(), EXTRACTION_PREFIX)


def acquire_fmu(path: str | os.PathLike[str]) -> Extraction:
    """Check ``path`` is an FMI 2.0 co-simulation FMU with a linux64 binary and hold an extraction of it.

    The extraction folder is shared by every holder of the same unchanged file in this process
    (keyed by path, size, modification time and process id), must not be modified, and is removed by
    :func:`release_fmu` when its last holder lets go. Raises :class:`FileNotFoundError` or
    :class:`ValueError` naming the file and what is wrong (then nothing is held or left on disk).
    """
    p = Path(path).expanduser().resolve()
    if not p.exists():
        raise FileNotFoundError(f"FMU file {str(p)!r} does not exist")
    if not p.is_file():
        raise ValueError(f"FMU {str(p)!r} is not a file")
    st = p.stat()
    file_key = (str(p), st.st_size, st.st_mtime_ns)
    key = (*file_key, os.getpid())
    with _unpack_lock:
        _in_section.active = True
        try:
            return _acquire_locked(p, key, file_key)
        finally:
            _in_section.active = False
            pending = _deferred[:]
            _deferred.clear()
            for u in pending:
                release_fmu(u)


def _acquire_locked(p: Path, key: tuple[str, int, int, int], file_key: tuple[str, int, int]) -> Extraction:
    hit = _unpacked.get(key)
    if hit is not None and hit.directory.is_dir():
        hit.users += 1
        return hit
    md = _descriptions.get(file_key)
    if md is None:
        md = _check_fmu_archive(p)
    _sweep_stale_once()
    directory = Path(tempfile.mkdtemp(prefix=f"{EXTRACTION_PREFIX}{p.stem}-"))
    try:
        mark_owned(directory)
        with zipfile.ZipFile(p) as zf:
            zf.extractall(directory)
    except BaseException:
        shutil.rmtree(directory, ignore_errors=True)
        raise
    _descriptions[file_key] = md
    u = Extraction(key, directory, md, os.getpid(), users=1)
    _unpacked[key] = u
    return u


def release_fmu(u: Extraction) -> None:
    """Let go of an extraction held by :func:`acquire_fmu` (once per acquisition): the last holder
    removes the folder. Called inside :func:`acquire_fmu`'s section on the same thread (a finalizer the garbage
    collector runs there), it is applied when that section ends."""
    with _unpack_lock:
        if getattr(_in_section, "active", False):
            _deferred.append(u)
            return
        u.users -= 1
        if u.users > 0:
            return
        if _unpacked.get(u.key) is u:
            del _unpacked[u.key]
    _remove_folder(u)


_kept_lock = threading.Lock()
_kept: dict[str, list[Extraction]] = {}


def keep_extracted(fmu_dir: str | os.PathLike[str]) -> None:
    """Hold an extraction of every FMU file in ``fmu_dir`` until :func:`let_go_kept` (or this process's exit): a
    worker that runs job after job on the same FMUs extracts each once, not once per job (about a twentieth of a
    tuning trial's time went to extracting its two FMUs and removing them again). Only the folder given last is
    held: an earlier one's extractions are let go. An FMU that cannot be held is left to the job that loads it,
    whose error names it as before."""
    key = str(Path(fmu_dir).resolve())
    with _kept_lock:
        if key in _kept:
            return
        _let_go_locked()
        held = []
        for path in sorted(Path(key).glob("*.fmu")):
            try:
                held.append(acquire_fmu(path))
            except (OSError, ValueError):
                continue
        _kept[key] = held


def let_go_kept() -> None:
    """Release what :func:`keep_extracted` holds (an extraction no component holds is removed)."""
    with _kept_lock:
        _let_go_locked()


def _let_go_locked() -> None:
    for held in _kept.values():
        for u in held:
            release_fmu(u)
    _kept.clear()


def _check_fmu_archive(p: Path) -> ModelDescription:
    if not zipfile.is_zipfile(p):
        raise ValueError(f"FMU {str(p)!r} is not a zip archive (an FMU is a zip file)")
    try:
        with zipfile.ZipFile(p) as zf:
            names = set(zf.namelist())
            bad = zf.testzip()
    except (zipfile.BadZipFile, OSError) as e:
        raise ValueError(f"FMU {str(p)!r} is a damaged zip archive: {e}") from e
    if bad is not None:
        raise ValueError(f"FMU {str(p)!r} is a damaged zip archive (member {bad!r} fails its CRC check)")
    if "modelDescription.xml" not in names:
        raise ValueError(f"{str(p)!r} is not an FMU: the archive has no modelDescription.xml")
    try:
        md = read_model_description(str(p), validate=False)
    except Exception as e:
        raise ValueError(f"FMU {str(p)!r}: its modelDescription.xml cannot be read: {e}") from e
    if md.fmiVersion != "2.0":
        raise ValueError(f"FMU {str(p)!r} is FMI {md.fmiVersion}; only FMI 2.0 is supported")
    if md.coSimulation is None:
        raise ValueError(f"FMU {str(p)!r} has no co-simulation interface (model exchange only)")
    ident = md.coSimulation.modelIdentifier
    lib = binary_entry(ident)
    if lib not in names:
        found = sorted(n for n in names if n.startswith("binaries/") and not n.endswith("/"))
        raise ValueError(
            f"FMU {str(p)!r} has no {PLATFORM} binary: expected {lib!r}, the archive has {found or 'no binaries'}"
        )
    return md
