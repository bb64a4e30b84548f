"""Hardware in the loop on loopback: the adapter against the emulator serving the real actuator FMU,
a scripted device for exact packet accounting, the device watchdog, and real-time pacing.

Every emulator, scripted device and process is stopped by the test that started it; every test is
bounded by a timeout. Measured figures are printed (``pytest -s``) for the report.
"""

from __future__ import annotations

import math
import random
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from kneecosim.cosim.component import Component, ComponentError
from kneecosim.cosim.fmu_component import FMUComponent
from kneecosim.cosim.hardware import HardwareAdapter
from kneecosim.cosim.hil import HILAdapter, HILCounters, parse_udp_address
from kneecosim.cosim.hil_protocol import (
    PACKET_SIZE,
    Command,
    Error,
    ErrorCode,
    Hello,
    Mode,
    PacketType,
    Reply,
    Status,
    Welcome,
    decode,
    encode,
)
from kneecosim.cosim.realtime import RealTimePacer, realtime_scheduling
from kneecosim.hil_channels import ACTUATOR_CHANNELS
from kneecosim.hil_emulator import HILEmulator
from kneecosim.models.gait_reference import knee_trajectory

H = 0.001
N_REF = 3000  # 3 s of walking at 1 kHz (2.7 gait cycles of 1.1 s)
TRAJ = knee_trajectory(np.arange(N_REF) * H)

# the adapter, the emulator and the pacer run against the wall clock: run alone (make test)
pytestmark = [pytest.mark.timeout(60), pytest.mark.realtime]


def _drive(component: Component, n: int, inputs: Callable[[int], tuple[float, float, float]] | None = None,
           start: int = 0) -> np.ndarray:
    """Step ``component`` ``n`` base steps over the knee trajectory; the first 7 outputs of each step."""
    out = np.empty((n, 7))
    for i in range(n):
        k = start + i
        u = inputs(k) if inputs is not None else (TRAJ.torque[k], TRAJ.angle[k], TRAJ.velocity[k])
        component.set_inputs(np.array(u, dtype=float))
        component.step(k * H, H)
        out[i] = component.get_outputs()[:7]
    return out


@pytest.fixture(scope="module")
def reference(actuator_fmu: Path) -> np.ndarray:
    """The actuator FMU in process over the trajectory: what the HIL runs must reproduce."""
    fmu = FMUComponent(actuator_fmu, "actuator")
    try:
        fmu.setup(0.0, {})
        return _drive(fmu, N_REF)
    finally:
        fmu.close()


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def _wait_for(cond: Callable[[], bool], timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.002)
    return cond()


# ------------------------------------------------------------------------------------------ addresses


def test_parse_udp_address() -> None:
    assert str(parse_udp_address("udp://127.0.0.1:5005")) == "udp://127.0.0.1:5005"
    assert parse_udp_address("udp://localhost:1").host == "127.0.0.1"
    assert parse_udp_address("UDP://10.0.0.7:65535").port == 65535
    for bad, match in [
        ("tcp://127.0.0.1:5005", "must start with 'udp://'"), ("127.0.0.1:5005", "must start"),
        ("udp://127.0.0.1", "HOST:PORT"), ("udp://:5005", "HOST:PORT"), ("udp://127.0.0.1:0", "port '0'"),
        ("udp://127.0.0.1:65536", "port '65536'"), ("udp://127.0.0.1:50x", "port '50x'"),
        ("udp://device.lan:5005", "host names are not resolved"), ("udp://0.0.0.0:5005", "not 0.0.0.0"),
        ("udp://255.255.255.255:5005", "broadcast"), ("udp://224.0.0.1:5005", "multicast"),
        ("udp://127.0.0.1:5005/x", "no path"), ("udp://[::1]:5005", "no path, query, user or IPv6"),
    ]:
        with pytest.raises(ValueError, match=re.escape(match)):
            parse_udp_address(bad)
    with pytest.raises(ValueError, match="max_hold_steps = -1"):
        HILAdapter("udp://127.0.0.1:5005", max_hold_steps=-1, name="actuator", channels=ACTUATOR_CHANNELS)
    with pytest.raises(ValueError, match="deadline_s = 0"):
        HILAdapter("udp://127.0.0.1:5005", deadline_s=0, name="actuator", channels=ACTUATOR_CHANNELS)


def test_udp_source_is_registered_for_systems() -> None:
    from kneecosim.cosim.system import SystemConfigError, make_component

    comp = make_component("fmu", "udp://127.0.0.1:5999", "actuator", Path("."),
                          {"deadline_s": 0.01, "channels": "kneecosim.hil_channels:ACTUATOR_CHANNELS"})
    assert isinstance(comp, HILAdapter) and isinstance(comp, Component) and isinstance(comp, HardwareAdapter)
    assert comp.deadline_s == 0.01 and comp.name == "actuator" and comp.channels is ACTUATOR_CHANNELS
    assert comp.inputs == ("torque_command", "knee_angle", "knee_velocity")
    assert comp.outputs == ("knee_torque", "motor_current", "motor_voltage", "motor_speed", "screw_force",
                            "moment_arm", "saturated", "device_knee_angle", "device_knee_velocity", "hil_held",
                            "hil_faulted", "hil_round_trip")
    # without channels, the protocol's own fields
    generic = make_component("udp", "udp://127.0.0.1:5999", "bench", Path("."), {})
    assert generic.inputs == ("effort_command", "sim_position", "sim_velocity")
    assert generic.outputs == ("position", "velocity", "effort", "current", "voltage", "speed", "aux_0", "aux_1",
                               "saturated", "hil_held", "hil_faulted", "hil_round_trip")
    generic.close()
    comp.close()
    with pytest.raises(SystemConfigError, match="not a HILChannels"):
        make_component("udp", "udp://127.0.0.1:5999", "actuator", Path("."), {"channels": "kneecosim.signals:KNEE_R"})
    with pytest.raises(SystemConfigError, match=r"udp options \['deadline'\] are unknown"):
        make_component("udp", "udp://127.0.0.1:5999", "actuator", Path("."), {"deadline": 0.01})
    with pytest.raises(SystemConfigError, match="port '0'"):
        make_component("udp", "udp://127.0.0.1:0", "actuator", Path("."), {})


