"""``cosim.executors.map_jobs``: jobs on local worker processes, values back in the order of their arguments, and
the training session that uses it (its numbers do not depend on the number of workers)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from kneecosim.cosim.executors import map_jobs


def square_with_pid(fmu_dir: Path, x: int) -> tuple[int, int, bytes]:
    return x * x, os.getpid(), (fmu_dir / "walker.fmu").read_bytes()


def fails_on_three(fmu_dir: Path, x: int) -> int:
    if x == 3:
        raise ValueError("three is refused")
    return x


@pytest.fixture
def fmus(tmp_path: Path) -> Path:
    d = tmp_path / "fmus"
    d.mkdir()
    (d / "walker.fmu").write_bytes(b"walker bytes")
    return d


def test_values_come_back_in_argument_order_from_worker_processes(fmus: Path) -> None:
    args = list(range(12))
    out = map_jobs(square_with_pid, args, fmus, ["walker.fmu"], workers=2)
    assert [v for v, _, _ in out] == [x * x for x in args]
    assert {pid for _, pid, _ in out} - {os.getpid()}, "the jobs ran in this process"
    assert {b for _, _, b in out} == {b"walker bytes"}  # the workers read a snapshot of the same FMUs
    inline = map_jobs(square_with_pid, args, fmus, ["walker.fmu"], workers=1)
    assert [v for v, _, _ in inline] == [v for v, _, _ in out] and {pid for _, pid, _ in inline} == {os.getpid()}


def dies_on_three(fmu_dir: Path, x: int) -> int:
    if x == 3:
        os._exit(1)  # the worker process dies: its pool is broken
    return os.getpid()


def test_an_executor_that_keeps_its_pool_runs_the_next_call_on_the_same_processes(fmus: Path) -> None:
    from kneecosim.cosim.executors import LocalExecutor

    with LocalExecutor(2, keep_pool=True) as executor:
        first = {pid for _, pid, _ in map_jobs(square_with_pid, range(8), fmus, ["walker.fmu"], 2, executor)}
        again = map_jobs(square_with_pid, range(8), fmus, ["walker.fmu"], 2, executor)
        assert [v for v, _, _ in again] == [x * x for x in range(8)]
        assert {pid for _, pid, _ in again} <= first and os.getpid() not in first
        # a worker that dies breaks the kept pool: the next call gets a fresh one, and the others' values come back
        with pytest.raises(RuntimeError, match=r"job 3 of 5 failed:(.|\n)*worker process died"):
            map_jobs(dies_on_three, range(5), fmus, ["walker.fmu"], 2, executor)
        after = {pid for _, pid, _ in map_jobs(square_with_pid, range(4), fmus, ["walker.fmu"], 2, executor)}
        assert not after & first
    assert executor._pool is None  # closed on leaving the block
    with pytest.raises(ValueError, match="workers = 3 but the executor has 2"):
        map_jobs(square_with_pid, range(4), fmus, ["walker.fmu"], 3, LocalExecutor(2))


def test_a_failed_job_is_raised_with_its_index_and_traceback(fmus: Path) -> None:
    with pytest.raises(RuntimeError, match=r"job 3 of 5 failed:(.|\n)*ValueError: three is refused"):
        map_jobs(fails_on_three, range(5), fmus, ["walker.fmu"], workers=2)


@pytest.mark.parametrize("workers", [0, -1, 1.5, True])
def test_bad_worker_counts_are_named(fmus: Path, workers) -> None:
    with pytest.raises(ValueError, match=rf"workers = {workers!r} must be a positive integer"):
        map_jobs(square_with_pid, [1], fmus, ["walker.fmu"], workers=workers)


def test_parallel_sensitivity_needs_a_measure_the_workers_can_run() -> None:
    from kneecosim.training import estimate_full_sensitivity

    with pytest.raises(ValueError, match="workers = 2 needs a WalkFeatures measure"):
        estimate_full_sensitivity(lambda table: np.zeros((4, 2)), workers=2)


@pytest.mark.acceptance
def test_the_training_session_is_the_same_on_one_or_two_workers(fmu_dir: Path, tmp_path: Path) -> None:
    from kneecosim.models.subjects import training_subject
    from kneecosim.training import train_policy

    paths = [tmp_path / f"policy_{w}.json" for w in (1, 2)]
    for w, path in zip((1, 2), paths, strict=True):
        train_policy(fmu_dir, path, walker_parameters=training_subject(), cycles=2, rounds=1, trials=2,
                     progress=None, workers=w)
    assert paths[0].read_bytes() == paths[1].read_bytes()


class _PoolBrokenAtSubmit:
    """A kept pool in which a worker died while a round was being submitted: the first ``ok`` submissions run (in
    this process), every later one raises ``BrokenProcessPool``, as ``ProcessPoolExecutor.submit`` does once a
    worker has died."""

    def __init__(self, ok: int) -> None:
        self.ok, self.shut = ok, False

    def submit(self, fn, *args):
        from concurrent.futures import Future
        from concurrent.futures.process import BrokenProcessPool

        if self.ok <= 0:
            raise BrokenProcessPool("A child process terminated abruptly, the process pool is not usable anymore")
        self.ok -= 1
        future: Future = Future()
        future.set_result(fn(*args))
        return future

    def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
        self.shut = True


def test_a_pool_that_breaks_while_its_jobs_are_submitted_loses_only_them_and_they_run_again(fmus: Path) -> None:
    """The race a fresh clone's CI met: a worker died before the round's last jobs were submitted, and submit raised
    instead of the jobs' futures. The unsubmitted jobs are lost like the running ones and retried on a fresh pool."""
    from kneecosim.cosim.executors import LocalExecutor

    with LocalExecutor(2, keep_pool=True) as executor:
        broken = _PoolBrokenAtSubmit(ok=3)
        executor._pool = broken  # type: ignore[assignment]
        out = map_jobs(square_with_pid, range(8), fmus, ["walker.fmu"], 2, executor)
        assert [v for v, _, _ in out] == [x * x for x in range(8)]
        assert broken.shut and executor._pool is not broken  # the broken pool was let go, a fresh one ran the rest
        assert {pid for _, pid, _ in out[3:]} - {os.getpid()}  # the lost five ran in worker processes
