"""Stopped, shared and degraded safely (issue 23): each case at the command line, in subprocesses, with real
signals, real second processes and a real emulator; synthetic trials (``tests/synthetic_cli.py``) where a real
trial's numbers are not the point."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pandas as pd
import psutil
import pytest
from synthetic_cli import CALLS_ENV, HELD_ENV, PAUSE_ENV, SLOW_ENV

TESTS = Path(__file__).resolve().parent
STOP_S = 5.0
"""Every command ends within this long of SIGTERM or SIGINT, its whole process tree with it (issue 23)."""
SYNTHETIC = f"import sys; sys.path.insert(0, {str(TESTS)!r}); import synthetic_cli; sys.exit(synthetic_cli.main())"


def synthetic(*args: str, cwd: Path, env: dict[str, str] | None = None, **popen: object) -> subprocess.Popen:
    """``kneecosim ARGS`` with synthetic trials, started (not waited for)."""
    return subprocess.Popen([sys.executable, "-c", SYNTHETIC, *args], cwd=cwd, env={**os.environ, **(env or {})},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)


def kneecosim(*args: str, cwd: Path, **popen: object) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "kneecosim.cli", *args], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **popen)


def await_condition(what: str, condition: Callable[[], bool], proc: subprocess.Popen, timeout: float = 60) -> None:
    """Poll ``condition`` until true (bounded); the command must still be running meanwhile."""
    deadline = time.monotonic() + timeout
    while not condition():
        if proc.poll() is not None:
            out, err = proc.communicate()
            raise AssertionError(f"the command ended (exit {proc.returncode}) before {what}: {err[-2000:]}")
        assert time.monotonic() < deadline, f"no {what} within {timeout:g} s"
        time.sleep(0.01)


def stop_and_check_tree(proc: subprocess.Popen, signum: int = signal.SIGTERM) -> tuple[int, str, str]:
    """Send ``signum`` to the command alone (as ``timeout`` or a scheduler does) and collect its exit: within
    :data:`STOP_S`, and no process of its tree left (children seen just before the signal, re-parented or not)."""
    tree = psutil.Process(proc.pid).children(recursive=True)
    t0 = time.monotonic()
    proc.send_signal(signum)
    try:
        stdout, stderr = proc.communicate(timeout=STOP_S)
        took = time.monotonic() - t0
        _, alive = psutil.wait_procs(tree, timeout=max(0.1, STOP_S - took))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        for child in tree:
            if child.is_running():
                child.kill()
    assert not alive, f"processes of the command's tree outlived it: {[(p.pid, p.cmdline()) for p in alive]}"
    return proc.returncode, stdout, stderr


def last_line(stderr: str) -> str:
    assert "Traceback" not in stderr, stderr
    lines = stderr.strip().splitlines()
    assert lines, "nothing on stderr"
    return lines[-1]


# ---------------------------------------------------------------------------------------- case 1: SIGTERM

def trial_files(folder: Path) -> list[Path]:
    return sorted(folder.rglob("trial_*.parquet"))


BATCH_COMMANDS = {
    "batch": (["batch", "--trials", "4", "--workers", "2", "--policy", "zero", "--quiet"], "b", 4),
    "tune": (["tune", "--policy", "zero"], "t", 1),
    "compare": (["compare", "--tuners", "policy-iteration", "--subjects", "AB1", "--seeds", "4", "--workers", "2",
                 "--policy", "zero", "--quiet"], "c", 4),
}


@pytest.mark.timeout(120)
@pytest.mark.parametrize("command", sorted(BATCH_COMMANDS))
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
    # the rerun (fast now) runs exactly the trials that had not finished
    calls.unlink()
    again = synthetic(*argv, cwd=tmp_path, env={CALLS_ENV: str(calls)})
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


# ---------------------------------------------------------------------------------------- case 2: one writer

@pytest.mark.timeout(60)
def test_2_a_second_batch_on_a_folder_is_refused_naming_the_other_process_or_waits(fmu_dir, tmp_path):
    base = ["batch", "--workers", "1", "--policy", "zero", "--quiet", "--fmus", str(fmu_dir), "--out", "b"]
    first = synthetic(*base, "--trials", "3", cwd=tmp_path, env={SLOW_ENV: "3"})
    await_condition("first trial", lambda: len(trial_files(tmp_path / "b")) >= 1, first)
    second = synthetic(*base, "--trials", "2", cwd=tmp_path)
    _, stderr = second.communicate(timeout=60)
    assert second.returncode == 75, stderr
    assert last_line(stderr) == (f"kneecosim batch: error: batch folder b is in use by process {first.pid} (one "
                                 "writer at a time): wait for it to end, pass --wait, or use another folder")
    assert first.poll() is None  # refused before it did anything: the first one goes on
    waiter = synthetic(*base, "--trials", "4", "--wait", cwd=tmp_path)
    _, stderr = waiter.communicate(timeout=60)
    assert first.wait(10) == 0 and waiter.returncode == 0, stderr
    assert f"batch folder b is in use by process {first.pid}: waiting for it to end (--wait)" in stderr
    summary = pd.read_parquet(tmp_path / "b" / "summary.parquet")
    assert summary["trial"].tolist() == [0, 1, 2, 3]
    assert json.loads((tmp_path / "b" / "config.json").read_text())["trials"] == 4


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


# ---------------------------------------------------------------------------------------- case 3: bounded inputs

BOUNDED = [
    (["batch", "--trials", "999999999999"], "--trials 999999999999 must be an integer in [1, 10000]"),
    (["batch", "--seed", "99999999999999999999"], "--seed 99999999999999999999 must be an integer in [0, 4294967295]"),
    (["batch", "--seed", "4294967290", "--trials", "10"],
     "--seed 4294967290 with --trials 10: the last trial's seed 4294967299 is above numpy's seed range "
     "[0, 4294967295]: the first seed must be at most 4294967286"),
    (["batch", "--workers", "0"], "--workers 0 must be an integer in [1, 256]"),
    (["tune", "--seed", "-1"], "--seed -1 must be an integer in [0, 4294967295]"),
    (["tune", "--mode", "human", "--max-updates", "0"], "--max-updates 0 must be an integer in [1, 10000]"),
    (["compare", "--seeds", "100000"], "--seeds 100000 must be an integer in [1, 10000]"),
    (["walk", "--cycles", "1000000"], "--cycles 1000000 must be an integer in [1, 1000]"),
    (["train-policy", "--rounds", "0"], "--rounds 0 must be an integer in [1, 100]"),
    (["train-policy", "--workers", "100000"], "--workers 100000 must be an integer in [1, 256]"),
    (["hil-emulator", "--port", "70000"], "--port 70000 must be an integer in [0, 65535]"),
]


@pytest.mark.timeout(120)
def test_3_every_count_and_seed_is_bounded_at_the_command_line_before_any_work(tmp_path):
    for argv, message in BOUNDED:
        out = [] if argv[0] == "hil-emulator" else ["--out", "o.json" if argv[0] == "train-policy" else "o"]
        t0 = time.monotonic()
        proc = kneecosim(*argv, *out, cwd=tmp_path)
        _, stderr = proc.communicate(timeout=60)
        assert proc.returncode == 2, (argv, stderr)
        assert last_line(stderr) == f"kneecosim {argv[0]}: error: {message}"
        assert len(stderr.strip().splitlines()) == 1, stderr
        assert time.monotonic() - t0 < 30  # refused, not worked on
        assert not [p.name for p in tmp_path.iterdir()], argv  # no folder, no policy, no build/
    # a configuration file's seed, named by the file and the key
    (tmp_path / "big.json").write_text(json.dumps({"seed": 2**32 - 3, "trials": 5}))
    proc = kneecosim("batch", "--config", "big.json", "--policy", "zero", "--out", "o", cwd=tmp_path)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 2 and last_line(stderr) == (
        "kneecosim batch: error: batch config file big.json seed = 4294967293 with trials = 5: the last trial's seed "
        "4294967297 is above numpy's seed range [0, 4294967295]: the first seed must be at most 4294967291"), stderr
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------------------------------- cases 4 and 5: the bench

class Emulator:
    """``kneecosim hil-emulator`` in its own process on a free loopback port; it announces each session."""

    def __init__(self, fmu: Path, *extra: str) -> None:
        self.proc = kneecosim("hil-emulator", "--fmu", str(fmu), "--port", "0", *extra, cwd=fmu.parent)
        line = self.proc.stdout.readline()
        assert "serving" in line, line
        self.address = line.split(" on ")[1].split()[0]

    def await_session(self) -> None:
        line = self.proc.stdout.readline()
        assert "session" in line, line

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.communicate(timeout=10)


@pytest.mark.timeout(120)
@pytest.mark.realtime  # a real-time walk over UDP against an emulator process
def test_4_a_degraded_bench_is_told_on_stderr_and_in_hardware_json(fmu_dir, tmp_path):
    emu = Emulator(fmu_dir / "actuator.fmu", "--loss", "0.5", "--seed", "1")
    try:
        proc = kneecosim("walk", "--cycles", "2", "--actuator", emu.address, "--fmus", str(fmu_dir), "--out", "w",
                         cwd=tmp_path)
        _, stderr = proc.communicate(timeout=90)
    finally:
        emu.stop()
    assert proc.returncode == 0, stderr
    warnings = [line for line in stderr.splitlines() if line.startswith("kneecosim walk: warning: degraded bench: ")]
    assert any("actuator steps were held replies (late or lost; threshold 2.0%)" in w for w in warnings), stderr
    hw = json.loads((tmp_path / "w" / "hardware.json").read_text())
    assert hw["thresholds"] == {"max_held_fraction": 0.02, "max_overrun_fraction": 0.1}
    held = hw["counters"]["held_steps"] / hw["counters"]["sent"]
    assert 0.4 < held < 0.6 and any(f"{held:.1%} of" in d for d in hw["degraded"]), hw
    assert not hw["faulted"] and hw["counters"]["safe_stops"] == 1  # written after the close's SAFE_STOP


@pytest.mark.timeout(120)
@pytest.mark.realtime  # a real-time walk over UDP against an emulator process
@pytest.mark.parametrize("signum, code, line", [(signal.SIGINT, 130, "kneecosim walk: interrupted"),
                                                (signal.SIGTERM, 143, "kneecosim walk: terminated (SIGTERM); "
                                                                      "finished work is kept")])
def test_5_an_interrupted_hardware_walk_keeps_its_record_and_data(fmu_dir, tmp_path, signum, code, line):
    from kneecosim.cosim.hil_emulator import HILEmulator

    # the emulator in this process (a real one on a real socket), so that the test can see the walk's commands
    with HILEmulator(fmu_dir / "actuator.fmu", 0) as emu:
        proc = kneecosim("walk", "--cycles", "20", "--actuator", emu.address, "--fmus", str(fmu_dir), "--out", "w",
                         cwd=tmp_path)
        await_condition("2 s of walking on the bench", lambda: emu.stats.commands >= 2000, proc)
        got, stdout, stderr = stop_and_check_tree(proc, signum)
    assert got == code and last_line(stderr) == line, stderr
    hw = json.loads((tmp_path / "w" / "hardware.json").read_text())
    assert hw["interrupted"] and not hw["faulted"] and hw["counters"]["sent"] >= 2000
    assert hw["counters"]["safe_stops"] == 1  # the close's one SAFE_STOP (docs/hil-protocol.md, section 2)
    ts = pd.read_parquet(tmp_path / "w" / "timeseries.parquet")
    assert len(ts) >= hw["counters"]["sent"] - 1 and (tmp_path / "w" / "gait.parquet").is_file()
    assert "(partial)" in stdout


@pytest.mark.timeout(60)
def test_walk_checks_its_inputs_before_making_its_folder_and_leaves_no_stale_record(fmu_dir, tmp_path):
    (tmp_path / "bad.json").write_text("{")
    broken = tmp_path / "fmus"
    broken.mkdir()
    (broken / "walker.fmu").write_bytes((fmu_dir / "walker.fmu").read_bytes()[:5000])
    for argv, fragment in ((["--impedance", "bad.json"], "bad.json"),
                           (["--subject", "nobody"], "nobody"),
                           (["--fmus", "fmus"], "walker.fmu")):
        proc = kneecosim("walk", "--cycles", "1", *argv, "--out", "w", cwd=tmp_path)
        _, stderr = proc.communicate(timeout=60)
        assert proc.returncode == 2 and fragment in last_line(stderr), stderr
        assert not (tmp_path / "w").exists(), argv
    # a plain walk into an earlier hardware walk's folder: its hardware.json is not this walk's
    (tmp_path / "w").mkdir()
    (tmp_path / "w" / "hardware.json").write_text('{"faulted": true}')
    proc = kneecosim("walk", "--cycles", "1", "--fmus", str(fmu_dir), "--out", "w", cwd=tmp_path)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    assert not (tmp_path / "w" / "hardware.json").exists()


@pytest.mark.timeout(60)
def test_4_trials_on_a_degraded_bench_are_told_by_batch_and_in_the_report(fmu_dir, tmp_path):
    proc = synthetic("batch", "--trials", "2", "--workers", "1", "--policy", "zero", "--quiet", "--fmus",
                     str(fmu_dir), "--out", "b", cwd=tmp_path, env={HELD_ENV: "0.25"})
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    message = ("degraded bench in 2 of 2 trials (trial 0: 25.0% of 10000 actuator steps were held replies (late or "
               "lost; threshold 2.0%)); their numbers come from a link below its thresholds")
    assert f"kneecosim batch: warning: {message}" in stderr.splitlines(), stderr
    report = kneecosim("report", "b", cwd=tmp_path)
    _, stderr = report.communicate(timeout=60)
    assert report.returncode == 0 and last_line(stderr) == f"kneecosim report: warning: {message}", stderr
    assert f"**Warning: {message}.**" in (tmp_path / "b" / "report.md").read_text()


# ---------------------------------------------------------------------------------------- case 6: broken FMUs

def erroring_trial(fmu_dir: Path, spec) -> None:
    raise RuntimeError("the walker FMU is broken")


@pytest.mark.timeout(120)
def test_6_broken_fmus_are_named_before_any_work_and_a_folder_they_made_is_resumed(fmu_dir, tmp_path):
    import shutil

    from kneecosim.batch import BatchConfig, run_batch

    broken = tmp_path / "build" / "fmus"  # the default --fmus of a command run in tmp_path
    broken.mkdir(parents=True)
    shutil.copy(fmu_dir / "actuator.fmu", broken)
    (broken / "walker.fmu").write_bytes((fmu_dir / "walker.fmu").read_bytes()[:5000])  # truncated
    message = f"FMU {str(broken / 'walker.fmu')!r} is not a zip archive (an FMU is a zip file)"  # the user's file
    for argv in (["tune", "--policy", "zero", "--out", "o"],
                 ["compare", "--tuners", "policy-iteration", "--subjects", "AB1", "--policy", "zero", "--out", "o"],
                 ["train-policy", "--out", "o.json"],
                 ["batch", "--out", "o"]):  # the default policy: its training session is not started either
        proc = kneecosim(*argv, cwd=tmp_path)
        _, stderr = proc.communicate(timeout=60)
        assert proc.returncode == 2 and last_line(stderr) == f"kneecosim {argv[0]}: error: {message}", stderr
        assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*")) == [
            "build", "build/fmus", "build/fmus/actuator.fmu", "build/fmus/walker.fmu"], argv

    # a folder made with the broken FMUs before they were checked (every trial errored) is taken with the fixed
    # ones: none of its trials is a result, so nothing is mixed
    made = run_batch(tmp_path / "b", BatchConfig(trials=2, fmu_dir=broken), workers=1, trial_fn=erroring_trial,
                     progress=False)
    assert made["status"].tolist() == ["errored", "errored"]
    proc = synthetic("batch", "--trials", "2", "--workers", "1", "--policy", "zero", "--quiet", "--fmus",
                     str(fmu_dir), "--out", "b", cwd=tmp_path)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    assert "was made with other FMUs, and none of its 2 trials has a result" in stderr
    assert pd.read_parquet(tmp_path / "b" / "summary.parquet")["status"].tolist() == ["converged", "converged"]
    # once it holds results, other FMUs are another configuration again
    with pytest.raises(ValueError, match=r"holds a batch with a different configuration \(fmu_sha256"):
        run_batch(tmp_path / "b", BatchConfig(trials=2, fmu_dir=broken), workers=1, trial_fn=erroring_trial,
                  progress=False)


# ---------------------------------------------------------------------------------------- case 7: smaller

def run(*argv: str, cwd: Path, timeout: float = 60) -> tuple[int, str, str]:
    proc = kneecosim(*argv, cwd=cwd)
    stdout, stderr = proc.communicate(timeout=timeout)
    return proc.returncode, stdout, stderr


def test_7_policy_files_are_checked_for_their_version_and_labels(tmp_path):
    from kneecosim.tuner.tuning import Policy

    gains = {ph: [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]] for ph in ("STF", "STE", "SWF", "SWE")}
    for extra, message in (({"version": 0}, r"version 0 is not one this kneecosim reads \(it reads version 1\)"),
                           ({"version": 2}, "version 2 is not one this kneecosim reads"),
                           ({}, "version None is not one"),
                           ({"version": 1, "state": ["dD_pct", "dP_deg"]},
                            r"state = \['dD_pct', 'dP_deg'\] must be \['dP_deg', 'dD_pct'\] \(the gains' columns\)"),
                           ({"version": 1, "action": ["dB", "dK", "dtheta_e_deg"]},
                            r"action = .* \(the gains' rows\)")):
        path = tmp_path / "p.json"
        path.write_text(json.dumps({"format": "kneecosim-policy", "gains": gains, **extra}))
        with pytest.raises(ValueError, match=f"policy file {path}: {message}"):
            Policy.load(path)
    Policy.zero().save(path)
    assert Policy.load(path).gains.shape == (4, 3, 2)  # what save writes, load reads


@pytest.mark.timeout(120)
def test_7_errors_name_the_file_and_the_thing_as_it_is(fmu_dir, tmp_path):
    for key, value, message in (("trials", 0, "trials = 0 must be an integer in [1, 10000]"),
                                ("spread", 2, "spread = 2 must be a number in [0, 1)"),
                                ("compensation", "yes", "compensation = 'yes' must be true or false"),
                                ("walker_parameters", 5, "walker_parameters = 5 must map names to numbers")):
        (tmp_path / "c.json").write_text(json.dumps({key: value}))
        code, _, stderr = run("batch", "--config", "c.json", "--policy", "zero", "--out", "b", cwd=tmp_path)
        assert code == 2 and last_line(stderr) == f"kneecosim batch: error: batch config file c.json {message}", stderr
    (tmp_path / "d").mkdir()
    code, _, stderr = run("batch", "--policy", "d", "--fmus", str(fmu_dir), "--out", "b", cwd=tmp_path)
    assert code == 2 and last_line(stderr) == "kneecosim batch: error: policy file d is a folder, not a file"
    code, _, stderr = run("walk", "--subject", "d", "--out", "w", cwd=tmp_path)
    assert code == 2 and last_line(stderr) == ("kneecosim walk: error: --subject d is a folder; a subject is a name "
                                               "of models/subjects or a subject file (.toml)")
    # a read-only target is refused before the training session, not after it
    code, _, stderr = run("train-policy", "--fmus", str(fmu_dir), "--out", "/proc/p.json", cwd=tmp_path)
    assert code == 2 and "cannot write into folder of the policy file /proc" in last_line(stderr), stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json", "d"]


@pytest.mark.timeout(60)
def test_7_the_emulator_takes_localhost_as_the_adapter_does(fmu_dir, tmp_path):
    proc = kneecosim("hil-emulator", "--host", "localhost", "--port", "0", "--fmu", str(fmu_dir / "actuator.fmu"),
                     cwd=tmp_path)
    line = proc.stdout.readline()
    code, _, stderr = stop_and_check_tree(proc)
    assert "udp://127.0.0.1:" in line and code == 143, (line, stderr)


@pytest.mark.timeout(120)
def test_7_no_device_at_all_is_exit_1_for_walk_and_tune(fmu_dir, tmp_path):
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:  # a port where nothing answers
        silent.bind(("127.0.0.1", 0))
        address = f"udp://127.0.0.1:{silent.getsockname()[1]}"
        walked = run("walk", "--cycles", "1", "--actuator", address, "--fmus", str(fmu_dir), "--out", "w",
                     cwd=tmp_path)
        tuned = run("tune", "--actuator", address, "--policy", "zero", "--fmus", str(fmu_dir), "--out", "t",
                    cwd=tmp_path)
    assert walked[0] == 1 and "kneecosim walk: error: HILAdapter 'actuator': no WELCOME from" in last_line(walked[2])
    assert tuned[0] == 1, tuned[2]
    assert "kneecosim tune: error: trial faulted: hardware fault at set-up: HILAdapter 'actuator': no WELCOME" in \
        last_line(tuned[2])


@pytest.mark.timeout(60)
def test_7_a_report_of_an_all_errored_batch_prints_no_library_warnings(fmu_dir, tmp_path):
    from kneecosim.batch import BatchConfig, run_batch

    run_batch(tmp_path / "b", BatchConfig(trials=2, fmu_dir=fmu_dir), workers=1, trial_fn=erroring_trial,
              progress=False)
    code, _, stderr = run("report", "b", cwd=tmp_path)
    assert code == 0 and stderr.strip().splitlines() == [
        "kneecosim report: warning: Unfinished batch: 0 of its 2 trials have a result (2 faulted or errored); the "
        "numbers below cover only the trials in the summary. Run `kneecosim batch` on this folder again to finish "
        "it."], stderr


@pytest.mark.timeout(60)
def test_7_no_policy_is_trained_into_another_folder(fmu_dir, tmp_path):
    code, _, stderr = run("batch", "--trials", "1", "--fmus", str(fmu_dir), "--out", "b", cwd=tmp_path)
    assert code == 2 and last_line(stderr) == (
        f"kneecosim batch: error: no policy at build/policy.json (relative to this folder) for the FMUs in {fmu_dir}: "
        f"pass --policy FILE or --policy zero, or train one with `kneecosim train-policy --fmus {fmu_dir} --out "
        "FILE`"), stderr
    assert not [p.name for p in tmp_path.iterdir()]  # no build/, no batch folder


@pytest.mark.timeout(90)
def test_7_tune_and_batch_defaults_are_one_configuration(fmu_dir, tmp_path):
    """``tune``'s default subject ``nominal`` and ``batch``'s default (no subject) are the same walker: either
    command resumes the other's folder, and nothing finished is recomputed."""
    calls = tmp_path / "calls"
    common = ["--policy", "zero", "--fmus", str(fmu_dir), "--out", "d"]
    for argv in (["batch", "--trials", "1", "--workers", "1", "--quiet", *common], ["tune", *common],
                 ["batch", "--trials", "2", "--workers", "1", "--quiet", *common]):
        proc = synthetic(*argv, cwd=tmp_path, env={CALLS_ENV: str(calls)})
        _, stderr = proc.communicate(timeout=60)
        assert proc.returncode == 0, (argv, stderr)
    assert calls.read_text().split() == ["0", "1"]  # trial 0 once, then only trial 1


