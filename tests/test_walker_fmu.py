"""walker.fmu (models/walker.py through the FMU pipeline) as a co-simulation component.

Oracles, independent of the FMU's C code:

- ``fmpy.validation.validate_fmu`` and the variable contract of ``docs/architecture.md`` ("FMU contracts");
- the same semi-implicit Euler integration of ``kneecosim.models.multibody.load_walker().qdd`` written here in
  CasADi (same scheme, same substep, same held torques): the bare body (``human_control = 0``) stepped
  through the master must equal it to rounding, and its GRF outputs must equal ``load_walker().grf``;
- OpenSim 4.6 on the same ``.osim`` (a subprocess, ``benchmarks/opensim_side.py``: a Manager at accuracy
  1e-9 whose ``PrescribedController`` constants are set to the same torques before each 1 ms
  ``integrate``): the FMU must agree within what the integration study (models/README.md) measured for
  semi-implicit Euler at 0.2 ms on this dropped start: 3.2e-3 rad and 7.5e-4 m over the first 0.5 s.

The runs start from the study's dropped-and-moving start (``dropped_start``) so that the right foot
strikes the floor at 0.08 s and the body folds onto its joint limits: contact, friction and limit forces
all act.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from kneecosim.cosim.component import ComponentError
from kneecosim.cosim.fmu_component import FMUComponent
from kneecosim.cosim.master import Execution
from kneecosim.cosim.python_component import FunctionComponent
from kneecosim.cosim.recorder import Recorder
from kneecosim.cosim.system import System
from kneecosim.models.human_controller import PARAMETERS
from kneecosim.models.multibody import GRF_NAMES, WALKER_OSIM, load_walker
from kneecosim.models.walker import INTERNAL_STEP
from kneecosim.tools.integration_study import dropped_start

ROOT = Path(__file__).resolve().parents[1]
OPENSIM_SIDE = ROOT / "benchmarks" / "opensim_side.py"
H = 1e-3
"""Communication step [s]."""
DURATION = 0.5
"""[s] The study's short horizon: the heel strike and the collapse onto the joint limits."""
N = round(DURATION / H)
OPENSIM_ACCURACY = 1e-9
# What the integration study (models/README.md) measured for semi-implicit Euler at 0.2 ms on this start
# over 0.5 s against a tight reference; OpenSim's own error at 1e-9 is some 1e-8 (test_walker_model.py).
ANGLE_TOL = 3.2e-3  # [rad]
POSITION_TOL = 7.5e-4  # [m]
BODY_WEIGHT = 73.0 * 9.81  # [N]

CONTRACT_COORDINATES = ("pelvis_tilt", "pelvis_tx", "pelvis_ty", "hip_r", "hip_l", "knee_r", "knee_l")
TRANSLATIONS = ("pelvis_tx", "pelvis_ty")


