"""The FMU pipeline end to end: ModelSpec -> C -> FMI 2.0 co-simulation FMU, checked with fmpy.

Oracles: the oscillator's closed-form solution; RK4 on a linear system, which is exactly the
degree-4 Taylor polynomial of ``exp(A h)`` (numpy); ``exp(-t)`` for the decay model; numpy float64
squaring for the overflow; hand dimensional analysis for units; cc's own stderr for a compile error.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import zipfile
from math import factorial
from pathlib import Path

import casadi as ca
import fmpy
import numpy as np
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
    fmi2LastSuccessfulTime,
)
from fmpy.validation import validate_fmu
from fmu_test_models import blowup_spec, broken_factory, counter_spec, decay_spec, oscillator_spec

import kneecosim.fmus.build as fb
from kneecosim.fmus.codegen import c_double, dense_column_function
from kneecosim.fmus.model_description import base_unit
from kneecosim.fmus.spec import value_references

# ------------------------------------------------------------------------------------------------
# Fixtures and helpers


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> dict[str, fb.BuildResult]:
    out = tmp_path_factory.mktemp("fmus")
    specs = (oscillator_spec(), decay_spec(), blowup_spec(), blowup_spec(name="blowup_grouped", multistep_substeps=5),
             counter_spec())
    return {s.name: fb.build(s, out) for s in specs}


@pytest.fixture(scope="module")
def unzipped(built: dict[str, fb.BuildResult], tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    root = tmp_path_factory.mktemp("unzipped")
    return {name: fmpy.extract(str(r.path), unzipdir=str(root / name)) for name, r in built.items()}


class Slave:
    """An FMU2Slave with a logger that keeps every message (status, category, text)."""

    def __init__(self, fmu: Path, unzipdir: str, instance_name: str = "inst", library_path: str | None = None):
        md = read_model_description(str(fmu))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.messages: list[tuple[int, str, str]] = []
        # ctypes objects must stay referenced as long as the FMU may call them.
        self._logger = fmi2CallbackLoggerTYPE(self._log)
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = self._logger
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        kwargs = {"libraryPath": library_path} if library_path else {}
        self.fmu = FMU2Slave(
            guid=md.guid,
            unzipDirectory=unzipdir,
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName=instance_name,
            **kwargs,
        )
        self.fmu.instantiate(callbacks=self.callbacks, loggingOn=True)
        self.time = 0.0

    def _log(self, env, name, status, category, message) -> None:  # noqa: ANN001 (ctypes callback)
        self.messages.append((status, category.decode(), message.decode()))

    def errors(self) -> list[str]:
        return [m for s, _, m in self.messages if s >= fmi2Error]

    def start(self, parameters: dict[str, float] | None = None, t0: float = 0.0) -> None:
        self.fmu.setupExperiment(startTime=t0)
        self.fmu.enterInitializationMode()
        if parameters:
            self.set(parameters)
        self.fmu.exitInitializationMode()
        self.time = t0

    def set(self, values: dict[str, float]) -> None:
        self.fmu.setReal([self.vr[n] for n in values], list(values.values()))

    def get(self, *names: str) -> np.ndarray:
        return np.array(self.fmu.getReal([self.vr[n] for n in names]))

    def step(self, h: float) -> None:
        self.fmu.doStep(currentCommunicationPoint=self.time, communicationStepSize=h)
        self.time += h

    def close(self) -> None:
        self.fmu.freeInstance()


@pytest.fixture
def slaves(built, unzipped):
    """Factory of Slave instances, all freed after the test."""
    made: list[Slave] = []

    def make(model: str, instance_name: str = "inst", **kwargs) -> Slave:
        s = Slave(built[model].path, unzipped[model], instance_name, **kwargs)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


def oscillator_matrix(m: float, k: float, c: float, F: float) -> np.ndarray:
    """A of z' = A z for z = [x, v, 1] (the constant input rides along as a third state)."""
    return np.array([[0.0, 1.0, 0.0], [-k / m, -c / m, F / m], [0.0, 0.0, 0.0]])