# ------------------------------------------------------------------------------------------ against the emulator


def test_adapter_matches_in_process_fmu(actuator_fmu: Path, reference: np.ndarray) -> None:
    with HILEmulator(actuator_fmu) as emu:
        adapter = HILAdapter(emu.address, deadline_s=0.05, name="actuator", channels=ACTUATOR_CHANNELS)
        try:
            adapter.setup(0.0, {})
            assert adapter.device_watchdog_s == pytest.approx(0.05)
            t0 = time.perf_counter()
            y = _drive(adapter, N_REF)
            wall = time.perf_counter() - t0
            c = adapter.drain(0.02)
            stats = emu.stats  # before close(), whose SAFE_STOP is one more command
        finally:
            adapter.close()
    err = y - reference
    torque_rms, torque_max = _rms(err[:, 0]), float(np.abs(err[:, 0]).max())
    print(f"\nHIL vs in-process over {N_REF} steps: torque RMS {torque_rms:.3g} N·m, max {torque_max:.3g} N·m; "
          f"{wall / N_REF * 1e6:.0f} µs per step; {c}")
    assert not adapter.faulted
    assert c.sent == N_REF and c.lost == 0 and c.malformed == c.unexpected == c.duplicate == 0
    assert c.sent == c.answered + c.timeouts
    assert stats.commands == N_REF and stats.replies_dropped == 0
    # float32 on the wire is the only difference; a late reply (a loaded machine) would cost one held step
    assert torque_rms < 0.05, "delivered torque must match the in-process FMU"
    assert torque_rms < 2.0
    scale = np.abs(reference).max(axis=0)
    assert np.all(_rms_cols(err) <= 0.01 * scale + 1e-9)  # every output within 1 % of its range (RMS)
    assert np.abs(reference[:, 0]).max() > 20  # the trajectory really loads the actuator


def _rms_cols(a: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(np.square(a), axis=0))


def test_swapping_the_fmu_for_udp_in_a_system_changes_no_code(actuator_fmu: Path) -> None:
    """The same system built from ``fmu = path`` and from ``udp = address`` (with the actuator's channels as its
    option, as a system file gives them) gives the same knee torque."""
    from kneecosim.cosim.master import Execution
    from kneecosim.cosim.python_component import FunctionComponent
    from kneecosim.cosim.system import System, make_component

    def gait(t: float, h: float, u: np.ndarray) -> tuple[float, float, float]:
        r = knee_trajectory(np.array([t]))
        return float(r.torque[0]), float(r.angle[0]), float(r.velocity[0])

    def run(source: str, options: dict) -> tuple[np.ndarray, Component]:
        system = System(H)
        system.add(FunctionComponent("gait", gait, inputs=(), outputs=("torque", "angle", "velocity")))
        actuator = system.add(make_component("fmu", source, "actuator", actuator_fmu.parent, options))
        system.connect("gait.torque -> actuator.torque_command", "gait.angle -> actuator.knee_angle",
                       "gait.velocity -> actuator.knee_velocity")
        ex = Execution(system)
        i = ex.index("actuator.knee_torque")
        torque: list[float] = []
        ex.add_observer(lambda j, t, v: torque.append(float(v[i])))
        ex.initialize()
        ex.run_until(0.5)
        system.close()
        return np.array(torque), actuator

    in_process, _ = run(actuator_fmu.name, {})
    with HILEmulator(actuator_fmu) as emu:
        # A deadline far beyond a round trip: this test is about the system's code, not the link's timing, and
        # with the default 2 ms a stall of this shared host's (1-10 ms wake-ups, measured) holds an output.
        over_udp, adapter = run(emu.address, {"channels": "kneecosim.hil_channels:ACTUATOR_CHANNELS",
                                              "deadline_s": 0.2})
    assert isinstance(adapter, HILAdapter)
    assert adapter.counters.timeouts == 0
    assert len(over_udp) == len(in_process) == 501
    # [1:]: before its first reply the adapter outputs zeros, the FMU its initial outputs
    assert _rms(over_udp[1:] - in_process[1:]) < 0.05 and np.abs(in_process).max() > 5


