"""The master's native inner loop (``cosim/c/native_loop.c``) against the Python loop, bit for bit.

Oracle: the same system run by an :class:`kneecosim.cosim.master.Execution` with ``native_loop=False``
(every base step in Python, the loop the other master tests check against fmpy and scipy). Every
recorded signal, the observers' samples, the final value vector, the run results and the FMUs' times
must be equal bit for bit (``np.array_equal``), with the native loop checked to be in use. The systems
exercise what the loop must reproduce: several FMUs at different rates, a Python component at the start
and in the middle of the order, held inputs (a constant and a start value), both algorithms, recorders
that must grow, decimation, Python observers, threshold and Python stop conditions, an FMU without the
fused step, and the real prosthesis system over gait cycles and a tuning trial.
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from fmu_test_models import blowup_spec, decay_spec, oscillator_spec

import kneecosim.cosim.master as master
import kneecosim.fmus.build as fb
from kneecosim.cosim.component import ComponentError, SystemConfigError
from kneecosim.cosim.fmu_component import FMUComponent
from kneecosim.cosim.master import Execution, NativeStop, signal_above
from kneecosim.cosim.native_loop import NATIVE_LOOP_ENV, build_native_loop, load_native_loop
from kneecosim.cosim.python_component import FunctionComponent, SampledSource
from kneecosim.cosim.recorder import Recorder
from kneecosim.cosim.system import System
from kneecosim.prosthesis_system import build_prosthesis_system
from kneecosim.trial import HeelStrikeStop, run_trial
from kneecosim.tuner.fsm import ProsthesisController
from kneecosim.tuner.tuning import Policy, TuningConfig
from kneecosim.walk import RECORDED

H = 1e-3


@pytest.fixture(scope="module")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("native")
    built = {s.name: fb.build(s, out).path for s in (oscillator_spec(), decay_spec(), blowup_spec())}
    mp = pytest.MonkeyPatch()  # the oscillator as a third-party FMU would be: no kneecosim_step
    mp.setattr(fb, "CFLAGS", (*fb.CFLAGS, "-DKNEECOSIM_NO_FUSED_STEP"))
    try:
        built["plain"] = fb.build(oscillator_spec(), tmp_path_factory.mktemp("plain")).path
    finally:
        mp.undo()
    return built


def test_the_native_loop_builds_and_loads() -> None:
    assert load_native_loop() is not None, "the native loop could not be built or loaded (see the warning)"


def drive(name: str = "drive") -> FunctionComponent:
    """A Python controller: a force from the time and the sampled position [N]."""
    return FunctionComponent(name, lambda t, _h, u: (3.0 * math.sin(2 * math.pi * 2.0 * t) - 20.0 * u[0] + 1.0,),
                             inputs=("position",), outputs=("force",))


def toy_system(fmus: dict[str, Path], order: str, *, wrap: Callable[[FMUComponent], None] | None = None,
               wrapped: str = "osc1") -> System:
    """osc1 (1 kHz, driven by ``drive`` at 200 Hz), osc2 (500 Hz, driven by osc1's spring), decay (333 Hz, no
    inputs), osc3 (1 kHz, input held at a constant), plain (1 kHz, an FMU without kneecosim_step, input
    held at its start value). ``order``: ``"python-first"`` or ``"python-middle"``."""
    comps = {
        "drive": (drive(), 5 * H),
        "osc1": (FMUComponent(fmus["osc"], "osc1"), H),
        "osc2": (FMUComponent(fmus["osc"], "osc2"), 2 * H),
        "decay": (FMUComponent(fmus["decay"], "decay"), 3 * H),
        "osc3": (FMUComponent(fmus["osc"], "osc3"), H),
        "plain": (FMUComponent(fmus["plain"], "plain"), H),
    }
    names = {"python-first": ["drive", "osc1", "osc2", "decay", "osc3", "plain"],
             "python-middle": ["osc2", "osc3", "decay", "drive", "plain", "osc1"]}[order]
    system = System(H)
    for n in names:
        comp, step = comps[n]
        params = {"position_0": 0.05 * (1 + names.index(n))} if n.startswith("osc") else None
        system.add(comp, step=step, parameters=params)
    system.connect("osc1.position -> drive.position", "drive.force -> osc1.F", "osc1.spring_force -> osc2.F")
    system.set_input("osc3.F", 2.5)
    if wrap is not None:
        wrap(comps[wrapped][0])
    return system


class Run:
    """Everything a run shows: recorders' tables, a Python observer's samples, run results, final state."""

    def __init__(self, ex: Execution, recorders: list[Recorder], samples: list[tuple[int, float, np.ndarray]],
                 results: list[object], system: System) -> None:
        self.tables = [r.to_dataframe() for r in recorders]
        self.samples = samples
        self.results = results
        self.values = ex.values.copy()
        self.steps = ex.step_count
        self.times = {m.name: m.component.time for m in system.members if isinstance(m.component, FMUComponent)}
        self.native = ex.native_components


def assert_identical(a: Run, b: Run) -> None:
    assert a.results == b.results
    assert a.steps == b.steps
    assert np.array_equal(a.values, b.values)
    assert a.times == b.times
    assert len(a.tables) == len(b.tables)
    for ta, tb in zip(a.tables, b.tables, strict=True):
        assert list(ta.columns) == list(tb.columns) and len(ta) == len(tb)
        for c in ta.columns:
            assert np.array_equal(ta[c].to_numpy(), tb[c].to_numpy()), c
    assert len(a.samples) == len(b.samples)
    for (ja, ta_, va), (jb, tb_, vb) in zip(a.samples, b.samples, strict=True):
        assert ja == jb and ta_ == tb_ and np.array_equal(va, vb)


def run_toy(fmus: dict[str, Path], order: str, algorithm: str, native: bool,
            stops: Callable[[Execution], list[object]] = lambda ex: [None], **kw: object) -> Run:
    system = toy_system(fmus, order, **kw)
    with system:
        ex = Execution(system, algorithm=algorithm, native_loop=native)
        recorders = [Recorder(capacity=3), Recorder(["osc2.position", "osc3.F", "decay.level", "drive.force"],
                                                    decimation=7, capacity=1)]
        for r in recorders:
            ex.add_observer(r)
        samples: list[tuple[int, float, np.ndarray]] = []
        ex.add_observer(lambda j, t, v: samples.append((j, t, v.copy())), every=13)
        ex.initialize()
        results = [ex.run_until(ex.time + 0.4, stop=stop) for stop in stops(ex)]
        results.append(ex.run_until(ex.time + 0.123))  # and on, from wherever the stops left it
        return Run(ex, recorders, samples, results, system)


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("order", ["python-first", "python-middle"])
def test_a_multi_rate_system_runs_bit_identically_in_the_native_loop(fmus, order, algorithm) -> None:
    ref = run_toy(fmus, order, algorithm, native=False)
    got = run_toy(fmus, order, algorithm, native=True)
    assert ref.native == () and set(got.native) == {"osc1", "osc2", "decay", "osc3", "plain"}
    assert_identical(ref, got)
    assert len(got.tables[0]) == ref.steps + 1 and len(got.tables[1]) == ref.steps // 7 + 1  # grown, decimated
    held = got.tables[1]["osc3.F"].to_numpy()
    assert np.all(held == 2.5)


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_spans_cut_short_give_the_same_results(fmus, algorithm, monkeypatch: pytest.MonkeyPatch) -> None:
    """The loop hands back every 3 base steps (as it does every _MAX_SPAN for Ctrl-C), so spans end between
    Python's base steps and before them."""
    ref = run_toy(fmus, "python-middle", algorithm, native=False)
    monkeypatch.setattr(master, "_MAX_SPAN", 3)
    got = run_toy(fmus, "python-middle", algorithm, native=True)
    assert got.native
    assert_identical(ref, got)


