"""A degraded bench says so (issue 23, case 4): a real emulator with loss for a walk, synthetic trials on a bench
of held replies for batch, tune and the report."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from cli_processes import kneecosim, last_line, run, run_in_process, synthetic, synthetic_in_process
from synthetic_cli import HELD_ENV

# ---------------------------------------------------------------------------------------- case 4: a degraded bench

class Emulator:
    """``kneecosim hil-emulator`` in its own process on a free loopback port."""

    def __init__(self, fmu: Path, *extra: str) -> None:
        self.proc = kneecosim("hil-emulator", "--fmu", str(fmu), "--port", "0", *extra, cwd=fmu.parent)
        line = self.proc.stdout.readline()
        assert "serving" in line, line
        self.address = line.split(" on ")[1].split()[0]

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.communicate(timeout=10)


@pytest.mark.timeout(120)
@pytest.mark.realtime  # a real-time walk over UDP against an emulator process
def test_4_a_degraded_bench_is_told_on_stderr_and_in_hardware_json(fmu_dir, tmp_path):
    emu = Emulator(fmu_dir / "actuator.fmu", "--loss", "0.2", "--seed", "1")
    try:
        proc = kneecosim("walk", "--cycles", "2", "--actuator", emu.address, "--fmus", str(fmu_dir), "--out", "w",
                         cwd=tmp_path)
        _, stderr = proc.communicate(timeout=90)
    finally:
        emu.stop()
    hw = json.loads((tmp_path / "w" / "hardware.json").read_text())
    # A loaded machine's late replies add to the lost ones and may, rarely, fault the walk (21 misses in a row):
    # degraded either way, and said so before the fault's error line.
    assert proc.returncode == (1 if hw["faulted"] else 0), stderr
    warnings = [line for line in stderr.splitlines() if line.startswith("kneecosim walk: warning: degraded bench: ")]
    assert any("hardware steps were held replies (late or lost; threshold 2.0%)" in w for w in warnings), stderr
    assert hw["thresholds"] == {"max_held_fraction": 0.02, "max_overrun_fraction": 0.1}
    held = hw["counters"]["held_steps"] / hw["counters"]["sent"]
    assert held > 0.15 and any(f"{held:.1%} of" in d for d in hw["degraded"]), hw
    # written after the close: its SAFE_STOP counted (one at a healthy close, three at a fault)
    assert hw["counters"]["safe_stops"] == (3 if hw["faulted"] else 1)


@pytest.mark.timeout(60)
def test_4_trials_on_a_degraded_bench_are_told_by_batch_and_in_the_report(fmu_dir, tmp_path):
    proc = synthetic("batch", "--trials", "2", "--workers", "1", "--policy", "zero", "--quiet", "--fmus",
                     str(fmu_dir), "--out", "b", cwd=tmp_path, env={HELD_ENV: "0.25"})
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    message = ("degraded bench in 2 of 2 trials (trial 0: 25.0% of 10000 hardware steps were held replies (late or "
               "lost; threshold 2.0%)); their numbers come from a link below its thresholds")
    assert f"kneecosim batch: warning: {message}" in stderr.splitlines(), stderr
    # the report in this process: the batch's subprocess above is the exit code and stderr a shell sees
    code, _, stderr = run_in_process("report", "b", cwd=tmp_path)
    assert code == 0 and last_line(stderr) == f"kneecosim report: warning: {message}", stderr
    assert f"**Warning: {message}.**" in (tmp_path / "b" / "report.md").read_text()

@pytest.mark.timeout(60)
def test_4_the_thresholds_are_settings_of_batch_and_tune_too(fmu_dir, tmp_path, monkeypatch):
    argv = ["--workers", "1", "--policy", "zero", "--quiet", "--fmus", str(fmu_dir), "--out", "b"]
    # batch in a subprocess: nothing on its stderr says degraded, library or log lines included
    proc = synthetic("batch", "--trials", "1", *argv, "--max-held-fraction", "0.5", cwd=tmp_path,
                     env={HELD_ENV: "0.25"})
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0 and "degraded" not in stderr, stderr  # 25 % held is within 50 %
    # tune's threshold reaches its report: the same command line in this process, without a second start
    code, _, stderr = synthetic_in_process("tune", "--policy", "zero", "--fmus", str(fmu_dir), "--out", "t",
                                           "--max-held-fraction", "0.1", cwd=tmp_path, monkeypatch=monkeypatch,
                                           env={HELD_ENV: "0.25"})
    assert code == 0, stderr
    assert "kneecosim report: warning: degraded bench in 1 of 1 trials (trial 0: 25.0% of 10000 hardware steps " \
           "were held replies (late or lost; threshold 10.0%))" in stderr, stderr
    assert "threshold 10.0%" in (tmp_path / "t" / "report.md").read_text()
    code, _, stderr = run("batch", "--max-overrun-fraction", "-1", "--out", "b", cwd=tmp_path)
    assert code == 2 and last_line(stderr) == ("kneecosim batch: error: --max-overrun-fraction -1.0 must be a fraction "
                                               "in [0, 1]"), stderr