def test_second_trial_resets_device_and_counts(actuator_fmu: Path, reference: np.ndarray) -> None:
    with HILEmulator(actuator_fmu) as emu:
        adapter = HILAdapter(emu.address, deadline_s=0.05, name="actuator", channels=ACTUATOR_CHANNELS)
        try:
            adapter.setup(0.0, {})
            _drive(adapter, 300)
            first_session = adapter._session
            adapter.setup(0.0, {})  # a new trial: new session, the device's model back at its initial state
            assert adapter._session != first_session and adapter.counters.sent == 0
            y = _drive(adapter, 100)
            rt = adapter.get_outputs()[adapter.outputs.index("hil_round_trip")]
            c = adapter.counters
        finally:
            adapter.close()
        assert _wait_for(lambda: bool(emu.status & Status.SAFE_STOP), 1.0)  # close() stopped the device
        assert emu.stats.hellos == 2
    assert c.sent == c.answered == 100
    assert _rms(y[:, 0] - reference[:100, 0]) < 0.05
    assert 0 < rt < 0.05


def test_loss_jitter_and_duplicates_are_counted(actuator_fmu: Path, reference: np.ndarray) -> None:
    n, loss, dup = 2000, 0.05, 0.02
    with HILEmulator(actuator_fmu, loss=loss, jitter_ms=2.0, duplicate=dup, seed=7) as emu:
        adapter = HILAdapter(emu.address, deadline_s=0.005, max_hold_steps=50,
                             name="actuator", channels=ACTUATOR_CHANNELS)
        try:
            adapter.setup(0.0, {})
            y = _drive(adapter, n)
            c = adapter.drain(0.05)
            s = emu.stats  # before close(), whose SAFE_STOP is one more command
        finally:
            adapter.close()
    torque_rms = _rms(y[:, 0] - reference[:n, 0])
    print(f"\n5 % loss, 2 ms jitter, 2 % duplicates: {c}\nemulator: {s}\ntorque RMS vs in-process {torque_rms:.3g} N·m")
    assert not adapter.faulted, adapter.fault_reason
    # what the adapter counted is what the emulator injected
    assert c.sent == n == s.commands
    assert c.lost == s.replies_dropped
    assert c.answered + c.late == s.replies_sent
    assert c.duplicate == s.replies_duplicated
    assert c.sent == c.answered + c.timeouts and c.timeouts == c.late + c.lost
    assert c.held_steps == c.timeouts
    assert c.malformed == c.unexpected == 0
    # and the injection did what was asked, within sampling error (4 sigma of a binomial)
    assert abs(s.replies_dropped - loss * n) < 4 * math.sqrt(n * loss * (1 - loss))
    assert abs(s.replies_duplicated - dup * (n - s.replies_dropped)) < 4 * math.sqrt(n * dup)
    assert s.replies_delayed == s.replies_sent  # U(0, 2 ms) is > 0 for every reply
    assert torque_rms < 2.0


def test_late_replies_are_late_not_answered(actuator_fmu: Path) -> None:
    n = 200
    with HILEmulator(actuator_fmu, delay_ms=3.0) as emu:
        adapter = HILAdapter(emu.address, deadline_s=0.001, max_hold_steps=10 * n,
                             name="actuator", channels=ACTUATOR_CHANNELS)
        try:
            adapter.setup(0.0, {})
            y = _drive(adapter, n)
            c = adapter.drain(0.05)
        finally:
            adapter.close()
    print(f"\nevery reply 3 ms late, deadline 1 ms: {c}")
    # a reply already queued when the adapter looks is used even if the adapter itself was descheduled
    # past the deadline (a loaded machine); otherwise every reply is late
    assert c.answered + c.late == n and c.answered == n - c.timeouts and c.lost == 0 and c.out_of_order == 0
    assert c.late >= 0.9 * n
    # nothing late was trusted: the outputs change only in the steps that were answered
    changed = np.any(np.diff(np.vstack([np.zeros(7), y]), axis=0) != 0, axis=1)
    assert int(changed.sum()) == c.answered


