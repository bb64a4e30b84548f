"""Faults told truthfully (issue 13): each numbered case of the issue, at the command line where it fits
CI's time (``python -m kneecosim.cli ...`` in a subprocess: the exit code, one line naming the cause, no
traceback), else through the same functions in-process with synthetic trials.

The synthetic trial functions are module-level (worker processes import them by reference, as in
``tests/test_batch.py``); side channels to the test are files named by environment variables.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from cli_processes import run_in_process
from test_hil_walk import Emulator as HILEmulatorProcess

from kneecosim.batch import resolve, run_batch
from kneecosim.batch_config import BatchConfig, TrialSpec
from kneecosim.cli import cli_batch
from kneecosim.trial import TrialResult, summarize
from kneecosim.trial_store import (
    CONFIG_FILE,
    SYMMETRY_SUMMARY_COLUMNS,
    batch_verdict,
    read_trial,
    trial_identity,
    trial_path,
)
from kneecosim.tuner.impedance import nominal_impedance
from kneecosim.tuner.symmetry import SYMMETRY_COLUMNS

ROOT = Path(__file__).resolve().parents[1]
CALLS_ENV = "KNEECOSIM_FAULTS_CALLS"
BENCH_ENV = "KNEECOSIM_FAULTS_BENCH"


# ---------------------------------------------------------------------------------------- helpers

def kneecosim(*args: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "kneecosim.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


def in_process(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """:func:`kneecosim` run in this process (``cli_processes.run_in_process``): for the second and later error
    cases of a command, whose subprocess would pay 1-1.5 s of imports each; the first stays a subprocess."""
    code, stdout, stderr = run_in_process(*args, cwd=cwd)
    return subprocess.CompletedProcess(["kneecosim", *args], code, stdout, stderr)


def one_line_error(out: subprocess.CompletedProcess, *fragments: str) -> str:
    """The last stderr line, checked: no traceback, and it names every fragment."""
    assert "Traceback" not in out.stderr and "Traceback" not in out.stdout, out.stderr
    line = out.stderr.strip().splitlines()[-1]
    for f in fragments:
        assert f in line, (f, line)
    return line


def _log_call(spec: TrialSpec) -> None:
    if os.environ.get(CALLS_ENV):
        with open(os.environ[CALLS_ENV], "a") as fh:
            fh.write(f"{spec.trial}\n")


def _result(spec: TrialSpec, status: str, reason: str = "", hardware: dict | None = None) -> TrialResult:
    rows = [dict(k=k, phase=ph, peak_prosthesis_deg=20.0, peak_target_deg=20.0, duration_prosthesis_s=0.3,
                 duration_target_s=0.3, error_peak_deg=1.0 / (k + 1), error_duration_pct=0.5, dK=0.0, dB=0.0,
                 dtheta_e=0.0, K=100.0, B=2.0, theta_e=5.0, cost=1.0)
            for k in range(12) for ph in ("STF", "STE", "SWF", "SWE")]
    df = pd.DataFrame(rows)
    summary = summarize(df, spec.trial, spec.seed, status, reason, 12 if status == "converged" else None, 14)
    return TrialResult(df, summary, [], hardware=hardware)


def converging_trial(fmu_dir: Path, spec: TrialSpec) -> TrialResult:
    """Converged, except seeds ≡ 1 (mod 3), which fail (both are results: never rerun)."""
    _log_call(spec)
    return _result(spec, "failed" if spec.seed % 3 == 1 else "converged", "synthetic")


def bench_trial(fmu_dir: Path, spec: TrialSpec) -> TrialResult:
    """The bench (a file named by $KNEECOSIM_FAULTS_BENCH) is away: trial 0 faults, trial 1 errors; with the
    bench there every trial converges."""
    _log_call(spec)
    if Path(os.environ[BENCH_ENV]).exists():
        return _result(spec, "converged", "synthetic")
    if spec.trial == 0:
        hw = {"counters": {"sent": 10, "lost": 21}, "faulted": True, "fault_reason": "no reply", "fault_time": 1.5,
              "pacer": None}
        return _result(spec, "faulted", "hardware fault at t = 1.500 s: no reply", hardware=hw)
    raise RuntimeError("no WELCOME from the bench")


def broken_trial(fmu_dir: Path, spec: TrialSpec) -> TrialResult:
    raise RuntimeError("the walker FMU is broken")


class Emulator(HILEmulatorProcess):
    """``kneecosim hil-emulator`` in its own process (tests/test_hil_walk.py); it announces each session."""

    def kill_at_session(self) -> None:
        """Wait for the client's session, then ``kill -9`` (the lost device)."""
        line = self.proc.stdout.readline()
        assert "session" in line, line
        time.sleep(0.5)
        self.kill()


