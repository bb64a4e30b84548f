"""The co-simulation master, the FMU and Python components and the recorder, against independent oracles.

Oracles: fmpy's own ``simulate_fmu`` on the same FMU and input; ``scipy.integrate.solve_ivp`` of the
sampled-data (zero-order-hold) closed loop; closed-form counters for the scheduling and data-flow rules.
The FMU used here is a mass-spring-damper whose equations are written below (built by the project's
FMU pipeline into a temporary folder).
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import casadi as ca
import fmpy
import numpy as np
import pandas as pd
import pytest
from scipy.integrate import solve_ivp

from kneecosim.cosim.component import ComponentError
from kneecosim.cosim.fmu_component import FMUComponent
from kneecosim.cosim.master import Execution, signal_above
from kneecosim.cosim.python_component import FunctionComponent, PythonComponent
from kneecosim.cosim.recorder import Recorder
from kneecosim.cosim.system import System
from kneecosim.fmus.spec import ModelSpec, Variable

H = 0.001  # base step [s]

# ------------------------------------------------------------------------------------------------ FMU

MASS, STIFF, DAMP, X0, V0 = 2.0, 40.0, 0.8, 0.1, -0.2  # start values [kg, N/m, N·s/m, m, m/s]


def msd_spec(internal_step: float = 1e-4) -> ModelSpec:
    """m x'' = F - k x - c x' with RK4 substeps; outputs position, velocity, acceleration."""
    x, u, p, h = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 5), ca.SX.sym("h")

    def f(s):
        return ca.vertcat(s[1], (u[0] - p[1] * s[0] - p[2] * s[1]) / p[0])

    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    par = [("mass", "kg", MASS, 1e-3), ("stiffness", "N/m", STIFF, 0.0), ("damping", "N.s/m", DAMP, 0.0),
           ("x0", "m", X0, None), ("v0", "m/s", V0, None)]
    return ModelSpec(
        name="msd",
        description="mass-spring-damper for the master's tests",
        inputs=(Variable("force", "input", "N", "applied force", start=0.0, min=-100.0, max=100.0),),
        outputs=(Variable("position", "output", "m", "x"), Variable("velocity", "output", "m/s", "x'"),
                 Variable("accel", "output", "m/s2", "x''")),
        parameters=tuple(Variable(n, "parameter", un, n, start=s, min=lo) for n, un, s, lo in par),
        state_names=("x", "v"),
        init=ca.Function("init", [p], [ca.vertcat(p[3], p[4])]),
        step=ca.Function("step", [x, u, p, h], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)]),
        output=ca.Function("output", [x, u, p], [ca.vertcat(x[0], x[1], f(x)[1])]),
        internal_step=internal_step,
    )


def msd_rhs(force: float, m: float = MASS, k: float = STIFF, c: float = DAMP):
    return lambda t, s: [s[1], (force - k * s[0] - c * s[1]) / m]


@pytest.fixture(scope="module")
def msd_fmu(tmp_path_factory) -> Path:
    from kneecosim.fmus.build import build_fmu

    return build_fmu(msd_spec(), tmp_path_factory.mktemp("fmus"))


def forcing(t: float) -> float:
    return 5.0 * math.sin(2 * math.pi * 3.0 * t) + 1.0


# ------------------------------------------------------------------------------------ against simulate_fmu


def test_master_stepping_one_fmu_equals_fmpy_simulate_fmu(msd_fmu):
    t_end = 0.5
    params = {"mass": 1.5, "damping": 0.3}
    grid = np.arange(round(t_end / H) + 1) * H
    signal = np.array([(t, forcing(t)) for t in grid], dtype=[("time", float), ("force", float)])
    ref = fmpy.simulate_fmu(str(msd_fmu), start_time=0.0, stop_time=t_end, output_interval=H, input=signal,
                            start_values=params, output=["position", "velocity", "accel"])

    system = System(base_step=H)
    # output_start: the source's value before its first step, which fmpy applies at initialisation
    system.add(FunctionComponent("src", lambda t, h, u: [forcing(t)], inputs=(), outputs=("force",),
                                 output_start=(forcing(0.0),)))
    plant = system.add(FMUComponent(msd_fmu, "plant"), parameters=params)
    system.connect("src.force -> plant.force")
    with system:
        ex = Execution(system)
        rec = Recorder(["plant.position", "plant.velocity", "plant.accel"])
        ex.add_observer(rec)
        ex.initialize()
        res = ex.run_until(t_end)
        df = rec.to_dataframe()
    assert res.reason == "t_end" and res.steps == len(grid) - 1
    assert plant.time == pytest.approx(t_end, abs=1e-12)
    assert len(df) == len(ref) == len(grid)
    np.testing.assert_allclose(df["time"], ref["time"], rtol=0, atol=1e-12)
    for name in ("position", "velocity", "accel"):
        scale = np.max(np.abs(ref[name]))
        np.testing.assert_allclose(df[f"plant.{name}"], ref[name], rtol=0, atol=1e-12 * scale, err_msg=name)
    # the trajectory is not trivial (the comparison would not catch a frozen FMU otherwise)
    assert np.ptp(df["plant.position"]) > 0.05