def rk4_matrix(A: np.ndarray, h: float) -> np.ndarray:
    """One classical RK4 step of z' = A z is exactly z <- sum_{j<=4} (hA)^j / j! z."""
    M = np.eye(len(A))
    term = np.eye(len(A))
    for j in range(1, 5):
        term = term @ (h * A)
        M = M + term / factorial(j)
    return M


def oscillator_closed_form(t: np.ndarray, m: float, k: float, c: float, F: float, x0: float, v0: float):
    """Exact x(t), v(t) of m x'' + c x' + k x = F (underdamped)."""
    a = c / (2 * m)
    w0sq = k / m
    wd = math.sqrt(w0sq - a * a)
    y0 = x0 - F / k
    e = np.exp(-a * t)
    x = F / k + e * (y0 * np.cos(wd * t) + (v0 + a * y0) / wd * np.sin(wd * t))
    v = e * (v0 * np.cos(wd * t) - (w0sq * y0 + a * v0) / wd * np.sin(wd * t))
    return x, v


OSC = oscillator_spec()
OSC_START = {v.name: v.start for v in OSC.inputs + OSC.parameters}

# ------------------------------------------------------------------------------------------------
# Validation and the model description


def test_every_fmu_validates_and_fmpy_can_read_it(built) -> None:
    for name, r in built.items():
        assert validate_fmu(str(r.path)) == [], name
        md = read_model_description(str(r.path))
        assert md.coSimulation.modelIdentifier == name
        assert md.guid == r.guid


def test_model_description_matches_the_spec(built) -> None:
    md = read_model_description(str(built["osc"].path))
    by_name = {v.name: v for v in md.modelVariables}
    refs = value_references(OSC)
    assert list(by_name) == [v.name for v in OSC.variables]
    for v in OSC.variables:
        mv = by_name[v.name]
        assert mv.valueReference == refs[v.name]
        assert mv.causality == v.causality
        assert mv.unit == v.unit
        assert mv.variability == ("fixed" if v.causality == "parameter" else "continuous")
        if v.causality == "output":
            assert mv.start is None
        else:
            assert float(mv.start) == v.start
        for which in ("min", "max"):
            got = getattr(mv, which)
            assert (None if got is None else float(got)) == getattr(v, which)
    assert [u.variable.name for u in md.outputs] == [v.name for v in OSC.outputs]
    cs = md.coSimulation
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate and cs.canHandleVariableCommunicationStepSize
    assert not cs.providesDirectionalDerivative
    assert float(md.defaultExperiment.stepSize) == 1e-3


def test_units_are_declared_with_their_si_base(built) -> None:
    md = read_model_description(str(built["osc"].path))
    units = {u.name: u for u in md.unitDefinitions}
    assert {v.unit for v in OSC.variables} <= set(units)
    b = units["N·s/m"].baseUnit  # N s / m = kg m s^-2 s m^-1 = kg s^-1
    assert (b.kg, b.m, b.s, b.A, b.rad) == (1, 0, -1, 0, 0)
    b = units["N/m"].baseUnit
    assert (b.kg, b.m, b.s) == (1, 0, -2)


@pytest.mark.parametrize(
    ("unit", "expected", "factor"),
    [
        ("N.m", {"kg": 1, "m": 2, "s": -2}, 1.0),
        ("N·m·s/rad", {"kg": 1, "m": 2, "s": -1, "rad": -1}, 1.0),
        ("N*m/rad", {"kg": 1, "m": 2, "s": -2, "rad": -1}, 1.0),
        ("m/s2", {"m": 1, "s": -2}, 1.0),
        ("rad/s^2", {"rad": 1, "s": -2}, 1.0),
        ("V/(rad/s)", {"kg": 1, "m": 2, "s": -2, "A": -1, "rad": -1}, 1.0),  # back-EMF constant
        ("kg.m2", {"kg": 1, "m": 2}, 1.0),
        ("Ohm", {"kg": 1, "m": 2, "s": -3, "A": -2}, 1.0),
        ("1", {}, 1.0),
        ("deg", {"rad": 1}, math.pi / 180),
    ],
)
def test_base_unit_by_dimensional_analysis(unit: str, expected: dict[str, int], factor: float) -> None:
    b = base_unit(unit)
    assert b is not None
    assert dict(b.exponents) == expected
    assert b.factor == pytest.approx(factor, rel=1e-15)


