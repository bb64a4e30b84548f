"""actuator.fmu through fmpy: the current loop against python-control, the saturation envelope, bad input.

Oracles: python-control's step responses of the linear current loop (the sampled loop the FMU runs,
and its continuous idealisation); the hand-derived steady-state limit ``torque_speed_limit``; the
slider-crank's closed form recomputed here for the torque and current scales.
"""

from __future__ import annotations

import math
from pathlib import Path

import control as ct
import fmpy
import numpy as np
import pandas as pd
import pytest
from fmpy import calloc, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Error,
)

from kneecosim.models import actuator as A

P = A.ActuatorParams()
G = A.design_current_gains(P)
V_MAX = P.max_duty * P.supply_voltage
PEAK_ARM_ANGLE = math.radians(46.5)  # where the moment arm is largest (5 cm): the voltage limit bites first


def moment_arm(theta: float, params: A.ActuatorParams = P) -> float:
    """d c sin(phi) / |PC| from the two points, for scaling torques into currents."""
    d, c, phi = params.pivot_distance, params.crank_length, params.crank_offset + theta
    pivot, tip = np.array([d, 0.0]), c * np.array([math.cos(phi), math.sin(phi)])
    return abs(pivot[0] * tip[1] - pivot[1] * tip[0]) / float(np.linalg.norm(tip - pivot))


def knee_per_amp(theta: float, params: A.ActuatorParams = P) -> float:
    """Knee torque per motor ampere at rest [N.m/A]: eta * Kt * N * 2 pi / lead * r."""
    return (params.screw_efficiency * params.torque_constant * params.belt_ratio * 2 * math.pi
            / params.screw_lead * moment_arm(theta, params))


def steady_losses(theta: float, omega: float, params: A.ActuatorParams = P) -> float:
    """Knee torque [N.m] that friction and the rotor's acceleration take at constant knee speed.

    The motor speed is n(theta) omega, so even at constant knee speed the rotor accelerates at
    N (2 pi / lead) r'(theta) omega^2 (r' by a central difference here).
    """
    k = params.belt_ratio * 2 * math.pi / params.screw_lead
    n = k * moment_arm(theta, params)
    wm = n * omega
    friction = params.coulomb_friction * math.tanh(wm / params.friction_smoothing_speed) + (
        params.viscous_friction * wm
    )
    dr = (moment_arm(theta + 1e-6, params) - moment_arm(theta - 1e-6, params)) / 2e-6
    inertial = (params.rotor_inertia + params.transmission_inertia) * k * dr * omega**2
    return params.screw_efficiency * n * (friction + inertial)


class Actuator:
    """One instance of actuator.fmu, with a logger that keeps every message."""

    def __init__(self, fmu: Path, unzipdir: str, parameters: dict[str, float] | None = None):
        md = read_model_description(str(fmu))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.messages: list[tuple[int, str]] = []
        # The ctypes callbacks must outlive the instance.
        self._logger = fmi2CallbackLoggerTYPE(self._log)
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = self._logger
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName="actuator")
        self.fmu.instantiate(callbacks=self.callbacks, loggingOn=True)
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        if parameters:
            self.set(parameters)
        self.fmu.exitInitializationMode()
        self.time = 0.0

    def _log(self, env, name, status, category, message) -> None:  # noqa: ANN001 (ctypes callback)
        self.messages.append((status, message.decode()))

    def set(self, values: dict[str, float]) -> None:
        self.fmu.setReal([self.vr[n] for n in values], list(values.values()))

    def get(self, *names: str) -> np.ndarray:
        return np.array(self.fmu.getReal([self.vr[n] for n in names]))

    def step(self, h: float, n: int = 1) -> None:
        for _ in range(n):
            self.fmu.doStep(currentCommunicationPoint=self.time, communicationStepSize=h)
            self.time += h

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


@pytest.fixture(scope="module")
def unzipped(actuator_fmu: Path, tmp_path_factory: pytest.TempPathFactory) -> str:
    return fmpy.extract(str(actuator_fmu), unzipdir=str(tmp_path_factory.mktemp("actuator")))


@pytest.fixture
def make(actuator_fmu: Path, unzipped: str):
    made: list[Actuator] = []

    def factory(parameters: dict[str, float] | None = None) -> Actuator:
        a = Actuator(actuator_fmu, unzipped, parameters)
        made.append(a)
        return a

    yield factory
    for a in made:
        a.close()