def test_actuator_fmu_through_master_equals_simulate_fmu(actuator_fmu):
    """The project's actuator FMU on a torque-command ramp with a moving knee, master vs fmpy."""
    t_end = 0.2
    grid = np.arange(round(t_end / H) + 1) * H

    def command(t):
        return 20.0 * math.sin(2 * math.pi * 2.0 * t)

    def angle(t):
        return 0.3 + 0.2 * math.sin(2 * math.pi * 1.0 * t)

    def velocity(t):
        return 0.2 * 2 * math.pi * math.cos(2 * math.pi * 1.0 * t)

    signal = np.array([(t, command(t), angle(t), velocity(t)) for t in grid],
                      dtype=[("time", float), ("torque_command", float), ("knee_angle", float),
                             ("knee_velocity", float)])
    outs = ["knee_torque", "motor_current", "motor_voltage", "motor_speed"]
    ref = fmpy.simulate_fmu(str(actuator_fmu), start_time=0.0, stop_time=t_end, output_interval=H,
                            input=signal, output=outs)
    system = System(base_step=H)
    system.add(FunctionComponent("leg", lambda t, h, u: [command(t), angle(t), velocity(t)], inputs=(),
                                 outputs=("cmd", "angle", "vel"),
                                 output_start=(command(0.0), angle(0.0), velocity(0.0))))
    system.add(FMUComponent(actuator_fmu, "actuator"))
    system.connect("leg.cmd -> actuator.torque_command", "leg.angle -> actuator.knee_angle",
                   "leg.vel -> actuator.knee_velocity")
    with system:
        ex = Execution(system)
        rec = Recorder([f"actuator.{o}" for o in outs])
        ex.add_observer(rec)
        ex.initialize()
        ex.run_until(t_end)
        df = rec.to_dataframe()
    assert len(df) == len(ref)
    for name in outs:
        scale = max(np.max(np.abs(ref[name])), 1e-9)
        np.testing.assert_allclose(df[f"actuator.{name}"], ref[name], rtol=0, atol=1e-12 * scale, err_msg=name)
    assert np.max(np.abs(df["actuator.knee_torque"])) > 1.0


# ------------------------------------------------------------------------------- closed loop vs solve_ivp


class PD(PythonComponent):
    """F = kp (r - x) - kd v, computed from the sample at t and held over the step."""

    inputs = ("x", "v")
    outputs = ("force",)
    parameters = ("kp", "kd", "r")

    def setup(self, start_time, parameters):
        super().setup(start_time, parameters)
        self.kp = self.parameter_values.get("kp", 30.0)
        self.kd = self.parameter_values.get("kd", 2.0)
        self.r = self.parameter_values.get("r", 0.05)

    def step(self, t, h):
        self.y[0] = self.kp * (self.r - self.u[0]) - self.kd * self.u[1]


def sampled_loop_oracle(t_end: float, ctrl_step: float, sample_delay: float, apply_delay: float):
    """solve_ivp of the plant under a held controller force.

    The controller samples the state at ``k·ctrl_step + sample_delay`` and its force acts from
    ``k·ctrl_step + apply_delay`` until the next one (before the first, the force is 0). Returns the
    state at every base-step time.
    """
    pd_ = PD("oracle")
    pd_.setup(0.0, {})
    n = round(t_end / H)
    grid = np.arange(n + 1) * H
    m = round(ctrl_step / H)
    ds, da = round(sample_delay / H), round(apply_delay / H)
    state = np.array([X0, V0])
    out = np.empty((n + 1, 2))
    out[0] = state
    force, pending = 0.0, None
    for j in range(n):
        if (j - ds) % m == 0 and j >= ds:  # sample at the start of this base step
            pending = pd_.kp * (pd_.r - state[0]) - pd_.kd * state[1]
        if (j - da) % m == 0 and j >= da and pending is not None:
            force = pending
        sol = solve_ivp(msd_rhs(force), (grid[j], grid[j + 1]), state, method="DOP853", rtol=1e-12, atol=1e-14)
        state = sol.y[:, -1]
        out[j + 1] = state
    return grid, out