@pytest.mark.parametrize("unit", ["furlong/fortnight", "N.m/", "(m/s", "m//s"])
def test_base_unit_of_an_unknown_expression_is_none(unit: str) -> None:
    assert base_unit(unit) is None


def test_fmpy_dump_lists_the_variables(built, capsys) -> None:
    fmpy.dump(str(built["osc"].path))
    text = capsys.readouterr().out
    assert "Co-Simulation" in text
    for v in OSC.inputs + OSC.outputs:
        assert v.name in text


def test_start_values_reach_the_binary_exactly(slaves) -> None:
    s = slaves("osc")
    names = [v.name for v in OSC.inputs + OSC.parameters]
    assert s.get(*names).tolist() == [OSC_START[n] for n in names]  # exact: C literals round-trip


def test_c_double_literals_round_trip() -> None:
    rng = np.random.default_rng(1)
    for x in [*rng.standard_normal(50) * 10.0 ** rng.integers(-300, 300, 50), 0.1, 1e-3, 5e-324, -0.0]:
        assert float(c_double(float(x))) == x
    assert c_double(math.inf) == "INFINITY"
    with pytest.raises(ValueError, match="NaN"):
        c_double(math.nan)


def test_dense_wrapper_fills_structural_zeros_and_flattens_shapes() -> None:
    x = ca.SX.sym("x", 1, 2)  # a row vector input and an output with a structural zero
    f = ca.Function("f", [x], [ca.vertcat(x[0] * x[1], ca.SX(1, 1), x[1])])
    assert not f.sparsity_out(0).is_dense()
    g = dense_column_function(f, "kc_init", (2,), "init")
    assert g.sparsity_out(0).is_dense() and g.size_in(0) == (2, 1)
    assert np.array(g([3.0, 4.0])).ravel().tolist() == [12.0, 0.0, 4.0]


# ------------------------------------------------------------------------------------------------
# Numerics


