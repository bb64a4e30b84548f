"""The Open Source Leg bridge (issue 22, ``docs/osl.md``), with real parts: the real SDK (``opensourceleg`` 3.5.0 in
``.venv-osl``, no hardware), real processes and real UDP sockets.

Direction one: the example controller, written against the SDK, walks the virtual subject served by ``kneecosim
virtual-leg``; lock-step twice gives the same knee angles. Direction two: ``kneecosim tune --actuator udp://...``
against ``python -m kneecosim_osl.bench`` (the SDK driving the physics double) runs a trial end to end, and faults
when the bench is killed; the bench's watchdog zeroes its actuator's torque.

The OSL environment is built by ``make osl`` (a prerequisite of ``make test``); if it is missing the fixture builds it
the same way, and fails naming the command if that does not work: these tests never skip.
"""

from __future__ import annotations

import contextlib
import json
import re
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from kneecosim.cosim import hil_protocol as hp
from kneecosim.virtual_leg import SENSOR_CHANNELS, VirtualLegServer

ROOT = Path(__file__).resolve().parents[1]
OSL_VENV = ROOT / ".venv-osl"
OSL_PYTHON = OSL_VENV / "bin" / "python"
EXAMPLE = ROOT / "examples" / "osl_knee_fsm.py"


@pytest.fixture(scope="session")
def osl_python() -> Path:
    """The OSL environment's Python, built by ``make osl`` when missing."""
    if not (OSL_VENV / ".installed").is_file():
        out = subprocess.run(["make", "osl"], cwd=ROOT, capture_output=True, text=True, timeout=900)
        if out.returncode != 0:
            pytest.fail(f"the OSL environment is missing and `make osl` failed (exit {out.returncode}): "
                        f"{out.stderr.strip()[-2000:]}")
    assert OSL_PYTHON.is_file(), f"`make osl` left no {OSL_PYTHON}"
    return OSL_PYTHON


class Bench:
    """``python -m kneecosim_osl.bench --actuator simulated`` in the OSL environment, on a free loopback port."""

    def __init__(self, python: Path, cwd: Path, *extra: str) -> None:
        self.proc = subprocess.Popen([str(python), "-m", "kneecosim_osl.bench", "--actuator", "simulated", "--port",
                                      "0", *extra], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True)
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        found = re.search(r"udp://127\.0\.0\.1:\d+", line)
        if not found:
            self.kill()
            raise RuntimeError(f"the OSL bench did not announce its address: {line!r}")
        self.address = found.group(0)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)

    def stop(self) -> str:
        """SIGTERM, and what it printed."""
        if self.proc.poll() is None:
            self.proc.terminate()
        out, _ = self.proc.communicate(timeout=10)
        return out