def closed_loop(msd_fmu, order, algorithm, t_end, ctrl_step):
    system = System(base_step=H)
    comps = {"ctrl": (PD("ctrl"), ctrl_step), "plant": (FMUComponent(msd_fmu, "plant"), H)}
    for name in order:
        system.add(comps[name][0], step=comps[name][1])
    system.connect("plant.position -> ctrl.x", "plant.velocity -> ctrl.v", "ctrl.force -> plant.force")
    with system:
        ex = Execution(system, algorithm=algorithm)
        rec = Recorder(["plant.position", "plant.velocity"])
        ex.add_observer(rec)
        ex.initialize()
        ex.run_until(t_end)
        return rec.to_dataframe()


@pytest.mark.parametrize(
    "order, algorithm, sample_delay, apply_delay",
    [
        # Gauss-Seidel, controller first: it samples x(t_k) and the plant uses that force at once
        (("ctrl", "plant"), "gauss-seidel", 0.0, 0.0),
        # Gauss-Seidel, plant first: the controller sees the plant after its step, x(t_k + h)
        (("plant", "ctrl"), "gauss-seidel", H, H),
        # Jacobi: both read the values at t_k, so the plant gets the new force one base step later
        (("ctrl", "plant"), "jacobi", 0.0, H),
    ],
)
def test_fmu_python_closed_loop_matches_solve_ivp_of_the_sampled_loop(msd_fmu, order, algorithm, sample_delay,
                                                                      apply_delay):
    t_end, ctrl_step = 0.3, 0.01
    df = closed_loop(msd_fmu, order, algorithm, t_end, ctrl_step)
    grid, ref = sampled_loop_oracle(t_end, ctrl_step, sample_delay, apply_delay)
    np.testing.assert_allclose(df["time"], grid, rtol=0, atol=1e-12)
    np.testing.assert_allclose(df["plant.position"], ref[:, 0], rtol=0, atol=1e-10)
    np.testing.assert_allclose(df["plant.velocity"], ref[:, 1], rtol=0, atol=1e-9)


def test_closed_loop_variants_differ_so_the_oracle_comparison_is_sharp(msd_fmu):
    a = closed_loop(msd_fmu, ("ctrl", "plant"), "gauss-seidel", 0.1, 0.01)
    b = closed_loop(msd_fmu, ("ctrl", "plant"), "jacobi", 0.1, 0.01)
    assert np.max(np.abs(a["plant.position"] - b["plant.position"])) > 1e-6


# ------------------------------------------------------------------------------------- scheduling rules


class Probe(PythonComponent):
    """Logs (t, h, inputs) of every step; outputs its step count."""

    outputs = ("count",)

    def __init__(self, name, inputs=()):
        super().__init__(name, inputs=inputs)
        self.calls: list[tuple[float, float, tuple[float, ...]]] = []

    def step(self, t, h):
        self.calls.append((t, h, tuple(self.u)))
        self.y[0] += 1.0


def test_100hz_component_steps_exactly_at_100hz_in_a_1khz_system():
    system = System(base_step=0.001)
    slow = system.add(Probe("slow"), step=0.01)
    fast = system.add(Probe("fast"), step=0.001)
    ex = Execution(system)
    ex.initialize()
    ex.run_until(0.1)
    t_slow = np.array([c[0] for c in slow.calls])
    t_fast = np.array([c[0] for c in fast.calls])
    assert len(t_slow) == 10 and len(t_fast) == 100
    np.testing.assert_allclose(t_slow, 0.01 * np.arange(10), rtol=0, atol=1e-15)
    np.testing.assert_allclose(t_fast, 0.001 * np.arange(100), rtol=0, atol=1e-15)
    assert {c[1] for c in slow.calls} == {0.01} and {c[1] for c in fast.calls} == {0.001}
    assert ex.time == pytest.approx(0.1, abs=1e-15) and ex.step_count == 100


