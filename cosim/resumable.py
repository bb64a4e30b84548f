"""A resumable batch: jobs in, one result file per job out, on local worker processes or a Dask cluster
(:mod:`kneecosim.cosim.executors`).

A folder holds a record of what its results were made with (a JSON file, e.g. ``config.json``) and one
file per job, written atomically as each job ends; each result file carries the record's identity (a
hash of its settings but those that may differ between runs). Run again on the same folder with the same
record, the jobs whose files are there, readable, of this record and final are not run again (a job that
errored is: :meth:`ResultStore.final`); an unreadable file, or one of another record, is kept aside as
``<name>.corrupt`` and its job rerun; a different record is an error before anything is written. A folder
whose record is missing or unreadable is taken only if every result file in it carries this record's
identity (then the record is written again); otherwise it is an error, since its results would be mixed
with others. What a result is and how it is stored is the caller's: a :class:`ResultStore`.
"""

from __future__ import annotations

import logging
import pickle
from collections.abc import Callable, Collection, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol, TypeVar

from kneecosim.cosim.executors import FmuBundle, Job, Outcome, check_scheduler_address, make_executor
from kneecosim.files import set_aside, write_json_atomic

log = logging.getLogger("kneecosim.batch")

R = TypeVar("R")


class ResultFileError(ValueError):
    """A result file that cannot be read, or that is not the result of its job."""


class ResultStore(Protocol[R]):
    """How a batch's results are stored: one file per job key."""

    def path(self, out_dir: Path, key: int) -> Path:
        """The result file of job ``key`` in ``out_dir``."""

    def files(self, out_dir: Path) -> list[Path]:
        """Every result file in ``out_dir`` (of any job, this run's or not)."""

    def identity(self, path: Path) -> str | None:
        """The record identity the result file ``path`` carries (None: written before files carried one);
        :class:`ResultFileError` if it is unreadable."""

    def read(self, path: Path, job: Job) -> R:
        """The result in ``path``; :class:`ResultFileError` if it is unreadable or not ``job``'s."""

    def write(self, path: Path, result: R, identity: str) -> Path:
        """Write ``result`` to ``path`` atomically, carrying the record identity ``identity``."""

    def result(self, job: Job, outcome: Outcome) -> R:
        """The result to store for ``job``'s ``outcome`` (its value checked, or its error recorded)."""

    def final(self, result: R) -> bool:
        """Whether ``result`` stands (True), or a resumed batch runs its job again (False: e.g. a job
        that errored or lost its hardware)."""


def read_record(path: Path) -> dict | None:
    """The JSON record at ``path`` (None if there is none); a :class:`ValueError` if it is not readable."""
    import json

    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path} is not readable JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"{path} is not a JSON table of settings")
    return data


