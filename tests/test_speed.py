"""The master's fast mechanisms against plain, name-based implementations of the same documented rules.

- the hot loop's precomputed plans (index arrays, per-residue schedules of who steps, ``take`` into the
  input buffers) against a reference master written with dictionaries of names, for Gauss-Seidel and
  Jacobi, multi-rate, with held inputs: bit-identical trajectories, the same step calls;
- the precomputed observer schedule: the same sample points and call order as checking every observer
  at every step, observers added during a run included;
- the recorder's ``take`` and the walk's :class:`kneecosim.walk.HeelStrikeStop` against their plain forms;
- the controller's compensation through casadi's function buffer against the plain ``Function`` call.
"""

from __future__ import annotations

import copy
import math
import pickle

import numpy as np
import pytest

from kneecosim.cosim.master import Execution
from kneecosim.cosim.python_component import FunctionComponent, PythonComponent
from kneecosim.cosim.recorder import Recorder
from kneecosim.cosim.system import System
from kneecosim.tuner.fsm import ActuatorCompensation
from kneecosim.walk import HeelStrikeStop

H = 1e-3

# A multi-rate system with feedback, feed-through and a held input: (name, step multiple, inputs,
# outputs, function), in stepping order. The functions are nonlinear so any change of data flow shows.
SPEC = (
    ("ctrl", 10, ("x", "v"), ("u", "mode"),
     lambda t, h, u: (-3.0 * math.tanh(u[0]) - 0.7 * u[1] + math.sin(7 * t), float(u[0] > 0.0))),
    ("filt", 3, ("u", "bias"), ("uf",), lambda t, h, u: (0.8 * u[0] + u[1] + 0.01 * math.cos(t / h),)),
    ("plant", 1, ("uf", "mode"), ("x", "v"), None),  # a stateful integrator, below
    ("probe", 7, ("x", "uf"), ("p",), lambda t, h, u: (u[0] * u[1] + t,)),
)
CONNECTIONS = ("plant.x -> ctrl.x", "plant.v -> ctrl.v", "ctrl.u -> filt.u", "filt.uf -> plant.uf",
               "ctrl.mode -> plant.mode", "plant.x -> probe.x", "filt.uf -> probe.uf")
HELD = {"filt.bias": 0.05}


class Plant(PythonComponent):
    """x'' = uf - 2 x - 0.1 v (+ a kick while mode is 1), semi-implicit Euler; logs its step calls."""

    inputs = ("uf", "mode")
    outputs = ("x", "v")
    output_start = (0.3, -0.1)

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.calls: list[tuple[float, float]] = []

    def step(self, t: float, h: float) -> None:
        self.calls.append((t, h))
        x, v = self.y
        v = v + h * (self.u[0] - 2.0 * x - 0.1 * v + 0.5 * self.u[1])
        self.y[:] = (x + h * v, v)


def make_components() -> list[PythonComponent]:
    out: list[PythonComponent] = []
    for name, _, ins, outs, fn in SPEC:
        out.append(Plant(name) if fn is None else FunctionComponent(name, fn, inputs=ins, outputs=outs))
    return out


def build(order: tuple[int, ...] = (0, 1, 2, 3)) -> tuple[System, list[PythonComponent]]:
    comps = make_components()
    system = System(base_step=H)
    for k in order:
        system.add(comps[k], step=SPEC[k][1] * H)
    system.connect(*CONNECTIONS)
    for sig, val in HELD.items():
        system.set_input(sig, val)
    return system, [comps[k] for k in order]