def _tune(fmu_dir: Path, address: str, cwd: Path, impedance: Path | None, *extra: str,
          policy: str = "zero") -> subprocess.Popen:
    """``kneecosim tune`` on the bench at ``address``, without the actuator FMU's compensation (an OSL's actuator is
    another) unless ``extra`` says otherwise; from ``impedance`` (a table file), or the trial's own ±20 % draw."""
    start = ["--initial-impedance", str(impedance)] if impedance is not None else []
    return subprocess.Popen([sys.executable, "-m", "kneecosim.cli", "tune", "--actuator", address, "--policy", policy,
                             *start, "--fmus", str(fmu_dir), "--out", "t", *(extra or ("--no-compensation",))],
                            cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.fixture
def nominal_file(tmp_path: Path) -> Path:
    from kneecosim.tuner.impedance import nominal_impedance

    path = tmp_path / "nominal.json"
    nominal_impedance().save(path)
    return path


# ---------------------------------------------------------------------------------------- the environments


def test_the_osl_side_runs_on_numpy_1_without_kneecosim(osl_python: Path, tmp_path: Path) -> None:
    code = ("import sys, numpy, opensourceleg, kneecosim_osl.bench, kneecosim_osl.virtual_leg, kneecosim_osl.simulated;"
            "print(numpy.__version__, any(m == 'kneecosim' or m.startswith('kneecosim.') for m in sys.modules))")
    out = subprocess.run([str(osl_python), "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    version, kneecosim_loaded = out.stdout.split()
    assert version.startswith("1.") and kneecosim_loaded == "False"
    assert np.__version__.startswith("2.")  # and kneecosim's own environment keeps numpy 2


def test_tune_no_compensation_belongs_to_the_simulation_protocol(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "kneecosim.cli", "tune", "--mode", "human", "--no-compensation",
                          "--out", "t"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines()[-1] == "kneecosim tune: error: --no-compensation belongs to --mode sim"


# ---------------------------------------------------------------------------------------- direction one


@contextlib.contextmanager
def _leg_session(server: VirtualLegServer, session: int) -> Iterator[socket.socket]:
    """A socket with session ``session`` open on ``server`` (served on a thread): HELLO answered by INFO then
    WELCOME (the INFO's values as :attr:`VirtualLegServer.info`), then 5 s per reply; the socket closed and the
    server stopped after."""
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    host, port = server.address.removeprefix("udp://").split(":")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(30.0)  # the first HELLO builds the system
    try:
        sock.connect((host, int(port)))
        sock.send(hp.encode(hp.Hello(session, 0)))
        info = hp.decode_info(sock.recv(2048))
        assert info.session == session and info.values == pytest.approx(server.info, rel=1e-6)
        assert isinstance(hp.decode(sock.recv(2048)), hp.Welcome)
        sock.settimeout(5.0)
        yield sock
    finally:
        sock.close()
        server.request_stop()
        thread.join(5)


def test_the_virtual_leg_server_answers_each_command_with_sensors_then_a_reply(fmu_dir: Path) -> None:
    with VirtualLegServer(fmu_dir) as server, _leg_session(server, 5) as sock:
        for seq, t_us in ((1, 10_000), (2, 20_000)):
            sock.send(hp.encode(hp.Command(5, seq, t_us, 0.0, 0.0, 0.0)))
            sensors, reply = hp.decode(sock.recv(2048)), hp.decode(sock.recv(2048))
            assert isinstance(sensors, hp.Sensors) and isinstance(reply, hp.Reply)
            assert sensors.seq == reply.seq == seq and sensors.device_time_us == reply.device_time_us == t_us
        channels = dict(zip([c[0] for c in SENSOR_CHANNELS], sensors.channels, strict=True))
        assert channels["loadcell_fz"] < -100 and channels["fallen"] == 0.0  # standing on the prosthesis: loaded
        sock.send(hp.encode(hp.Command(5, 2, 30_000, 0.0, 0.0, 0.0)))  # a replayed seq is not stepped
        sock.send(hp.encode(hp.Command(6, 3, 30_000, 0.0, 0.0, 0.0)))  # another session
        error = hp.decode(sock.recv(2048))
        assert isinstance(error, hp.Error) and error.code is hp.ErrorCode.NO_SESSION
        assert server.stats.base_steps == 20 and server.stats.stale_commands == 1
        sock.send(hp.encode(hp.Command(5, 4, 5_000_000, 0.0, 0.0, 0.0)))  # 5 s at once: beyond max_step_s
        hp.decode_sensors(sock.recv(2048))
        reply = hp.decode_reply(sock.recv(2048))
        assert reply.status & hp.Status.FAULT and reply.status & hp.Status.SAFE_STOP
        assert "more than max_step_s = 1 s" in server.fault_reason and server.stats.base_steps == 20


def test_the_virtual_leg_serves_the_walker_with_feet_and_an_amputee_subject(fmu_dir: Path) -> None:
    """``walker="walker_feet"`` (``kneecosim virtual-leg --subject TF1`` picks it from the subject): the 7-segment
    walker's FMU steps behind the protocol; a 5-segment reading of TF1 is refused, naming both walkers. The session's
    INFO tells the 7-segment walker's nominal table (not the 5-segment one's) and TF1's 80 kg."""
    from kneecosim.prosthesis_system import subject_walker_parameters, walker_model
    from kneecosim.virtual_leg import INFO_CHANNELS

    name, params = subject_walker_parameters("TF1", None)
    assert name == "walker_feet" and params["hip_r_strength"] == pytest.approx(0.8)
    with pytest.raises(ValueError, match="walker_feet"):
        subject_walker_parameters("TF1", "walker")
    with VirtualLegServer(fmu_dir, params, walker=name) as server, _leg_session(server, 7) as sock:
        sock.send(hp.encode(hp.Command(7, 1, 10_000, 0.0, 0.0, 0.0)))
        sensors, reply = hp.decode(sock.recv(2048)), hp.decode(sock.recv(2048))
        assert isinstance(sensors, hp.Sensors) and isinstance(reply, hp.Reply)
        assert server._system.component("walker").path.name == "walker_feet.fmu"
        channels = dict(zip([c[0] for c in SENSOR_CHANNELS], sensors.channels, strict=True))
        assert channels["fallen"] == 0.0 and server.stats.base_steps == 10
    info = dict(zip(INFO_CHANNELS, server.info, strict=True))  # what _leg_session saw on the wire
    feet, five = walker_model("walker_feet").nominal, walker_model("walker").nominal
    assert [info[f"nominal_{c}_{ph}"] for ph in ("STF", "STE", "SWF", "SWE") for c in ("K", "B", "theta_e")] == \
        pytest.approx(feet.values.ravel().tolist())
    assert info["nominal_K_SWF"] == pytest.approx(14.36, abs=0.01) and five.K[2] == 100.0
    assert info["body_mass"] == pytest.approx(80.0) and info["walker_segments"] == 7


def test_the_virtual_leg_sends_a_fitted_table_instead_of_the_walkers_nominal(fmu_dir: Path) -> None:
    """``kneecosim virtual-leg --nominal-impedance TABLE``: the INFO's table is the one fitted to the subject (an
    amputee whose walker's nominal does not walk it, TF2); one outside the safe bounds is refused, naming it."""
    import numpy as np

    from kneecosim.prosthesis_system import subject_walker_parameters, walker_model
    from kneecosim.tuner.impedance import ImpedanceTable
    from kneecosim.virtual_leg import INFO_CHANNELS

    name, params = subject_walker_parameters("TF2", None)
    fitted = ImpedanceTable(walker_model(name).nominal.values * np.array([1.3, 1.1, 1.0]))
    with VirtualLegServer(fmu_dir, params, walker=name, nominal=fitted) as server:
        info = dict(zip(INFO_CHANNELS, server.info, strict=True))
    assert [info[f"nominal_{c}_{ph}"] for ph in ("STF", "STE", "SWF", "SWE") for c in ("K", "B", "theta_e")] == \
        pytest.approx(fitted.values.ravel().tolist())
    low = fitted.values.copy()
    low[2, 2] = np.radians(20.0)
    with pytest.raises(ValueError, match="outside the safe bounds: theta_e of SWF = 20°"):
        VirtualLegServer(fmu_dir, params, walker=name, nominal=ImpedanceTable(low))


def test_device_info_reads_a_devices_info_and_none_where_there_is_none(fmu_dir: Path) -> None:
    """``kneecosim.cosim.hil.device_info``, what ``tune`` asks before a trial on hardware: the virtual leg's INFO
    values; None from a port where nothing answers, within the timeout."""
    import time

    from kneecosim.cosim.hil import device_info

    with VirtualLegServer(fmu_dir) as server:
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        try:
            values = device_info(server.address, timeout_s=30.0)  # the first HELLO builds the system
        finally:
            server.request_stop()
            thread.join(5)
    assert values == pytest.approx(server.info, rel=1e-6) and values[-1] == 1.0  # the virtual leg's layout
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))
        start = time.monotonic()
        assert device_info(f"udp://127.0.0.1:{silent.getsockname()[1]}", timeout_s=0.3) is None
        assert 0.25 < time.monotonic() - start < 2.0


def test_a_master_that_does_not_know_sensors_packets_still_drives_the_virtual_leg(fmu_dir: Path) -> None:
    from kneecosim.cosim.hil import HILAdapter
    from kneecosim.hil_channels import ACTUATOR_CHANNELS

    with VirtualLegServer(fmu_dir) as server:
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        adapter = HILAdapter(server.address, deadline_s=5.0, handshake_timeout_s=30.0,
                             name="actuator", channels=ACTUATOR_CHANNELS)
        try:
            adapter.setup(0.0, {})
            for k in range(10):
                adapter.set_inputs(np.zeros(3))
                adapter.step(k * 1e-3, 1e-3)
            counters = adapter.drain(0.1)
            assert counters.answered == 10 and not adapter.faulted
            # the SENSORS packets, the INFO before the WELCOME (and both again for HELLO retries), dropped
            assert counters.unexpected >= 11
        finally:
            adapter.close()
            server.request_stop()
            thread.join(5)
    assert server.stats.base_steps == 10


def test_the_virtual_actuator_obeys_the_sdks_control_modes(osl_python: Path, fmu_dir: Path, tmp_path: Path) -> None:
    with VirtualLegServer(fmu_dir) as server:
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        try:
            # in a folder of its own: the SDK's logger writes its file into the working directory
            out = subprocess.run([str(osl_python), str(ROOT / "tests" / "osl_leg_probe.py"), server.address],
                                 cwd=tmp_path, capture_output=True, text=True, timeout=120)
        finally:
            server.request_stop()
            thread.join(5)
    assert out.returncode == 0, out.stderr
    probe = json.loads(out.stdout)
    assert "frequency = 300 Hz must divide 1000 Hz" in probe["frequency_error"]
    assert probe["voltage_mode_refuses_torque"] == "ControlModeException"
    assert probe["torque_mode_nm"] == 5.0
    assert probe["current_mode_nm"] == pytest.approx(1.0 * 0.1133 * 41.5)  # 1 A · kt · gear ratio
    assert probe["time_after_two_updates_s"] == pytest.approx(0.002)  # 1 kHz: 1 ms an update
    assert probe["impedance_nm"] == pytest.approx(10.0, rel=1e-5)  # K (θe − θ) with θe 0.1 rad above θ
    assert probe["loadcell_fz_n"] < -100  # standing: the prosthesis foot loaded
    assert server.stats.base_steps == 2


def _example(osl_python: Path, out: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(osl_python), str(EXAMPLE), "--out", str(out), *args], cwd=out.parent,
                          capture_output=True, text=True, timeout=300)


def test_the_sdk_example_walks_the_virtual_subject_and_lock_step_is_deterministic(osl_python: Path,
                                                                                  fmu_dir: Path,
                                                                                  tmp_path: Path) -> None:
    runs = []
    for name in ("a", "b"):
        out = _example(osl_python, tmp_path / name, "--cycles", "3")
        assert out.returncode == 0, out.stdout + out.stderr
        summary = json.loads((tmp_path / name / "summary.json").read_text())
        assert summary["cycles"] == 3 and not summary["fallen"] and summary["lock_step"]
        assert (tmp_path / name / "knee_profiles.png").stat().st_size > 10_000
        runs.append((tmp_path / name / "knee_angles.csv").read_text())
    assert runs[0] == runs[1]  # lock-step: the same knee angles, sample for sample
    rows = [r.split(",") for r in runs[0].splitlines()[1:]]
    knee, intact = np.array([float(r[2]) for r in rows]), np.array([float(r[3]) for r in rows])
    assert 45 < knee.max() < 70 and 45 < intact.max() < 70  # both knees swing like knees
    assert {r[1] for r in rows} == {"e_stance", "l_stance", "e_swing", "l_swing"}
    # the walker's nominal table mirrors the intact knee (measured: swing peaks 57.1° and 57.3°, mean profiles 4.2°
    # RMS apart over 9 cycles of 10; 2 cycles of 3 here)
    assert summary["walker_segments"] == 5 and summary["body_mass_kg"] == pytest.approx(73.0)
    assert abs(summary["knee_swing_peak_deg"] - summary["intact_swing_peak_deg"]) < 3.0
    assert summary["profile_rms_deg"] < 6.0


def test_the_sdk_example_walks_an_amputee_subject_with_its_walkers_nominal(osl_python: Path, fmu_dir: Path,
                                                                          tmp_path: Path) -> None:
    """TF1 (the 7-segment walker, 80 kg): the example takes the impedances and the load thresholds' body weight from
    the virtual leg's INFO. With the 5-segment walker's table hard-coded (SWF K 100 N·m/rad against this walker's 14)
    it fell in its third cycle: 5 cycles tell them apart (10 measured the same peaks and RMS to 0.1°, 1.5 s longer)."""
    out = _example(osl_python, tmp_path / "tf1", "--cycles", "5", "--subject", "TF1")
    assert out.returncode == 0, out.stdout + out.stderr
    summary = json.loads((tmp_path / "tf1" / "summary.json").read_text())
    assert summary["cycles"] == 5 and not summary["fallen"]
    assert summary["walker_segments"] == 7 and summary["body_mass_kg"] == pytest.approx(80.0)
    assert summary["nominal"]["SWF"][0] == pytest.approx(14.36, abs=0.01)
    # measured: the prosthesis swings to 67.9°, the intact knee to 57.4° (mean profiles 7.0° RMS apart; 10 cycles:
    # 67.8°, 57.5°, 7.0°): the walker's nominal is not TF1's own intact knee (its subject scales that), so they differ
    # more
    assert 45 < summary["intact_swing_peak_deg"] < 70 and 45 < summary["knee_swing_peak_deg"] < 75
    assert abs(summary["knee_swing_peak_deg"] - summary["intact_swing_peak_deg"]) < 15.0
    assert summary["profile_rms_deg"] < 10.0 and summary["prosthesis_cycles"] == summary["intact_cycles"] == 4


def test_kneecosims_tuner_tunes_the_sdk_example_through_a_served_leg(osl_python: Path, fmu_dir: Path,
                                                                      tmp_path: Path, policy_file: Path) -> None:
    """Direction one, tuned: ``kneecosim tune --serve-leg`` serves its trial's co-simulation to the SDK example,
    whose state machine drives the knee; the tuner's tables reach the example's states (the last one it walked with
    is the trial's last, to float32), the trial converges from its ±20 % start, and when it ends the leg stops the
    example, which exits 0."""
    from kneecosim.models.phases import PHASES
    from kneecosim.trial_store import read_trial, trial_path

    tune = subprocess.Popen([sys.executable, "-m", "kneecosim.cli", "tune", "--serve-leg", "udp://127.0.0.1:0",
                             "--policy", str(policy_file), "--fmus", str(fmu_dir), "--out", "t"], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert tune.stdout is not None
        line = tune.stdout.readline()
        found = re.search(r"udp://127\.0\.0\.1:\d+", line)
        assert found, line + tune.stderr.read() if tune.poll() is not None else line
        example = _example(osl_python, tmp_path / "ex", "--leg", found.group(0), "--cycles", "200")
        stdout, stderr = tune.communicate(timeout=120)
    finally:
        if tune.poll() is None:
            tune.kill()
    assert example.returncode == 0, example.stdout + example.stderr
    assert tune.returncode == 0, stdout + stderr
    result = read_trial(trial_path(tmp_path / "t", 0))
    assert result.summary["status"] == "converged", result.summary
    updates = int(result.updates["k"].max()) + 1
    summary = json.loads((tmp_path / "ex" / "summary.json").read_text())
    assert summary["stopped_by_leg"] and not summary["fallen"]
    assert summary["tables_applied"] == updates  # one table per update, each applied
    last = result.updates[result.updates["k"] == updates - 1].set_index("phase")  # the table after its step
    for phase in PHASES:
        k, b, theta = summary["last_table"][phase]
        after = (last.loc[phase, ["K", "B", "theta_e"]].to_numpy(float)
                 + last.loc[phase, ["dK", "dB", "dtheta_e"]].to_numpy(float))
        np.testing.assert_allclose([k, b, np.degrees(theta)], after, rtol=1e-6)
    assert "served at" in line and "udp://" in line


@pytest.mark.parametrize(("args", "message"), [
    (("--serve-leg", "tcp://127.0.0.1:5"), "serve_leg = 'tcp://127.0.0.1:5' must be udp://HOST:PORT"),
    (("--serve-leg", "udp://127.0.0.1:70000"), "PORT in 0..65535"),
    (("--serve-leg", "udp://example.org:5"), "HOST an IPv4 address"),
    (("--serve-leg", "udp://127.0.0.1:0", "--mode", "human"), "--serve-leg belongs to --mode sim"),
])
def test_tune_names_a_bad_served_leg_before_any_trial(tmp_path: Path, args: tuple[str, ...], message: str,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    from kneecosim.cli import main

    assert main(["tune", *args, "--policy", "zero", "--out", str(tmp_path / "t")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err, err
    assert not (tmp_path / "t").exists()


def test_a_batch_serves_a_leg_to_one_trial_only() -> None:
    from kneecosim.batch_config import BatchConfig

    with pytest.raises(ValueError, match=r"serves one trial to one controller; trials = 3 must be 1"):
        BatchConfig(trials=3, serve_leg="udp://127.0.0.1:0")


def test_a_served_trial_faults_naming_a_controller_that_never_came_or_fell_silent(fmu_dir: Path,
                                                                                  monkeypatch: pytest.MonkeyPatch,
                                                                                  ) -> None:
    """No controller within the wait for the first command, or one that stops sending: the trial ends
    ``faulted`` with the reason, never hangs (a scripted master: HELLO, then a second of commands, then silence)."""
    import kneecosim.virtual_leg as vl
    from kneecosim.trial import run_trial
    from kneecosim.tuner.tuning import Policy

    monkeypatch.setattr(vl, "FIRST_COMMAND_S", 0.5)
    result = run_trial(fmu_dir, 0, policy=Policy.zero(), leg=vl.HostedLeg("walker", watchdog_s=0.5))
    assert result.summary["status"] == "faulted" and "no OSL controller connected" in result.summary["reason"]

    addresses: list[str] = []
    leg = vl.HostedLeg("walker", watchdog_s=0.5, announce=addresses.append)

    def master() -> None:
        while not addresses:
            threading.Event().wait(0.01)
        host, port = addresses[0].removeprefix("udp://").rsplit(":", 1)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.settimeout(5.0)
            sock.sendto(hp.encode(hp.Hello(7, 0)), (host, int(port)))
            while not isinstance(hp.decode(sock.recv(2048)), hp.Welcome):
                pass
            for seq in range(1, 201):  # 1 s of 5 ms commands, each waited for
                sock.sendto(hp.encode(hp.Command(7, seq, seq * 5000, 0.0, 0.0, 0.0, hp.Mode.RUN)), (host, int(port)))
                while not isinstance(hp.decode(sock.recv(2048)), hp.Reply):
                    pass

    thread = threading.Thread(target=master, daemon=True)
    thread.start()
    result = run_trial(fmu_dir, 0, policy=Policy.zero(), leg=leg)
    thread.join(10)
    assert result.summary["status"] == "faulted", result.summary
    assert "sent no command for 0.5 s (t = 1.000 s)" in result.summary["reason"], result.summary["reason"]


def test_cycle_profiles_cut_at_the_loads_rise_through_the_threshold_and_leave_the_first_cycle_out() -> None:
    from kneecosim.tools.osl_profiles import cycle_profiles

    t = np.arange(0.0, 4.5, 0.001)
    # cycles of 1.0, 1.1 and 1.0 s; the "strike" at 4.4 s is one loaded sample (the tape ends): chatter, not a strike
    strikes = np.array([0.3, 1.3, 2.4, 3.4, 4.4])
    phase = np.interp(t, strikes, np.arange(len(strikes)), left=np.nan, right=np.nan) % 1.0
    load = np.where(np.nan_to_num(phase, nan=0.9) < 0.6, 700.0, 0.0)  # stance: the first 60 % of each cycle
    knee = np.where(np.isnan(phase), 0.0, 60.0 * np.sin(np.pi * np.nan_to_num(phase)) ** 2)
    rows = cycle_profiles(t, knee, load, 56.0)
    assert rows.shape == (2, 101)  # the cycles from 1.3 and 2.4 s; the one from 0.3 s is the start's, 3.4 s has no end
    expected = 60.0 * np.sin(np.pi * np.linspace(0, 1, 101)) ** 2
    np.testing.assert_allclose(rows, np.tile(expected, (2, 1)), atol=0.6)  # to the 1 ms sampling of the strikes


@pytest.mark.acceptance
def test_the_sdk_example_walks_thirty_cycles_as_kneecosims_fsm_ic_does_at_its_rate(osl_python: Path, fmu_dir: Path,
                                                                                  tmp_path: Path) -> None:
    """The issue's claims: the example walks the nominal subject 30 cycles through the SDK's classes, and its knee
    profile is that of kneecosim's own FSM-IC on the same table within what their sampling explains: at the
    example's 200 Hz and without the actuator's feed-forward the two agree far closer than the FSM-IC at 100 and at
    200 Hz differ, and against the FSM-IC at 100 Hz the difference is about that sampling difference."""
    from kneecosim.tools.osl_profiles import compare, rms

    out = _example(osl_python, tmp_path / "long", "--cycles", "30")
    assert out.returncode == 0, out.stdout + out.stderr
    summary = json.loads((tmp_path / "long" / "summary.json").read_text())
    assert summary["cycles"] == 30 and not summary["fallen"]
    example, own, at_100, at_200 = compare(tmp_path / "long", fmu_dir)
    assert len(example.cycles) >= 28 and len(at_200.cycles) >= 28
    sampling = rms(at_100, at_200)
    assert 0.2 < sampling < 3.0, sampling  # 200 Hz is not 100 Hz: a difference there is to explain
    assert rms(example, at_200) < 0.25 * sampling, (rms(example, at_200), sampling)
    assert rms(example, at_100) < 1.5 * sampling, (rms(example, at_100), sampling)
    assert abs(example.swing_peak - at_200.swing_peak) < 0.5
    assert rms(own, at_100) > sampling  # kneecosim's own FSM-IC feeds the actuator forward: another profile


@pytest.mark.realtime  # paced to the wall clock
def test_the_sdk_example_paced_to_the_wall_clock(osl_python: Path, fmu_dir: Path, tmp_path: Path) -> None:
    out = _example(osl_python, tmp_path / "rt", "--cycles", "1", "--realtime")
    assert out.returncode == 0, out.stdout + out.stderr
    summary = json.loads((tmp_path / "rt" / "summary.json").read_text())
    assert summary["simulated_s"] > 1.0  # about the wall time it took
    assert summary["cycles"] == 1 and not summary["fallen"] and not summary["lock_step"]


# ---------------------------------------------------------------------------------------- direction two


def test_kneecosim_osl_bench_runs_the_bench_in_the_osl_environment(osl_python: Path, tmp_path: Path) -> None:
    """``kneecosim osl-bench`` (in ``.venv``) starts ``kneecosim_osl.bench`` with ``.venv-osl``'s Python, forwarding
    its options: the bench announces itself, answers the handshake with the forwarded watchdog and a command with
    its reply; SIGTERM reaches it through the command, which exits 143 once the bench has stopped (its port free)."""
    proc = subprocess.Popen([sys.executable, "-m", "kneecosim.cli", "osl-bench", "--actuator", "simulated", "--port",
                             "0", "--watchdog-ms", "1500", "--max-torque", "5"], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        found = re.search(r"udp://127\.0\.0\.1:(\d+)", line)
        assert found and "simulated actuator" in line and "max torque 5 N·m" in line, line
        port = int(found.group(1))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.settimeout(10.0)
            sock.connect(("127.0.0.1", port))
            sock.send(hp.encode(hp.Hello(11, 0)))
            info = hp.decode_info(sock.recv(2048))  # the bench's INFO (docs/osl.md), forwarded options in it
            assert info.session == 11 and info.values[-1] == 2  # the bench's layout
            assert info.values[:4] == pytest.approx((41.5, 0.05, 5.0, 1000.0))  # gear, inertia, max torque, rate
            welcome = hp.decode_welcome(sock.recv(2048))
            assert welcome.session == 11 and welcome.watchdog_us == 1_500_000
            sock.send(hp.encode(hp.Command(11, 1, 1_000, 10.0, 0.0, 0.0)))
            reply = hp.decode_reply(sock.recv(2048))
            assert reply.seq == 1 and reply.status & hp.Status.SATURATED  # 10 N·m clipped to the forwarded 5
        proc.terminate()
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 143, stderr
    assert "osl-bench: stopped after 1 commands" in stdout and "Traceback" not in stderr
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as free:
        free.bind(("127.0.0.1", port))  # the bench process is gone: its port is free again


def test_kneecosim_osl_bench_names_a_missing_osl_environment(tmp_path: Path) -> None:
    missing = tmp_path / "no-venv" / "bin" / "python"
    out = subprocess.run([sys.executable, "-m", "kneecosim.cli", "osl-bench", "--port", "0", "--osl-python",
                          str(missing)], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith("kneecosim osl-bench: error: the OSL environment's Python") and str(missing) in last
    assert "`make osl` creates" in last and ".venv-osl" in last


def test_the_osl_sides_paced_loops_ask_for_sched_fifo_and_restore_the_policy_they_found(osl_python: Path,
                                                                                       tmp_path: Path) -> None:
    """``kneecosim_osl.realtime`` is kneecosim's ``cosim/realtime.py`` loaded into ``.venv-osl``: SCHED_FIFO where
    the OS grants it (here root: granted), and each block gives back the policy it found, a nested block the outer
    block's FIFO priority rather than the normal policy. The bench's serving thread and a paced virtual leg's thread
    run under it; a lock-step leg's does not (``tests/osl_realtime_probe.py``, inside the OSL process)."""
    import os

    out = subprocess.run([str(osl_python), str(ROOT / "tests" / "osl_realtime_probe.py")], cwd=tmp_path,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    probe = json.loads(out.stdout)
    fifo, normal = [os.SCHED_FIFO], probe["nested"]["before"]
    n = probe["nested"]
    granted = n["granted"] == [True, True]
    if os.geteuid() == 0 and sys.platform == "linux":
        assert granted, n  # root may: the helper must not fail to ask
    assert n["outer"] == (fifo + [5] if granted else normal) and n["inner"] == (fifo + [10] if granted else normal)
    assert n["after_inner"] == n["outer"] and n["after_outer"] == normal  # each restores what it found
    b = probe["bench"]
    assert b["granted"] is granted and b["serving"] == (fifo + [10] if granted else normal) and b["after"] == normal
    paced, lock_step = probe["leg"]["paced"], probe["leg"]["lock_step"]
    assert paced["granted"] is granted and paced["open"] == (fifo + [10] if granted else normal)
    assert paced["closed"] == normal
    assert lock_step == {"open": normal, "granted": None, "closed": normal}


@pytest.mark.realtime  # the watchdog is wall-clock time
def test_the_bench_zeroes_its_actuator_on_lost_commands_and_keeps_the_sdks_limits(osl_python: Path,
                                                                                tmp_path: Path) -> None:
    out = subprocess.run([str(osl_python), str(ROOT / "tests" / "osl_bench_probe.py")], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    probe = json.loads(out.stdout)
    wd = probe["watchdog"]
    assert wd["torque_before_first_command"] == 0.0 and wd["torque_running"] == pytest.approx(10.0)
    assert wd["running_status"] == 0
    # zero torque within the watchdog time (plus the bench's poll and this probe's sampling)
    assert wd["zero_after_s"] is not None and 0.9 * wd["watchdog_s"] <= wd["zero_after_s"] <= wd["watchdog_s"] + 0.02
    assert wd["late_status"] & hp.Status.WATCHDOG and wd["late_status"] & hp.Status.SAFE_STOP
    assert wd["torque_after_late_command"] == 0.0 and wd["trips"] == 1  # latched: a late command does not resume
    th = probe["thermal"]
    assert all(s == 0 for s in th["statuses"][:4])
    assert all(s & hp.Status.FAULT for s in th["statuses"][4:]) and th["torque_after"] == 0.0
    assert "ThermalLimitException" in th["reason"]


def test_tune_with_compensation_on_the_osl_bench_names_the_mismatch(osl_python: Path, fmu_dir: Path, tmp_path: Path,
                                                                     nominal_file: Path) -> None:
    """The bench's INFO says it is an OSL actuator; ``tune`` (compensation on) refuses before a trial, naming the
    actuator FMU's reflected inertia the compensation would feed forward and ``--no-compensation``, where it used to
    run a trial that failed at its first update. Nothing was commanded: the bench saw a session, no command."""
    bench = Bench(osl_python, tmp_path)
    try:
        proc = _tune(fmu_dir, bench.address, tmp_path, nominal_file, "--seed", "0")  # compensation on
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        log = bench.stop()
    assert proc.returncode == 2 and "Traceback" not in stderr, stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith(f"kneecosim tune: error: the actuator at {bench.address} is an Open Source Leg actuator")
    assert "gear ratio 41.5, output inertia 0.05 kg·m²" in last and "actuator FMU's reflected inertia (0.0795" in last
    assert last.endswith("run without it: kneecosim tune --no-compensation")
    assert not (tmp_path / "t" / "summary.parquet").exists()
    assert "stopped after 0 commands" in log


def test_a_batch_with_compensation_on_the_osl_bench_names_the_mismatch(osl_python: Path, fmu_dir: Path,
                                                                       tmp_path: Path) -> None:
    """``kneecosim batch`` whose configuration puts the trials on the bench with compensation on: refused before
    its first trial, the remedy named as a batch configuration's."""
    bench = Bench(osl_python, tmp_path)
    try:
        config = tmp_path / "osl.toml"
        config.write_text(f'actuator = "{bench.address}"\ntrials = 1\n')
        out = subprocess.run([sys.executable, "-m", "kneecosim.cli", "batch", "--config", str(config), "--policy",
                              "zero", "--fmus", str(fmu_dir), "--out", "b", "--quiet"], cwd=tmp_path,
                             capture_output=True, text=True, timeout=120)
    finally:
        log = bench.stop()
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith("kneecosim batch: error: the actuator at") and "Open Source Leg actuator" in last
    assert last.endswith("run without it: compensation = false in the batch configuration")
    assert "stopped after 0 commands" in log


@pytest.mark.timeout(180)
@pytest.mark.realtime  # paced to the wall clock against a 50 ms watchdog: alone on the cores (`make check`)
@pytest.mark.acceptance  # a whole tuning trial with its report: the slow tier
def test_a_tuning_trial_through_the_osl_bench_converges(osl_python: Path, fmu_dir: Path, tmp_path: Path,
                                                        policy_file: Path) -> None:
    """The issue's claim: kneecosim's tuner, from the training session's policy and the trial's own ±20 % start
    (seed 0), tunes the simulated OSL actuator behind the bench to convergence on the nominal subject."""
    from kneecosim.trial_store import read_trial, trial_path

    # The bench's watchdog at 1 s, not its 50 ms default: this checks that a whole trial runs through the bridge.
    # On a shared VM the host takes the CPU in bursts of 5-20 ms (docs/osl.md), which a 50 ms watchdog trips
    # within a minute of pacing; the watchdog's own timing is tested by
    # test_the_bench_zeroes_its_actuator_on_lost_commands_and_keeps_the_sdks_limits.
    bench = Bench(osl_python, tmp_path, "--watchdog-ms", "1000")
    try:
        proc = _tune(fmu_dir, bench.address, tmp_path, None, policy=str(policy_file))
        stdout, stderr = proc.communicate(timeout=150)
    finally:
        log = bench.stop()
    assert proc.returncode == 0, stderr
    assert re.search(r"^k=\s*0 ", stdout, re.M), stdout
    result = read_trial(trial_path(tmp_path / "t", 0))
    assert result.summary["status"] == "converged", result.summary
    hw = result.hardware
    assert not hw["faulted"] and hw["counters"]["answered"] > 1000 and hw["counters"]["lost"] == 0
    assert "session" in log and "0 faults" in log


@pytest.mark.timeout(180)
@pytest.mark.realtime  # a real-time tuning trial over UDP against the bench process
def test_tune_reports_a_fault_when_the_osl_bench_is_killed(osl_python: Path, fmu_dir: Path, tmp_path: Path,
                                                           nominal_file: Path) -> None:
    from kneecosim.trial_store import read_trial, trial_path

    bench = Bench(osl_python, tmp_path)
    proc = _tune(fmu_dir, bench.address, tmp_path, nominal_file)
    try:
        assert bench.proc.stdout is not None
        line = bench.proc.stdout.readline()  # the trial's session: it is walking on the bench
        assert "session" in line, line
        threading.Event().wait(1.0)
        bench.kill()
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        bench.kill()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, stderr
    last = stderr.strip().splitlines()[-1]
    assert "Traceback" not in stderr and "trial faulted" in last and "no reply" in last, stderr
    result = read_trial(trial_path(tmp_path / "t", 0))
    assert result.summary["status"] == "faulted"
    assert result.hardware["faulted"] and result.hardware["counters"]["lost"] > 0