def test_a_threshold_stop_in_the_native_loop_stops_after_the_first_base_step_above_the_level(fmus) -> None:
    free = run_toy(fmus, "python-first", "gauss-seidel", native=False)
    x = free.tables[0]["osc3.spring_force"].to_numpy()[:400]
    peak = np.maximum.accumulate(x)
    # a new maximum at sample `first` (after base step first - 1), not after a base step in which drive
    # steps (j % 5 == 0), after which Python would test the stop anyway
    first = next(k for k in range(51, 400) if x[k] > peak[k - 1] and k % 5 != 1)
    level = 0.5 * (x[first] + peak[first - 1])  # so the first sample above the level is number `first`

    def stops(ex: Execution) -> list[object]:
        return [signal_above(ex, "osc3.spring_force", level), signal_above(ex, "osc1.velocity", 1e9)]

    ref = run_toy(fmus, "python-first", "gauss-seidel", native=False, stops=stops)
    got = run_toy(fmus, "python-first", "gauss-seidel", native=True, stops=stops)
    assert got.native
    assert_identical(ref, got)
    assert got.results[0].reason == "stop" and got.results[0].steps == first
    assert got.results[1].reason == "t_end"


class CountingStop:
    """True once it has seen ``osc1.position`` below zero after 3 of drive's steps; counts its calls. It
    looks only after a base step in which drive stepped, so it keeps the promise of
    ``NativeStop(call_after="drive")``; ``native=False``: it has no native description."""

    def __init__(self, ex: Execution, native: bool) -> None:
        self.calls = 0
        self.seen = 0
        self._ex = ex
        self._last = -1
        self._native = native

    def __call__(self, ex: Execution) -> bool:
        self.calls += 1
        j = ex.step_count - 1  # the base step just done
        if j % 5 == 0 and j != self._last:  # drive stepped in it
            self._last = j
            self.seen += ex.value("osc1.position") < 0.0
        return self.seen >= 3

    def native_stop(self, _ex: Execution) -> NativeStop | None:
        return NativeStop(call_after="drive") if self._native else None