def test_simulate_fmu_matches_closed_form_and_exact_rk4(built) -> None:
    F, x0, v0, T = 2.0, 0.1, -0.3, 2.0
    m, k, c = OSC_START["mass"], OSC_START["stiffness"], OSC_START["damping"]
    res = fmpy.simulate_fmu(
        str(built["osc"].path),
        stop_time=T,
        output_interval=1e-3,
        start_values={"F": F, "position_0": x0, "velocity_0": v0},
        output=["position", "velocity"],
    )
    t = res["time"]
    assert t[0] == 0.0 and t[-1] == pytest.approx(T) and len(t) == 2001
    x_exact, v_exact = oscillator_closed_form(t, m, k, c, F, x0, v0)
    # RK4's phase error per step is (w h)^5 / 120, so after T/h steps the error is about
    # A T w^5 h^4 / 120 in position and w times that in velocity (factor 3 for the higher terms).
    w, h = math.sqrt(k / m), 1e-3
    amp = math.hypot(x0 - F / k, v0 / w)
    bound = 3 * amp * T * w**5 * h**4 / 120
    err_x = np.max(np.abs(res["position"] - x_exact))
    err_v = np.max(np.abs(res["velocity"] - v_exact))
    assert err_x < bound and err_v < w * bound
    # The scheme itself, step by step with the step sizes fmpy used: equal up to rounding.
    A = oscillator_matrix(m, k, c, F)
    z = np.array([x0, v0, 1.0])
    zs = [z]
    for hk in np.diff(t):
        z = rk4_matrix(A, hk) @ z
        zs.append(z)
    zs = np.array(zs)
    np.testing.assert_allclose(res["position"], zs[:, 0], rtol=0, atol=1e-13)
    np.testing.assert_allclose(res["velocity"], zs[:, 1], rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    ("H", "n_expected"),
    [(2.5e-3, 3), (1e-3 * (1 + 1e-12), 1), (1e-3 * (1 + 1e-6), 2), (2e-3, 2), (0.4e-3, 1)],
)
def test_do_step_uses_ceil_equal_substeps(slaves, H: float, n_expected: int) -> None:
    m, k, c = 1.0, 1e4, 3.0  # stiff enough (w h ~ 0.1) that the number of substeps shows in the result
    s = slaves("osc")
    s.start({"stiffness": k, "damping": c, "position_0": 0.01})
    s.set({"F": 5.0})
    s.step(H)
    got = s.get("position", "velocity")
    A = oscillator_matrix(m, k, c, 5.0)

    def rk4(n: int) -> np.ndarray:
        return (np.linalg.matrix_power(rk4_matrix(A, H / n), n) @ [0.01, 0.0, 1.0])[:2]

    np.testing.assert_allclose(got, rk4(n_expected), rtol=1e-12, atol=1e-15)
    for n_other in (n_expected - 1, n_expected + 1):
        if n_other >= 1:
            assert np.max(np.abs(got - rk4(n_other))) > 1e3 * np.max(np.abs(got - rk4(n_expected))) + 1e-13
    status = s.fmu.getRealStatus(fmi2LastSuccessfulTime)
    assert status == pytest.approx(H, rel=1e-15)


def test_decay_model_without_inputs_or_parameters_is_exact(built) -> None:
    res = fmpy.simulate_fmu(str(built["decay"].path), stop_time=1.0, output_interval=1e-2)
    np.testing.assert_allclose(res["level"], np.exp(-res["time"]), rtol=1e-13)


def test_instances_are_independent_even_across_fmus(slaves) -> None:
    a = slaves("osc", "a")
    b = slaves("osc", "b")
    d = slaves("decay", "d")
    a.start({"mass": 1.0})
    b.start({"mass": 2.0, "position_0": -0.2})
    d.start()
    za, zb = np.array([0.1, 0.0, 1.0]), np.array([-0.2, 0.0, 1.0])
    Ma = rk4_matrix(oscillator_matrix(1.0, OSC_START["stiffness"], 0.4, 0.0), 1e-3)
    Mb = rk4_matrix(oscillator_matrix(2.0, OSC_START["stiffness"], 0.4, 0.0), 1e-3)
    for _ in range(200):  # interleaved: any shared state in the wrapper would mix the trajectories
        a.step(1e-3)
        d.step(1e-3)
        b.step(1e-3)
        za, zb = Ma @ za, Mb @ zb
    np.testing.assert_allclose(a.get("position", "velocity"), za[:2], atol=1e-13)
    np.testing.assert_allclose(b.get("position", "velocity"), zb[:2], atol=1e-13)
    assert d.get("level")[0] == pytest.approx(math.exp(-0.2), rel=1e-13)


# ------------------------------------------------------------------------------------------------
# FMU state


def _drive(s: Slave, k0: int, n: int) -> np.ndarray:
    """n steps of 1 ms with a varying input; rows of (F, position, velocity, spring_force)."""
    rows = []
    for k in range(k0, k0 + n):
        s.set({"F": 5.0 * math.sin(0.01 * k)})
        s.step(1e-3)
        rows.append(s.get("F", "position", "velocity", "spring_force"))
    return np.array(rows)