def finish_after(proc: subprocess.Popen, emu: Emulator, fault: Callable[[], None], timeout: float,
                 ) -> subprocess.CompletedProcess:
    """Fault the bench (``fault()``, which kills the emulator), then wait for the command's exit; the
    emulator and the command are killed whatever happens."""
    try:
        fault()
        stdout, stderr = proc.communicate(timeout=timeout)
    finally:
        emu.kill()
        if proc.poll() is None:
            proc.kill()
    return subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)


# ---------------------------------------------------------------------------------------- case 1: a lost device

@pytest.mark.timeout(180)
@pytest.mark.realtime  # a real-time walk over UDP against an emulator process
def test_1_lost_device_ends_the_trial_faulted_with_its_record_and_a_non_zero_exit(fmu_dir, tmp_path):
    emu = Emulator(fmu_dir / "actuator.fmu")
    proc = subprocess.Popen([sys.executable, "-m", "kneecosim.cli", "tune", "--actuator", emu.address, "--policy",
                             "zero", "--fmus", str(fmu_dir), "--out", "t"], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)

    def at_first_update() -> None:
        for line in proc.stdout:  # the first update: the trial is walking on the bench
            if line.startswith("k="):
                break
        emu.kill()

    out = finish_after(proc, emu, at_first_update, timeout=120)
    stdout, stderr = out.stdout, out.stderr
    assert out.returncode == 1, stderr
    one_line_error(out, "kneecosim tune: error: trial faulted", "hardware fault", "no reply")
    assert "failed" not in stdout.split("trial 0")[-1].split("\n")[0]
    result = read_trial(trial_path(tmp_path / "t", 0))
    assert result.summary["status"] == "faulted" and "no reply" in result.summary["reason"]
    hw = result.hardware
    assert hw["faulted"] and hw["fault_reason"] and hw["fault_time"] > 0 and hw["counters"]["lost"] > 0
    summary = pd.read_parquet(tmp_path / "t" / "summary.parquet")
    assert summary.loc[0, "status"] == "faulted"
    assert json.loads(summary.loc[0, "hardware"]) == json.loads(json.dumps(hw, sort_keys=True))


# ---------------------------------------------------------------------------------------- case 2: walk after a fault

