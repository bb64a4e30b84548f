"""One writer per batch folder (issue 23, case 2): real second processes, up to twenty at once."""

from __future__ import annotations

import json
import os
import signal
import threading

import pandas as pd
import pytest
from cli_processes import await_condition, last_line, synthetic, trial_files
from synthetic_cli import CALLS_ENV, GATE_ENV, PAUSE_ENV, SLOW_ENV

# ---------------------------------------------------------------------------------------- case 2: one writer

@pytest.mark.timeout(120)
def test_2_a_second_batch_on_a_folder_is_refused_naming_the_other_process_or_waits(fmu_dir, tmp_path):
    base = ["batch", "--workers", "1", "--policy", "zero", "--quiet", "--fmus", str(fmu_dir), "--out", "b"]
    gate = tmp_path / "gate"
    first = synthetic(*base, "--trials", "3", cwd=tmp_path, env={GATE_ENV: str(gate)})
    await_condition("first trial", lambda: len(trial_files(tmp_path / "b")) >= 1, first)
    # both started while the first one's trials 1 and 2 wait for the gate: it holds the folder, however slow
    # their start-up, until the test has seen both the refusal and the waiting
    second = synthetic(*base, "--trials", "2", cwd=tmp_path)
    waiter = synthetic(*base, "--trials", "4", "--wait", cwd=tmp_path)
    _, stderr = second.communicate(timeout=60)
    assert second.returncode == 75, stderr
    assert last_line(stderr) == (f"kneecosim batch: error: batch folder b is in use by process {first.pid} (one "
                                 "writer at a time): wait for it to end, pass --wait, or use another folder")
    assert first.poll() is None  # refused before it did anything: the first one goes on
    waiting = f"batch folder b is in use by process {first.pid}: waiting for it to end (--wait)"
    lines: list[str] = []
    said = threading.Event()

    def read_waiter() -> None:
        for line in waiter.stderr:
            lines.append(line)
            if waiting in line:
                said.set()

    reader = threading.Thread(target=read_waiter, daemon=True)
    reader.start()
    await_condition("the waiter's waiting", said.is_set, waiter)
    assert first.poll() is None and not (tmp_path / "b" / "trials" / "trial_0001.parquet").exists()
    gate.touch()  # the first one finishes now, and the waiter resumes the folder after it
    assert first.wait(60) == 0
    waiter.wait(60)
    reader.join(10)
    stderr = "".join(lines)
    assert waiter.returncode == 0, stderr
    summary = pd.read_parquet(tmp_path / "b" / "summary.parquet")
    assert summary["trial"].tolist() == [0, 1, 2, 3]
    assert json.loads((tmp_path / "b" / "config.json").read_text())["trials"] == 4


@pytest.mark.acceptance
@pytest.mark.timeout(180)
def test_2_twenty_concurrent_starts_on_one_folder_leave_it_consistent(fmu_dir, tmp_path):
    """20 batches started at once on one folder, of 1 to 5 trials, half of them waiting for the folder: each
    either runs alone or is refused with exit 75, no trial is computed twice, and the summary, config.json
    and the trial files agree."""
    calls = tmp_path / "calls"
    procs = []
    for i in range(20):
        args = ["batch", "--trials", str(1 + i % 5), "--workers", "1", "--policy", "zero", "--quiet", "--fmus",
                str(fmu_dir), "--out", "b", *(["--wait"] if i % 2 else [])]
        procs.append((i, synthetic(*args, cwd=tmp_path, env={CALLS_ENV: str(calls), PAUSE_ENV: "0.05"})))
    codes = {}
    for i, proc in procs:
        _, stderr = proc.communicate(timeout=150)
        codes[i] = proc.returncode
        assert proc.returncode in (0, 75), stderr
        assert "Traceback" not in stderr, stderr
    assert all(codes[i] == 0 for i in codes if i % 2), codes  # the waiting ones all ran
    ran = [1 + i % 5 for i in codes if codes[i] == 0]
    started = [int(x) for x in calls.read_text().split()]
    assert sorted(started) == list(range(max(ran))), started  # every trial once
    folder = tmp_path / "b"
    files = trial_files(folder)
    config = json.loads((folder / "config.json").read_text())
    summary = pd.read_parquet(folder / "summary.parquet")
    assert config["trials"] == len(files) == len(summary) == max(ran)
    assert summary["trial"].tolist() == list(range(max(ran)))
    assert [p.name for p in files] == [f"trial_{i:04d}.parquet" for i in range(max(ran))]


@pytest.mark.timeout(60)
def test_2_the_lock_of_a_killed_process_is_no_lock(fmu_dir, tmp_path):
    base = ["batch", "--workers", "1", "--policy", "zero", "--quiet", "--fmus", str(fmu_dir), "--out", "b"]
    first = synthetic(*base, "--trials", "3", cwd=tmp_path, env={SLOW_ENV: "60"}, start_new_session=True)
    await_condition("first trial", lambda: len(trial_files(tmp_path / "b")) >= 1, first)
    os.killpg(first.pid, signal.SIGKILL)  # nothing cleaned up: the lock file stays, its lock goes with the process
    first.wait(10)
    assert (tmp_path / "b" / ".kneecosim.lock").read_text().split() == [str(first.pid)]
    again = synthetic(*base, "--trials", "3", cwd=tmp_path)
    _, stderr = again.communicate(timeout=60)
    assert again.returncode == 0, stderr
    assert len(trial_files(tmp_path / "b")) == 3