def reference_run(order: tuple[int, ...], algorithm: str, n_steps: int) -> tuple[np.ndarray, list]:
    """The documented rules (module docstring of :mod:`kneecosim.cosim.master`) with dictionaries keyed by name:
    values after every base step of every output, in the order ``name.output`` of the components."""
    _, comps = build(order)
    multiple = {c.name: SPEC[[s[0] for s in SPEC].index(c.name)][1] for c in comps}
    source = {dst.strip(): src.strip() for src, dst in (c.split("->") for c in CONNECTIONS)}
    values: dict[str, float] = {}
    for c in comps:
        c.setup(0.0, {})
        values.update({f"{c.name}.{o}": float(y) for o, y in zip(c.outputs, c.get_outputs(), strict=True)})

    def inputs_of(c: PythonComponent) -> np.ndarray:
        return np.array([values[source[f"{c.name}.{i}"]] if f"{c.name}.{i}" in source else HELD[f"{c.name}.{i}"]
                         for i in c.inputs])

    def write(c: PythonComponent) -> None:
        values.update({f"{c.name}.{o}": float(y) for o, y in zip(c.outputs, c.get_outputs(), strict=True)})

    for c in comps:  # the initialisation pass
        c.set_inputs(inputs_of(c))
        write(c)
    names = [f"{c.name}.{o}" for c in comps for o in c.outputs]
    rows = [[values[n] for n in names]]
    for j in range(n_steps):
        t = j * H
        due = [c for c in comps if j % multiple[c.name] == 0]
        if algorithm == "jacobi":
            gathered = [inputs_of(c) for c in due]
            for c, u in zip(due, gathered, strict=True):
                c.set_inputs(u)
                c.step(t, multiple[c.name] * H)
            for c in due:
                write(c)
        else:
            for c in due:
                c.set_inputs(inputs_of(c))
                c.step(t, multiple[c.name] * H)
                write(c)
        rows.append([values[n] for n in names])
    plant = next(c for c in comps if isinstance(c, Plant))
    return np.array(rows), plant.calls


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("order", [(0, 1, 2, 3), (2, 3, 1, 0), (1, 2, 0, 3)])
def test_plan_based_execution_equals_the_name_based_reference(algorithm: str, order: tuple[int, ...]) -> None:
    n = 420  # several full cycles of the schedule (lcm 210) and a partial one
    ref, ref_calls = reference_run(order, algorithm, n)
    system, comps = build(order)
    ex = Execution(system, algorithm=algorithm)
    rec = Recorder(capacity=8)  # every output; grows on the way
    ex.add_observer(rec)
    ex.initialize()
    ex.run_until(200 * H)
    ex.run_until(n * H)  # in two calls: the schedule resumes at its residue
    got = rec.to_dataframe().drop(columns="time").to_numpy()
    assert np.array_equal(got, ref)  # bit-identical
    assert next(c for c in comps if isinstance(c, Plant)).calls == ref_calls
    assert np.array_equal(rec.time, np.arange(n + 1) * H)


def test_multi_rate_components_step_only_when_due_with_their_own_step() -> None:
    system, _ = build()
    seen: dict[str, list[tuple[float, float]]] = {}
    for m in system.members:  # log every component's step calls
        comp = m.component
        log = seen.setdefault(comp.name, [])
        inner = comp.step
        comp.step = lambda t, h, inner=inner, log=log: (log.append((t, h)), inner(t, h))[1]
    ex = Execution(system)
    ex.initialize()
    ex.run_until(0.1)
    for name, multiple, *_ in SPEC:
        assert seen[name] == [(j * H, multiple * H) for j in range(100) if j % multiple == 0], name


def test_a_long_schedule_cycle_falls_back_to_filtering_and_gives_the_same_run(monkeypatch) -> None:
    import kneecosim.cosim.master as master

    def run() -> np.ndarray:
        system, _ = build()
        ex = Execution(system)
        rec = Recorder()
        ex.add_observer(rec)
        ex.add_observer(lambda j, t, v: None, every=11)
        ex.initialize()
        ex.run_until(0.3)
        assert (ex._schedule is None) == (master._MAX_SCHEDULE < 210)
        return rec.to_dataframe().to_numpy()

    planned = run()
    monkeypatch.setattr(master, "_MAX_SCHEDULE", 5)
    assert np.array_equal(run(), planned)


