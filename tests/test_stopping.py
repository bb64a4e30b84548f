"""Stopped safely (issue 23, cases 1 and 5): SIGTERM and SIGINT on every command, sent to the command alone as a
scheduler sends them, and the command's whole process tree checked; synthetic trials (``tests/synthetic_cli.py``)
where a real trial's numbers are not the point."""

from __future__ import annotations

import json
import signal
from pathlib import Path

import pandas as pd
import psutil
import pytest
from cli_processes import await_condition, kneecosim, last_line, stop_and_check_tree, synthetic, trial_files
from synthetic_cli import CALLS_ENV, PAUSE_ENV, SLOW_ENV

# ---------------------------------------------------------------------------------------- case 1: SIGTERM

BATCH_COMMANDS = {
    "batch": (["batch", "--trials", "4", "--workers", "2", "--policy", "zero", "--quiet"], "b", 4),
    "tune": (["tune", "--policy", "zero"], "t", 1),
    "compare": (["compare", "--tuners", "policy-iteration", "--subjects", "AB1", "--seeds", "4", "--workers", "2",
                 "--policy", "zero", "--quiet"], "c", 4),
}


@pytest.mark.timeout(120)
@pytest.mark.parametrize("command", [
    # make test stops a batch; make check also tune and compare, which stop through the same handler
    pytest.param(c, marks=() if c == "batch" else pytest.mark.acceptance) for c in sorted(BATCH_COMMANDS)])
def test_1_sigterm_stops_workers_keeps_finished_trials_and_a_rerun_recomputes_none(command, fmu_dir, tmp_path):
    args, out, trials = BATCH_COMMANDS[command]
    calls = tmp_path / "calls"
    argv = [*args, "--fmus", str(fmu_dir), "--out", out]
    # tune's one trial is slow too: it is stopped while it runs (trial 0 is otherwise at once)
    env = {CALLS_ENV: str(calls), SLOW_ENV: "60", **({PAUSE_ENV: "60"} if command == "tune" else {})}
    proc = synthetic(*argv, cwd=tmp_path, env=env)
    if command == "tune":  # stopped while its one trial runs: the trial has started in its worker
        await_condition("trial start", lambda: calls.exists() and calls.read_text().strip() != "", proc)
    else:  # stopped once trial 0 is on disk, the others running in the two workers
        await_condition("finished trial", lambda: len(trial_files(tmp_path / out)) >= 1, proc)
    await_condition("busy workers", lambda: len(calls.read_text().split()) >= min(trials, 3) if trials > 1
                    else True, proc)
    code, _, stderr = stop_and_check_tree(proc)
    assert code == 143, stderr
    assert last_line(stderr) == f"kneecosim {command}: terminated (SIGTERM); finished work is kept"
    finished = trial_files(tmp_path / out)
    assert len(finished) == (1 if trials > 1 else 0), finished
    if trials > 1:
        summary = pd.read_parquet(next((tmp_path / out).rglob("summary.parquet")))
        assert summary["trial"].tolist() == [0]
    # the rerun (fast now) runs exactly the trials that had not finished; on one worker, in its own process: what
    # it resumes is the folder's, and a pool's start would only add two spawned imports
    calls.unlink()
    rerun = [("1" if before == "--workers" else a) for before, a in zip(["", *argv], argv, strict=False)]
    again = synthetic(*rerun, cwd=tmp_path, env={CALLS_ENV: str(calls)})
    stdout, stderr = again.communicate(timeout=90)
    assert again.returncode == 0, stderr
    assert sorted(int(x) for x in calls.read_text().split()) == list(range(1 if trials > 1 else 0, trials))
    assert len(trial_files(tmp_path / out)) == trials


@pytest.mark.timeout(60)
def test_1_sigint_to_the_command_alone_stops_its_workers_too(fmu_dir, tmp_path):
    """Ctrl-C is sent to a terminal's whole process group; a ``kill -INT PID`` reaches the client alone, whose
    workers ignore SIGINT: the client stops them."""
    proc = synthetic("batch", "--trials", "4", "--workers", "2", "--policy", "zero", "--quiet", "--fmus",
                     str(fmu_dir), "--out", "b", cwd=tmp_path, env={SLOW_ENV: "60"})
    await_condition("finished trial", lambda: len(trial_files(tmp_path / "b")) >= 1, proc)
    code, _, stderr = stop_and_check_tree(proc, signal.SIGINT)
    assert code == 130 and last_line(stderr) == "kneecosim batch: interrupted", stderr