def test_emulator_killed_mid_run_brings_zero_torque_and_fault(actuator_fmu: Path) -> None:
    """The emulator as its own process (``main``), killed with SIGKILL after 0.5 s of walking."""
    proc = subprocess.Popen([sys.executable, "-m", "kneecosim.hil_emulator", "--fmu", str(actuator_fmu),
                             "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()  # type: ignore[union-attr]
        m = re.search(r"udp://127\.0\.0\.1:\d+", line)
        assert m, f"emulator did not announce its address: {line!r} {proc.stderr.read() if proc.poll() else ''}"
        max_hold, deadline = 20, 0.002
        adapter = HILAdapter(m.group(0), deadline_s=deadline, max_hold_steps=max_hold,
                             name="actuator", channels=ACTUATOR_CHANNELS)
        adapter.setup(0.0, {})
        _drive(adapter, 500)
        assert not adapter.faulted and abs(adapter.get_outputs()[0]) > 1.0
        proc.kill()
        proc.wait(5)
        killed = time.perf_counter()
        steps, faulted_at, fault_steps = 0, None, None
        torque_after = []
        for k in range(500, 700):
            _drive(adapter, 1, start=k)
            steps += 1
            if adapter.faulted and faulted_at is None:
                faulted_at = time.perf_counter() - killed
                fault_steps = steps
            if faulted_at is not None:
                torque_after.append(adapter.get_outputs()[0])
        c = adapter.counters
        adapter.close()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    assert faulted_at is not None and fault_steps is not None
    print(f"\nemulator killed: faulted after {fault_steps} steps, {faulted_at * 1e3:.1f} ms wall "
          f"(bound {(max_hold + 1) * deadline * 1e3:.0f} ms of deadlines); reason: {adapter.fault_reason}\n{c}")
    # the stated bound: at most max_hold_steps held steps, so the (max_hold_steps + 1)-th miss faults
    assert 1 <= fault_steps <= max_hold + 1
    assert faulted_at < (max_hold + 1) * deadline + 0.05
    assert adapter.fault_time == pytest.approx((500 + fault_steps) * H)
    assert "no reply" in adapter.fault_reason and str(max_hold) in adapter.fault_reason
    assert torque_after and all(t == 0.0 for t in torque_after)
    assert adapter.get_outputs()[adapter.outputs.index("hil_faulted")] == 1.0
    assert c.safe_stops == 3 and c.sent == 500 + fault_steps  # no RUN command after the fault


def test_emulator_process_stops_cleanly_on_sigterm(actuator_fmu: Path) -> None:
    proc = subprocess.Popen([sys.executable, "-m", "kneecosim.hil_emulator", "--fmu", str(actuator_fmu),
                             "--port", "0",
                             "--loss", "0.1", "--jitter-ms", "1"], stdout=subprocess.PIPE, text=True)
    try:
        assert "serving" in proc.stdout.readline()  # type: ignore[union-attr]
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(5) == 143  # 128 + SIGTERM, as every command stopped by it (kneecosim.stopping)
        assert "stopped after" in proc.stdout.read()  # type: ignore[union-attr]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    bad = subprocess.run([sys.executable, "-m", "kneecosim.hil_emulator", "--fmu", str(actuator_fmu),
                             "--port", "0",
                          "--loss", "1.5"], capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "loss = 1.5" in bad.stderr


def test_device_watchdog_stops_driving_when_commands_stop(actuator_fmu: Path) -> None:
    with HILEmulator(actuator_fmu, watchdog_s=0.05) as emu:
        adapter = HILAdapter(emu.address, deadline_s=0.05, name="actuator", channels=ACTUATOR_CHANNELS)
        try:
            adapter.setup(0.0, {})
            time.sleep(0.12)  # not armed before the first command: set-up may take long
            assert emu.stats.watchdog_trips == 0
            _drive(adapter, 200, inputs=lambda k: (20.0, 0.3, 0.0))
            driving = emu.outputs
            assert driving["knee_torque"] > 15 and emu.applied_torque_command == 20.0
            stopped = time.monotonic()
            assert _wait_for(lambda: emu.stats.watchdog_trips == 1, 1.0)
            tripped_after = time.monotonic() - stopped
            idle = emu.outputs
            assert emu.applied_torque_command == 0.0
            assert emu.status & Status.WATCHDOG and emu.status & Status.SAFE_STOP
            # the adapter learns it from the next reply and faults
            _drive(adapter, 1, inputs=lambda k: (20.0, 0.3, 0.0), start=200)
            assert adapter.faulted and "WATCHDOG" in adapter.fault_reason
            assert adapter.get_outputs()[0] == 0.0
            assert emu.applied_torque_command == 0.0  # the RUN command after the trip did not re-arm it
        finally:
            adapter.close()
    print(f"\nwatchdog 50 ms: tripped {tripped_after * 1e3:.1f} ms after the last command; motor current "
          f"{driving['motor_current']:.2f} A -> {idle['motor_current']:.2g} A, torque "
          f"{driving['knee_torque']:.2f} -> {idle['knee_torque']:.2g} N·m")
    assert 0.049 <= tripped_after < 0.05 + 0.05  # measured from the last reply, polled every 2 ms
    assert abs(idle["motor_current"]) < 0.01 * abs(driving["motor_current"])
    assert abs(idle["knee_torque"]) < 0.5


def _discard(sock: socket.socket) -> None:
    timeout = sock.gettimeout()
    sock.setblocking(False)
    try:
        while True:
            sock.recv(2048)
    except BlockingIOError:
        pass
    finally:
        sock.settimeout(timeout)


def test_emulator_survives_fuzz_and_answers_bad_requests(actuator_fmu: Path) -> None:
    rng = random.Random(99)
    with HILEmulator(actuator_fmu) as emu, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as fuzz:
        fuzz.settimeout(1.0)
        target = ("127.0.0.1", emu.port)
        valid = [encode(Command(5, 1, 1000, 1.0, 0.1, 0.0)), encode(Reply(5, 1, 0, *([0.0] * 8)))]
        sent = 0
        for _batch in range(15):  # batches so that the socket's receive buffer never overflows
            for _ in range(200):
                r = rng.random()
                if r < 0.5:
                    data = rng.randbytes(rng.randrange(0, 100))
                else:
                    data = bytearray(rng.choice(valid))
                    data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
                    data = bytes(data)
                fuzz.sendto(data, target)
                sent += 1
            assert _wait_for(lambda s=sent: emu.stats.malformed >= s, 2.0)
        assert emu.stats.malformed == sent
        _discard(fuzz)  # ERRORs answering fuzzed packets whose version byte was hit
        errors_before = emu.stats.errors_sent
        # a command of another version gets an ERROR naming what the device speaks
        fuzz.sendto(b"KC\x02\x01" + bytes(36), target)
        err = decode(fuzz.recv(64))
        assert isinstance(err, Error) and err.code is ErrorCode.UNSUPPORTED_VERSION and err.max_version == 1
        # a command without a session gets NO_SESSION; a reply sent to a device is unexpected
        fuzz.sendto(encode(Command(5, 1, 1000, 1.0, 0.1, 0.0)), target)
        err = decode(fuzz.recv(64))
        assert isinstance(err, Error) and err.code is ErrorCode.NO_SESSION and err.seq == 1
        fuzz.sendto(valid[1], target)
        # a HELLO asking for versions 2..3 only is refused
        fuzz.sendto(encode(Hello(77, 0, 2, 3)), target)
        err = decode(fuzz.recv(64))
        assert isinstance(err, Error) and err.code is ErrorCode.UNSUPPORTED_VERSION and err.session == 77
        # a session of our own: a replayed (repeated) command is dropped, not executed again
        fuzz.sendto(encode(Hello(78, 0)), target)
        assert isinstance(decode(fuzz.recv(64)), Welcome)
        cmd = encode(Command(78, 1, 1000, 5.0, 0.2, 0.0))
        fuzz.sendto(cmd, target)
        first = decode(fuzz.recv(128))
        fuzz.sendto(cmd, target)
        fuzz.sendto(encode(Command(78, 2, 2000, 5.0, 0.2, 0.0)), target)
        second = decode(fuzz.recv(128))
        assert isinstance(first, Reply) and first.seq == 1 and isinstance(second, Reply) and second.seq == 2
        # a retried HELLO of the running session is answered but does not reset it: seq 2 is still stale
        fuzz.sendto(encode(Hello(78, 0)), target)
        assert isinstance(decode(fuzz.recv(64)), Welcome)
        fuzz.sendto(encode(Command(78, 2, 2000, 5.0, 0.2, 0.0)), target)
        assert _wait_for(lambda: emu.stats.unexpected == 1 and emu.stats.stale_commands == 2, 1.0)
        s = emu.stats
        assert s.hellos == 1 and s.commands == 2 and s.errors_sent - errors_before == 3
        assert s.malformed == sent + 1
        # still serving an adapter normally afterwards
        adapter = HILAdapter(emu.address, deadline_s=0.05, name="actuator", channels=ACTUATOR_CHANNELS)
        try:
            adapter.setup(0.0, {})
            _drive(adapter, 100)
            c = adapter.counters
        finally:
            adapter.close()
    print(f"\nemulator fuzzed with {sent} packets: {s}")
    assert c.answered == 100 and not adapter.faulted


def test_adapter_setup_errors(actuator_fmu: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))
        adapter = HILAdapter(f"udp://127.0.0.1:{silent.getsockname()[1]}", handshake_timeout_s=0.2,
                             name="actuator", channels=ACTUATOR_CHANNELS)
        t0 = time.perf_counter()
        with pytest.raises(ComponentError, match="no WELCOME .* within 0.2 s"):
            adapter.setup(0.0, {})
        assert time.perf_counter() - t0 < 0.5
        assert len(silent.recv(64)) == PACKET_SIZE[PacketType.HELLO]
        with pytest.raises(ComponentError, match="before setup"):
            adapter.step(0.0, H)
        adapter.close()
    with HILEmulator(actuator_fmu) as emu:
        adapter = HILAdapter(emu.address, name="actuator", channels=ACTUATOR_CHANNELS)
        try:
            with pytest.raises(ValueError, match=r"takes no parameters .*\['supply_voltage'\]"):
                adapter.setup(0.0, {"supply_voltage": 24.0})
            adapter.setup(0.0, {})
            adapter.set_inputs(np.array([math.nan, 0.0, 0.0]))
            with pytest.raises(ComponentError, match="torque_command"):
                adapter.step(0.0, H)
        finally:
            adapter.close()
    with pytest.raises(ValueError, match="loss = 1.0"):
        HILEmulator(actuator_fmu, loss=1.0)
    with pytest.raises(ValueError, match=r"parameters \['no_such_parameter'\] are not parameters"):
        HILEmulator(actuator_fmu, parameters={"no_such_parameter": 1.0})