def _loops(h: float) -> tuple[ct.TransferFunction, ct.TransferFunction]:
    """Closed current loops i/i_ref: sampled (ZOH plant, forward-Euler PI) and continuous."""
    plant = ct.tf([1.0], [P.winding_inductance, P.winding_resistance])
    sampled = ct.feedback((G.kp + ct.tf([G.ki * h], [1.0, -1.0], h)) * ct.c2d(plant, h, "zoh"))
    continuous = ct.feedback(ct.tf([G.kp, G.ki], [1.0, 0.0]) * plant)
    return sampled, continuous


def test_current_loop_step_response_matches_python_control(make) -> None:
    """A 10 N.m step at rest, read every 50 us (one current-loop sample per communication step)."""
    h, n = A.CURRENT_LOOP_PERIOD, 30
    theta, tau = 0.3, 10.0
    act = make()
    act.set({"torque_command": tau, "knee_angle": theta, "knee_velocity": 0.0})
    rows = []
    for _ in range(n + 1):
        rows.append(act.get("knee_torque", "motor_current", "motor_voltage", "saturated"))
        act.step(h)
    torque, current, voltage, sat = np.array(rows).T
    t = np.arange(n + 1) * h
    sampled, continuous = _loops(h)
    i_ref = tau / knee_per_amp(theta)
    y_sampled = ct.step_response(sampled, T=t).outputs.ravel()
    y_cont = ct.forced_response(continuous, T=t, U=np.ones_like(t)).outputs.ravel()
    assert current == pytest.approx(i_ref * y_sampled, abs=1e-9 * i_ref)
    assert torque == pytest.approx(tau * y_sampled, abs=1e-9 * tau)
    # The 20 kHz sampling costs a little lag against the continuous idealisation, nothing more.
    assert np.max(np.abs(torque - tau * y_cont)) < 0.08 * tau
    assert torque[-1] == pytest.approx(tau, rel=1e-3)
    assert np.all(sat == 0.0) and np.all(np.abs(voltage) < V_MAX)


def test_current_loop_at_the_masters_1ms_step(make) -> None:
    """At 1 ms communication steps (20 loop samples each) the torque is settled to within 0.5 %."""
    tau, h = -25.0, A.CURRENT_LOOP_PERIOD
    act = make()
    act.set({"torque_command": tau, "knee_angle": 1.2, "knee_velocity": 0.0})
    got = []
    for _ in range(5):
        act.step(1e-3)
        got.append(act.get("knee_torque")[0])
    sampled, _ = _loops(h)
    expect = tau * ct.step_response(sampled, T=np.arange(101) * h).outputs.ravel()[20::20]
    assert np.array(got) == pytest.approx(expect, abs=1e-9 * abs(tau))
    assert np.all(np.abs(np.array(got) - tau) < 5e-3 * abs(tau))


def _steady(act: Actuator, tau: float, theta: float, omega: float, t_end: float = 0.03) -> dict[str, float]:
    act.set({"torque_command": tau, "knee_angle": theta, "knee_velocity": omega})
    act.step(1e-3, round(t_end / 1e-3))
    names = ("knee_torque", "motor_current", "motor_voltage", "motor_speed", "screw_force", "moment_arm",
             "saturated")
    return dict(zip(names, act.get(*names), strict=True))


@pytest.mark.parametrize("omega", [8.5, 9.0, 10.0])
def test_back_emf_saturation_envelope(make, omega: float) -> None:
    """Flexing fast with a flexion command: the rail binds and the torque falls to the hand-derived limit."""
    tau = 120.0
    y = _steady(make(), tau, PEAK_ARM_ANGLE, omega)
    limit = A.torque_speed_limit(P, PEAK_ARM_ANGLE, omega)
    assert limit < tau - 10.0
    assert y["knee_torque"] == pytest.approx(limit, rel=1e-6, abs=1e-6)
    assert y["saturated"] == 1.0
    assert y["motor_voltage"] == pytest.approx(V_MAX, rel=1e-12)
    # The current is what the rail leaves over the back-EMF: (V - Ke w_m) / R.
    wm = y["motor_speed"]
    assert y["motor_current"] == pytest.approx((V_MAX - P.torque_constant * wm) / P.winding_resistance, rel=1e-9)
    assert y["moment_arm"] == pytest.approx(moment_arm(PEAK_ARM_ANGLE), rel=1e-12)