def _maps_hold(pid: int, fragment: str) -> bool:
    try:
        return fragment in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


@pytest.mark.timeout(120)
def test_1_sigterm_stops_a_walk_and_a_training_session(fmu_dir, tmp_path):
    # a walk: stopped once the walker FMU's binary is loaded (it is walking), nothing half-written
    proc = kneecosim("walk", "--cycles", "500", "--fmus", str(fmu_dir), "--out", "w", cwd=tmp_path)
    await_condition("walker FMU loaded", lambda: _maps_hold(proc.pid, "walker.so"), proc)
    code, _, stderr = stop_and_check_tree(proc)
    assert code == 143 and last_line(stderr) == "kneecosim walk: terminated (SIGTERM); finished work is kept"
    assert not [p for p in (tmp_path / "w").glob("*") if p.name.startswith(".")], "a temporary file was left"

    # a training session on two workers: stopped once both workers run walks; no policy file written
    proc = kneecosim("train-policy", "--workers", "2", "--fmus", str(fmu_dir), "--out", "p.json", cwd=tmp_path)

    def two_walking_workers() -> bool:
        kids = psutil.Process(proc.pid).children(recursive=True)
        return sum(_maps_hold(k.pid, "walker.so") for k in kids) >= 2

    await_condition("two walking workers", two_walking_workers, proc, timeout=90)
    code, _, stderr = stop_and_check_tree(proc)
    assert code == 143, stderr
    assert last_line(stderr) == "kneecosim train-policy: terminated (SIGTERM); finished work is kept"
    assert not (tmp_path / "p.json").exists()


@pytest.mark.timeout(60)
def test_1_sigterm_and_sigint_stop_the_emulator_with_one_line(fmu_dir, tmp_path):
    for signum, code, word in ((signal.SIGTERM, 143, "terminated (SIGTERM); finished work is kept"),
                               (signal.SIGINT, 130, "interrupted")):
        proc = kneecosim("hil-emulator", "--port", "0", "--fmu", str(fmu_dir / "actuator.fmu"), cwd=tmp_path)
        assert "serving" in proc.stdout.readline()
        got, stdout, stderr = stop_and_check_tree(proc, signum)
        assert got == code and last_line(stderr) == f"kneecosim hil-emulator: {word}", stderr
        assert "stopped after" in stdout

# ---------------------------------------------------------------------------------------- case 5: interrupted walks

@pytest.mark.timeout(120)
@pytest.mark.realtime  # a real-time walk over UDP against an emulator process
@pytest.mark.parametrize("signum, code, line", [(signal.SIGINT, 130, "kneecosim walk: interrupted"),
                                                (signal.SIGTERM, 143, "kneecosim walk: terminated (SIGTERM); "
                                                                      "finished work is kept")])
def test_5_an_interrupted_hardware_walk_keeps_its_record_and_data(fmu_dir, tmp_path, signum, code, line):
    from kneecosim.hil_emulator import HILEmulator

    # the emulator in this process (a real one on a real socket), so that the test can see the walk's commands
    with HILEmulator(fmu_dir / "actuator.fmu", 0) as emu:
        proc = kneecosim("walk", "--cycles", "20", "--actuator", emu.address, "--fmus", str(fmu_dir), "--out", "w",
                         cwd=tmp_path)
        await_condition("0.5 s of walking on the bench", lambda: emu.stats.commands >= 500, proc)
        got, stdout, stderr = stop_and_check_tree(proc, signum)
    assert got == code and last_line(stderr) == line, stderr
    hw = json.loads((tmp_path / "w" / "hardware.json").read_text())
    assert hw["interrupted"] and not hw["faulted"] and hw["counters"]["sent"] >= 500
    assert hw["counters"]["safe_stops"] == 1  # the close's one SAFE_STOP (docs/hil-protocol.md, section 2)
    ts = pd.read_parquet(tmp_path / "w" / "timeseries.parquet")
    assert len(ts) >= hw["counters"]["sent"] - 1 and (tmp_path / "w" / "gait.parquet").is_file()
    assert "(partial)" in stdout
