"""Where a batch's trials run: local worker processes (default) or a Dask cluster.

Both executors take :class:`Job` objects (a picklable function and its argument) and report one
:class:`Outcome` per job to a callback, on the client, in completion order. They know nothing of
trials or files: :mod:`kneecosim.cosim.resumable` writes the results (its caller makes the jobs), so workers never need
the client's disk.

The FMUs travel as an :class:`FmuBundle` (their bytes, keyed by a content hash). A Dask worker
unpacks it once into a folder of its own temporary directory named after that hash, so several
tasks, workers or batches on one machine share it, and a rebuilt FMU can never be mistaken for the
old one. Local workers share a snapshot unpacked for the run and removed after it.

- :class:`LocalExecutor`: a ``concurrent.futures.ProcessPoolExecutor`` (``spawn`` start method:
  the client may hold threads — the progress bar, a Dask client — which ``fork`` would copy in an
  unsafe state). A worker process that dies (killed, segfault) breaks the pool; the jobs it took
  with it are resubmitted on a fresh pool, and a job lost twice is then run alone, so a job that
  kills its worker every time ends as an error instead of looping or taking others down with it.
  With one worker the jobs run in the client itself, one after another, as :func:`map_jobs` runs
  them: a one-process pool runs them in the same order, and starting it (a spawned interpreter
  importing the trial stack) cost about 1.5 s of a core per batch, a ``tune`` every time. The
  price: there is no worker to lose, so a job that kills its process (a segfault) ends the client.
- :class:`DaskExecutor`: a ``distributed.Client`` connected to a scheduler address. The bundle is
  scattered to the workers once; Dask resubmits work lost with a worker by itself and gives up with
  ``KilledWorker``, which is reported as the job's error.
"""

from __future__ import annotations

import contextlib
import hashlib
import multiprocessing
import os
import re
import signal
import tempfile
import traceback
import uuid
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from kneecosim.checks import check_int
from kneecosim.files import mark_owned, write_folder_atomic

CONNECT_TIMEOUT_S = 4.0
"""How long to wait for a Dask scheduler before giving up [s]."""
MAX_SHARED_LOSSES = 2
"""A job lost with this many broken pools is run alone on a pool of its own."""
SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss")


class SchedulerUnreachable(RuntimeError):
    """The Dask scheduler could not be reached (or the connection to it was lost)."""


@dataclass(frozen=True)
class FmuBundle:
    """FMU files by name (``"walker.fmu"``) with their bytes: what a worker without the client's
    disk needs to run a trial."""

    files: tuple[tuple[str, bytes], ...]

    def __post_init__(self) -> None:
        names = [n for n, _ in self.files]
        bad = [n for n in names if not n or Path(n).name != n]
        if bad:
            raise ValueError(f"FMU bundle: file names {bad} must be plain names without folders")
        if len(set(names)) != len(names):
            raise ValueError(f"FMU bundle: file names {sorted(names)} are not unique")

    @classmethod
    def from_paths(cls, paths: Mapping[str, Path]) -> FmuBundle:
        """The bundle of ``{name: path}``; a missing file is a :class:`FileNotFoundError` naming it."""
        files = []
        for name, path in sorted(paths.items()):
            path = Path(path)
            if not path.is_file():
                raise FileNotFoundError(f"FMU {name} not found at {path} (build it with `kneecosim build`)")
            files.append((name, path.read_bytes()))
        return cls(tuple(files))

    def hashes(self) -> dict[str, str]:
        """SHA-256 of each file, by name."""
        return {name: hashlib.sha256(data).hexdigest() for name, data in self.files}

    @property
    def digest(self) -> str:
        """One hash of the names and contents (names the unpacked folder)."""
        h = hashlib.sha256()
        for name, sha in sorted(self.hashes().items()):
            h.update(f"{name}\0{sha}\0".encode())
        return h.hexdigest()

    def materialize(self, root: Path | None = None) -> Path:
        """The folder ``root/kneecosim-fmus-<digest>`` holding the files (default ``root``: this
        machine's temporary directory), created atomically if it is not there yet."""
        root = Path(root) if root is not None else Path(tempfile.gettempdir())
        # atomic: readers see all files or no folder; another worker's whole folder is taken as it is
        return write_folder_atomic(root / f"kneecosim-fmus-{self.digest[:24]}", self.files)