def test_a_python_stop_condition_is_called_only_when_its_native_stop_says_and_stops_at_the_same_step(fmus) -> None:
    made: list[CountingStop] = []

    def stops(native: bool) -> Callable[[Execution], list[object]]:
        def make(ex: Execution) -> list[object]:
            made.append(CountingStop(ex, native))
            return [made[-1]]
        return make

    ref = run_toy(fmus, "python-first", "gauss-seidel", native=False, stops=stops(True))
    every = run_toy(fmus, "python-first", "gauss-seidel", native=True, stops=stops(False))
    got = run_toy(fmus, "python-first", "gauss-seidel", native=True, stops=stops(True))
    assert_identical(ref, got)
    assert_identical(ref, every)
    assert got.results[0].reason == "stop"
    steps = got.results[0].steps
    assert made[0].calls == made[1].calls == steps  # the Python loop, and a stop without native_stop
    # with native_stop: after drive's steps, and after the steps Python handles anyway (the observer every 13)
    expected = len({j for j in range(steps) if j % 5 == 0} | {j for j in range(steps) if (j + 1) % 13 == 0})
    assert made[2].calls == expected < steps


def test_the_prosthesis_system_walks_bit_identically_in_the_native_loop(fmu_dir: Path) -> None:
    runs = []
    for native in (False, True):
        controller = ProsthesisController("controller")
        system = build_prosthesis_system(fmu_dir, controller)
        with system:
            ex = Execution(system, native_loop=native)
            rec = Recorder(RECORDED, capacity=500)
            ex.add_observer(rec)
            ex.initialize()
            stop = HeelStrikeStop(ex, controller, cycles=3)
            r = ex.run_until(6.0, stop=stop)
            runs.append(Run(ex, [rec], [], [r, stop.strikes], system))
    ref, got = runs
    assert got.native == ("actuator", "walker") and ref.native == ()
    assert ref.results[0].reason == "stop" and ref.results[1] == 4  # three cycles walked, not a fall
    assert_identical(ref, got)