def test_anti_windup_recovers_at_once_when_the_command_drops(make) -> None:
    """30 ms against the rail, then a command the drive can meet: it is met within 2 ms.

    A PI that kept integrating the ~18 A error on the rail would have wound up by some 900 V and would
    stay on the rail (at the limit torque, about 38 N.m) for a tenth of a second.
    """
    theta, omega = PEAK_ARM_ANGLE, 9.0
    act = make()
    assert _steady(act, 120.0, theta, omega)["saturated"] == 1.0
    y = _steady(act, 20.0, theta, omega, t_end=2e-3)
    assert y["saturated"] == 0.0
    assert y["knee_torque"] == pytest.approx(20.0 - steady_losses(theta, omega), rel=2e-3)


def test_below_the_envelope_the_command_is_met_less_friction(make) -> None:
    theta, omega, tau = PEAK_ARM_ANGLE, 4.0, 60.0
    y = _steady(make(), tau, theta, omega)
    n = P.belt_ratio * 2 * math.pi / P.screw_lead * moment_arm(theta)
    assert y["motor_speed"] == pytest.approx(n * omega, rel=1e-12)
    assert y["saturated"] == 0.0
    assert y["knee_torque"] == pytest.approx(tau - steady_losses(theta, omega), rel=1e-7)
    assert y["knee_torque"] < A.torque_speed_limit(P, theta, omega)


def test_braking_is_limited_by_the_driver_not_the_voltage(make) -> None:
    """An extension command while flexing fast: back-EMF helps, the 30 A driver limit binds."""
    theta, omega = PEAK_ARM_ANGLE, 10.0
    y = _steady(make(), -200.0, theta, omega)
    assert y["motor_current"] == pytest.approx(-P.driver_current_limit, rel=1e-9)
    assert y["saturated"] == 1.0
    assert y["knee_torque"] == pytest.approx(A.torque_speed_limit(P, theta, omega, direction=-1), rel=1e-6)


def test_reflected_inertia_through_the_filtered_derivative(make) -> None:
    """A knee-velocity ramp held step by step (as the master does): the rotor's inertia resists it.

    Oracle: the filter s / (T s + 1)^2 discretised by python-control with a zero-order hold at the
    communication step (the FMU's exact integration of a held input is that discretisation), feeding
    eta J n^2 alpha_hat plus the friction and r' terms recomputed here. The command is zero, but the
    growing back-EMF drives a small current until the PI integrator catches up; its torque is added
    from the FMU's own ``motor_current`` (the loop itself is checked in the step-response tests).
    """
    theta, accel, H, n_steps = PEAK_ARM_ANGLE, 40.0, 1e-3, 60
    T = P.accel_filter_time_constant
    filt = ct.c2d(ct.tf([1.0, 0.0], [T * T, 2 * T, 1.0]), H, "zoh")
    omega = accel * H * np.arange(n_steps)
    alpha_hat = ct.forced_response(filt, T=np.arange(n_steps) * H, U=omega).outputs.ravel()
    k = P.belt_ratio * 2 * math.pi / P.screw_lead
    n = k * moment_arm(theta)
    j_knee = P.screw_efficiency * (P.rotor_inertia + P.transmission_inertia) * n**2
    act = make()
    got, expect = [], []
    for i in range(n_steps - 1):
        act.set({"torque_command": 0.0, "knee_angle": theta, "knee_velocity": omega[i]})
        act.step(H)
        torque, current = act.get("knee_torque", "motor_current")
        got.append(torque)
        # alpha_hat after the step is the ZOH system's output one sample later.
        expect.append(knee_per_amp(theta) * current - steady_losses(theta, omega[i]) - j_knee * alpha_hat[i + 1])
        last_current = current
    assert np.array(got) == pytest.approx(np.array(expect), rel=1e-7, abs=1e-9)
    # Settled on the ramp, the estimate reads the true acceleration within the documented 2 %.
    inertial = knee_per_amp(theta) * last_current - steady_losses(theta, omega[-2]) - got[-1]
    assert inertial == pytest.approx(j_knee * accel, rel=0.03)
    assert j_knee * accel > 5.0  # the effect is large enough to matter (N.m)


def test_initial_knee_speed_gives_no_acceleration_spike(make) -> None:
    """Starting at 3 rad/s: the filter starts at that speed, so the estimated acceleration is zero.

    (A filter started at zero would read some 1000 rad/s^2, i.e. a spike of order 100 N.m.)
    """
    theta, omega = 0.6, 3.0
    act = make()
    act.set({"torque_command": 0.0, "knee_angle": theta, "knee_velocity": omega})
    act.step(1e-3)
    torque, current = act.get("knee_torque", "motor_current")
    assert torque == pytest.approx(knee_per_amp(theta) * current - steady_losses(theta, omega), rel=1e-9)
    assert abs(torque) < 3.0
    act.step(1e-3, 20)  # the back-EMF transient of the current loop dies out (L/R 0.18 ms, L/Kp 0.13 ms)
    assert act.get("knee_torque")[0] == pytest.approx(-steady_losses(theta, omega), rel=1e-6)


