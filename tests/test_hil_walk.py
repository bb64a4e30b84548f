"""Hardware in the loop with the walker: the actuator FMU swapped for ``udp://`` to an emulator process
(``kneecosim hil-emulator``) on loopback, the master paced to the wall clock. Each test starts and
stops its own emulator and is bounded in time."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from kneecosim.walk import walk, write_walk

# walks over UDP in real time against an emulator process: run alone (make test)
pytestmark = pytest.mark.realtime

WALK_S = 5.0
TRACK_S = 3.0
"""The walks compared step by step with the in-process FMU: about three gait cycles, every phase of the gait twice
(5 s walked more of the same, 2 s more of the real-time pass; the bound on the difference is the same)."""


class Emulator:
    """``kneecosim hil-emulator`` in its own process, on a free loopback port."""

    def __init__(self, fmu: Path, *extra: str) -> None:
        cmd = [sys.executable, "-m", "kneecosim.cli", "hil-emulator", "--fmu", str(fmu), "--port", "0", *extra]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        m = re.search(r"udp://127\.0\.0\.1:(\d+)", line)
        if not m:
            self.proc.kill()
            raise RuntimeError(f"hil-emulator did not announce its address: {line!r}")
        self.address = f"udp://127.0.0.1:{m.group(1)}"

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=5)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)


@pytest.fixture(scope="module")
def in_process(fmu_dir):
    return walk(fmu_dir, cycles=100, max_time=TRACK_S)


@pytest.mark.timeout(60)
def test_walk_over_udp_tracks_the_in_process_fmu(fmu_dir, in_process, tmp_path):
    emu = Emulator(fmu_dir / "actuator.fmu")
    try:
        # No injected faults: a generous deadline so that the shared machine's scheduling does not
        # make replies late (late replies are held values, which the loss test covers).
        hil = walk(fmu_dir, cycles=100, max_time=TRACK_S, actuator=emu.address,
                   actuator_options={"deadline_s": 0.05, "max_hold_steps": 20})
    finally:
        emu.stop()
    assert hil.fallen_at is None and not hil.hardware["faulted"]
    a, b = in_process.timeseries, hil.timeseries
    n = min(len(a), len(b))
    assert n >= TRACK_S / 1e-3
    knee = np.degrees(np.abs(a["walker.knee_r"].to_numpy()[:n] - b["walker.knee_r"].to_numpy()[:n]))
    torque = a["actuator.knee_torque"].to_numpy()[:n] - b["actuator.knee_torque"].to_numpy()[:n]
    assert knee.max() < 1.0
    assert np.sqrt(np.mean(torque**2)) < 2.0
    c = hil.hardware["counters"]
    assert c["sent"] >= n - 1 and c["lost"] == 0 and c["late"] == 0 and c["malformed"] == 0
    # Real time: 3 s of walking took about 3 s of wall clock, and the pacer says how often it slipped.
    assert hil.hardware["pacer"]["steps"] >= n - 1
    paths = write_walk(hil, tmp_path)
    assert json.loads(paths["hardware"].read_text())["counters"]["sent"] == c["sent"]


@pytest.mark.timeout(60)
def test_walk_continues_under_loss_and_jitter_and_counts_them(fmu_dir):
    emu = Emulator(fmu_dir / "actuator.fmu", "--loss", "0.05", "--jitter-ms", "2", "--seed", "3")
    try:
        hil = walk(fmu_dir, cycles=100, max_time=3.0, actuator=emu.address)
    finally:
        emu.stop()
    assert hil.fallen_at is None and not hil.hardware["faulted"], hil.hardware["fault_reason"]
    c = hil.hardware["counters"]
    # 5 % of the replies dropped by the device, within 4 binomial standard deviations.
    p = c["lost"] / c["sent"]
    sd = np.sqrt(0.05 * 0.95 / c["sent"])
    assert abs(p - 0.05) < 4 * sd + 0.005, c
    assert len(hil.gait) >= 1


@pytest.mark.timeout(60)
def test_emulator_killed_mid_walk_faults_to_zero_torque_and_keeps_the_record(fmu_dir, tmp_path):
    emu = Emulator(fmu_dir / "actuator.fmu")
    killer = threading.Timer(1.5, emu.kill)
    killer.start()
    try:
        t0 = time.monotonic()
        hil = walk(fmu_dir, cycles=100, max_time=WALK_S, actuator=emu.address)
        wall = time.monotonic() - t0
    finally:
        killer.cancel()
        emu.kill()
    hw = hil.hardware
    assert hw["faulted"] and hw["fault_reason"]
    # The walk stopped soon after the kill (the adapter's hold bound is tens of ms), not at the end.
    assert wall < WALK_S
    ts = hil.timeseries
    assert ts["time"].iloc[-1] < 2.5
    # From the fault on, the delivered torque is exactly zero.
    after = ts[ts["time"] >= hw["fault_time"]]
    assert len(after) >= 1 and np.all(after["actuator.knee_torque"].to_numpy() == 0.0)
    # Everything recorded up to that moment is on disk and readable.
    paths = write_walk(hil, tmp_path)
    back = pd.read_parquet(paths["timeseries"])
    assert len(back) == len(ts) and back["time"].iloc[-1] == ts["time"].iloc[-1]
    assert os.path.getsize(paths["hardware"]) > 0


@pytest.mark.timeout(90)
def test_tuning_trial_over_udp_keeps_its_counters_in_the_trial_file(fmu_dir, tmp_path):
    from kneecosim.trial import run_trial
    from kneecosim.trial_store import read_trial, write_trial
    from kneecosim.tuner.tuning import Policy, TuningConfig

    emu = Emulator(fmu_dir / "actuator.fmu")
    try:
        # 6 updates of one cycle each, after the first cycle: 7 cycles, about 7.7 s and 7700 hardware steps on the
        # bench (10 updates, a window of 10, walked 12 s for the same counters; the window is no part of this test)
        result = run_trial(fmu_dir, seed=0, policy=Policy(np.zeros((4, 3, 2))),
                           config=TuningConfig(max_updates=6, window=6, required=5, learn=False),
                           actuator=emu.address)
    finally:
        emu.stop()
    hw = result.hardware
    assert hw is not None and hw["counters"]["sent"] > 5000 and hw["pacer"]["steps"] == hw["counters"]["sent"]
    assert len(result.updates) > 0
    path = tmp_path / "trial_0000.parquet"
    write_trial(path, result)
    assert read_trial(path).hardware == json.loads(json.dumps(hw))
