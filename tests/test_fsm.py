"""The prosthesis FSM-IC on synthetic sensor signals (the walk-level checks live with the walker)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kneecosim.models.gait_reference import knee_trajectory
from kneecosim.models.phases import STE, STF, SWE, SWF
from kneecosim.tuner.fsm import FSMThresholds, ProsthesisController
from kneecosim.tuner.impedance import DEFAULT_BOUNDS, ImpedanceTable, nominal_impedance


def _synthetic_gait(cycles: int = 5, dt: float = 0.01, period: float = 1.1):
    t = np.arange(0.0, cycles * period, dt)
    traj = knee_trajectory(t, cycle_duration=period)
    phase = np.mod(t / period, 1.0)
    # Stance for the first 60 % of the cycle: the foot carries ~body weight, then nothing.
    load = np.where(phase < 0.6, 700.0, 0.0)
    return t, traj.angle, traj.velocity, load


def _run(ctrl: ProsthesisController, t, angle, vel, load, dt=0.01):
    ctrl.setup(0.0, {})
    phases, torques = [], []
    for ti, a, w, f in zip(t, angle, vel, load, strict=True):
        ctrl.set_inputs(np.array([a, w, f]))
        ctrl.step(ti, dt)
        y = ctrl.get_outputs()
        torques.append(y[0])
        phases.append(int(y[1]))
    return np.array(phases), np.array(torques)


def test_phase_sequence_is_always_the_papers_order():
    ctrl = ProsthesisController()
    phases, _ = _run(ctrl, *_synthetic_gait(cycles=6))
    changes = phases[np.flatnonzero(np.diff(phases)) + 1]
    prev = phases[0]
    for nxt in changes:
        assert nxt == (prev + 1) % 4, f"illegal transition {prev} -> {nxt}"
        prev = nxt
    # Every cycle after the first heel strike visits all four phases: 5 heel strikes in 6 cycles.
    assert np.count_nonzero(changes == STF) >= 5


def test_heel_strikes_output_counts_the_swe_to_stf_transitions_since_setup():
    ctrl = ProsthesisController()
    gait = _synthetic_gait(cycles=6)
    for _ in range(2):  # a second set-up starts the count again
        ctrl.setup(0.0, {})
        assert ctrl.get_outputs()[2] == 0
        counts, last = [], SWE  # the initial phase
        expected = 0
        for ti, a, w, f in zip(*gait, strict=True):
            ctrl.set_inputs(np.array([a, w, f]))
            ctrl.step(ti, 0.01)
            y = ctrl.get_outputs()
            expected += last == SWE and y[1] == STF
            last = int(y[1])
            counts.append(y[2])
        assert counts == sorted(counts) and counts[-1] == expected >= 5 and ctrl.heel_strikes == expected


def test_phases_match_the_gait_events():
    t, angle, vel, load = _synthetic_gait(cycles=4)
    phases, _ = _run(ProsthesisController(), t, angle, vel, load)
    cycle_phase = np.mod(t / 1.1, 1.0)
    # After settling: heel strike (phase 0 entry) within one tick of the load rising.
    # The first strike only ends the initial SWE, whatever the load: skip it.
    strikes = t[1:][(phases[1:] == STF) & (phases[:-1] == SWE)][1:]
    assert len(strikes) >= 3
    assert np.all(np.abs(np.mod(strikes / 1.1 + 0.5, 1.0) - 0.5) < 0.02)
    # Swing flexion starts when the load drops (60 % of the cycle).
    swings = t[1:][(phases[1:] == SWF) & (phases[:-1] == STE)]
    assert np.allclose(np.mod(swings / 1.1, 1.0), 0.6, atol=0.02)
    # STF ends near the stance flexion peak (15 % of the cycle), SWF near the swing peak (~73 %).
    ste = t[1:][(phases[1:] == STE) & (phases[:-1] == STF)]
    swe = t[1:][(phases[1:] == SWE) & (phases[:-1] == SWF)]
    assert np.allclose(np.mod(ste / 1.1, 1.0), 0.15, atol=0.04)
    assert np.allclose(np.mod(swe / 1.1, 1.0), 0.735, atol=0.04)
    assert cycle_phase.size == phases.size


def test_torque_is_the_impedance_law_of_the_current_phase():
    table = ImpedanceTable(np.array([[500.0, 5.0, 0.1], [300.0, 4.0, 0.05], [30.0, 1.0, 1.1], [40.0, 3.0, 0.0]]))
    ctrl = ProsthesisController(impedance=table, compensation=False)
    t, angle, vel, load = _synthetic_gait(cycles=3)
    phases, torques = _run(ctrl, t, angle, vel, load)
    k, b, th = table.values[phases].T
    expected = -(k * (angle - th) + b * vel)
    np.testing.assert_allclose(torques, expected, rtol=0, atol=1e-12)


def test_out_of_bounds_impedance_is_clipped_and_never_applied(caplog):
    bad = nominal_impedance().values.copy()
    bad[SWF, 0] = 1e6  # stiffness far above the bound
    bad[STE, 2] = math.radians(-40.0)  # hyperextension equilibrium below the bound
    ctrl = ProsthesisController()
    with caplog.at_level("WARNING"):
        applied = ctrl.set_impedance(ImpedanceTable(bad))
    assert "K of SWF" in caplog.text and "theta_e of STE" in caplog.text
    assert applied.violations(DEFAULT_BOUNDS) == []
    assert ctrl.impedance.values[SWF, 0] == DEFAULT_BOUNDS.upper[SWF, 0]
    assert ctrl.impedance.values[STE, 2] == DEFAULT_BOUNDS.lower[STE, 2]


def test_impedance_file_round_trip_and_errors(tmp_path):
    table = nominal_impedance()
    path = tmp_path / "imp.json"
    table.save(path)
    np.testing.assert_allclose(ImpedanceTable.load(path).values, table.values, rtol=1e-15)
    path.write_text('{"STF": {"K": 1, "B": 2, "theta_e_deg": 3}}')
    with pytest.raises(ValueError, match="expected the phases"):
        ImpedanceTable.load(path)
    path.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        ImpedanceTable.load(path)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        ImpedanceTable.load(tmp_path / "missing.json")
    with pytest.raises(ValueError, match=r"shape \(4, 3\)"):
        ImpedanceTable(np.zeros((3, 3)))


def test_bad_thresholds_and_phase_are_refused():
    with pytest.raises(ValueError, match="load_swing"):
        FSMThresholds(grf_on=20.0, load_swing=30.0)
    with pytest.raises(ValueError, match="t_min_phase"):
        FSMThresholds(t_min_phase=-1.0)
    with pytest.raises(ValueError, match="initial_phase"):
        ProsthesisController(initial_phase=7)
    with pytest.raises(ValueError, match="takes no parameters"):
        ProsthesisController().setup(0.0, {"K": 1.0})
    assert {STF, STE, SWF, SWE} == {0, 1, 2, 3}


def test_refine_phase_dates_each_transition_when_its_condition_first_held():
    from kneecosim.tuner.fsm import refine_phase

    th = FSMThresholds()
    n = 60
    # 1 kHz samples; the 100 Hz FSM saw each event only at the next tick (index multiple of 10).
    load = np.full(n, 700.0)
    vel = np.zeros(n)
    phase = np.full(n, STF)
    vel[13:] = -1.0  # extension starts at sample 13 -> STE recorded from tick 20
    phase[20:] = STE
    load[34:] = 0.0  # unloading at sample 34 -> SWF recorded from tick 40
    phase[40:] = SWF
    refined = refine_phase(phase, vel, load, th, ticks=10)
    assert np.flatnonzero(refined == STE)[0] == 13
    assert np.flatnonzero(refined == SWF)[0] == 34
    # A condition that held for longer than one tick before the switch is capped at one tick back.
    phase2 = phase.copy()
    phase2[20:] = STE
    vel2 = np.full(n, -1.0)
    assert np.flatnonzero(refine_phase(phase2, vel2, load, th, ticks=10) == STE)[0] == 10
    # The order of phases is untouched: only the transition instants move.
    seq = refined[np.flatnonzero(np.diff(refined)) + 1]
    assert seq.tolist() == [STE, SWF]


def test_actuator_compensation_makes_the_knee_receive_the_commanded_torque(actuator_fmu):
    """The actuator FMU driven over the normative gait at 100 Hz: with the feed-forward of its reflected
    inertia and friction, the delivered torque follows the reference far better than without."""
    from kneecosim.cosim.fmu_component import FMUComponent
    from kneecosim.tuner.fsm import ActuatorCompensation

    act = FMUComponent(actuator_fmu, "actuator")
    rms = {}
    try:
        for comp in (None, ActuatorCompensation()):
            act.setup(0.0, {})
            t, h, cmd, err = 0.0, 1e-3, 0.0, []
            for k in range(3300):
                tr = knee_trajectory(np.array([t + h]), 1.1, 72.0)
                if k % 10 == 0:
                    extra = comp.torque(tr.angle[0], tr.velocity[0], 0.01) if comp is not None else 0.0
                    cmd = tr.torque[0] + extra
                act.set_inputs(np.array([cmd, tr.angle[0], tr.velocity[0]]))
                act.step(t, h)
                t += h
                if t > 1.1:
                    err.append(act.get_outputs()[0] - tr.torque[0])
            rms[comp is not None] = float(np.sqrt(np.mean(np.square(err))))
    finally:
        act.close()
    assert rms[True] < 0.5 * rms[False], rms
    with pytest.raises(ValueError, match="filter_gain"):
        ActuatorCompensation(filter_gain=0.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_refine_phase_is_the_whole_array_refinement_bit_for_bit(seed: int) -> None:
    """Each change's condition evaluated on its last ``ticks`` samples only is the first implementation's
    whole-array refinement exactly, also for changes closer together than a tick and runs of any length."""
    from feature_oracles import array_refine_phase

    from kneecosim.tuner.fsm import refine_phase

    rng = np.random.default_rng(seed)
    n = 5000
    phase = np.repeat(np.cumsum(rng.random(n // 5) < 0.3) % 4, 5)[:n]  # the FSM's order, runs of 5 to 100s
    if seed == 2:
        phase = rng.integers(0, 4, n)  # any order, changes at every sample
    vel = rng.normal(0.0, 0.3, n)
    load = rng.uniform(0.0, 120.0, n)
    th = FSMThresholds()
    for ticks in (0, 1, 10, 25):
        expected = array_refine_phase(phase, vel, load, th, ticks)
        got = refine_phase(phase, vel, load, th, ticks)
        np.testing.assert_array_equal(got, expected)
        assert ticks == 0 or not np.array_equal(got, phase)  # something moved
