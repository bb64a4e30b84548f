"""The online tuning loop's logic on a surrogate plant whose features are linear in the impedance.

The full co-simulation trial is tested with the walker; here the plant is known exactly, so the
loop's bookkeeping (targets, errors, actions, bounds, convergence, failure) can be checked against
closed-form expectations.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from kneecosim.models.phases import PHASES
from kneecosim.tuner.features import CycleFeatures
from kneecosim.tuner.impedance import DEFAULT_BOUNDS, ImpedanceTable, nominal_impedance
from kneecosim.tuner.rules import PolicyIterationRule
from kneecosim.tuner.tuning import OnlineTuner, Policy, TuningConfig

CYCLE = 1.1
TARGET_PEAK = np.array([15.0, 4.0, 60.0, 2.0])
TARGET_DUR = np.array([0.15, 0.45, 0.2, 0.3])
# Sensitivities per phase: rows (ΔP deg, ΔD % of the cycle), columns (ΔK, ΔB, Δθe deg).
J = np.array([
    [[-0.06, -1.5, 1.8], [0.004, 0.5, 0.0]],
    [[-0.03, -0.9, 2.1], [-0.002, 1.0, 0.05]],
    [[-0.3, -9.0, 1.2], [-0.02, 2.0, 0.02]],
    [[-0.15, -3.0, 1.5], [0.01, -1.5, 0.03]],
])


class LinearPlant:
    """Features = target + J·(I − I*) with I* the nominal table, θe in degrees."""

    def __init__(self, noise_deg: float = 0.0, seed: int = 0) -> None:
        self.ref = nominal_impedance().values
        self.rng = np.random.default_rng(seed)
        self.noise = noise_deg

    def features(self, table: ImpedanceTable) -> tuple[CycleFeatures, CycleFeatures]:
        d = table.values - self.ref
        d[:, 2] = np.degrees(d[:, 2])
        dx = np.einsum("pij,pj->pi", J, d)
        peak = TARGET_PEAK + dx[:, 0] + self.rng.normal(0, self.noise, 4)
        dur = TARGET_DUR + dx[:, 1] / 100 * CYCLE
        pros = CycleFeatures(0.0, float(dur.sum()), tuple(peak), tuple(dur))
        intact = CycleFeatures(0.0, CYCLE, tuple(TARGET_PEAK), tuple(TARGET_DUR))
        return pros, intact


def _gauss_newton_policy(alpha: float = 0.5) -> Policy:
    return Policy(np.array([-alpha * np.linalg.pinv(J[p]) for p in range(4)]))


def _perturbed(seed: int) -> ImpedanceTable:
    rng = np.random.default_rng(seed)
    return ImpedanceTable(nominal_impedance().values * rng.uniform(0.8, 1.2, (4, 3)))


def pi_tuner(initial: ImpedanceTable, policy: Policy, config: TuningConfig | None = None,
             rng: np.random.Generator | None = None) -> OnlineTuner:
    """An online tuner around the paper's policy iteration from ``policy`` (the rule and the tuner share ``rng``,
    default ``default_rng(0)``, as :func:`kneecosim.trial.run_trial`'s do)."""
    cfg, rng = config or TuningConfig(), rng or np.random.default_rng(0)
    return OnlineTuner(initial, PolicyIterationRule(policy, cfg, rng), cfg, rng=rng)


def _run(tuner: OnlineTuner, plant: LinearPlant, limit: int = 200) -> OnlineTuner:
    table = tuner.impedance
    for _ in range(limit):
        if tuner.status.state != "running":
            break
        table = tuner.update(*plant.features(table))
    return tuner


@pytest.mark.parametrize("seed", range(5))
def test_converges_on_a_linear_plant_from_perturbed_impedances(seed):
    plant = LinearPlant()
    initial = _perturbed(seed)
    x0 = plant.features(initial)[0]
    assert np.max(np.abs(np.array(x0.peak_deg) - TARGET_PEAK)) > 1.5  # starts out of tolerance
    tuner = _run(pi_tuner(initial, _gauss_newton_policy(), TuningConfig(learn=False)), plant)
    assert tuner.status.state == "converged", tuner.status.reason
    # Errors halve per update (alpha = 0.5): within tolerance after at most a few, so 8 of 10 are
    # within as soon as the window is full, or one or two updates later.
    assert 10 <= tuner.status.updates_to_converge <= 12
    last = tuner.records[-4:]
    assert all(abs(r.error_peak_deg) <= 1.5 and abs(r.error_duration_pct) <= 2.0 for r in last)


def test_records_follow_the_impedance_arithmetic():
    plant = LinearPlant()
    tuner = pi_tuner(_perturbed(3), _gauss_newton_policy(), TuningConfig(learn=False))
    before = tuner.impedance.values.copy()
    after = tuner.update(*plant.features(tuner.impedance)).values
    rows = tuner.records
    assert [r.phase for r in rows] == list(PHASES)
    for i, r in enumerate(rows):
        assert r.K == pytest.approx(before[i, 0]) and r.theta_e == pytest.approx(math.degrees(before[i, 2]))
        assert after[i, 0] == pytest.approx(r.K + r.dK)
        assert after[i, 1] == pytest.approx(r.B + r.dB)
        assert math.degrees(after[i, 2]) == pytest.approx(r.theta_e + r.dtheta_e)
        assert r.error_peak_deg == pytest.approx(r.peak_prosthesis_deg - r.peak_target_deg)
        x = np.array([r.error_peak_deg, r.error_duration_pct])
        u = np.array([r.dK, r.dB, r.dtheta_e])
        assert r.cost == pytest.approx(x @ x + u @ np.diag(TuningConfig().Ru) @ u)