def test_get_set_fmu_state_replays_bit_identically(slaves) -> None:
    s = slaves("osc")
    s.start()
    _drive(s, 0, 300)
    t1 = s.time
    snap = s.fmu.getFMUstate()
    f_at_snap = s.get("F")[0]
    first = _drive(s, 300, 300)
    s.set({"F": 99.0})
    s.fmu.setFMUstate(snap)
    assert s.get("F")[0] == f_at_snap  # inputs are part of the state
    assert s.fmu.getRealStatus(fmi2LastSuccessfulTime) == t1
    s.time = t1
    second = _drive(s, 300, 300)
    assert np.array_equal(first, second)
    assert np.max(np.abs(np.diff(first[:, 1]))) > 0  # the replay did move
    s.fmu.freeFMUstate(snap)


def test_serialized_state_restores_into_another_instance(slaves) -> None:
    a = slaves("osc", "a")
    a.start()
    _drive(a, 0, 250)
    t1 = a.time
    snap = a.fmu.getFMUstate()
    blob = a.fmu.serializeFMUstate(snap)
    first = _drive(a, 250, 200)

    b = slaves("osc", "b")
    b.start({"mass": 2.0, "position_0": 1.0})  # different parameters: the state must carry a's
    state_b = b.fmu.deSerializeFMUstate(blob)
    b.fmu.setFMUstate(state_b)
    assert b.get("mass")[0] == OSC_START["mass"]
    b.time = t1
    second = _drive(b, 250, 200)
    assert np.array_equal(first, second)
    assert b.fmu.serializeFMUstate(state_b) == blob
    a.fmu.freeFMUstate(snap)
    b.fmu.freeFMUstate(state_b)


def test_foreign_or_corrupt_serialized_state_is_refused(slaves) -> None:
    o = slaves("osc", "o")
    o.start()
    blob = o.fmu.serializeFMUstate(o.fmu.getFMUstate())
    d = slaves("decay", "d")
    d.start()
    foreign = d.fmu.serializeFMUstate(d.fmu.getFMUstate())

    with pytest.raises(FMICallException):
        o.fmu.deSerializeFMUstate(blob[:-1])
    assert "bytes given" in o.errors()[-1]
    corrupt = bytearray(blob)
    corrupt[10] ^= 0xFF  # inside the GUID
    with pytest.raises(FMICallException):
        o.fmu.deSerializeFMUstate(bytes(corrupt))
    assert "GUID" in o.errors()[-1]
    with pytest.raises(FMICallException):
        o.fmu.deSerializeFMUstate(foreign)
    o.step(1e-3)  # still alive and usable


# ------------------------------------------------------------------------------------------------
# Refusals: bad values and misuse


def test_non_finite_input_is_refused_naming_the_variable(slaves) -> None:
    """After the fmi2Error of a refused input the instance refuses doStep (naming the cause) until
    fmi2Reset, as the standard says: only reset or free may follow an error."""
    s = slaves("osc")
    for bad in (math.nan, math.inf):
        s.start()
        with pytest.raises(FMICallException) as exc:
            s.set({"F": bad})
        assert exc.value.status == fmi2Error
        msg = s.errors()[-1]
        assert "'F'" in msg and ("nan" in msg if math.isnan(bad) else "inf" in msg)
        assert s.get("F")[0] == 0.0  # not applied
        with pytest.raises(FMICallException):
            s.step(1e-3)
        assert "DoStep refused" in s.errors()[-1] and "'F'" in s.errors()[-1], s.errors()[-1]
        s.fmu.reset()
    s.start()
    s.step(1e-3)  # usable again after the reset


def test_out_of_range_parameter_is_refused_with_the_allowed_range(slaves) -> None:
    s = slaves("osc")
    s.fmu.setupExperiment()
    s.fmu.enterInitializationMode()
    mass = next(v for v in OSC.parameters if v.name == "mass")
    with pytest.raises(FMICallException):
        s.set({"mass": -1.0})
    msg = s.errors()[-1]
    assert "'mass'" in msg and "-1" in msg and f"[{mass.min:.17g}, {mass.max:.17g}]" in msg
    assert s.get("mass")[0] == mass.start
    with pytest.raises(FMICallException):
        s.set({"F": 2e4})
    assert "'F'" in s.errors()[-1]
    s.set({"mass": 2.0})  # an admissible value still goes through
    s.fmu.exitInitializationMode()
    assert s.get("mass")[0] == 2.0