@pytest.mark.timeout(120)
@pytest.mark.realtime  # a real-time walk over UDP against an emulator process
def test_2_walk_exits_non_zero_naming_the_hardware_fault(fmu_dir, tmp_path):
    emu = Emulator(fmu_dir / "actuator.fmu")
    proc = subprocess.Popen([sys.executable, "-m", "kneecosim.cli", "walk", "--cycles", "20", "--actuator",
                             emu.address, "--fmus", str(fmu_dir), "--out", "w"], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out = finish_after(proc, emu, emu.kill_at_session, timeout=90)
    assert out.returncode == 1, out.stderr
    one_line_error(out, "kneecosim walk: error: the hardware actuator faulted at t =", "no reply")
    assert json.loads((tmp_path / "w" / "hardware.json").read_text())["faulted"]


# ---------------------------------------------------------------------------------------- case 3: mixed folders

def test_3_a_folder_without_its_config_is_taken_only_if_every_trial_file_matches(fmu_dir, tmp_path, caplog):
    base = BatchConfig(trials=3, fmu_dir=fmu_dir)
    done = tmp_path / "done"
    run_batch(done, base, workers=1, trial_fn=converging_trial, progress=False)
    identity = trial_identity(trial_path(done, 0))
    assert identity and all(trial_identity(trial_path(done, i)) == identity for i in range(3))

    copy = tmp_path / "copy"
    shutil.copytree(done, copy)
    (copy / CONFIG_FILE).unlink()
    other = dataclasses.replace(base, compensation=False)
    with pytest.raises(ValueError, match=r"does not exist, and 3 of its 3 result files were not made with this "
                                         r"configuration \(trial_0000.parquet: made with another configuration"):
        run_batch(copy, other, workers=1, trial_fn=converging_trial, progress=False)
    assert not (copy / CONFIG_FILE).exists()  # nothing written

    # a corrupt config.json is no way around it either
    (copy / CONFIG_FILE).write_text("{not json")
    with pytest.raises(ValueError, match="is not readable JSON.*not made with this configuration"):
        run_batch(copy, other, workers=1, trial_fn=converging_trial, progress=False)

    # the configuration that made them resumes the folder (nothing recomputed) and writes its record again
    calls = tmp_path / "calls"
    os.environ[CALLS_ENV] = str(calls)
    try:
        with caplog.at_level(logging.WARNING, "kneecosim.batch"):
            summary = run_batch(copy, base, workers=1, trial_fn=converging_trial, progress=False)
    finally:
        del os.environ[CALLS_ENV]
    assert len(summary) == 3 and not calls.exists()
    assert "carry this configuration's identity" in caplog.text
    assert json.loads((copy / CONFIG_FILE).read_text())["compensation"] is True

    # a trial file of another configuration slipped into a folder is set aside and recomputed
    stranger = tmp_path / "stranger"
    run_batch(stranger, dataclasses.replace(other, trials=1), workers=1, trial_fn=converging_trial, progress=False)
    shutil.copy(trial_path(stranger, 0), trial_path(done, 0))
    run_batch(done, base, workers=1, trial_fn=converging_trial, progress=False)
    assert (trial_path(done, 0).parent / "trial_0000.parquet.corrupt").exists()
    assert trial_identity(trial_path(done, 0)) == identity


# ---------------------------------------------------------------------------------------- case 4: tuning settings

def test_4_tuning_settings_are_checked_by_type_at_the_command_line(fmu_dir, tmp_path):
    cases = {'learn = "no"': "tuning learn = 'no' must be true or false",
             "window = 10.5": "tuning window = 10.5 must be an integer",
             'window = "ten"': "tuning window = 'ten' must be an integer"}
    for i, (line, message) in enumerate(cases.items()):
        (tmp_path / f"t{i}.toml").write_text(f"[tuning]\n{line}\n")
        out = (kneecosim if i == 0 else in_process)("batch", "--config", f"t{i}.toml", "--policy", "zero", "--fmus",
                                                    str(fmu_dir), "--trials", "1", "--out", f"b{i}", cwd=tmp_path)
        assert out.returncode == 2
        one_line_error(out, f"batch config file t{i}.toml", message)
        assert not (tmp_path / f"b{i}").exists()


def test_4_tuning_settings_in_code_are_checked_too():
    from kneecosim.tuner.tuning import TuningConfig

    for bad, message in ((dict(learn="no"), "learn = 'no' must be true or false"),
                         (dict(forgetting=2.0), r"forgetting = 2.0 must be in \(0, 1\]"),
                         (dict(Rx=(1.0, math.nan)), "Rx = .* must be .*2 finite numbers")):
        with pytest.raises(ValueError, match=message):
            BatchConfig(tuning=TuningConfig(**bad))
    with pytest.raises(ValueError, match="tuning exploration = .* must be a list of 3 finite numbers"):
        BatchConfig.from_mapping({"tuning": {"exploration": [0.1, "x", 0.1]}})
    assert BatchConfig.from_mapping({"tuning": {"learn": False, "window": 12, "required": 9}}).tuning.window == 12


def test_4_walker_and_actuator_parameters_are_checked_against_the_fmus(fmu_dir):
    with pytest.raises(ValueError, match="walker_parameters\\['no_such'\\]: walker.fmu has no parameter"):
        resolve(BatchConfig(fmu_dir=fmu_dir, walker_parameters={"no_such": 1.0}))
    with pytest.raises(ValueError, match="actuator_parameters\\['rotor_inertia'\\] = -1.0 is outside"):
        resolve(BatchConfig(fmu_dir=fmu_dir, actuator_parameters={"rotor_inertia": -1.0}))


# ---------------------------------------------------------------------------------------- case 5: errored trials

def test_5_faulted_and_errored_trials_are_retried_and_results_are_not(fmu_dir, tmp_path, capsys):
    bench, calls = tmp_path / "bench", tmp_path / "calls"
    os.environ.update({BENCH_ENV: str(bench), CALLS_ENV: str(calls)})
    try:
        # one worker: the batch runs in this process (what is retried is the folder's business, not the executor's:
        # a pool's start here cost two spawned imports of this module per batch)
        args = argparse.Namespace(out=str(tmp_path / "b"), trials=2, fmus=str(fmu_dir), quiet=True, policy="zero",
                                  workers=1)
        assert cli_batch(args, trial_fn=bench_trial) == 1
        err = capsys.readouterr().err
        assert "1 of 2 trials faulted (trial 0: hardware fault at t = 1.500 s: no reply)" in err
        s = pd.read_parquet(tmp_path / "b" / "summary.parquet")
        assert s["status"].tolist() == ["faulted", "errored"] and json.loads(s.loc[0, "hardware"])["faulted"]
        bench.touch()  # the bench is back: both are run again
        assert cli_batch(args, trial_fn=bench_trial) == 0
        assert calls.read_text().split() == ["0", "1", "0", "1"]
        calls.unlink()
        # converged and failed trials are results: a resume runs none of them
        args3 = argparse.Namespace(out=str(tmp_path / "c"), trials=3, fmus=str(fmu_dir), quiet=True, policy="zero",
                                   workers=1)
        assert cli_batch(args3, trial_fn=converging_trial) == 0
        assert cli_batch(args3, trial_fn=converging_trial) == 0
        assert sorted(calls.read_text().split()) == ["0", "1", "2"]
        assert pd.read_parquet(tmp_path / "c" / "summary.parquet")["status"].tolist() == ["converged", "failed",
                                                                                         "converged"]
    finally:
        for k in (BENCH_ENV, CALLS_ENV):
            os.environ.pop(k, None)


def test_5_a_batch_whose_every_trial_errored_exits_non_zero_naming_the_cause(fmu_dir, tmp_path):
    args = argparse.Namespace(out=str(tmp_path / "b"), trials=2, fmus=str(fmu_dir), quiet=True, policy="zero",
                              workers=1)
    assert cli_batch(args, trial_fn=broken_trial) == 1
    code, why = batch_verdict(pd.read_parquet(tmp_path / "b" / "summary.parquet"))
    assert code == 1 and why.startswith("every trial errored (trial 0: RuntimeError: the walker FMU is broken)")


@pytest.mark.timeout(180)
def test_5_broken_fmus_at_the_command_line(fmu_dir, tmp_path):
    broken = tmp_path / "fmus"
    broken.mkdir()
    shutil.copy(fmu_dir / "actuator.fmu", broken)
    (broken / "walker.fmu").write_bytes((fmu_dir / "walker.fmu").read_bytes()[:5000])  # truncated
    out = kneecosim("batch", "--policy", "zero", "--fmus", str(broken), "--trials", "2", "--workers", "1",
                    "--quiet", "--out", "b", cwd=tmp_path)
    # checked before the first trial (issue 23, case 6), naming the user's file, not a worker's copy
    assert out.returncode == 2, out.stderr
    one_line_error(out, f"kneecosim batch: error: FMU {str(broken / 'walker.fmu')!r} is not a zip archive")
    assert not (tmp_path / "b").exists()


# ---------------------------------------------------------------------------------------- case 6: clipped impedance

def test_6_a_clipped_initial_impedance_is_warned_about_in_degrees(fmu_dir, tmp_path, caplog):
    table = nominal_impedance().to_json()
    table["STF"]["K"] = -10.0
    table["SWE"]["theta_e_deg"] = 500.0
    path = tmp_path / "start.json"
    path.write_text(json.dumps(table))
    with caplog.at_level(logging.WARNING, "kneecosim.batch"):
        resolve(BatchConfig(fmu_dir=fmu_dir, initial_impedance=path))
    assert "clipped to the safe bounds" in caplog.text and "K of STF = -10" in caplog.text
    assert re.search(r"theta_e of SWE = 500° outside \[-?[\d.]+°, [\d.]+°\]", caplog.text), caplog.text
    table["STF"]["K"] = True
    path.write_text(json.dumps(table))
    out = kneecosim("tune", "--initial-impedance", str(path), "--policy", "zero", "--fmus", str(fmu_dir),
                    "--out", "t", cwd=tmp_path)
    assert out.returncode == 2
    one_line_error(out, str(path), "STF.K = True must be a finite number")


# ---------------------------------------------------------------------------------------- case 7: no tracebacks

def test_7_file_system_and_port_errors_are_one_line(fmu_dir, tmp_path):
    (tmp_path / "afile").write_text("x")
    t0 = time.monotonic()
    out = kneecosim("walk", "--cycles", "20", "--fmus", str(fmu_dir), "--out", "afile", cwd=tmp_path)
    assert out.returncode == 2 and time.monotonic() - t0 < 30  # refused before it walks
    one_line_error(out, "output folder afile exists and is not a folder")
    out = in_process("walk", "--cycles", "2", "--fmus", str(fmu_dir), "--out", "afile/sub", cwd=tmp_path)
    assert out.returncode == 2
    one_line_error(out, "cannot create output folder afile/sub: Not a directory")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        out = in_process("hil-emulator", "--port", str(port), "--fmu", str(fmu_dir / "actuator.fmu"), cwd=tmp_path)
    assert out.returncode == 2
    one_line_error(out, f"cannot bind udp://127.0.0.1:{port}", "Address already in use")


def test_7_a_read_only_output_folder_is_refused_before_any_work(tmp_path, monkeypatch):
    import errno

    from kneecosim.files import ensure_folder

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    with pytest.raises(ValueError, match="cannot write into output folder .*: Read-only file system"):
        ensure_folder(tmp_path / "out")


@pytest.mark.timeout(120)
def _signal_dispositions(pid: int) -> str:
    """The ``Sig*`` lines of ``/proc/PID/status`` for each of the process's threads (blocked, ignored, caught), and
    the process's ``SigPnd``/``ShdPnd``: a signal that has no effect shows there why."""
    lines = []
    for task in sorted(Path(f"/proc/{pid}/task").glob("*")):
        try:
            status = (task / "status").read_text().splitlines()
        except OSError:
            continue
        name = next((ln.split(None, 1)[-1] for ln in status if ln.startswith("Name:")), "?")
        sig = " ".join(ln.replace("\t", " ") for ln in status if ln[:3] in ("Sig", "Shd"))
        lines.append(f"  thread {task.name} ({name}): {sig}")
    return "\n".join(lines) or "  (no /proc entry)"


def test_7_ctrl_c_on_a_batch_prints_one_line_and_keeps_what_finished(fmu_dir, tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "kneecosim.cli", "batch", "--policy", "zero", "--fmus",
                             str(fmu_dir), "--trials", "8", "--workers", "2", "--out", "b"], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    trials = tmp_path / "b" / "trials"
    try:
        # Ctrl-C once the first trial has finished: with 8 trials on 2 workers, others are still running then,
        # however fast this machine is (a fixed delay would race the batch's end).
        deadline = time.monotonic() + 90
        while not (trials.is_dir() and any(trials.glob("trial_*.parquet"))):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no trial finished within 90 s"
            time.sleep(0.01)
        # Once in some ten runs the signal had no effect (the batch ran to its end, exit 0): what the batch's
        # threads block, ignore and catch when it is sent is kept for the failure's message.
        dispositions = _signal_dispositions(proc.pid)
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C in a terminal: the whole process group
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    finished = sorted(trials.glob("trial_*.parquet"))
    assert proc.returncode == 130, f"{stderr}\nthe batch's signal masks when SIGINT was sent:\n{dispositions}"
    assert 1 <= len(finished) < 8, [p.name for p in finished]  # what had finished is kept, the rest did not run
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    assert stderr.strip().splitlines()[-1] == "kneecosim batch: interrupted"
    assert (tmp_path / "b" / CONFIG_FILE).is_file()


# ---------------------------------------------------------------------------------------- case 8: unfinished batches

def test_8_report_says_a_batch_is_unfinished_and_a_folder_is_never_shrunk(fmu_dir, tmp_path, caplog):
    folder = tmp_path / "b"
    run_batch(folder, BatchConfig(trials=8, fmu_dir=fmu_dir), workers=1, trial_fn=converging_trial, progress=False)
    with caplog.at_level(logging.WARNING, "kneecosim.batch"):
        summary = run_batch(folder, BatchConfig(trials=4, fmu_dir=fmu_dir), workers=1, trial_fn=converging_trial,
                            progress=False)
    assert len(summary) == 8 and "holds 8 trials" in caplog.text and "never shrunk" in caplog.text
    assert json.loads((folder / CONFIG_FILE).read_text())["trials"] == 8

    # an interrupted batch: 3 of its 8 trials finished (the summary is rewritten after every trial)
    part = tmp_path / "part"
    shutil.copytree(folder, part)
    pd.read_parquet(part / "summary.parquet").iloc[:3].to_parquet(part / "summary.parquet", index=False)
    out = kneecosim("report", "part", cwd=tmp_path)
    assert out.returncode == 0
    line = one_line_error(out, "kneecosim report: warning: Unfinished batch: 3 of its 8 trials have a result",
                          "5 have not run")
    assert line
    assert "Unfinished batch" in (part / "report.md").read_text()


# ---------------------------------------------------------------------------------------- case 9: policy files

def test_9_policy_file_errors_name_the_file_the_phase_and_the_entry(fmu_dir, tmp_path):
    from kneecosim.tuner.tuning import Policy

    good = {ph: [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]] for ph in ("STF", "STE", "SWF", "SWE")}
    cases = {"nan": ({**good, "SWF": [[0.0, 0.0], [float("nan"), 0.0], [0.0, 0.0]]},
                     r"gains SWF\[1\]\[0\] = nan must be a finite number"),
             "shape": ({**good, "STE": [[0.0, 0.0], [0.0]]}, r"gains STE = .* must be a 3 × 2 list"),
             "string": ({**good, "SWE": [[0.0, "x"], [0.0, 0.0], [0.0, 0.0]]},
                        r"gains SWE\[0\]\[1\] = 'x' must be a finite number")}
    for name, (gains, message) in cases.items():
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps({"format": "kneecosim-policy", "version": 1, "gains": gains}))
        with pytest.raises(ValueError, match=f"policy file {re.escape(str(path))}: {message}"):
            Policy.load(path)
    out = kneecosim("batch", "--policy", "nan.json", "--fmus", str(fmu_dir), "--trials", "1", "--out", "b",
                    cwd=tmp_path)
    assert out.returncode == 2
    one_line_error(out, "policy file nan.json: gains SWF[1][0] = nan must be a finite number")