def test_driver_current_limit_at_rest(make) -> None:
    theta = 0.3
    y = _steady(make(), 200.0, theta, 0.0)
    assert y["motor_current"] == pytest.approx(P.driver_current_limit, rel=1e-9)
    assert y["knee_torque"] == pytest.approx(knee_per_amp(theta) * P.driver_current_limit, rel=1e-9)
    assert y["saturated"] == 1.0


def test_screw_force_limit_as_a_parameter(make) -> None:
    theta = 0.9
    y = _steady(make({"screw_force_limit": 1500.0}), 150.0, theta, 0.0)
    assert y["screw_force"] == pytest.approx(1500.0, rel=1e-9)
    assert y["knee_torque"] == pytest.approx(1500.0 * moment_arm(theta), rel=1e-9)
    assert y["saturated"] == 1.0


def test_nan_torque_command_is_an_fmi_error_naming_it(make) -> None:
    act = make()
    act.set({"torque_command": 5.0, "knee_angle": 0.4, "knee_velocity": 1.0})
    act.step(1e-3)
    with pytest.raises(FMICallException) as err:
        act.set({"torque_command": float("nan")})
    assert err.value.status == fmi2Error
    errors = [m for s, m in act.messages if s >= fmi2Error]
    assert errors and "torque_command" in errors[-1]
    # After fmi2Error the standard allows only reset or free: the instance refuses to step, naming the input.
    with pytest.raises(FMICallException) as err:
        act.step(1e-3)
    assert err.value.status >= fmi2Error
    assert "torque_command" in [m for s, m in act.messages if s >= fmi2Error][-1]
    # Refused, not applied: after a reset the instance steps again on good commands.
    act.fmu.reset()
    act.fmu.setupExperiment(startTime=0.0)
    act.fmu.enterInitializationMode()
    act.fmu.exitInitializationMode()
    act.set({"torque_command": 5.0, "knee_angle": 0.4, "knee_velocity": 1.0})
    act.step(1e-3, 3)
    assert np.isfinite(act.get("knee_torque")[0])


# ------------------------------------------------------------------------- the drive over the normative gait

def test_run_actuator_trajectory_scales_the_command_by_a_number_or_a_function_of_time(fmu_dir, tmp_path) -> None:
    """``torque_scale`` multiplies the normative command sample for sample (the knee's motion unchanged):
    a constant, or a factor chosen by the sample time (here 3 in the first half of each cycle)."""
    from kneecosim.actuator_run import run_actuator_trajectory

    cycle = 0.8

    def run(name, **kw):
        summary = run_actuator_trajectory(fmu_dir, tmp_path / name, 2, cycle, **kw)
        return summary, pd.read_parquet(summary.timeseries)

    plain, ts = run("plain")
    _, same = run("one", torque_scale=1.0)
    pd.testing.assert_frame_equal(same, ts, check_exact=True)  # the default is no scaling at all

    half, ts_half = run("half", torque_scale=0.5)
    np.testing.assert_array_equal(ts_half["gait.knee_angle"], ts["gait.knee_angle"])
    np.testing.assert_array_equal(ts_half["gait.torque"], 0.5 * ts["gait.torque"])
    assert half.torque_peak_command == pytest.approx(0.5 * plain.torque_peak_command, rel=1e-12)
    assert not np.array_equal(ts_half["actuator.knee_torque"], ts["actuator.knee_torque"])  # the FMU saw it

    seen = []

    def early_stance(t: float) -> float:
        seen.append(t)
        return 3.0 if (t % cycle) < cycle / 2 else 1.0

    _, ts_fn = run("fn", torque_scale=early_stance)
    # one call per step, at the step's end: row i (i >= 1) of the record is the step that ended at its time
    # (the player's clock and the recorder's may differ by a rounding, so the factor is taken from the call)
    assert len(seen) == len(ts_fn) - 1 and np.allclose(seen, ts_fn["time"][1:], rtol=0, atol=1e-12)
    factor = np.array([early_stance(t) for t in seen[: len(ts_fn) - 1]])
    assert {1.0, 3.0} <= set(factor)
    np.testing.assert_array_equal(ts_fn["gait.torque"][1:], ts["gait.torque"][1:] * factor)

    for bad in (float("nan"), "2", True):
        with pytest.raises(ValueError, match="torque_scale"):
            run_actuator_trajectory(fmu_dir, tmp_path / "bad", 1, cycle, torque_scale=bad)