# ------------------------------------------------------------------------------------------ a scripted device


class ScriptedDevice:
    """A device played by the test: answers HELLO with WELCOME (or what ``on_hello`` returns) and each
    command with the datagrams ``on_command(cmd, session)`` returns, as ``(bytes, from_device)`` pairs
    (``from_device=False``: sent from a second, foreign socket)."""

    def __init__(self, on_command: Callable[[Command, int], list[tuple[bytes, bool]]],
                 on_hello: Callable[[Hello], bytes] | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.02)
        self.foreign = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.on_command, self.on_hello = on_command, on_hello
        self.commands: list[Command] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)

    @property
    def address(self) -> str:
        return f"udp://127.0.0.1:{self.sock.getsockname()[1]}"

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(2048)
            except TimeoutError:
                continue
            p = decode(data)
            if isinstance(p, Hello):
                self.sock.sendto(self.on_hello(p) if self.on_hello else encode(Welcome(p.session, 0, 1, 1, 50_000)),
                                 addr)
            elif isinstance(p, Command):
                self.commands.append(p)
                if p.mode is Mode.RUN:
                    for out, from_device in self.on_command(p, p.session):
                        (self.sock if from_device else self.foreign).sendto(out, addr)

    def __enter__(self) -> ScriptedDevice:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()
        self.foreign.close()


OK = Status(0)