# ---------------------------------------------------------------------------------------- case 10: smaller

def test_10_walk_files_are_readable_by_all(fmu_dir, tmp_path):
    from kneecosim.walk import walk, write_walk

    paths = write_walk(walk(fmu_dir, cycles=1, max_time=1.5), tmp_path / "w")
    for path in paths.values():
        assert path.stat().st_mode & 0o777 == 0o644, path


def test_10_extraction_folders_of_a_killed_process_are_removed_later(actuator_fmu, tmp_path):
    hold = ("import sys, time; from kneecosim.cosim.fmu_component import acquire_fmu; "
            "u = acquire_fmu(sys.argv[1]); print(u.directory, flush=True); time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", hold, str(actuator_fmu)], stdout=subprocess.PIPE, text=True)
    folder = Path(proc.stdout.readline().strip())
    assert folder.is_dir()
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    assert folder.is_dir()  # nothing cleaned up by a process killed with -9
    later = ("import sys; from kneecosim.cosim.fmu_component import acquire_fmu, release_fmu; "
             "release_fmu(acquire_fmu(sys.argv[1]))")
    subprocess.run([sys.executable, "-c", later, str(actuator_fmu)], check=True, timeout=60)
    assert not folder.exists()


def test_subject_files_name_the_file_and_the_key(tmp_path):
    from kneecosim.models.subjects import load_subject

    for text, message in (("speed = 1.2\nparameters = 5\n", "parameters = 5 must be a table"),
                          ("speed = [1\n", "does not parse as TOML"),
                          ('speed = "fast"\n', "speed = 'fast' must be a number")):
        path = tmp_path / "s.toml"
        path.write_text(text)
        with pytest.raises(ValueError, match=f"subject file {re.escape(str(path))}.*{message}"):
            load_subject(str(path))