def test_observers_are_called_at_their_sample_points_in_the_order_they_were_added() -> None:
    system, _ = build()
    ex = Execution(system)
    calls: list[tuple[str, int, float]] = []
    everies = {"a": 3, "b": 1, "c": 5, "d": 2}
    for name, every in everies.items():
        ex.add_observer(lambda j, t, v, name=name: calls.append((name, j, t)), every=every)
    late: list[int] = []

    def adder(j: int, t: float, v: np.ndarray) -> None:
        calls.append(("e", j, t))
        if j == 30:  # an observer added during a run: called at once, then at its sample points
            ex.add_observer(lambda j, t, v: late.append(j), every=4)

    ex.add_observer(adder, every=10)
    everies["e"] = 10
    ex.initialize()
    ex.run_until(0.05)
    expected = [(name, j, j * H if j else 0.0) for j in range(51) for name, every in everies.items()
                if j % every == 0]
    assert [(n, j) for n, j, _ in calls] == [(n, j) for n, j, _ in expected]
    assert all(t == ex.start_time + j * ex.base_step for _, j, t in calls)
    assert late == [30] + list(range(32, 51, 4))


def test_recorder_rows_equal_fancy_indexing() -> None:
    system, _ = build()
    ex = Execution(system)
    signals = ["plant.v", "ctrl.u", "filt.bias", "probe.p", "plant.x"]  # unordered, a held input included
    rec = Recorder(signals, capacity=3)
    rows: list[np.ndarray] = []
    idx = None

    def plain(j: int, t: float, v: np.ndarray) -> None:
        rows.append(v[idx].copy())

    ex.add_observer(rec)
    idx = np.array([ex.index(s) for s in signals])
    ex.add_observer(plain)
    ex.initialize()
    ex.run_until(0.1)
    assert np.array_equal(rec.to_dataframe()[signals].to_numpy(), np.array(rows))


class _Phases(PythonComponent):
    """A stand-in for the prosthesis controller: its ``phase`` follows a script, and it counts its SWE → STF
    transitions in ``heel_strikes`` as the controller does; ``walker.fallen`` too."""

    outputs = ("phase", "heel_strikes")

    def __init__(self, name: str, script: list[int]) -> None:
        super().__init__(name)
        self.script = script
        self.phase = script[0]

    def step(self, t: float, h: float) -> None:
        last, self.phase = self.phase, self.script[round(t / h) % len(self.script)]
        self.y[0] = self.phase
        self.y[1] += last == 3 and self.phase == 0


def test_heel_strike_stop_decides_as_the_plain_closure_did() -> None:
    rng = np.random.default_rng(3)
    script = [int(p) for p in rng.integers(0, 4, 400)]
    fallen_at = 0.31

    def run(make_stop) -> tuple[float, str]:
        ctrl = _Phases("controller", script)
        system = System(base_step=H)
        system.add(ctrl)
        system.add(FunctionComponent("walker", lambda t, h, u: (float(t >= fallen_at),), inputs=(),
                                     outputs=("fallen",)))
        ex = Execution(system)
        ex.initialize()
        r = ex.run_until(1.0, stop=make_stop(ex, ctrl))
        return r.time, r.reason

    def closure(ex: Execution, controller: _Phases, cycles: int):  # kneecosim.walk's stop before HeelStrikeStop
        strikes = 0
        last_phase = [int(controller.phase)]

        def stop(ex: Execution) -> bool:
            nonlocal strikes
            ph = controller.phase
            if ph == 0 and last_phase[0] == 3:
                strikes += 1
            last_phase[0] = ph
            return strikes > cycles or ex.value("walker.fallen") > 0.5

        return stop

    for cycles in (0, 2, 5, 1000):
        assert run(lambda ex, c, n=cycles: HeelStrikeStop(ex, c, n)) == run(lambda ex, c, n=cycles: closure(ex, c, n))
    # the walker reports the fall from its step at fallen_at: the run ends after that step
    assert run(lambda ex, c: HeelStrikeStop(ex, c, 1000))[0] == pytest.approx(fallen_at + H)


def test_compensation_through_the_function_buffer_is_bit_identical_and_survives_copies() -> None:
    comp = ActuatorCompensation()
    rng = np.random.default_rng(0)
    for theta, omega in zip(rng.uniform(-0.3, 2.2, 3000), rng.uniform(-20, 20, 3000), strict=True):
        assert comp._losses(theta, omega) == tuple(float(v) for v in comp._f(theta, omega))
    for other in (pickle.loads(pickle.dumps(comp)), copy.deepcopy(comp)):
        assert other._losses(0.4, -3.0) == comp._losses(0.4, -3.0)
        assert other._io is not comp._io