def _reply(cmd: Command, session: int | None = None, seq: int | None = None, torque: float | None = None,
           status: Status = OK) -> Reply:
    return Reply(cmd.session if session is None else session, cmd.seq if seq is None else seq, cmd.time_us,
                 cmd.position, cmd.velocity, float(cmd.seq) if torque is None else torque,
                 1.0, 2.0, 3.0, 4.0, 0.04, status)


def test_adapter_drops_and_counts_every_bad_packet() -> None:
    """Before each true reply the device sends garbage, a truncated, a wrong-version and a corrupted
    reply, a reply of another session, one to a command never sent, a replay of the previous reply, and
    a forged reply from a foreign address with a huge torque; after it, a duplicate."""
    previous: dict[str, bytes] = {}

    def script(cmd: Command, session: int) -> list[tuple[bytes, bool]]:
        good = encode(_reply(cmd))
        corrupted = bytearray(good)
        corrupted[30] ^= 0x10
        out = [
            (b"\x00garbage", True), (good[:-1], True), (good[:2] + b"\x07" + good[3:], True),
            (bytes(corrupted), True),
            (encode(_reply(cmd, session=session ^ 1, torque=500.0)), True),
            (encode(_reply(cmd, seq=cmd.seq + 1000, torque=500.0)), True),
            (encode(_reply(cmd, torque=500.0)), False),
        ]
        if "last" in previous:
            out.append((previous["last"], True))
        out += [(good, True), (good, True)]
        previous["last"] = good
        return out

    n = 300
    with ScriptedDevice(script) as dev:
        adapter = HILAdapter(dev.address, deadline_s=0.1, name="actuator", channels=ACTUATOR_CHANNELS)
        try:
            adapter.setup(0.0, {})
            torques = _drive(adapter, n)[:, 0]
            c = adapter.drain(0.05)
        finally:
            adapter.close()
    print(f"\nscripted bad packets: {c}")
    assert np.array_equal(torques, np.arange(1, n + 1, dtype=float))  # only the true reply was used, each step
    assert not adapter.faulted
    assert c.answered == c.sent == n and c.timeouts == c.late == c.lost == 0
    assert c.malformed == 4 * n
    assert c.unexpected == 3 * n
    assert c.duplicate == 2 * n - 1  # the duplicate after each reply, the replay before each but the first


def test_adapter_fuzzed_from_the_device_address() -> None:
    rng = random.Random(5)
    per_step, n = 10, 300

    def script(cmd: Command, session: int) -> list[tuple[bytes, bool]]:
        good = encode(_reply(cmd))
        junk = []
        for _ in range(per_step):
            if rng.random() < 0.5:
                junk.append((rng.randbytes(rng.randrange(0, 120)), True))
            else:
                b = bytearray(good)
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
                junk.append((bytes(b), True))
        return junk + [(good, True)]

    with ScriptedDevice(script) as dev:
        adapter = HILAdapter(dev.address, deadline_s=0.1, name="actuator", channels=ACTUATOR_CHANNELS)
        try:
            adapter.setup(0.0, {})
            torques = _drive(adapter, n)[:, 0]
            c = adapter.counters
        finally:
            adapter.close()
    assert np.array_equal(torques, np.arange(1, n + 1, dtype=float))
    assert c.malformed == per_step * n and c.answered == n and not adapter.faulted


@pytest.mark.parametrize("status", [Status.FAULT, Status.WATCHDOG, Status.SAFE_STOP])
def test_device_reported_fault_faults_the_adapter(status: Status) -> None:
    def script(cmd: Command, session: int) -> list[tuple[bytes, bool]]:
        return [(encode(_reply(cmd, status=status if cmd.seq >= 10 else OK)), True)]

    with ScriptedDevice(script) as dev:
        adapter = HILAdapter(dev.address, deadline_s=0.1, name="actuator", channels=ACTUATOR_CHANNELS)
        try:
            adapter.setup(0.0, {})
            y = _drive(adapter, 15)
            assert _wait_for(lambda: sum(c.mode is Mode.SAFE_STOP for c in dev.commands) == 3, 1.0)
            run_commands = [c for c in dev.commands if c.mode is Mode.RUN]
        finally:
            adapter.close()
    assert adapter.faulted and status.name in adapter.fault_reason
    assert adapter.fault_time == pytest.approx(10 * H)
    assert np.array_equal(y[:9, 0], np.arange(1, 10, dtype=float)) and np.all(y[9:, 0] == 0.0)
    assert len(run_commands) == 10  # nothing driven after the fault


def test_device_error_packets_fault_the_adapter_or_refuse_setup() -> None:
    def lost_session(cmd: Command, session: int) -> list[tuple[bytes, bool]]:
        if cmd.seq < 5:
            return [(encode(_reply(cmd)), True)]
        return [(encode(Error(session, cmd.seq, ErrorCode.NO_SESSION)), True)]

    with ScriptedDevice(lost_session) as dev:
        adapter = HILAdapter(dev.address, deadline_s=0.1, name="actuator", channels=ACTUATOR_CHANNELS)
        try:
            adapter.setup(0.0, {})
            _drive(adapter, 8)
        finally:
            adapter.close()
    assert adapter.faulted and "no session" in adapter.fault_reason and adapter.counters.device_errors == 1

    with ScriptedDevice(lost_session, on_hello=lambda h: encode(Error(h.session, 0, ErrorCode.UNSUPPORTED_VERSION,
                                                                      2, 3))) as dev:
        adapter = HILAdapter(dev.address, deadline_s=0.1, name="actuator", channels=ACTUATOR_CHANNELS)
        with pytest.raises(ComponentError, match=r"speaks protocol versions 2\.\.3; this adapter speaks 1"):
            adapter.setup(0.0, {})
        adapter.close()