def knee_torques(n: int) -> np.ndarray:
    """Prosthesis-knee torque [N·m] held over each 1 ms step: a 3 Hz swing of ±25 N·m plus a ±15 N·m
    square wave jumping every 25 ms (a discrete controller's commands)."""
    k = np.arange(n)
    return 25.0 * np.sin(2 * np.pi * 3.0 * k * H) + np.where((k // 25) % 2 == 0, 15.0, -15.0)


# --------------------------------------------------------------------------- the oracle integration


def substeps() -> tuple[int, float]:
    """Substeps per communication step and their length [s], as the FMU's doStep divides H."""
    n = max(1, math.ceil(H / INTERNAL_STEP - 1e-9))
    return n, H / n


def euler_reference(x0: np.ndarray, knee: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Semi-implicit Euler of the bare body: q̇ ← q̇ + h q̈(q, q̇, τ), q ← q + h q̇, with τ = knee torque on
    knee_r only, held over each 1 ms. Returns the states (N + 1, 2 n_q) at the communication points and
    the lowest pelvis height [m] over the substeps of each step (N,)."""
    # The FMU's equations are the parametric build, its body parameters set at run time: the reference
    # takes them as an input too, so both evaluate the same operations (no constant folding on one side).
    eq = load_walker(parametric=True)
    b = eq.body
    n_sub, h = substeps()
    x = ca.SX.sym("x", 2 * b.n_q)
    torque = ca.SX.sym("torque")
    body = ca.SX.sym("b", len(eq.parameter_names))
    tau = ca.vertcat(*[torque if a == "knee_r" else 0 for a in b.actuator_names])
    xk, lowest = x, ca.inf
    for _ in range(n_sub):
        q, qd = xk[: b.n_q], xk[b.n_q :]
        qd1 = qd + h * eq.qdd(q, qd, tau, body)
        xk = ca.vertcat(q + h * qd1, qd1)
        lowest = ca.fmin(lowest, xk[b.index("pelvis_ty")])
    run = ca.Function("comm_step", [x, torque, body], [xk, lowest]).mapaccum("run", knee.size)
    xs, low = run(x0, knee.reshape(1, -1), ca.repmat(ca.DM(eq.parameter_defaults), 1, knee.size))
    return np.vstack([x0, np.asarray(xs).T]), np.asarray(low).ravel()


def start_parameters(x0: np.ndarray, **extra: float) -> dict[str, float]:
    """FMU parameters of the bare body starting at x0 = [q; q̇] (free coordinates)."""
    b = load_walker().body
    p = {"human_control": 0.0}
    for i, name in enumerate(b.coordinate_names):
        p[f"{name}_0"] = float(x0[i])
        p[f"{name}_u_0"] = float(x0[b.n_q + i])
    return p | extra


def run_master(path: Path, params: dict[str, float], knee: np.ndarray) -> dict[str, np.ndarray]:
    """walker.fmu in an Execution at 1 ms, a Python source feeding ``knee`` to the prosthesis input;
    every output at t = 0, 1 ms, ..., N ms."""
    system = System(base_step=H)
    # Gauss-Seidel, source first: the walker's step from t_k sees knee[k].
    system.add(FunctionComponent("prosthesis", lambda t, _h, _u: (knee[round(t / H)],), inputs=(),
                                 outputs=("torque",)))
    walker = FMUComponent(path, "walker")
    system.add(walker, parameters=params)
    system.connect("prosthesis.torque -> walker.prosthesis_knee_torque")
    try:
        ex = Execution(system)
        rec = Recorder([f"walker.{o}" for o in walker.outputs], capacity=knee.size + 1)
        ex.add_observer(rec)
        ex.initialize()
        ex.run_until(knee.size * H)
        df = rec.to_dataframe()
    finally:
        system.close()
    assert len(df) == knee.size + 1 and df["time"].iloc[-1] == pytest.approx(knee.size * H)
    return {o: df[f"walker.{o}"].to_numpy() for o in walker.outputs}


def states(out: dict[str, np.ndarray]) -> np.ndarray:
    """The FMU's outputs as body states [q; q̇] (rows: samples; m, rad and per s)."""
    b = load_walker().body
    return np.column_stack([out[n] for n in b.coordinate_names] + [out[f"{n}_u"] for n in b.coordinate_names])


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def walker_fmu(fmu_dir: Path) -> Path:
    return fmu_dir / "walker.fmu"


@pytest.fixture(scope="module")
def drop() -> dict:
    """The dropped start, the torque sequence and the oracle integration of the bare body."""
    eq = load_walker()
    x0 = dropped_start(eq)
    knee = knee_torques(N)
    ref, _ = euler_reference(x0, knee)
    return {"x0": x0, "knee": knee, "ref": ref}


@pytest.fixture(scope="module")
def fmu_drop(walker_fmu: Path, drop: dict) -> dict[str, np.ndarray]:
    return run_master(walker_fmu, start_parameters(drop["x0"]), drop["knee"])


@pytest.fixture(scope="module")
def opensim_drop(drop: dict, tmp_path_factory: pytest.TempPathFactory) -> dict[str, np.ndarray]:
    """OpenSim on the same run, q at every 1 ms, columns in the order of ``all_coordinate_names``."""
    b = load_walker().body
    q0, u0 = np.zeros(len(b.all_coordinate_names)), np.zeros(len(b.all_coordinate_names))
    for name, value in b.locked:
        q0[b.all_coordinate_names.index(name)] = value
    for i, name in enumerate(b.coordinate_names):
        q0[b.all_coordinate_names.index(name)] = drop["x0"][i]
        u0[b.all_coordinate_names.index(name)] = drop["x0"][b.n_q + i]
    tau = np.zeros((N, b.n_tau))
    tau[:, b.actuator_index("knee_r")] = drop["knee"]
    tmp = tmp_path_factory.mktemp("opensim_walker")
    job, out = tmp / "job.npz", tmp / "out.npz"
    np.savez(job, model=str(WALKER_OSIM), coordinate_names=np.array(b.all_coordinate_names),
             actuator_names=np.array(b.actuator_names), q0=q0, u0=u0, tau=tau, h=H,
             stepped_accuracies=np.array([OPENSIM_ACCURACY]))
    subprocess.run([sys.executable, str(OPENSIM_SIDE), str(job), str(out)], check=True, timeout=120)
    with np.load(out) as f:
        return {"q": f["stepped_q"][0], "u": f["stepped_u"][0]}


# --------------------------------------------------------------------------- the FMU and its contract


def test_fmpy_validation_reports_nothing(walker_fmu: Path):
    assert validate_fmu(str(walker_fmu)) == []


def test_variable_contract_with_units(walker_fmu: Path):
    md = read_model_description(str(walker_fmu))
    var = {v.name: v for v in md.modelVariables}
    declared_units = {u.name for u in md.unitDefinitions}

    def check(name: str, causality: str, unit: str | None) -> None:
        assert name in var, f"{name} missing from walker.fmu"
        v = var[name]
        assert (v.causality, v.type) == (causality, "Real"), (name, v.causality, v.type)
        if unit is not None:
            assert v.unit == unit, (name, v.unit, unit)
        if v.unit is not None:
            assert v.unit in declared_units, (name, v.unit)

    check("prosthesis_knee_torque", "input", "N.m")
    assert [v.name for v in md.modelVariables if v.causality == "input"] == ["prosthesis_knee_torque"]
    for c in CONTRACT_COORDINATES:
        unit = "m" if c in TRANSLATIONS else "rad"
        check(c, "output", unit)
        check(f"{c}_u", "output", f"{unit}/s")
    for g in ("grf_r_x", "grf_r_y", "grf_l_x", "grf_l_y"):
        check(g, "output", "N")
    check("fallen", "output", None)
    # The initial state: one pair per coordinate that is a state (pelvis_tilt is locked in walker.osim,
    # so it has no initial value to set; unlocking it must add the pair).
    b = load_walker().body
    assert set(b.coordinate_names) == set(CONTRACT_COORDINATES) - {n for n, _ in b.locked}
    for c in b.coordinate_names:
        unit = "m" if c in TRANSLATIONS else "rad"
        check(f"{c}_0", "parameter", unit)
        check(f"{c}_u_0", "parameter", f"{unit}/s")
    check("human_control", "parameter", None)
    hc = var["human_control"]
    assert (float(hc.start), float(hc.min), float(hc.max)) == (1.0, 0.0, 1.0)  # on by default (§5)
    check("fallen_height", "parameter", "m")
    # Every human-controller parameter is an FMU parameter with its unit and documented range.
    for p in PARAMETERS:
        check(p.name, "parameter", p.unit)
        assert (float(var[p.name].min), float(var[p.name].max)) == (p.min, p.max), p.name


# --------------------------------------------------------------------------- the bare body


def test_bare_body_equals_semi_implicit_euler_of_the_equations(fmu_drop, drop):
    b = load_walker().body
    err = np.abs(states(fmu_drop) - drop["ref"])
    print(f"\nbare walker.fmu vs semi-implicit Euler of load_walker().qdd over {DURATION} s: max |dx| = "
          f"{err.max():.1e}")
    assert err.max() <= 1e-9
    # The locked coordinate is an output too, held at its value.
    assert np.all(fmu_drop["pelvis_tilt"] == dict(b.locked)["pelvis_tilt"])
    assert np.all(fmu_drop["pelvis_tilt_u"] == 0.0)
    # The comparison has teeth: the prosthesis torque moves the body far more than the tolerance, and it
    # acts on knee_r (the reference applies it there and nowhere else).
    unforced, _ = euler_reference(drop["x0"], np.zeros(N))
    assert np.abs(unforced[:, b.index("knee_r")] - drop["ref"][:, b.index("knee_r")]).max() > 0.05
    moved = np.abs(drop["ref"] - drop["ref"][0]).max(axis=0)
    assert moved[b.index("knee_r")] > 0.2 and moved[b.index("pelvis_ty")] > 0.05


def test_grf_outputs_equal_the_equations_at_the_same_state(fmu_drop):
    eq = load_walker()
    b = eq.body
    x = states(fmu_drop)
    mine = np.column_stack([fmu_drop[g] for g in GRF_NAMES])
    theirs = np.asarray(eq.grf(x[:, : b.n_q].T, x[:, b.n_q :].T)).T
    scale = np.abs(theirs).max()
    np.testing.assert_allclose(mine, theirs, rtol=0, atol=1e-9 * scale)
    # Not vacuous: the right foot strikes hard, with friction, and there is flight before it.
    assert fmu_drop["grf_r_y"].max() > 1.5 * BODY_WEIGHT
    assert np.abs(fmu_drop["grf_r_x"]).max() > 50.0
    assert fmu_drop["grf_r_y"][:50].max() < 1e-3  # the first 50 ms are in the air


def test_bare_body_agrees_with_opensim(fmu_drop, opensim_drop, drop):
    b = load_walker().body
    cols = [b.all_coordinate_names.index(n) for n in b.coordinate_names]
    ref = opensim_drop["q"][:, cols]
    assert np.array_equal(ref[0], states(fmu_drop)[0, : b.n_q])  # the same start
    err = np.abs(states(fmu_drop)[:, : b.n_q] - ref)
    angles = [i for i, m in enumerate(b.coordinate_motion) if m == "rotational"]
    positions = [i for i, m in enumerate(b.coordinate_motion) if m == "translational"]
    e_ang, e_pos = err[:, angles].max(), err[:, positions].max()
    print(f"\nwalker.fmu (semi-implicit Euler, {INTERNAL_STEP * 1e3:g} ms) vs OpenSim ({OPENSIM_ACCURACY:g}) "
          f"over {DURATION} s: {e_ang:.1e} rad, {e_pos:.1e} m")
    assert e_ang < ANGLE_TOL and e_pos < POSITION_TOL
    # OpenSim held the same torques, on the right knee: the body without them is far from OpenSim.
    unforced, _ = euler_reference(drop["x0"], np.zeros(N))
    assert np.abs(unforced[:, b.index("knee_r")] - ref[:, b.index("knee_r")]).max() > 10 * ANGLE_TOL
    tilt = b.all_coordinate_names.index("pelvis_tilt")
    assert np.abs(opensim_drop["q"][:, tilt]).max() < 1e-12  # locked there too


# --------------------------------------------------------------------------- fallen


@pytest.mark.parametrize("fallen_height", [1.05, 0.99])
def test_fallen_latches_when_the_pelvis_drops_below_fallen_height(walker_fmu: Path, fallen_height: float):
    """A ballistic hop: the pelvis starts at 1.0 m moving up at 2 m/s, peaks near 1.2 m, lands at 0.44 s.
    With 1.05 m it starts below the bound, rises above it (fallen must stay 1), and comes back; with 0.99 m
    it is above until the descent. ``fallen`` must be 1 from the first step that took the pelvis below
    the bound (substeps included) and stay 1."""
    eq = load_walker()
    b = eq.body
    x0 = np.concatenate([np.array(b.default_values), np.zeros(b.n_q)])
    x0[b.index("pelvis_ty")], x0[b.n_q + b.index("pelvis_ty")] = 1.0, 2.0
    n = 600
    knee = np.zeros(n)
    out = run_master(walker_fmu, start_parameters(x0, fallen_height=fallen_height), knee)
    ref, lowest = euler_reference(x0, knee)
    np.testing.assert_allclose(states(out), ref, rtol=0, atol=1e-9)
    expected = np.maximum.accumulate(lowest < fallen_height).astype(float)
    fallen = out["fallen"]
    assert set(np.unique(fallen)) <= {0.0, 1.0}
    np.testing.assert_array_equal(fallen[1:], expected)
    pelvis = out["pelvis_ty"]
    first = int(np.argmax(fallen == 1.0))
    assert fallen[-1] == 1.0 and pelvis[first] < fallen_height and np.all(pelvis[1:first] >= fallen_height)
    if fallen_height > 1.0:
        assert first == 1 and np.any(pelvis[first:] > fallen_height + 0.1)  # held while far above the bound
    else:
        assert first > 300  # up and most of the way down first


# --------------------------------------------------------------------------- refused values


def _controller_bounds() -> list[tuple[str, float, float]]:
    """(name, min, max) of the first and last human-controller parameter (whatever their defaults)."""
    return [(p.name, p.min, p.max) for p in (PARAMETERS[0], PARAMETERS[-1])]


@pytest.mark.parametrize(
    "name, value",
    [("human_control", 2.0), ("human_control", -0.5)]
    + [(n, hi + 1.0 + abs(hi)) for n, _, hi in _controller_bounds()]
    + [(n, lo - 1.0 - abs(lo)) for n, lo, _ in _controller_bounds()],
)
def test_parameter_outside_its_range_is_refused_naming_it(walker_fmu: Path, name: str, value: float):
    md = read_model_description(str(walker_fmu))
    v = {x.name: x for x in md.modelVariables}[name]
    lo, hi = float(v.min), float(v.max)
    assert not lo <= value <= hi
    w = FMUComponent(walker_fmu, "walker")
    try:
        with pytest.raises(ComponentError) as err:
            w.setup(0.0, {name: value})
        msg = str(err.value)
        assert f"'{name}'" in msg and "outside the allowed range" in msg, msg
        # The bound itself is allowed, so it is the value that was refused, not the parameter.
        w2 = FMUComponent(walker_fmu, "walker2")
        try:
            w2.setup(0.0, {name: hi if value > hi else lo})
        finally:
            w2.close()
    finally:
        w.close()


def test_nan_and_out_of_range_inputs_are_refused_naming_the_input(walker_fmu: Path):
    w = FMUComponent(walker_fmu, "walker")
    try:
        for bad, why in ((math.nan, "not finite"), (math.inf, "not finite"), (1e4, "outside the allowed range")):
            w.setup(0.0, {"human_control": 0.0})  # a reset: the instance steps again
            w.set_inputs(np.array([10.0]))
            w.step(0.0, H)
            with pytest.raises(ComponentError) as err:
                w.set_inputs(np.array([bad]))
            msg = str(err.value)
            assert "'prosthesis_knee_torque'" in msg and why in msg, msg
            # After the fmi2Error the FMU refuses to step (the standard: only reset or free may follow).
            with pytest.raises(ComponentError, match="refused"):
                w.step(H, H)
    finally:
        w.close()
    # Through the master: the run stops with the FMU's reason.
    system = System(base_step=H)
    system.add(FunctionComponent("prosthesis", lambda t, _h, _u: (math.nan if t >= 0.005 else 0.0,), inputs=(),
                                 outputs=("torque",)))
    system.add(FMUComponent(walker_fmu, "walker"), parameters={"human_control": 0.0})
    system.connect("prosthesis.torque -> walker.prosthesis_knee_torque")
    try:
        ex = Execution(system)
        ex.initialize()
        with pytest.raises(ComponentError, match="prosthesis_knee_torque.*not finite"):
            ex.run_until(0.02)
        assert ex.step_count == 5
    finally:
        system.close()