@pytest.mark.timeout(60)
def test_4_the_thresholds_are_settings_of_batch_and_tune_too(fmu_dir, tmp_path):
    argv = ["--workers", "1", "--policy", "zero", "--quiet", "--fmus", str(fmu_dir), "--out", "b"]
    proc = synthetic("batch", "--trials", "1", *argv, "--max-held-fraction", "0.5", cwd=tmp_path,
                     env={HELD_ENV: "0.25"})
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0 and "degraded" not in stderr, stderr  # 25 % held is within 50 %
    proc = synthetic("tune", "--policy", "zero", "--fmus", str(fmu_dir), "--out", "t", "--max-held-fraction", "0.1",
                     cwd=tmp_path, env={HELD_ENV: "0.25"})
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    assert "kneecosim report: warning: degraded bench in 1 of 1 trials (trial 0: 25.0% of 10000 actuator steps " \
           "were held replies (late or lost; threshold 10.0%))" in stderr, stderr
    assert "threshold 10.0%" in (tmp_path / "t" / "report.md").read_text()
    code, _, stderr = run("batch", "--max-overrun-fraction", "-1", "--out", "b", cwd=tmp_path)
    assert code == 2 and last_line(stderr) == ("kneecosim batch: error: --max-overrun-fraction -1.0 must be a fraction "
                                               "in [0, 1]"), stderr