def test_a_tuning_trial_is_bit_identical_in_the_native_loop(fmu_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    results = []
    for flag in ("0", "1"):
        monkeypatch.setenv(NATIVE_LOOP_ENV, flag)
        results.append(run_trial(fmu_dir, seed=3, policy=Policy.zero(), config=TuningConfig(max_updates=10)))
    ref, got = results
    assert ref.summary["gait_cycles"] >= 8
    assert ref.updates.equals(got.updates)
    assert pd.Series(ref.summary).equals(pd.Series(got.summary))  # NaN where NaN
    assert len(ref.profiles) == len(got.profiles)
    for a, b in zip(ref.profiles, got.profiles, strict=True):
        assert a["k"] == b["k"] and np.array_equal(a["knee_r_deg"], b["knee_r_deg"])
        assert np.array_equal(a["knee_l_deg"], b["knee_l_deg"])


def test_an_observer_added_during_a_run_and_a_recorder_cleared_between_runs(fmus) -> None:
    """From an observer, at base step 104, a recorder and a Python observer are added (the loop is planned
    anew); between two runs the first recorder is cleared and the execution re-initialised."""
    def run(native: bool) -> list[object]:
        system = toy_system(fmus, "python-first")
        with system:
            ex = Execution(system, native_loop=native)
            first, late = Recorder(capacity=2), Recorder(["osc1.position", "decay.level"], decimation=3)
            seen: list[tuple[int, float]] = []

            def adder(j: int, _t: float, _v: np.ndarray) -> None:
                if j == 104:
                    ex.add_observer(late)
                    ex.add_observer(lambda j, t, v: seen.append((j, float(v[0]))), every=11)

            ex.add_observer(first)
            ex.add_observer(adder, every=8)
            ex.initialize()
            out: list[object] = [ex.run_until(0.3), first.to_dataframe(), late.to_dataframe(), ex.native_components]
            first.clear()
            out += [ex.run_until(0.35), first.to_dataframe()]
            ex.initialize()
            out += [ex.run_until(0.05), first.to_dataframe(), list(seen), ex.values.copy()]
            return out

    ref, got = run(False), run(True)
    assert ref[3] == () and got[3]
    for a, b in zip(ref, got, strict=True):
        if isinstance(a, pd.DataFrame):
            assert a.equals(b) and len(a) > 0
        elif isinstance(a, np.ndarray):
            assert np.array_equal(a, b)
        elif a != ref[3]:
            assert a == b
    # the late recorder: at once when added (step 104), then after every base step that is a multiple of 3
    assert len(got[2]) == 1 + len(range(105, 301, 3)) and len(got[5]) == 50 and len(got[7]) == 51


class Doubled(SampledSource):
    def step(self, t: float, h: float) -> None:
        super().step(t, h)
        self.y *= 2.0


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_a_sampled_source_is_stepped_in_c_as_in_python(fmus, algorithm) -> None:
    """A table of forces (at 2 ms, shorter than the run: its last row is held) drives osc1 and osc2; a
    subclass that changes the step is left to Python."""
    forces = np.column_stack([np.sin(np.arange(120) * 0.1) * 5.0, np.arange(120) * 0.01])

    def run(native: bool, source: type[SampledSource]) -> Run:
        system = System(H)
        system.add(source("table", forces, outputs=("f1", "f2")), step=2 * H)
        system.add(FMUComponent(fmus["osc"], "osc1"))
        system.add(FMUComponent(fmus["plain"], "osc2"), step=3 * H)
        system.connect("table.f1 -> osc1.F", "table.f2 -> osc2.F")
        with system:
            ex = Execution(system, algorithm=algorithm, native_loop=native)
            rec = Recorder(capacity=10)
            ex.add_observer(rec)
            ex.initialize()
            results = [ex.run_until(0.3)]
            return Run(ex, [rec], [], results, system)

    ref, got = run(False, SampledSource), run(True, SampledSource)
    assert set(got.native) == {"table", "osc1", "osc2"}
    assert_identical(ref, got)
    f1 = got.tables[0]["table.f1"].to_numpy()
    assert f1[1] == forces[0, 0] and f1[3] == forces[1, 0] and np.all(f1[-60:] == forces[-1, 0])
    ref2, got2 = run(False, Doubled), run(True, Doubled)
    assert "table" not in got2.native
    assert_identical(ref2, got2)
    assert np.array_equal(got2.tables[0]["table.f1"].to_numpy()[1:], 2.0 * f1[1:])


def test_a_sampled_source_refuses_a_table_of_the_wrong_shape() -> None:
    with pytest.raises(ValueError, match=r"component 'src': samples have shape \(3, 2\); expected \(steps >= 1, 3\)"):
        SampledSource("src", np.zeros((3, 2)), outputs=("a", "b", "c"))
    with pytest.raises(ValueError, match=r"component 'src': samples are not numbers"):
        SampledSource("src", ["x", "y"], outputs=("a",))


# ------------------------------------------------------------------------------------------ the Python path


@pytest.mark.parametrize("wrapped", ["osc2", "osc1"])
def test_components_the_loop_cannot_drive_stay_in_python_with_the_same_results(fmus, wrapped) -> None:
    """A logging wrapper on an FMU instance (step_io would bypass it) keeps that FMU in Python: osc2 steps
    every 2 ms, so the loop runs the base steps between; osc1 steps in every base step, so the whole system
    stays in the Python loop."""
    calls = []

    def wrap(c: FMUComponent) -> None:
        set_inputs = c.set_inputs

        def logged(values: np.ndarray) -> None:
            calls.append(float(values[0]))
            set_inputs(values)

        c.set_inputs = logged

    ref = run_toy(fmus, "python-middle", "gauss-seidel", native=False)
    got = run_toy(fmus, "python-middle", "gauss-seidel", native=True, wrap=wrap, wrapped=wrapped)
    if wrapped == "osc2":
        assert set(got.native) == {"osc1", "decay", "osc3", "plain"}
        assert len(calls) == (got.steps + 1) // 2 + 1  # each of osc2's steps went through it, and initialize()
    else:
        assert got.native == ()
        assert len(calls) == got.steps + 1
    assert_identical(ref, got)


class TimesTwo(FMUComponent):
    """A subclass that changes what a step does: the native loop must not bypass it."""

    def get_outputs(self) -> np.ndarray:
        return super().get_outputs() * 2.0


def test_a_subclass_that_overrides_a_stepping_method_is_not_bypassed(fmus) -> None:
    system = System(H)
    system.add(TimesTwo(fmus["osc"], "osc"))
    with system:
        for native in (False, True):
            ex = Execution(system, native_loop=native)
            ex.initialize()
            ex.run_until(0.01)
            assert ex.native_components == ()
            assert ex.value("osc.position") == 2.0 * system.component("osc")._y[0] != 0.0


def test_native_loop_off_by_argument_or_environment(fmus, monkeypatch: pytest.MonkeyPatch) -> None:
    system = toy_system(fmus, "python-first")
    with system:
        for kw, env, expect in (({"native_loop": False}, "1", False), ({}, "0", False), ({}, "1", True),
                                ({"native_loop": True}, "0", True)):
            monkeypatch.setenv(NATIVE_LOOP_ENV, env)
            ex = Execution(system, **kw)
            ex.initialize()
            ex.run_until(0.005)
            assert bool(ex.native_components) is expect, (kw, env)


# ------------------------------------------------------------------------------------------ bad input


def test_bad_native_arguments_are_refused_naming_them(fmus) -> None:
    system = toy_system(fmus, "python-first")
    with system:
        with pytest.raises(TypeError, match=r"native_loop 'yes' must be True, False or None"):
            Execution(system, native_loop="yes")
        ex = Execution(system)
        ex.initialize()

        class Stop:
            def __init__(self, described: object) -> None:
                self.described = described

            def __call__(self, _ex: Execution) -> bool:
                return False

            def native_stop(self, _ex: Execution) -> object:
                return self.described

        with pytest.raises(SystemConfigError, match=r"call_after 'nobody' is not a component.*'osc1'"):
            ex.run_until(0.01, stop=Stop(NativeStop(call_after="nobody")))
        with pytest.raises(KeyError, match=r"no signal 'osc1.nothing'; signals of 'osc1'"):
            ex.run_until(0.01, stop=Stop(NativeStop(above=(("osc1.nothing", 1.0),))))
        with pytest.raises(TypeError, match=r"native_stop\(\) returned 42, not a NativeStop or None"):
            ex.run_until(0.01, stop=Stop(42))


def error_of(fn: Callable[[], object]) -> tuple[str, list[str], type]:
    try:
        fn()
    except Exception as e:  # the message and the notes the master adds
        return str(e), list(getattr(e, "__notes__", [])), type(e)
    raise AssertionError("no error")


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_an_fmu_failing_in_the_native_loop_is_reported_as_in_the_python_loop(fmus, algorithm) -> None:
    """blowup's state overflows in its 10th step: fmi2DoStep returns Error at t = 0.009 s."""
    outcomes = []
    for native in (False, True):
        system = System(H)
        system.add(FMUComponent(fmus["osc"], "osc"))
        system.add(FMUComponent(fmus["blowup"], "blowup"))
        rec = Recorder()
        with system:
            ex = Execution(system, algorithm=algorithm, native_loop=native)
            ex.add_observer(rec)
            ex.initialize()
            err = error_of(lambda ex=ex: ex.run_until(1.0))
            again = error_of(lambda ex=ex: ex.run_until(2.0))
            outcomes.append((err, again[0], ex.step_count, rec.to_dataframe(), ex.native_components,
                             system.component("osc").time, system.component("blowup").time))
    (err_p, again_p, n_p, df_p, _, *times_p), (err_n, again_n, n_n, df_n, nat, *times_n) = outcomes
    assert nat == ("osc", "blowup")
    assert err_n == err_p and err_n[2] is ComponentError
    assert "FMU 'blowup' (blowup.fmu): fmi2DoStep returned Error at t = 0.009 s" in err_n[0]
    assert err_n[1] == ["in component 'blowup' during base step 9 (t = 0.009 s)"]
    assert again_n == again_p and "failed earlier" in again_n
    assert n_n == n_p == 9 and df_n.equals(df_p) and times_n == times_p


@pytest.mark.parametrize("failed_call", [1, 2, 3])
def test_an_accepted_warning_in_the_native_loop_goes_on_as_the_python_loop_does(fmus, failed_call) -> None:
    """Our FMUs never warn, so kneecosim_step is stood in for by a C-callable function that makes the
    real calls up to ``failed_call`` and reports fmi2Warning from it; the loop then makes the remaining
    calls itself (allowed) or reports the warning as an error (not allowed), as FMUComponent does."""
    proto = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p,
                             ctypes.c_double, ctypes.c_double, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p,
                             ctypes.POINTER(ctypes.c_int))
    for allow in (True, False):
        outcomes = []
        for native in (False, True):
            system = System(H)
            system.add(drive(), step=5 * H)
            osc = FMUComponent(fmus["osc"], "osc1", allow_warnings=allow)
            system.add(osc)
            system.connect("osc1.position -> drive.position", "drive.force -> osc1.F")
            rec = Recorder()
            with system:
                ex = Execution(system, native_loop=native)
                ex.add_observer(rec)
                ex.initialize()
                f = osc

                def warn(c, vr_in, n_in, u, t, h, vr_out, n_out, y, failed, f=f):
                    c = ctypes.c_void_p(c)
                    assert f._set_real(c, ctypes.c_void_p(vr_in), ctypes.c_size_t(n_in), ctypes.c_void_p(u)) == 0
                    if failed_call >= 2:
                        assert f._do_step(c, ctypes.c_double(t), ctypes.c_double(h), f._true_c) == 0
                    if failed_call >= 3:
                        assert f._get_real(c, ctypes.c_void_p(vr_out), ctypes.c_size_t(n_out), ctypes.c_void_p(y)) == 0
                    failed[0] = failed_call
                    return 1

                stand_in = proto(warn)
                if native:
                    osc._fused_step = stand_in  # what native_binding hands the loop
                else:  # the Python path calls it with its ctypes objects
                    osc._fused_step = lambda *a, w=warn: w(a[0].value, ctypes.addressof(a[1]), a[2].value,
                                                           ctypes.addressof(a[3]), a[4].value, a[5].value,
                                                           ctypes.addressof(a[6]), a[7].value,
                                                           ctypes.addressof(a[8]), a[9])
                if allow:
                    r = ex.run_until(0.05)
                    outcomes.append((r, rec.to_dataframe(), ex.native_components))
                else:
                    outcomes.append((error_of(lambda ex=ex: ex.run_until(0.05))[:2], None, ex.native_components))
        (a, df_a, nat_a), (b, df_b, nat_b) = outcomes
        assert nat_a == () and nat_b == ("osc1",)
        assert a == b, (allow, a, b)
        if allow:
            assert df_a.equals(df_b) and a.steps == 50
        else:
            function = ("fmi2SetReal", "fmi2DoStep", "fmi2GetReal")[failed_call - 1]
            assert f"{function} returned Warning" in a[0]


# ------------------------------------------------------------------------------------------ the build


def test_the_loop_is_built_once_per_content_of_its_inputs(tmp_path: Path) -> None:
    first = build_native_loop(tmp_path)
    stamp = first.stat().st_mtime_ns
    assert build_native_loop(tmp_path) == first and first.stat().st_mtime_ns == stamp  # cached
    src = tmp_path / "extra.c"
    src.write_text("int kc_one(void) { return 1; }\n")
    a = fb.build_shared_library("extra", [src], tmp_path)
    src.write_text("int kc_one(void) { return 2; }\n")
    b = fb.build_shared_library("extra", [src], tmp_path)
    assert a != b and a.is_file() and b.is_file()
    src.write_text("int kc_one(void) { return ; }\n")
    with pytest.raises(fb.FMUBuildError, match=r"compiling extra.c failed"):
        fb.build_shared_library("extra", [src], tmp_path, extra_flags=("-Werror",))