# ------------------------------------------------------------------------------------------ real time


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt


class LateWakingClock(FakeClock):
    """A machine that wakes ``late_s`` after every sleep's end, as a virtual CPU the host descheduled does; a spin
    reads the clock, which advances 10 µs a read."""

    def __init__(self, late_s: float) -> None:
        super().__init__()
        self.late_s = late_s

    def __call__(self) -> float:
        self.t += 1e-5
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt + self.late_s


def test_pacer_spins_for_a_machine_that_wakes_late() -> None:
    """Woken 0.9 ms late from every sleep, a pacer that trusted its sleep would wake 0.7 ms into the next step and
    end its 0.5 ms of work 0.2 ms after that step's deadline, every step; it learns the wake-up lateness after one
    sleep and spins instead."""
    clock = LateWakingClock(0.0009)
    pacer = RealTimePacer(0.001, clock=clock, sleep=clock.sleep)
    for _ in range(200):
        clock.t += 0.0005  # half a step of work
        pacer.wait_next()
    assert pacer.overruns <= 1  # the first sleep, before it knew
    assert pacer.wake_margin_s == pytest.approx(0.0009, abs=2e-5)
    # on a machine that wakes on time the margin stays 0: the pacer sleeps all but its spin_s
    punctual = LateWakingClock(0.0)
    on_time = RealTimePacer(0.001, clock=punctual, sleep=punctual.sleep)
    for _ in range(50):
        punctual.t += 0.0005
        on_time.wait_next()
    assert on_time.wake_margin_s < 2e-5 and on_time.overruns == 0


def test_pacer_counts_overruns_on_a_fake_clock() -> None:
    clock = FakeClock()
    pacer = RealTimePacer(0.001, spin_s=0.0, resync_s=0.01, clock=clock, sleep=clock.sleep)
    for work in [0.0004, 0.0009, 0.0015, 0.0001, 0.0002, 0.0003]:
        clock.t += work
        pacer.wait_next()
    # the 1.5 ms step ends at 3.5 ms, 0.5 ms after its deadline; the next step catches up (ends at 3.6 < 4 ms)
    assert pacer.steps == 6 and pacer.overruns == 1
    assert pacer.max_lateness_s == pytest.approx(0.0005)
    assert clock.t == pytest.approx(0.006)  # the schedule did not shift: 6 steps took 6 ms
    clock.t += 0.05  # a long stall: re-anchored, not caught up
    assert pacer.wait_next() == pytest.approx(0.049)  # 56 ms, due at 7 ms
    assert pacer.resyncs == 1
    t = clock.t
    pacer.wait_next()
    assert clock.t == pytest.approx(t + 0.001)
    assert pacer.stats.overrun_rate == pytest.approx(2 / 8)
    with pytest.raises(ValueError, match="step_s = 0"):
        RealTimePacer(0)


def _descheduled_share(steps: int, step_s: float, gap_s: float = 2e-4) -> float:
    """The machine's load, measured in the same run: the share of ``step_s`` windows of a pure spin loop
    in which the process lost the CPU for more than ``gap_s`` (two clock reads that far apart)."""
    lost = 0
    t_prev = time.perf_counter()
    for _ in range(steps):
        end, hit = t_prev + step_s, False
        while (now := time.perf_counter()) < end:
            hit |= now - t_prev > gap_s
            t_prev = now
        lost += hit
        t_prev = time.perf_counter()
    return lost / steps


def test_pacer_keeps_1khz_on_this_machine() -> None:
    """Simulated time stays locked to wall time, and steps overrun no more than the machine's own load
    explains: at most 5 % on a quiet machine, at most twice the share of 1 ms windows in which a spin
    loop lost the CPU, measured just before (a shared machine's other jobs are not the pacer's fault).

    Time stays locked in every window; the overrun bound must hold in one of three 2 s windows, because a
    burst of the host's own work (seen here: 10 ms stalls for a second, right after a quiet load probe)
    can fall inside one window and not the probe before it."""
    steps, step_s = 2000, 0.001
    rates = []
    for _ in range(3):
        load = _descheduled_share(steps, step_s)
        pacer = RealTimePacer(step_s)
        # as a paced Execution runs it: under real-time scheduling where the OS grants it
        with realtime_scheduling():
            t0 = time.perf_counter()
            for _ in range(steps):
                busy = time.perf_counter() + 1e-4  # 0.1 ms of work per step
                while time.perf_counter() < busy:
                    pass
                pacer.wait_next()
            elapsed = time.perf_counter() - t0
        s = pacer.stats
        print(f"\npacer 1 kHz x {steps}: {elapsed:.4f} s wall, {s.overruns} overruns ({s.overrun_rate:.2%}), "
              f"max lateness {s.max_lateness_s * 1e3:.2f} ms; the machine took the CPU in {load:.2%} of 1 ms "
              "windows")
        assert elapsed == pytest.approx(steps * step_s, rel=0.02)
        rates.append((s.overrun_rate, max(0.05, 2.0 * load)))
        if s.overrun_rate < rates[-1][1]:
            return
    raise AssertionError(f"the pacer overran more than the machine's load explains in 3 windows: {rates}")