def test_gauss_seidel_and_jacobi_data_flow_and_zero_order_hold():
    """A slow counter (every 3 base steps) feeds a fast probe and a fast counter feeds a slow probe."""
    def build(algorithm, slow_first):
        system = System(base_step=0.001)
        first, second = (Probe("a"), Probe("b", inputs=("u",))) if slow_first else \
            (Probe("b", inputs=("u",)), Probe("a"))
        system.add(first, step=0.003 if first.name == "a" else 0.001)
        system.add(second, step=0.003 if second.name == "a" else 0.001)
        system.connect("a.count -> b.u")
        ex = Execution(system, algorithm=algorithm)
        ex.initialize()
        ex.run_until(0.009)
        return system.component("b").calls

    # a steps at j = 0, 3, 6 and its count after step j=3m is m+1. b steps every base step j.
    seen = {key: [c[2][0] for c in build(*key)] for key in
            [("gauss-seidel", True), ("gauss-seidel", False), ("jacobi", True), ("jacobi", False)]}
    # Gauss-Seidel, a first: b sees a's output of this base step, held until a's next step
    assert seen[("gauss-seidel", True)] == [1, 1, 1, 2, 2, 2, 3, 3, 3]
    # a after b (or Jacobi either way): b sees a's output from before this base step
    expected_late = [0, 1, 1, 1, 2, 2, 2, 3, 3]
    assert seen[("gauss-seidel", False)] == expected_late
    assert seen[("jacobi", True)] == expected_late
    assert seen[("jacobi", False)] == expected_late


def test_slow_component_samples_the_fast_output_only_when_it_steps():
    system = System(base_step=0.001)
    system.add(Probe("fast"))
    slow = system.add(Probe("slow", inputs=("u",)), step=0.004)
    system.connect("fast.count -> slow.u")
    ex = Execution(system)
    ex.initialize()
    ex.run_until(0.012)
    # fast steps first in each base step j, so at j = 0, 4, 8 the slow one sees count j + 1
    assert [c[2][0] for c in slow.calls] == [1.0, 5.0, 9.0]


def test_unconnected_inputs_are_held_at_constant_or_start_value():
    class WithStart(Probe):
        input_start = (7.0, -1.5)

    system = System(base_step=0.001)
    p = system.add(WithStart("p", inputs=("a", "b")))
    system.set_input("p.b", 2.5)
    ex = Execution(system)
    ex.initialize()
    ex.run_until(0.002)
    assert p.calls[0][2] == (7.0, 2.5) and p.calls[1][2] == (7.0, 2.5)
    assert ex.value("p.a") == 7.0 and ex.value("p.b") == 2.5


# ----------------------------------------------------------------------- observers, stop, run control


def test_observers_are_called_at_t0_and_every_n_steps_and_stop_ends_the_run():
    system = System(base_step=0.001)
    system.add(Probe("clock"))
    ex = Execution(system)
    seen_every, seen_each = [], []
    ex.add_observer(lambda step, t, v: seen_every.append((step, t, v[0])), every=5)
    ex.add_observer(lambda step, t, v: seen_each.append(step))
    ex.initialize()
    res = ex.run_until(1.0, stop=signal_above(ex, "clock.count", 12.5))
    assert res.reason == "stop" and res.steps == 13 and ex.step_count == 13
    assert res.time == pytest.approx(0.013, abs=1e-15)
    assert [s for s, _, _ in seen_every] == [0, 5, 10]
    assert [c for _, _, c in seen_every] == [0.0, 5.0, 10.0]
    np.testing.assert_allclose([t for _, t, _ in seen_every], [0.0, 0.005, 0.010], rtol=0, atol=1e-15)
    assert seen_each == list(range(14))
    # continuing after a stop resumes from where it stopped
    res2 = ex.run_until(0.02)
    assert res2.reason == "t_end" and res2.steps == 7 and ex.value("clock.count") == 20.0


def test_run_until_rounds_up_to_the_grid_and_refuses_the_past():
    system = System(base_step=0.001)
    system.add(Probe("p"))
    ex = Execution(system)
    ex.initialize()
    assert ex.run_until(0.0025).steps == 3
    assert ex.run_until(0.003).steps == 0
    with pytest.raises(ValueError, match="before the current time"):
        ex.run_until(0.001)


def test_component_failure_is_reported_with_component_and_time_and_stops_the_execution():
    def boom(t, h, u):
        if t > 0.0045:
            raise ArithmeticError("controller diverged")
        return [0.0]

    system = System(base_step=0.001)
    system.add(FunctionComponent("ctrl", boom, inputs=(), outputs=("y",)))
    ex = Execution(system)
    ex.initialize()
    with pytest.raises(ArithmeticError) as e:
        ex.run_until(1.0)
    assert any("component 'ctrl'" in n and "t = 0.005" in n for n in e.value.__notes__)
    with pytest.raises(RuntimeError, match="failed earlier"):
        ex.step()