def test_misuse_is_an_error_with_a_message_not_a_crash(slaves) -> None:
    s = slaves("osc")
    s.start()
    n_vars = len(OSC.variables)
    calls = [
        (lambda: s.set({"mass": 2.0}), "fixed"),
        (lambda: s.set({"position": 1.0}), "output"),
        (lambda: s.fmu.getReal([n_vars]), f"value reference {n_vars}"),
        (lambda: s.fmu.setReal([n_vars + 5], [1.0]), f"value reference {n_vars + 5}"),
        (lambda: s.fmu.getInteger([0]), "Integer"),
        (lambda: s.fmu.setBoolean([0], [True]), "Boolean"),
        (lambda: s.fmu.getString([0]), "String"),
        (lambda: s.fmu.getDirectionalDerivative([1], [0], [1.0]), "providesDirectionalDerivative"),
        (lambda: s.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=-1e-3), "positive"),
        (lambda: s.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=math.nan), "positive"),
        (lambda: s.fmu.enterInitializationMode(), "mode step"),
        (lambda: s.fmu.setDebugLogging(True, ["noSuchCategory"]), "noSuchCategory"),
        (lambda: s.fmu.cancelStep(), "synchronously"),
    ]
    for call, fragment in calls:
        before = len(s.errors())
        with pytest.raises(FMICallException):
            call()
        assert len(s.errors()) == before + 1 and fragment in s.errors()[-1], fragment
    assert s.get("mass")[0] == OSC_START["mass"]
    s.step(1e-3)  # none of that broke the instance


def test_guid_mismatch_refuses_to_instantiate(built, unzipped) -> None:
    md = read_model_description(str(built["osc"].path))
    fmu = FMU2Slave(guid="{not-the-guid}", unzipDirectory=unzipped["osc"], modelIdentifier="osc")
    messages = []
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(lambda env, name, status, cat, msg: messages.append(msg.decode()))
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    with pytest.raises(Exception, match="instantiate"):
        fmu.instantiate(callbacks=cb)
    assert any("GUID" in m and md.guid in m for m in messages)
    fmu.freeLibrary()


def test_state_blowup_is_an_error_naming_the_state_and_time(slaves) -> None:
    with np.errstate(over="ignore"):  # oracle: the same float64 squaring in numpy
        boom = np.float64(2.0)
        history = [boom]
        while np.isfinite(boom):
            boom = boom * boom
            history.append(boom)
    k_fail = len(history) - 1  # the internal step at which boom overflows
    s = slaves("blowup")
    s.start()
    snap = s.fmu.getFMUstate()
    for _ in range(k_fail - 1):
        s.step(1e-3)
    with pytest.raises(FMICallException):
        s.step(1e-3)
    msg = s.errors()[-1]
    assert "'boom'" in msg and "'calm'" not in msg
    t_reported = float(re.search(r"at t = (\S+) s", msg).group(1))
    assert t_reported == pytest.approx(k_fail * 1e-3, rel=1e-12)
    # Refused afterwards, still readable (the last finite state), and recoverable.
    with pytest.raises(FMICallException):
        s.fmu.doStep(currentCommunicationPoint=s.time, communicationStepSize=1e-3)
    assert "refused" in s.errors()[-1] and "'boom'" in s.errors()[-1]
    assert s.get("calm_out", "boom_out").tolist() == [1.0, float(history[k_fail - 1])]
    s.fmu.setFMUstate(snap)
    s.time = 0.0
    s.step(1e-3)
    assert s.get("boom_out")[0] == 4.0

    # One long communication step: the substep is reported.
    s.fmu.setFMUstate(snap)
    with pytest.raises(FMICallException):
        s.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=20e-3)
    assert f"substep {k_fail} of 20" in s.errors()[-1]
    s.fmu.freeFMUstate(snap)


