"""The walker walks: the full co-simulation (walker FMU, actuator FMU, prosthesis FSM-IC at 100 Hz).

These are the acceptance checks of the walker (issue 3): 100 gait cycles from the nominal start,
a steady speed, the four knee features in every cycle within human ranges, realistic heel-strike
loads, and robustness to a badly tuned prosthesis (±20 % on each impedance, 30 seeds).
"""

from __future__ import annotations

import numpy as np
import pytest

from kneecosim.models.phases import PHASES, STE, STF, SWE, SWF
from kneecosim.trial import perturbed_impedance
from kneecosim.walk import walk


@pytest.fixture(scope="module")
def nominal_walk(fmu_dir):
    return walk(fmu_dir, cycles=100)


def test_walks_100_cycles_at_a_steady_speed(nominal_walk):
    gait = nominal_walk.gait
    assert nominal_walk.fallen_at is None
    assert len(gait) >= 100
    speed = gait["speed_mps"].to_numpy()[5:]
    assert 0.6 <= speed.mean() <= 1.3
    # Steady: no drift between the first and the last 20 cycles, little cycle-to-cycle spread.
    assert abs(speed[:20].mean() - speed[-20:].mean()) < 0.05
    assert speed.std() < 0.05


def test_both_knees_show_the_four_features_in_human_ranges(nominal_walk):
    gait = nominal_walk.gait.iloc[2:]
    for side in ("prosthesis", "intact"):
        peaks = gait[[f"{side}_peak_{ph}_deg" for ph in PHASES]].to_numpy()
        assert np.all(np.isfinite(peaks)), f"{side}: a cycle lacks a feature"
        stf, ste, swf, swe = peaks.T
        assert np.all((stf >= 5) & (stf <= 25)), f"{side} stance flexion {stf.min():.1f}..{stf.max():.1f} deg"
        assert np.all((swf >= 40) & (swf <= 70)), f"{side} swing flexion {swf.min():.1f}..{swf.max():.1f} deg"
        # Two peaks and two troughs: each trough below the peaks around it.
        assert np.all(ste < stf) and np.all(ste < swf) and np.all(swe < swf)


def test_heel_strike_loads_are_realistic(nominal_walk):
    assert nominal_walk.gait["peak_grf_bw"].max() < 2.5


def test_prosthesis_phase_sequence_is_always_the_papers(nominal_walk):
    phase = nominal_walk.timeseries["controller.phase"].to_numpy().astype(int)
    changes = np.flatnonzero(np.diff(phase)) + 1
    for a, b in zip(phase[changes - 1], phase[changes], strict=True):
        assert b == (a + 1) % 4, f"illegal transition {a} -> {b}"
    assert {STF, STE, SWF, SWE} <= set(phase.tolist())


@pytest.mark.parametrize("seeds, must_walk", [
    pytest.param(range(3), 3, id="3-seeds"),
    pytest.param(range(30), 29, marks=pytest.mark.acceptance, id="30-seeds"),
])
def test_robust_to_a_badly_tuned_prosthesis(fmu_dir, seeds: range, must_walk: int):
    survived = []
    for seed in seeds:
        result = walk(fmu_dir, cycles=50, impedance=perturbed_impedance(seed, 0.2))
        survived.append(result.fallen_at is None and len(result.gait) >= 50)
    assert sum(survived) >= must_walk, (
        f"only {sum(survived)} of {len(seeds)} perturbed prostheses walked 50 cycles")


def test_gait_search_walk_is_the_standard_systems_and_scores_its_knee_cycles(fmu_dir):
    """kneecosim.tools.gait_search walks the prosthesis system on the master with its FMU instances reused over
    a search's walks: with the actuator it records the standard system's walk sample for sample (the
    controller started in the phase the walker's start gives), intact FSM observer included, it ends on the
    heel strike that completes its cycles (the sample the controller saw there is its last), and its metrics
    are the features of kneecosim.trial.knee_cycles, the tuner's and kneecosim walk's segmentation."""
    from kneecosim.cosim.master import Execution
    from kneecosim.cosim.recorder import Recorder
    from kneecosim.prosthesis_system import build_prosthesis_system
    from kneecosim.tools.gait_search import GaitRunner, metrics
    from kneecosim.trial import SIGNALS, knee_cycles
    from kneecosim.tuner.fsm import FSMThresholds, ProsthesisController

    table = perturbed_impedance(4)
    runner = GaitRunner(fmu_dir, actuator=True, build=False)
    try:
        trial = runner.run(impedance=table, cycles=8)
        phase0 = int(runner.defaults["human_phase_r_0"])
    finally:
        runner.close()
    assert not trial.fallen and trial.cycles == 8 and len(trial.strike_outputs) == 9
    assert trial.strike_outputs[-1][runner.out["knee_r"]] == trial.signals["knee_r"][-1]
    assert trial.signals["prosthesis_phase"][-1] != 0  # the strike's tick steps the controller after this sample

    system = build_prosthesis_system(fmu_dir, ProsthesisController("controller", impedance=table,
                                                                   initial_phase=phase0))
    rec = Recorder(SIGNALS)
    with system:
        ex = Execution(system)
        ex.add_observer(rec)
        ex.initialize()
        ex.run_until(trial.time[-1])
    assert len(rec) == len(trial.time)
    np.testing.assert_array_equal(rec.time, trial.time)
    lean_names = {"controller.phase": "prosthesis_phase", "intact_phase.phase": "intact_phase"}
    for s in (s for s in SIGNALS if not s.startswith("walker.foot_")):  # the search scores no gait symmetry
        np.testing.assert_array_equal(trial.signals[lean_names.get(s, s.removeprefix("walker."))], rec.column(s),
                                      err_msg=s)

    pros, intact = knee_cycles({s: rec.column(s) for s in SIGNALS} | {"time": rec.time}, FSMThresholds())
    m = metrics(trial, skip=3)
    assert m.peaks_r == [list(c.peak_deg) for c in pros[3:]] and len(m.peaks_r) >= 4
    assert m.peaks_l == [list(c.peak_deg) for c in intact[3:]] and len(m.peaks_l) >= 4
    assert m.features_ok