def test_hil_paced_in_real_time(actuator_fmu: Path, reference: np.ndarray) -> None:
    """An adapter paced at 1 kHz stays locked to the wall clock and tracks the in-process FMU.

    The lock must hold in one of three 1 s windows: adapter and emulator are two threads of one process that
    must both be woken within each 1 ms, and a burst of this shared host's own work (wake-ups 1-10 ms late,
    measured) inside one window made it last 1.10-1.32 s on an otherwise idle machine."""
    n = 1000
    elapsed_s: list[float] = []
    with HILEmulator(actuator_fmu) as emu:
        for _ in range(3):
            adapter = HILAdapter(emu.address, deadline_s=0.0008, max_hold_steps=50,
                                 name="actuator", channels=ACTUATOR_CHANNELS)
            pacer = RealTimePacer(H)
            try:
                adapter.setup(0.0, {})
                with realtime_scheduling():  # as a paced Execution runs (the emulator's thread asks for it itself)
                    pacer.reset()
                    t0 = time.perf_counter()
                    y = np.empty(n)
                    for k in range(n):
                        y[k] = _drive(adapter, 1, start=k)[0, 0]
                        pacer.wait_next()
                    elapsed = time.perf_counter() - t0
                c = adapter.drain(0.02)
            finally:
                adapter.close()
            s = pacer.stats
            torque_rms = _rms(y - reference[:n, 0])
            print(f"\nHIL at 1 kHz real time: {elapsed:.4f} s wall, {s.overruns} overruns ({s.overrun_rate:.2%}), "
                  f"max lateness {s.max_lateness_s * 1e3:.2f} ms; {c.timeouts} timeouts; torque RMS "
                  f"{torque_rms:.3g} N·m")
            # every window: no fault, every step taken, and the overruns counted as the lateness says
            assert not adapter.faulted
            assert s.steps == n and (s.overruns > 0) == (s.max_lateness_s > 0)
            # A resync is the pacer's answer to a stall of more than resync_s (the host took the CPU for over
            # 0.1 s: measured once in five idle runs here, 0.104 s): that window is disturbed, not a lost lock, and
            # the lock must hold in another. A resync without such a stall is a fault of the pacer.
            assert s.resyncs == 0 or s.max_lateness_s > pacer.resync_s, (s.resyncs, s.max_lateness_s)
            elapsed_s.append(elapsed)
            if s.resyncs:
                continue
            # The overrun rate itself is printed, not bounded: on this 2-core machine shared with the team it
            # measured 0-3 % when idle and 5-46 % with other jobs holding one or both cores. The pacer's own
            # bound is checked by test_pacer_keeps_1khz_on_this_machine.
            assert torque_rms < 2.0
            # simulated time stays locked to the wall clock: late steps are caught up, not lost
            if elapsed == pytest.approx(n * H, rel=0.05):
                return
    raise AssertionError(f"paced HIL did not keep 1 kHz within 5 % (without a resync) in 3 windows: {elapsed_s} s "
                         f"for {n * H} s")


def test_counters_dataclass_is_frozen_and_serialisable() -> None:
    c = HILCounters(**dict.fromkeys(HILCounters.__dataclass_fields__, 0))
    with pytest.raises(AttributeError):
        c.sent = 1  # type: ignore[misc]
    assert set(c.as_dict()) >= {"sent", "answered", "late", "lost", "out_of_order", "duplicate", "malformed"}


@pytest.fixture(autouse=True)
def _no_leaked_threads() -> Iterator[None]:
    before = {t.name for t in threading.enumerate()}
    yield
    leaked = [t.name for t in threading.enumerate() if t.name not in before and t.name.startswith("hil-emulator")]
    assert not leaked, f"emulator threads still running: {leaked}"


@pytest.mark.realtime
def test_a_paced_execution_runs_under_realtime_scheduling_and_restores_the_policy() -> None:
    """A paced run asks for SCHED_FIFO (granted here when the process may, as root or with CAP_SYS_NICE) and gives
    the thread its former policy back after; an unpaced run never changes it."""
    import os

    from kneecosim.cosim.master import Execution
    from kneecosim.cosim.python_component import FunctionComponent
    from kneecosim.cosim.system import System

    def execution(paced: bool) -> Execution:
        system = System(base_step=0.001)
        system.add(FunctionComponent("clock", lambda t, _h, _u: (t,), inputs=(), outputs=("t",)))
        return Execution(system, real_time_factor=1.0 if paced else None)

    before = os.sched_getscheduler(0)
    seen: list[int] = []
    ex = execution(paced=True)
    ex.add_observer(lambda _k, _t, _v: seen.append(os.sched_getscheduler(0)))
    ex.initialize()
    ex.run_until(0.05)
    assert isinstance(ex.realtime_scheduled, bool)
    assert (os.SCHED_FIFO in seen) == ex.realtime_scheduled  # the observers ran in the paced loop's thread
    assert os.sched_getscheduler(0) == before
    free = execution(paced=False)
    free.add_observer(lambda _k, _t, _v: seen.append(os.sched_getscheduler(0)))
    free.initialize()
    n = len(seen)
    free.run_until(0.05)
    assert free.realtime_scheduled is None and set(seen[n:]) == {before}