def test_actions_never_leave_the_bounds():
    plant = LinearPlant()
    # A wildly aggressive policy: every proposal overshoots far past the bounds.
    tuner = pi_tuner(_perturbed(1), _gauss_newton_policy(alpha=500.0), TuningConfig(learn=False))
    for _ in range(15):
        if tuner.status.state != "running":
            break
        table = tuner.update(*plant.features(tuner.impedance))
        assert table.violations(DEFAULT_BOUNDS) == []


def test_diverging_policy_fails_with_a_reason():
    plant = LinearPlant()
    tuner = _run(pi_tuner(_perturbed(2), _gauss_newton_policy(alpha=-0.8), TuningConfig(learn=False)), plant)
    assert tuner.status.state == "failed"
    assert "safety bounds" in tuner.status.reason or "not converged" in tuner.status.reason
    with pytest.raises(RuntimeError, match="has ended"):
        tuner.update(*plant.features(tuner.impedance))


def test_online_learning_keeps_converging_with_noise():
    plant = LinearPlant(noise_deg=0.3, seed=4)
    # The surrogate's stance peaks are ten times more sensitive to K than the walker's, so its
    # exploration is scaled down to keep the excitation below the tolerance.
    cfg = TuningConfig(learn=True, max_updates=80, exploration=(0.002, 0.01, 0.1))
    tuner = _run(pi_tuner(_perturbed(4), _gauss_newton_policy(), cfg, rng=np.random.default_rng(4)), plant)
    assert tuner.status.state == "converged", tuner.status.reason
    assert tuner.status.updates_to_converge <= 30


def test_policy_file_round_trip_and_errors(tmp_path):
    pol = _gauss_newton_policy()
    path = tmp_path / "policy.json"
    pol.save(path)
    np.testing.assert_array_equal(Policy.load(path).gains, pol.gains)
    path.write_text('{"format": "something-else"}')
    with pytest.raises(ValueError, match="not a kneecosim policy"):
        Policy.load(path)
    with pytest.raises(FileNotFoundError):
        Policy.load(tmp_path / "nope.json")
    with pytest.raises(ValueError, match=r"\(4, 3, 2\)"):
        Policy(np.zeros((4, 2, 2)))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"tol_peak_deg": 0.0}, "tol_peak_deg"), ({"required": 11}, "required"), ({"gamma": 1.5}, "gamma"),
     ({"Ru": (1.0, 0.0, 1.0)}, "positive definite"), ({"max_updates": 3}, "max_updates"),
     ({"target_window": 0}, "target_window"), ({"target_window": 2.5}, "target_window"),
     ({"target_peak_threshold_deg": -1.0}, "target_peak_threshold_deg"),
     ({"target_peak_threshold_deg": math.nan}, "target_peak_threshold_deg")],
)
def test_bad_config_is_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TuningConfig(**kwargs)


def test_target_filter_settings_reach_the_tuner_and_a_batch_file():
    import tomllib

    from kneecosim.batch_config import BatchConfig

    tuner = pi_tuner(nominal_impedance(), Policy(np.zeros((4, 3, 2))),
                     TuningConfig(target_window=5, target_peak_threshold_deg=0.5))
    assert tuner.targets.window == 5 and tuner.targets.peak_threshold_deg == 0.5
    default = pi_tuner(nominal_impedance(), Policy(np.zeros((4, 3, 2)))).targets
    assert default.window == 10 and default.peak_threshold_deg == 1.5  # the paper's
    data = tomllib.loads("[tuning]\ntarget_window = 5\ntarget_peak_threshold_deg = 2\n")
    tuning = BatchConfig.from_mapping(data).tuning
    assert tuning.target_window == 5 and tuning.target_peak_threshold_deg == 2
    with pytest.raises(ValueError, match="target_window"):
        BatchConfig.from_mapping({"tuning": {"target_window": "5"}})


def test_sensitivity_estimate_recovers_the_plant_and_its_policy_converges():
    from kneecosim.training import estimate_sensitivity, gauss_newton_policy

    plant = LinearPlant()

    def measure(table: ImpedanceTable) -> np.ndarray:
        pros, _ = plant.features(table)
        return np.column_stack([pros.peak_deg, 100 * np.asarray(pros.phase_duration_s) / CYCLE])

    J_est = estimate_sensitivity(measure)
    # The duration rows are measured in % of the nominal cycle; the plant's are defined the same way.
    np.testing.assert_allclose(J_est, J, rtol=1e-6, atol=1e-9)
    tuner = _run(pi_tuner(_perturbed(7), gauss_newton_policy(J_est), TuningConfig(learn=False)), plant)
    assert tuner.status.state == "converged"
    with pytest.raises(ValueError, match="alpha"):
        gauss_newton_policy(J_est, alpha=0.0)
