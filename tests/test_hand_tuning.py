"""The hand-tuning rules: signs and units of each knob, one phase per visit, nothing inside tolerance,
and a knob at its bound passed over."""

from __future__ import annotations

import numpy as np
import pytest

from kneecosim.tuner.hand_tuning import HandTuningConfig, HandTuningRule, hand_tuning_action
from kneecosim.tuner.impedance import DEFAULT_BOUNDS, ImpedanceTable, nominal_impedance
from kneecosim.tuner.tuning import TuningConfig

CFG = TuningConfig()
K, B, TH = 0, 1, 2


def _x(phase: int, dp: float = 0.0, dd: float = 0.0) -> np.ndarray:
    x = np.zeros((4, 2))
    x[phase] = (dp, dd)
    return x


@pytest.mark.parametrize("phase", range(4))
def test_a_too_flexed_peak_lowers_theta_e_by_half_the_error_in_degrees(phase):
    u = hand_tuning_action(_x(phase, dp=4.0), CFG)
    assert u[phase, TH] == pytest.approx(-2.0)  # deg of θe per deg of peak error: g_peak = 0.5
    assert np.count_nonzero(u) == 1
    assert hand_tuning_action(_x(phase, dp=-4.0), CFG)[phase, TH] == pytest.approx(2.0)


def test_duration_knobs_have_the_physical_signs():
    # STF ends at the flexion peak: too long -> smaller θe. STE ends at the extension peak: too long -> larger θe.
    assert hand_tuning_action(_x(0, dd=3.0), CFG)[0, TH] == pytest.approx(-3.0)
    assert hand_tuning_action(_x(1, dd=3.0), CFG)[1, TH] == pytest.approx(3.0)
    # Swing: too long -> stiffer, 5 % of the nominal K per % of error (N·m/rad).
    k_nominal = nominal_impedance().values[:, K]
    for p in (2, 3):
        u = hand_tuning_action(_x(p, dd=3.0), CFG)
        assert u[p, K] == pytest.approx(0.05 * 3.0 * k_nominal[p])
        assert u[p, TH] == 0.0 and u[p, B] == 0.0


def test_one_phase_per_visit_the_worst_normalised_error_and_nothing_within_tolerance():
    x = np.array([[2.0, 0.0], [0.0, 4.0], [1.0, 1.0], [0.0, 0.0]])  # STF 1.33 tol, STE 2.0 tol
    u = hand_tuning_action(x, CFG)
    assert np.flatnonzero(np.any(u != 0, axis=1)).tolist() == [1]
    assert np.all(hand_tuning_action(np.full((4, 2), 1.0), CFG) == 0.0)
    two = hand_tuning_action(x, CFG, HandTuningConfig(phases_per_visit=2))
    assert np.flatnonzero(np.any(two != 0, axis=1)).tolist() == [0, 1]


def test_a_knob_at_its_bound_is_passed_over_for_the_next_worst_error():
    values = nominal_impedance().values.copy()
    values[1, TH] = DEFAULT_BOUNDS.upper[1, TH]  # STE θe at its upper bound
    x = np.array([[2.0, 0.0], [0.0, 4.0], [0.0, 0.0], [0.0, 0.0]])  # STE too long wants a larger θe
    u = HandTuningRule(CFG).decide(0, x, ImpedanceTable(values), None)
    assert u[1].tolist() == [0.0, 0.0, 0.0]
    assert u[0, TH] == pytest.approx(-1.0)


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match="finite \\(4, 2\\)"):
        hand_tuning_action(np.zeros((4, 3)), CFG)
    with pytest.raises(ValueError, match="g_peak = -1"):
        HandTuningConfig(g_peak=-1)