def test_function_component_output_shape_is_checked():
    system = System(base_step=0.001)
    system.add(FunctionComponent("f", lambda t, h, u: 1.0, inputs=(), outputs=("a", "b")))
    ex = Execution(system)
    ex.initialize()
    with pytest.raises(ValueError, match=r"'f': fn returned 1\.0 .* expected 2 numbers"):
        ex.step()


@pytest.mark.realtime  # measures the wall clock
def test_real_time_pacing_keeps_simulated_time_at_the_wall_clock():
    import time

    system = System(base_step=0.005)
    system.add(Probe("p"))
    ex = Execution(system, real_time_factor=1.0)
    ex.initialize()
    t0 = time.perf_counter()
    ex.run_until(0.1)
    wall = time.perf_counter() - t0
    assert 0.1 <= wall < 0.25
    assert ex.pacer.steps == 20


def test_pacer_counts_the_base_steps_whose_work_overruns_the_slot():
    """A fake clock: a step's work costs h/4, every 7th step 3h/2 (binary fractions: exact arithmetic)."""
    from kneecosim.cosim.realtime import RealTimePacer

    h = 2.0**-10
    now = [0.0]

    class Busy(Probe):
        def step(self, t, h_):
            super().step(t, h_)
            now[0] += 1.5 * h if len(self.calls) % 7 == 0 else 0.25 * h

    def sleep(dt):
        now[0] += dt

    system = System(base_step=h)
    system.add(Busy("busy"))
    pacer = RealTimePacer(h, spin_s=0.0, clock=lambda: now[0], sleep=sleep)
    ex = Execution(system, pacer=pacer)
    ex.initialize()
    ex.run_until(70 * h)
    # steps 7, 14, ..., 70 end h/2 late; the h/4 step after each catches up within its slot
    assert pacer.steps == 70 and pacer.overruns == 10
    assert pacer.max_lateness_s == 0.5 * h
    assert now[0] == 70.5 * h  # the last step overran by h/2, nothing else drifted
    with pytest.raises(ValueError, match="not both"):
        Execution(system, pacer=pacer, real_time_factor=1.0)


def test_unknown_signal_names_the_component_signals():
    system = System(base_step=0.001)
    system.add(Probe("p"))
    ex = Execution(system)
    with pytest.raises(KeyError, match=r"no signal 'p\.cnt'.*p\.count"):
        ex.index("p.cnt")


# ------------------------------------------------------------------------------------------ recorder