def test_a_multistep_that_overflows_leaves_the_report_to_the_substeps(slaves) -> None:
    """Groups of 5 squarings in one call: the group that overflows is run again step by step, so the
    error names the same substep and time as the model without multistep."""
    messages = {}
    for model in ("blowup", "blowup_grouped"):
        s = slaves(model)
        s.start()
        with pytest.raises(FMICallException):
            s.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=20e-3)
        messages[model] = s.errors()[-1]
        assert s.get("boom_out")[0] == 2.0 ** 2 ** 9  # the last finite state: after substep 9 of 20
    assert messages["blowup_grouped"] == messages["blowup"]
    assert "substep 10 of 20" in messages["blowup"]


def test_multistep_covers_whole_groups_and_is_discarded_where_flagged(built) -> None:
    """The counter's multistep adds 4 increments; flagged (a negative increment) it returns 1000 too many,
    which the wrapper must discard for the 4 steps one by one. The counts say which path ran."""
    from kneecosim.cosim.fmu_component import FMUComponent

    c = FMUComponent(built["counter"].path, "counter")
    try:
        c.setup(0.0, {})
        assert c.substep_counts() == (0, 0)
        assert c.step_io(np.array([1.0]), 0.0, 4e-3)[0] == 4.0
        assert c.substep_counts() == (1, 0)
        assert c.step_io(np.array([1.0]), 4e-3, 10e-3)[0] == 14.0  # two groups and two steps
        assert c.substep_counts() == (3, 2)
        assert c.step_io(np.array([-1.0]), 14e-3, 8e-3)[0] == 6.0  # flagged: 8 steps one by one
        assert c.substep_counts() == (3, 10)
        assert c.step_io(np.array([2.0]), 22e-3, 3e-3)[0] == 12.0  # shorter than a group
        assert c.substep_counts() == (3, 13)
    finally:
        c.close()


def test_a_model_without_multistep_counts_every_substep_as_explicit(built) -> None:
    from kneecosim.cosim.fmu_component import FMUComponent

    c = FMUComponent(built["osc"].path, "osc")
    try:
        c.setup(0.0, {})
        c.step_io(np.array([1.0]), 0.0, 7e-3)
        assert c.substep_counts() == (0, 7)
    finally:
        c.close()


def test_spec_refuses_a_multistep_without_its_count_or_of_the_wrong_shape() -> None:
    import dataclasses

    spec = counter_spec()
    with pytest.raises(ValueError, match="go together"):
        dataclasses.replace(spec, multistep_substeps=0)
    with pytest.raises(ValueError, match="go together"):
        dataclasses.replace(spec, multistep=None)
    with pytest.raises(ValueError, match="multistep"):
        dataclasses.replace(spec, multistep=spec.step)  # no explicit output


def test_non_finite_initial_state_is_an_error_naming_the_state(slaves) -> None:
    s = slaves("blowup")
    s.fmu.setupExperiment()
    s.fmu.enterInitializationMode()
    s.set({"init_scale": 0.0})  # boom_0 / 0 = inf
    with pytest.raises(FMICallException):
        s.fmu.exitInitializationMode()
    assert "'boom'" in s.errors()[-1] and "initial state" in s.errors()[-1]
    s.fmu.reset()  # and the instance can start over
    s.start()
    s.step(1e-3)
    assert s.get("boom_out")[0] == 4.0


# ------------------------------------------------------------------------------------------------
# Build: cache, sources, errors