def record_identity(record: Mapping[str, Any], not_identity: Collection[str] = (),
                    defaults: Mapping[str, Any] | None = None) -> str:
    """The identity of a record: the SHA-256 of its settings but ``not_identity``, as canonical JSON.
    ``defaults``: settings added to the record after folders were written without them, each with the value
    those folders had; a setting at its default is left out, so that a record without it has the same identity
    (their result files are still this record's)."""
    import hashlib
    import json

    defaults = defaults or {}
    settings = {k: v for k, v in record.items()
                if k not in set(not_identity) and not (k in defaults and v == defaults[k])}
    return hashlib.sha256(json.dumps(settings, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def check_folder(out_dir: Path, record_file: str, record: Mapping[str, Any],
                 not_identity: Collection[str] = (), store: ResultStore | None = None,
                 defaults: Mapping[str, Any] | None = None) -> None:
    """Raise if ``out_dir`` holds results made with another record (naming the settings that differ);
    the keys ``not_identity`` may differ, a key of ``defaults`` missing from either record is its default
    (:func:`record_identity`). Without a readable record, the folder's result files (``store``) must all carry
    this record's identity."""
    defaults = defaults or {}
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"batch folder {out_dir} exists and is not a folder")
    try:
        old = read_record(out_dir / record_file)
    except ValueError as exc:
        if store is None:
            raise
        _check_orphans(out_dir, store, record_identity(record, not_identity, defaults), f"{exc}")
        return
    if old is None:
        if store is not None:
            _check_orphans(out_dir, store, record_identity(record, not_identity, defaults),
                           f"{out_dir / record_file} does not exist")
        return
    keys = sorted((set(old) | set(record)) - set(not_identity))
    differ = [k for k in keys if old.get(k, defaults.get(k)) != record.get(k, defaults.get(k))]
    if differ:
        detail = "; ".join(f"{k}: {old.get(k, defaults.get(k))!r} on disk, {record.get(k, defaults.get(k))!r} now"
                           for k in differ)
        raise ValueError(f"batch folder {out_dir} holds a batch with a different configuration ({detail}); "
                         "use another folder, or the same configuration to resume it")


def _check_orphans(out_dir: Path, store: ResultStore, identity: str, why: str) -> None:
    """The folder has no readable record (``why``): raise unless each of its result files carries ``identity``."""
    files = store.files(out_dir)
    if not files:
        return
    other = []
    for path in files:
        try:
            found = store.identity(path)
        except ResultFileError:
            found = "unreadable"
        if found != identity:
            what = {"unreadable": "unreadable", None: "carries no configuration identity"}.get(
                found, "made with another configuration")
            other.append(f"{path.name}: {what}")
    if other:
        shown = "; ".join(other[:3]) + (f"; and {len(other) - 3} more" if len(other) > 3 else "")
        raise ValueError(f"batch folder {out_dir}: {why}, and {len(other)} of its {len(files)} result files were "
                         f"not made with this configuration ({shown}); its results would be mixed with this "
                         "configuration's: use another folder (or restore its record)")
    log.warning("%s; all %d result files in %s carry this configuration's identity: resuming, the record is "
                "written again", why, len(files), out_dir)


def scan(out_dir: Path, jobs: Sequence[Job], store: ResultStore[R], identity: str | None = None,
         ) -> tuple[dict[int, R], dict[int, str]]:
    """The results already in ``out_dir`` that stand (readable, the job's, and final: see
    :meth:`ResultStore.final`), and the unreadable ones with why. A result that is not final is in
    neither: its job runs again and its file is replaced."""
    done: dict[int, R] = {}
    corrupt: dict[int, str] = {}
    for job in jobs:
        path = store.path(out_dir, job.key)
        if not path.exists():
            continue
        try:
            found = store.identity(path)
            if identity is not None and found is not None and found != identity:
                raise ResultFileError(f"result file {path} was made with another configuration (identity "
                                      f"{found[:12]}…, this one's {identity[:12]}…)")
            result = store.read(path, job)
        except ResultFileError as exc:
            corrupt[job.key] = str(exc)
            continue
        if store.final(result):
            done[job.key] = result
    return done, corrupt


def check_picklable(fn: Callable[..., Any]) -> None:
    """A :class:`ValueError` unless ``fn`` can be sent to worker processes."""
    try:
        pickle.dumps(fn)
    except (pickle.PicklingError, AttributeError, TypeError) as exc:
        raise ValueError(f"trial_fn {fn!r} cannot be sent to worker processes (define it at module "
                         f"level in an importable module): {exc}") from exc


def run_resumable(
    out_dir: Path, jobs: Sequence[Job], fmus: FmuBundle, store: ResultStore[R], *,
    record: Mapping[str, Any], record_file: str = "config.json", not_identity: Collection[str] = (),
    defaults: Mapping[str, Any] | None = None, workers: int | None = None, scheduler: str | None = None,
    on_start: Callable[[Mapping[int, R]], None] | None = None,
    on_result: Callable[[Job, R, Mapping[int, R]], None] | None = None,
) -> dict[int, R]:
    """Run (or resume) ``jobs`` into ``out_dir``; every job's result by key.

    ``workers``: local worker processes (default one per core); ``scheduler``: a Dask scheduler address
    instead. A folder of another record, an unpicklable job function or an unreachable scheduler raise
    before anything is written. ``on_start(done)`` is called with the results found on disk before the
    first job runs; ``on_result(job, result, done)`` after each job's file is written. ``defaults``: settings
    newer than some folders, with the value a record without them means (:func:`record_identity`)."""
    out_dir = Path(out_dir)
    if scheduler is not None:
        check_scheduler_address(scheduler)
    else:
        for fn in {job.fn for job in jobs}:
            check_picklable(fn)
    check_folder(out_dir, record_file, record, not_identity, store, defaults)
    identity = record_identity(record, not_identity, defaults)
    done, corrupt = scan(out_dir, jobs, store, identity)
    executor = make_executor(workers, scheduler)  # connects to Dask: fails here, before any write
    try:
        write_json_atomic(out_dir / record_file, dict(record))
        for key, why in corrupt.items():
            path = store.path(out_dir, key)
            log.warning("%s; kept as %s and recomputing trial %d", why, path.name + ".corrupt", key)
            set_aside(path, ".corrupt")
        if on_start is not None:
            on_start(done)

        def on_outcome(job: Job, outcome: Outcome) -> None:
            result = store.result(job, outcome)
            store.write(store.path(out_dir, job.key), result, identity)
            done[job.key] = result
            if on_result is not None:
                on_result(job, result, done)

        executor.run([job for job in jobs if job.key not in done], fmus, on_outcome)
    finally:
        executor.close()
    return done