# --- The composed step against the FMU that runs every sample (the parent's code path) ------------------

H_COMM = 1e-3


@pytest.fixture(scope="module")
def sample_by_sample_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """actuator.fmu as it was before the composed step: each 1 ms runs its 20 samples one by one."""
    from kneecosim.fmus.build import build

    return build(A.fmu_spec(compose_samples=False), tmp_path_factory.mktemp("sample_by_sample")).path


def _run(path: Path, tape: np.ndarray, h: float = H_COMM) -> tuple[np.ndarray, tuple[int, int] | None]:
    """Outputs after each step of ``tape`` (one row of inputs per step of ``h`` s) and the substep counts."""
    from kneecosim.cosim.fmu_component import FMUComponent

    c = FMUComponent(path, "actuator")
    try:
        c.setup(0.0, {})
        y = np.array([c.step_io(u, k * h, h).copy() for k, u in enumerate(tape)])
        return y, c.substep_counts()
    finally:
        c.close()


def test_composed_fmu_matches_the_sample_by_sample_fmu_to_rounding(actuator_fmu: Path, sample_by_sample_fmu: Path
                                                                    ) -> None:
    """5 gait cycles of each tape (5500 steps): every output within 1e-9 of its range, and the explicit
    samples run where the rail binds (the saturating tapes) and nowhere in the normative gait."""
    from kneecosim.actuator_run import input_tapes

    for name, tape in input_tapes(cycles=5).items():
        got, (composed, explicit) = _run(actuator_fmu, tape)
        want, none = _run(sample_by_sample_fmu, tape)
        assert none == (0, 20 * len(tape))  # the oracle never composes
        scale = np.max(np.abs(want), axis=0)
        scale[scale == 0.0] = 1.0
        assert np.max(np.abs(got - want) / scale) < 1e-9, name
        assert np.array_equal(got[:, 6], want[:, 6]), name  # the saturated flag, step for step
        assert composed * 20 + explicit == 20 * len(tape)
        if name == "normative gait":
            assert explicit == 0
        else:
            assert explicit >= 20 * 100 and np.mean(want[:, 6]) > 0.1, name


def test_explicit_samples_run_while_the_rail_binds(actuator_fmu: Path, sample_by_sample_fmu: Path) -> None:
    """At 12 rad/s the back-EMF (58 V) exceeds the rail (45.6 V): from rest the rail binds within the
    first step and stays bound. Every step then runs its samples one by one, the very code of the
    sample-by-sample FMU, so the two agree bit for bit; a gentle command afterwards composes again."""
    hard = np.tile([120.0, math.radians(46.5), 12.0], (200, 1))
    got, counts = _run(actuator_fmu, hard)
    want, _ = _run(sample_by_sample_fmu, hard)
    assert counts == (0, 20 * 200)
    assert np.array_equal(got, want)
    assert np.all(got[:, 6] == 1.0) and np.allclose(np.abs(got[:, 2]), V_MAX, rtol=0, atol=1e-12)
    gentle = np.vstack([hard, np.tile([5.0, 0.5, 0.0], (100, 1))])
    _, (composed, explicit) = _run(actuator_fmu, gentle)
    assert explicit >= 20 * 200 and composed >= 90  # the loop settles off the rail within a few steps


@pytest.mark.parametrize("h, groups, rest", [(0.5e-3, 0, 10), (2.5e-3, 2, 10), (4e-3, 4, 0)])
def test_steps_of_other_sizes_compose_their_whole_groups(actuator_fmu: Path, sample_by_sample_fmu: Path,
                                                         h: float, groups: int, rest: int) -> None:
    """A doStep covers each whole group of 20 samples in one map and runs the remainder one by one."""
    from kneecosim.actuator_run import input_tapes

    tape = input_tapes(cycles=1)["normative gait"][:400]
    got, counts = _run(actuator_fmu, tape, h)
    want, _ = _run(sample_by_sample_fmu, tape, h)
    assert counts == (groups * len(tape), rest * len(tape))
    scale = np.max(np.abs(want), axis=0)
    scale[scale == 0.0] = 1.0
    assert np.max(np.abs(got - want) / scale) < 1e-9