def test_cache_hits_and_misses(tmp_path: Path) -> None:
    src = tmp_path / "geometry.txt"
    src.write_text("segment lengths v1")
    first = fb.build(oscillator_spec(), tmp_path)
    assert first.compiled
    mtime = first.path.stat().st_mtime_ns
    again = fb.build(oscillator_spec(), tmp_path)
    assert not again.compiled and again.key == first.key and first.path.stat().st_mtime_ns == mtime

    changed = fb.build(oscillator_spec(stiffness=50.0), tmp_path)
    assert changed.compiled and changed.guid != first.guid
    assert read_model_description(str(changed.path)).guid == changed.guid
    assert fb.build(oscillator_spec(stiffness=50.0, version="2"), tmp_path).compiled

    with_src = oscillator_spec(stiffness=50.0, version="2", sources=(str(src),))
    assert fb.build(with_src, tmp_path).compiled
    assert not fb.build(with_src, tmp_path).compiled
    src.write_text("segment lengths v2")
    assert fb.build(with_src, tmp_path).compiled
    assert fb.build(with_src, tmp_path, force=True).compiled
    assert fb.build_fmu(with_src, tmp_path) == tmp_path / "osc.fmu"
    assert [p.name for p in tmp_path.glob(".osc.fmu*")] == []  # no temp files left behind


def test_missing_source_file_is_named(tmp_path: Path) -> None:
    spec = oscillator_spec(sources=(str(tmp_path / "nope.osim"),))
    with pytest.raises(fb.FMUBuildError, match=r"'osc'.*nope\.osim"):
        fb.build(spec, tmp_path)


def test_sources_in_the_fmu_rebuild_a_working_binary(built, unzipped, tmp_path: Path, slaves) -> None:
    with zipfile.ZipFile(built["osc"].path) as zf:
        names = zf.namelist()
    assert "binaries/linux64/osc.so" in names and "modelDescription.xml" in names
    sources = Path(unzipped["osc"]) / "sources"
    lib = tmp_path / "osc_rebuilt.so"
    md_files = [
        f for f in read_model_description(str(built["osc"].path)).buildConfigurations[0].sourceFileSets[0].sourceFiles
    ]
    # Only what the FMU carries: its listed source files and the sources/ folder as include path.
    subprocess.run(
        [
            "cc",
            "-O2",
            "-shared",
            "-fPIC",
            "-std=c99",
            f"-I{sources}",
            "-o",
            str(lib),
            *(str(sources / f) for f in md_files),
            "-lm",
        ],
        check=True,
        capture_output=True,
    )
    shipped, rebuilt = slaves("osc", "shipped"), slaves("osc", "rebuilt", library_path=str(lib))
    for s in (shipped, rebuilt):
        s.start()
    np.testing.assert_allclose(_drive(rebuilt, 0, 100), _drive(shipped, 0, 100), rtol=1e-14, atol=0)


def test_compile_error_reports_the_compilers_message(tmp_path: Path) -> None:
    bad = tmp_path / "broken.c"
    bad.write_text("int f(void) { return undeclared_thing; }\n")
    with pytest.raises(fb.FMUBuildError) as exc:
        fb.compile_shared_library([bad], tmp_path / "broken.so")
    own = subprocess.run(["cc", "-c", str(bad), "-o", os.devnull], capture_output=True, text=True)
    error_line = next(line for line in own.stderr.splitlines() if "error" in line)
    assert error_line.strip() in str(exc.value)
    assert "undeclared_thing" in str(exc.value)


def test_build_all_builds_the_given_models_and_names_failing_ones(tmp_path: Path) -> None:
    paths = fb.build_all(tmp_path, {"decay": decay_spec})
    assert paths == {"decay": tmp_path / "decay.fmu"} and validate_fmu(str(paths["decay"])) == []

    broken = {"broken": broken_factory}
    with pytest.raises(fb.FMUBuildError, match=r"model 'broken'.*on purpose"):
        fb.build_all(tmp_path, broken)
    with pytest.raises(fb.FMUBuildError, match=r"unknown model 'nope'.*broken"):
        fb.build_all(tmp_path, broken, ["nope"])
    with pytest.raises(fb.FMUBuildError, match="names must match"):
        fb.build_all(tmp_path, {"other": decay_spec})
    with pytest.raises(fb.FMUBuildError, match="not a ModelSpec"):
        fb.build_all(tmp_path, {"decay": lambda: "a string"})