def test_errored_results_round_trip_and_old_trial_files_still_read(fmu_dir, tmp_path):
    """A trial file written before the summary had its hardware column and before gait symmetry was recorded
    still reads (so does its folder)."""
    import pyarrow.parquet as pq

    folder = tmp_path / "b"
    run_batch(folder, BatchConfig(trials=1, fmu_dir=fmu_dir), workers=1, trial_fn=converging_trial, progress=False)
    path = trial_path(folder, 0)
    table = pq.read_table(path)
    meta = dict(table.schema.metadata)
    payload = json.loads(meta[b"kneecosim.trial"])
    del payload["summary"]["hardware"], payload["config_identity"]
    for c in SYMMETRY_SUMMARY_COLUMNS:  # and before gait symmetry was recorded
        del payload["summary"][c]
    meta[b"kneecosim.trial"] = json.dumps(payload).encode()
    table = table.drop_columns(list(SYMMETRY_COLUMNS))
    pq.write_table(table.replace_schema_metadata(meta), path)
    old = read_trial(path)
    assert old.summary["hardware"] is None and trial_identity(path) is None
    assert np.isnan(old.summary["sym_si_step_length_final"]) and old.updates["sym_si_step_length"].isna().all()
    summary = run_batch(folder, BatchConfig(trials=1, fmu_dir=fmu_dir), workers=1, trial_fn=converging_trial,
                        progress=False)
    assert summary["status"].tolist() == ["converged"]
    assert np.isnan(summary.loc[0, "rmse_peak_initial_STF"]) or summary.loc[0, "rmse_peak_initial_STF"] > 0