def test_recorder_decimates_records_all_outputs_by_default_and_writes_parquet_atomically(tmp_path):
    system = System(base_step=0.001)
    system.add(FunctionComponent("ramp", lambda t, h, u: [t + h, 2 * (t + h)], inputs=(), outputs=("a", "b")))
    system.add(Probe("c", inputs=("u",)))
    system.connect("ramp.a -> c.u")
    ex = Execution(system)
    rec = Recorder(decimation=10, capacity=2)  # tiny capacity: exercises the buffer growth
    ex.add_observer(rec)
    ex.initialize()
    ex.run_until(0.1)
    df = rec.to_dataframe()
    assert list(df.columns) == ["time", "ramp.a", "ramp.b", "c.count"]
    t = 0.01 * np.arange(11)
    np.testing.assert_allclose(df["time"], t, rtol=0, atol=1e-15)
    # ramp outputs t+h from its step at t, i.e. the time reached: a(t) = t, b = 2t (0 before any step)
    np.testing.assert_allclose(df["ramp.a"], t, rtol=0, atol=1e-15)
    np.testing.assert_allclose(df["ramp.b"], 2 * t, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(df["c.count"], 10 * np.arange(11))
    out = rec.write_parquet(tmp_path / "sub" / "timeseries.parquet")
    back = pd.read_parquet(out)
    pd.testing.assert_frame_equal(back, df)
    assert sorted(p.name for p in out.parent.iterdir()) == ["timeseries.parquet"]  # no temp file left


def test_recorder_selected_signals_include_inputs_and_unknown_is_refused():
    system = System(base_step=0.001)
    system.add(Probe("p", inputs=("u",)))
    system.set_input("p.u", 3.0)
    ex = Execution(system)
    rec = Recorder(["p.u"])
    ex.add_observer(rec)
    ex.initialize()
    ex.run_until(0.003)
    np.testing.assert_array_equal(rec.column("p.u"), [3.0] * 4)
    with pytest.raises(KeyError, match="p.nope"):
        ex.add_observer(Recorder(["p.nope"]))


def test_recorder_since_views_the_recent_samples_like_a_mask_of_the_whole_history():
    system = System(base_step=0.001)
    system.add(FunctionComponent("ramp", lambda t, h, u: [t + h, -(t + h)], inputs=(), outputs=("a", "b")))
    ex = Execution(system)
    rec = Recorder(capacity=4)  # tiny: the buffers grow (move) while views taken earlier are held
    ex.add_observer(rec)
    ex.initialize()
    ex.run_until(0.05)
    early = rec.since(0.0305)
    early_copy = {k: v.copy() for k, v in early.items()}
    ex.run_until(0.5)  # the buffers regrow several times
    for k, v in early.items():
        np.testing.assert_array_equal(v, early_copy[k])  # an earlier view is not disturbed
    np.testing.assert_array_equal(early["time"], rec.time[(rec.time >= 0.0305) & (rec.time <= 0.05 + 1e-12)])
    for t_start in (-1.0, 0.0, 0.123, 0.1235, 0.4999, 0.5, 0.7):
        got = rec.since(t_start)
        keep = rec.time >= t_start
        assert list(got) == ["time", "ramp.a", "ramp.b"]
        np.testing.assert_array_equal(got["time"], rec.time[keep])
        for s in ("ramp.a", "ramp.b"):
            np.testing.assert_array_equal(got[s], rec.column(s)[keep])
    assert len(rec.since(0.7)["time"]) == 0 and len(rec.since(-1.0)["time"]) == len(rec)
    view = rec.since(0.4)
    assert all(np.shares_memory(view[k], rec._data) for k in ("ramp.a", "ramp.b"))  # no copy
    with pytest.raises(ValueError, match="read-only"):
        view["ramp.a"][0] = 0.0  # nobody can edit the recording through a view
    ex.initialize()  # a new recording starts over
    assert len(rec.since(0.0)["time"]) == 1


# ------------------------------------------------------------------------------------- FMU component


def test_fmu_component_describes_its_variables(msd_fmu):
    with FMUComponent(msd_fmu, "plant") as c:
        assert c.inputs == ("force",)
        assert c.outputs == ("position", "velocity", "accel")
        assert c.parameters == ("mass", "stiffness", "damping", "x0", "v0")
        v = c.variables["force"]
        assert (v.unit, v.start, v.min, v.max) == ("N", 0.0, -100.0, 100.0)
        assert c.variables["mass"].start == MASS and c.variables["mass"].unit == "kg"
        assert c.input_start == (0.0,)


def test_fmu_initial_outputs_follow_parameters(msd_fmu):
    with FMUComponent(msd_fmu, "plant") as c:
        c.setup(0.0, {"x0": 0.3, "v0": 0.0, "mass": 4.0})
        # accel = (F - k x - c v) / m at the initial state with F = 0
        np.testing.assert_allclose(c.get_outputs(), [0.3, 0.0, -STIFF * 0.3 / 4.0], rtol=1e-15)


def test_fmu_error_names_fmu_function_time_and_logger_message(msd_fmu):
    with FMUComponent(msd_fmu, "plant") as c:
        c.setup(0.0, {})
        c.step(0.0, 0.001)
        with pytest.raises(ComponentError) as e:
            c.set_inputs(np.array([1e6]))
        msg = str(e.value)
        assert "'plant'" in msg and "msd.fmu" in msg and "fmi2SetReal" in msg and "t = 0.001" in msg
        assert "outside the allowed range" in msg and "force" in msg  # the FMU's own logger message
        # after the refused input the FMU refuses to step, naming the input it refused
        with pytest.raises(ComponentError, match=r"fmi2DoStep returned Error at t = 0\.001 s.*refused.*force"):
            c.step(0.001, 0.001)
        c.setup(0.0, {})  # a reset: the instance steps again
        with pytest.raises(ComponentError, match=r"fmi2DoStep returned Error at t = 0 s.*step size"):
            c.step(0.0, -1.0)


def test_fmu_unknown_parameter_lists_the_parameters(msd_fmu):
    with FMUComponent(msd_fmu, "plant") as c, pytest.raises(ValueError) as e:
        c.setup(0.0, {"masss": 1.0})
    assert "masss" in str(e.value) and "'mass', 'stiffness', 'damping', 'x0', 'v0'" in str(e.value)


def run_fmu(c: FMUComponent, n: int, t0: float = 0.0) -> np.ndarray:
    out = []
    for j in range(n):
        t = t0 + j * H
        c.set_inputs(np.array([forcing(t)]))
        c.step(t, H)
        out.append(c.get_outputs().copy())
    return np.array(out)


def test_fmu_state_save_restore_and_re_setup_reproduce_the_trajectory(msd_fmu):
    with FMUComponent(msd_fmu, "a") as a, FMUComponent(msd_fmu, "fresh") as fresh:
        a.setup(0.0, {"mass": 3.0})
        first = run_fmu(a, 50)
        st = a.get_state()
        cont = run_fmu(a, 30, 50 * H)
        a.set_state(st)
        again = run_fmu(a, 30, 50 * H)
        np.testing.assert_array_equal(again, cont)
        # a second setup resets the instance: same as a fresh instance
        a.setup(0.0, {"mass": 3.0})
        fresh.setup(0.0, {"mass": 3.0})
        np.testing.assert_array_equal(run_fmu(a, 50), first)
        np.testing.assert_array_equal(run_fmu(fresh, 50), first)
        # both instances share one extraction of the file
        assert a._unzip_dir == fresh._unzip_dir
        with pytest.raises(ValueError, match="live state"):
            a.set_state(st)  # freed by setup


def test_two_instances_of_one_fmu_are_independent(msd_fmu):
    with FMUComponent(msd_fmu, "a") as a, FMUComponent(msd_fmu, "b") as b, FMUComponent(msd_fmu, "s") as solo:
        a.setup(0.0, {"mass": 1.0})
        b.setup(0.0, {"mass": 5.0})
        solo.setup(0.0, {"mass": 1.0})
        ya, yb = [], []
        for j in range(40):
            t = j * H
            for c, store in ((a, ya), (b, yb)):
                c.set_inputs(np.array([forcing(t)]))
                c.step(t, H)
                store.append(c.get_outputs().copy())
        np.testing.assert_array_equal(np.array(ya), run_fmu(solo, 40))
        assert np.max(np.abs(np.array(ya) - np.array(yb))) > 1e-6


# ---------------------------------------------------------------------------------------- bad FMU files


def rezip(src: Path, dst: Path, *, drop=(), edit=None) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            if any(item.filename.startswith(d) for d in drop):
                continue
            data = zin.read(item.filename)
            if edit and item.filename == "modelDescription.xml":
                data = edit(data.decode()).encode()
            zout.writestr(item, data)
    return dst


def test_missing_fmu_file(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nope\.fmu.*does not exist"):
        FMUComponent(tmp_path / "nope.fmu", "x")


def test_file_that_is_not_a_zip(tmp_path):
    p = tmp_path / "junk.fmu"
    p.write_bytes(b"this is not an FMU")
    with pytest.raises(ValueError, match=r"junk\.fmu.*not a zip archive"):
        FMUComponent(p, "x")


def test_truncated_fmu_is_refused(msd_fmu, tmp_path):
    data = msd_fmu.read_bytes()
    p = tmp_path / "cut.fmu"
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"cut\.fmu.*(not a zip|damaged)"):
        FMUComponent(p, "x")


def test_zip_without_model_description(msd_fmu, tmp_path):
    p = rezip(msd_fmu, tmp_path / "nomd.fmu", drop=("modelDescription.xml",))
    with pytest.raises(ValueError, match=r"nomd\.fmu.*no modelDescription\.xml"):
        FMUComponent(p, "x")


def test_fmu_without_linux64_binary(msd_fmu, tmp_path):
    p = rezip(msd_fmu, tmp_path / "nobin.fmu", drop=("binaries/",))
    with pytest.raises(ValueError, match=r"nobin\.fmu.*no linux64 binary.*binaries/linux64/msd\.so"):
        FMUComponent(p, "x")


def test_fmu_without_cosimulation(msd_fmu, tmp_path):
    p = rezip(msd_fmu, tmp_path / "me.fmu", edit=lambda x: x.replace("CoSimulation", "ModelExchange"))
    with pytest.raises(ValueError, match=r"me\.fmu.*no co-simulation interface"):
        FMUComponent(p, "x")


def test_missing_fmu_in_toml_system_is_refused(tmp_path):
    from kneecosim.cosim.system import SystemConfigError

    (tmp_path / "s.toml").write_text('base_step = 0.001\n[components.act]\nfmu = "missing.fmu"\n')
    with pytest.raises(SystemConfigError, match=r"'act'.*missing\.fmu.*does not exist"):
        System.from_toml(tmp_path / "s.toml")


def test_toml_system_with_fmu_runs_like_the_code_built_one(msd_fmu, tmp_path):
    import shutil

    shutil.copy(msd_fmu, tmp_path / "msd.fmu")
    (tmp_path / "s.toml").write_text(
        "base_step = 0.001\n"
        "[components.plant]\nfmu = \"msd.fmu\"\nparameters = { mass = 1.5 }\ninputs = { force = 2.0 }\n"
    )
    with System.from_toml(tmp_path / "s.toml") as system:
        ex = Execution(system)
        ex.initialize()
        ex.run_until(0.2)
        x = ex.value("plant.position")
    sol = solve_ivp(msd_rhs(2.0, m=1.5), (0, 0.2), [X0, V0], method="DOP853", rtol=1e-12, atol=1e-14)
    assert x == pytest.approx(sol.y[0, -1], abs=1e-11)


def test_fmu_refuses_exchanges_before_setup_and_after_close(msd_fmu):
    c = FMUComponent(msd_fmu, "plant")
    with pytest.raises(ComponentError, match="'plant'.*not set up"):
        c.step(0.0, H)
    c.setup(0.0, {})
    c.step(0.0, H)
    c.close()
    c.close()  # idempotent
    with pytest.raises(ComponentError, match="'plant'.*closed"):
        c.get_outputs()
    with pytest.raises(ComponentError, match="after close"):
        c.setup(0.0, {})


def test_fmu_failure_inside_an_execution_names_fmu_time_and_message(msd_fmu):
    system = System(base_step=H)
    system.add(FunctionComponent("src", lambda t, h, u: [500.0 if t > 0.0035 else 1.0], inputs=(),
                                 outputs=("force",)))
    system.add(FMUComponent(msd_fmu, "plant"))
    system.connect("src.force -> plant.force")
    with system:
        ex = Execution(system)
        ex.initialize()
        with pytest.raises(ComponentError) as e:
            ex.run_until(1.0)
    # src steps at t = 0.004 first (Gauss-Seidel), the plant refuses the force before its step from 0.004
    assert "fmi2SetReal returned Error at t = 0.004 s" in str(e.value)
    assert "value 500 is outside the allowed range [-100, 100]" in str(e.value)
    assert any("component 'plant'" in n for n in e.value.__notes__)


def test_python_component_declarations_are_checked():
    with pytest.raises(ValueError, match=r"duplicate input names \['a'\]"):
        PythonComponent("p", inputs=("a", "a"))
    with pytest.raises(ValueError, match=r"both inputs and outputs"):
        PythonComponent("p", inputs=("a",), outputs=("a",))
    with pytest.raises(ValueError, match="input_start has 1 values, expected 2"):
        PythonComponent("p", inputs=("a", "b"), input_start=(1.0,))
    with pytest.raises(ValueError, match="component name '2x'"):
        PythonComponent("2x")
    with pytest.raises(TypeError, match="not callable"):
        FunctionComponent("f", 3, inputs=(), outputs=("y",))  # type: ignore[arg-type]
    p = PD("pd")
    with pytest.raises(ValueError, match=r"no parameter \['Kp'\]; its parameters are \['kp', 'kd', 'r'\]"):
        p.setup(0.0, {"Kp": 1.0})


def test_a_new_execution_of_the_same_system_is_a_fresh_trial(msd_fmu):
    system = System(base_step=H)
    system.add(PD("ctrl"), step=0.01)
    system.add(FMUComponent(msd_fmu, "plant"))
    system.connect("plant.position -> ctrl.x", "plant.velocity -> ctrl.v", "ctrl.force -> plant.force")

    def trial(**kw):
        ex = Execution(system, **kw)
        rec = Recorder()
        ex.add_observer(rec)
        ex.initialize()
        ex.run_until(0.1)
        ex.initialize()  # re-initialising restarts the recording too
        ex.run_until(0.1)
        return rec.to_dataframe()

    with system:
        first = trial()
        other = trial(parameters={"plant.mass": 4.0, "ctrl.kp": 10.0})
        again = trial()
    assert len(first) == 101
    pd.testing.assert_frame_equal(again, first)
    assert np.max(np.abs(other["plant.position"] - first["plant.position"])) > 1e-4