@dataclass(frozen=True)
class Job:
    """``fn(fmu_dir, arg)`` under the identifier ``key`` (a trial index)."""

    key: int
    fn: Callable[[Path, Any], Any]
    arg: Any


@dataclass(frozen=True)
class Outcome:
    """What became of a job: its ``value``, or ``error`` (a traceback or why the worker was lost)."""

    value: Any = None
    error: str = ""

    @property
    def ok(self) -> bool:
        return not self.error


def execute(job: Job, fmus: Path | FmuBundle) -> Outcome:
    """Run ``job`` on a worker: unpack the FMUs if they came as bytes, and catch what the job raises
    (its traceback goes back as the error, so one bad trial never stops a batch)."""
    try:
        fmu_dir = fmus.materialize() if isinstance(fmus, FmuBundle) else Path(fmus)
        from kneecosim.cosim.fmu_cache import keep_extracted  # (here: fmpy is the workers', not the client's import)

        keep_extracted(fmu_dir)  # extracted once for this worker's jobs, not once per job
        return Outcome(value=job.fn(fmu_dir, job.arg))
    except Exception:  # noqa: BLE001 - any failure of a trial is that trial's result
        return Outcome(error=traceback.format_exc())


OnOutcome = Callable[[Job, Outcome], None]


def _ignore_interrupts() -> None:
    """A local worker's initializer: SIGINT is the client's to handle (it stops the workers)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


STOP_GRACE_S = 2.0
"""How long stopped worker processes get to end after SIGTERM before they are killed [s]."""


def _stop_processes(processes: Sequence[multiprocessing.process.BaseProcess]) -> None:
    """SIGTERM to each process, then wait (at most :data:`STOP_GRACE_S` in all) and SIGKILL the ones left:
    a worker busy in a long FMU step would otherwise outlive the client, re-parented to PID 1."""
    import time

    for process in processes:
        with contextlib.suppress(OSError, ValueError):
            process.terminate()
    deadline = time.monotonic() + STOP_GRACE_S
    for process in processes:
        with contextlib.suppress(OSError, ValueError, AssertionError):
            process.join(max(0.0, deadline - time.monotonic()))
            if process.is_alive():
                process.kill()
                process.join(1.0)


class LocalExecutor:
    """Worker processes on this machine: ``workers`` of them (default: one per core); with one, the jobs run in
    this process (the module's docstring says why and what that gives up).

    ``keep_pool``: the worker processes of one :meth:`run` serve the next too (until :meth:`close`, or a
    worker dies), for a caller with several rounds of jobs (the training session's walks, then its trials):
    a spawned worker's imports take about a second of a core, paid once instead of each round."""

    def __init__(self, workers: int | None = None, *, start_method: str = "spawn", keep_pool: bool = False) -> None:
        if workers is None:
            workers = os.cpu_count() or 1
        self.workers = check_int("workers", workers, 1, hint="or None: one per core")
        self._context = multiprocessing.get_context(start_method)
        self._keep = keep_pool
        self._pool: ProcessPoolExecutor | None = None

    def run(self, jobs: Sequence[Job], fmus: FmuBundle, on_outcome: OnOutcome) -> None:
        if not jobs:
            return
        # The workers share this machine's disk: one snapshot of the FMUs for this run (immune to a
        # rebuild while the batch runs), removed when it ends.
        with tempfile.TemporaryDirectory(prefix="kneecosim-run-") as tmp:
            mark_owned(tmp)  # removed later by another process if this one is killed (kneecosim.files)
            fmu_dir = fmus.materialize(Path(tmp))
            if self.workers == 1:
                # In this process, in order: what a one-process pool computes, without its start (module
                # docstring). Ctrl-C and SIGTERM reach the job here and end the run as they end a pool's.
                try:
                    for job in jobs:
                        on_outcome(job, execute(job, fmu_dir))
                finally:
                    from kneecosim.cosim.fmu_cache import let_go_kept

                    let_go_kept()  # (a pool's workers let go when they end)
                return
            losses: Counter[int] = Counter()
            pending = list(jobs)
            while pending:
                shared = [j for j in pending if losses[j.key] < MAX_SHARED_LOSSES]
                alone = [j for j in pending if losses[j.key] >= MAX_SHARED_LOSSES]
                pending = []
                for job in self._round(shared, self.workers, fmu_dir, on_outcome):
                    losses[job.key] += 1
                    pending.append(job)
                for job in alone:
                    if self._round([job], 1, fmu_dir, on_outcome):
                        on_outcome(job, Outcome(error=(
                            f"the worker process died while running job {job.key} (killed or crashed), "
                            f"{losses[job.key] + 1} times, the last time running alone")))

    def _round(self, jobs: Sequence[Job], workers: int, fmu_dir: Path, on_outcome: OnOutcome) -> list[Job]:
        """Run ``jobs`` on one fresh pool; the jobs lost when a worker process died."""
        if not jobs:
            return []
        lost: list[Job] = []
        keep = self._keep and workers == self.workers  # a job run alone gets a pool of its own
        if keep and self._pool is not None:
            pool = self._pool
        else:
            pool = ProcessPoolExecutor(max_workers=workers if keep else min(workers, len(jobs)),
                                       mp_context=self._context, initializer=_ignore_interrupts)
            if keep:
                self._pool = pool
        try:
            futures = {}
            for job in jobs:
                try:
                    futures[pool.submit(execute, job, fmu_dir)] = job
                except BrokenProcessPool:  # a worker died while the round was still being submitted: lost too
                    lost.append(job)
            for future in as_completed(futures):
                job = futures[future]
                try:
                    outcome = future.result()
                except BrokenProcessPool:
                    lost.append(job)
                    continue
                on_outcome(job, outcome)
        except BaseException:
            # Ctrl-C, SIGTERM (kneecosim.stopping) or an error on the client: the workers (which ignore SIGINT,
            # so that a terminal's Ctrl-C does not print a traceback from each) are stopped, and their jobs'
            # results are not waited for.
            _stop_processes(list((getattr(pool, "_processes", None) or {}).values()))
            pool.shutdown(wait=False, cancel_futures=True)
            if keep:
                self._pool = None
            raise
        if not keep or lost:  # a lost job means a dead worker: that pool is broken
            pool.shutdown(wait=True)
            if keep:
                self._pool = None
        return lost

    def close(self) -> None:
        """End the kept worker processes (``keep_pool``); otherwise nothing to release: each run's pools are
        shut down when it ends."""
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> LocalExecutor:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


def check_scheduler_address(address: str) -> str:
    """``address`` if it looks like ``tcp://host:port`` (or tls/ws/wss), else a :class:`ValueError`."""
    if not isinstance(address, str) or not re.fullmatch(rf"({'|'.join(SCHEDULER_SCHEMES)})://[^/\s]+:\d+", address):
        raise ValueError(f"scheduler address {address!r} must look like tcp://host:port "
                         f"(schemes: {', '.join(SCHEDULER_SCHEMES)})")
    return address


class DaskExecutor:
    """A Dask cluster's workers, through a ``distributed.Client`` connected to ``address``.

    Connecting happens here, so an unreachable scheduler is a :class:`SchedulerUnreachable` before the
    caller has written anything."""

    def __init__(self, address: str, *, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
        from distributed import Client

        check_scheduler_address(address)
        self.address = address
        try:
            self.client = Client(address, timeout=timeout_s, set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise SchedulerUnreachable(
                f"cannot reach the Dask scheduler at {address} within {timeout_s:g} s: {exc}") from exc

    def run(self, jobs: Sequence[Job], fmus: FmuBundle, on_outcome: OnOutcome) -> None:
        from distributed import as_completed as dask_as_completed
        from distributed.scheduler import KilledWorker

        if not jobs:
            return
        token = uuid.uuid4().hex[:8]
        try:
            bundle = self.client.scatter(fmus, broadcast=True)
            futures = {self.client.submit(execute, job, bundle, key=f"kneecosim-job-{job.key}-{token}", pure=False): job
                       for job in jobs}
        except (OSError, TimeoutError) as exc:
            raise SchedulerUnreachable(f"the Dask cluster at {self.address} did not take the work (no workers, or "
                                       f"the scheduler went away): {exc}") from exc
        try:
            for future in dask_as_completed(list(futures), loop=self.client.loop):
                job = futures[future]
                try:
                    outcome = future.result()
                except KilledWorker as exc:
                    outcome = Outcome(error=f"Dask gave up on job {job.key}: its workers died ({exc})")
                except (OSError, TimeoutError) as exc:
                    raise SchedulerUnreachable(
                        f"lost the Dask scheduler at {self.address} (finished trials are kept; rerun to resume): "
                        f"{exc}") from exc
                except Exception:  # noqa: BLE001 - e.g. the job could not be unpickled on the worker
                    outcome = Outcome(error=traceback.format_exc())
                on_outcome(job, outcome)
        finally:
            self.client.cancel([f for f in futures if not f.done()])

    def close(self) -> None:
        self.client.close()


def make_executor(workers: int | None = None, scheduler: str | None = None) -> LocalExecutor | DaskExecutor:
    """Local processes unless a scheduler address is given (then its cluster decides the workers)."""
    if scheduler is not None:
        if workers is not None:
            raise ValueError(f"workers = {workers!r} applies to local processes; with scheduler = {scheduler!r} "
                             "the Dask cluster's workers are used (leave workers unset)")
        return DaskExecutor(scheduler)
    return LocalExecutor(workers)


def check_workers(workers: Any) -> int:
    """``workers`` if it is a positive integer (not a bool); else a :class:`ValueError` naming it."""
    return check_int("workers", workers, 1)


def map_jobs(fn: Callable[[Path, Any], Any], args: Sequence[Any], fmu_dir: Path, fmu_names: Sequence[str],
             workers: int = 1, executor: LocalExecutor | None = None) -> list[Any]:
    """``[fn(fmu_dir, a) for a in args]`` on ``workers`` local processes (1: in this process), in the order of
    ``args``; ``fmu_names`` are the files of ``fmu_dir`` the workers need (a snapshot, as a batch's). Every job
    must succeed: the first that failed is raised as a ``RuntimeError`` with its index and traceback.
    ``executor``: the local processes to use (e.g. one that keeps its pool across calls), with ``workers``
    of them; None: a new one."""
    check_workers(workers)
    if executor is not None and executor.workers != workers:
        raise ValueError(f"workers = {workers} but the executor has {executor.workers}")
    if workers == 1 or len(args) <= 1:
        return [fn(Path(fmu_dir), a) for a in args]
    values: dict[int, Any] = {}
    errors: dict[int, str] = {}

    def collect(job: Job, outcome: Outcome) -> None:
        if outcome.ok:
            values[job.key] = outcome.value
        else:
            errors[job.key] = outcome.error

    bundle = FmuBundle.from_paths({name: Path(fmu_dir) / name for name in fmu_names})
    (executor or LocalExecutor(workers)).run([Job(i, fn, a) for i, a in enumerate(args)], bundle, collect)
    if errors:
        first = min(errors)
        raise RuntimeError(f"job {first} of {len(args)} failed:\n{errors[first]}")
    return [values[i] for i in range(len(args))]