# ---------------------------------------------------------------------------------------- issue 11, the command line

def test_policy_zero_is_a_reserved_word_and_batch_defaults_to_the_trained_policy(tmp_path, monkeypatch):
    import kneecosim.cli as cli

    trained = tmp_path / "trained.json"
    monkeypatch.setattr(cli, "_default_policy", lambda fmu_dir: trained)
    seen = {}
    def fake_cli_batch(args, policy):
        seen["policy"] = policy
        return 0

    monkeypatch.setattr(cli, "cli_batch", fake_cli_batch)
    (tmp_path / "cfg.toml").write_text('policy = "zero"\n')
    (tmp_path / "own.toml").write_text('policy = "own.json"\n')
    for argv, expected in ((["--policy", "zero"], None), ([], trained), (["--policy", "p.json"], Path("p.json")),
                           (["--config", str(tmp_path / "cfg.toml")], None),
                           (["--config", str(tmp_path / "own.toml")], tmp_path / "own.json")):
        seen.clear()
        cli.main(["batch", "--trials", "1", "--out", str(tmp_path / "b"), *argv])
        assert seen["policy"] == expected, argv
    for command in ("batch", "tune", "compare"):
        sub = subprocess.run([sys.executable, "-m", "kneecosim.cli", command, "--help"], capture_output=True,
                             text=True, timeout=60)
        text = " ".join(sub.stdout.split())
        assert "'zero' (a reserved word: zero gains" in text, (command, text)


def test_compare_takes_a_batch_configuration_and_flags_override_it(fmu_dir, tmp_path, monkeypatch):
    import kneecosim.compare as compare

    subject = tmp_path / "walker.toml"
    shutil.copy(ROOT / "models" / "subjects" / "AB1.toml", subject)
    (tmp_path / "scenario.toml").write_text(
        f'spread = 0.3\ntrials = 3\nsubject = "{subject.name}"\ncompensation = false\n'
        'actuator_parameters = {rotor_inertia = 0.0}\n[tuning]\nlearn = false\n')
    captured = {}

    def fake_run(out_dir, config, **kwargs):
        captured["config"] = config
        return compare.comparison_frame([])

    monkeypatch.setattr(compare, "run_comparison", fake_run)
    monkeypatch.setattr(compare, "comparison_table", lambda *a, **k: "")
    from kneecosim.cli import add_compare_arguments

    args = add_compare_arguments(argparse.ArgumentParser()).parse_args(
        ["--out", str(tmp_path / "c"), "--config", str(tmp_path / "scenario.toml"), "--tuners", "policy-iteration",
         "--spread", "0.1", "--fmus", str(fmu_dir)])
    assert compare.cli_compare(args, policy=None) == 0
    config = captured["config"]
    assert config.seeds == 3 and config.spread == 0.1 and config.policy is None  # --spread wins over the file
    assert config.subjects == (str(subject),) and config.tuning.learn is False
    batch = config.batch(config.subjects[0])
    assert batch.compensation is False and dict(batch.actuator_parameters) == {"rotor_inertia": 0.0}
    assert batch.spread == 0.1 and dict(batch.walker_values()) == dict(BatchConfig(subject="AB1").walker_values())
    assert compare.tuner_folder(tmp_path, "policy-iteration", str(subject)).name == "walker"


def test_subject_may_be_a_file(tmp_path):
    from kneecosim.models.subjects import load_subject, read_subject

    path = tmp_path / "mine.toml"
    shutil.copy(ROOT / "models" / "subjects" / "AB2.toml", path)
    assert load_subject(str(path)) == load_subject("AB2") and read_subject(str(path)).name == "mine"
    out = kneecosim("walk", "--subject", str(tmp_path / "none.toml"), "--out", "w", cwd=tmp_path)
    assert out.returncode == 2
    one_line_error(out, f"subject file {tmp_path / 'none.toml'} does not exist")


@pytest.mark.parametrize("order", ["import kneecosim, gymnasium", "import gymnasium, kneecosim"])
def test_gymnasium_make_builds_the_tuning_environment(fmu_dir, order):
    code = (f"{order}\n"
            f"env = gymnasium.make('kneecosim/Tuning-v0', fmu_dir={str(fmu_dir)!r}, spread=0.1)\n"
            "from kneecosim.env import TuningEnv\n"  # after make: the id was registered without it
            "assert isinstance(env.unwrapped, TuningEnv) and env.unwrapped.spread == 0.1\n"
            "print('ok')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
