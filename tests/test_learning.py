"""The learning around the policy-iteration machinery: the reference, the online rule on a plant with a
known optimum, the recorded learning, the training session's curve, and the settings' validation."""

from __future__ import annotations

import json
from pathlib import Path

import control
import numpy as np
import pandas as pd
import pytest
from test_tuning import J as PLANT_J
from test_tuning import LinearPlant, _perturbed, _run, pi_tuner

from kneecosim.models.phases import PHASES
from kneecosim.tuner.reference import improvement_step, optimal_gains, relative_distance
from kneecosim.tuner.tuning import GAIN_COLUMNS, Policy, TuningConfig


def test_optimal_gains_are_dlqr_and_policy_iteration_on_the_model_reaches_them():
    rng = np.random.default_rng(3)
    J = rng.normal(0, 1, (4, 2, 3)) * np.array([0.02, 0.5, 1.0])
    cfg = TuningConfig()
    G_star = optimal_gains(J, cfg.Rx, cfg.Ru, cfg.gamma)
    for p in range(4):
        K, _, _ = control.dlqr(np.sqrt(cfg.gamma) * np.eye(2), np.sqrt(cfg.gamma) * J[p], np.diag(cfg.Rx),
                               np.diag(cfg.Ru))
        np.testing.assert_allclose(G_star[p], -np.asarray(K), rtol=1e-10, atol=1e-12)
    G, distances = np.zeros((4, 3, 2)), []
    for _ in range(6):
        distances.append(relative_distance(G, G_star))
        G = improvement_step(J, G, cfg.Rx, cfg.Ru, cfg.gamma)
    assert np.all(np.diff(np.array(distances), axis=0) <= 1e-12)  # Hewer's iteration: monotone here
    np.testing.assert_allclose(G, G_star, rtol=1e-8, atol=1e-10)
    with pytest.raises(ValueError, match="does not stabilise"):
        improvement_step(J, -G_star * 50, cfg.Rx, cfg.Ru, cfg.gamma)


def test_the_online_rule_learns_from_zero_gains_towards_the_plants_optimum():
    """On the linear surrogate plant (known J, no noise) policy iteration from zero gains converges, and
    its gains end near the plant's discounted-LQR optimum: the learning, not a transferred policy."""
    cfg = TuningConfig(max_updates=120)
    G_star = optimal_gains(PLANT_J, cfg.Rx, cfg.Ru, cfg.gamma)
    tuner = _run(pi_tuner(_perturbed(5), Policy.zero(), cfg, rng=np.random.default_rng(5)), LinearPlant())
    assert tuner.status.state == "converged", tuner.status.reason
    rows = pd.DataFrame([r.__dict__ for r in tuner.records])
    assert rows["improved"].any()
    first = rows.groupby("phase").head(1).set_index("phase").loc[list(PHASES)]
    last = rows.groupby("phase").tail(1).set_index("phase").loc[list(PHASES)]
    d0 = relative_distance(first[list(GAIN_COLUMNS)].to_numpy().reshape(4, 3, 2), G_star)
    d1 = relative_distance(last[list(GAIN_COLUMNS)].to_numpy().reshape(4, 3, 2), G_star)
    np.testing.assert_allclose(d0, 1.0)
    improved = rows.groupby("phase")["improved"].any()
    for i, ph in enumerate(PHASES):
        if improved[ph]:  # a phase that never left tolerance had nothing to learn from
            assert d1[i] < 0.35, (ph, d1)
    assert improved.sum() >= 2


def test_frozen_rule_records_its_gain_and_never_improves():
    pol = Policy(np.full((4, 3, 2), 0.01))
    tuner = _run(pi_tuner(_perturbed(1), pol, TuningConfig(learn=False)), LinearPlant(), limit=5)
    rows = pd.DataFrame([r.__dict__ for r in tuner.records])
    assert not rows["improved"].any() and (rows[list(GAIN_COLUMNS)] == 0.01).all().all()
    assert (rows["pi_samples"] == 0).all()


@pytest.mark.parametrize("key, value, message", [
    ("learn", "no", "learn = 'no' must be true or false"),
    ("window", 10.5, "window = 10.5 must be a positive integer"),
    ("window", "ten", "window = 'ten' must be a positive integer"),
    ("gamma", "0.8", "gamma = '0.8' must be a finite number"),
    ("forgetting", 1.5, "forgetting = 1.5 must be in"),
    ("min_samples", 50.0, "exceeds the memory"),
    ("Ru", (1.0, "x", 1.0), "Ru = \\(1.0, 'x', 1.0\\) must be 3 finite numbers"),
])
def test_tuning_settings_are_type_checked_naming_the_key(key, value, message):
    with pytest.raises(ValueError, match=message):
        TuningConfig(**{key: value})


def test_policy_files_name_the_file_phase_and_entry(tmp_path: Path):
    good = tmp_path / "p.json"
    Policy.zero().save(good, training={"rounds": []})
    assert np.all(Policy.load(good).gains == 0) and Policy.extras(good) == {"training": {"rounds": []}}
    data = json.loads(good.read_text())
    for entry, message in ((float("nan"), r"gains STE\[1\]\[0\] = nan must be a finite number"),
                           ("x", r"gains STE\[1\]\[0\] = 'x' must be a finite number"),
                           (True, r"gains STE\[1\]\[0\] = True must be a finite number")):
        data["gains"]["STE"][1][0] = entry
        bad = tmp_path / "bad.json"
        bad.write_text(json.dumps(data))
        with pytest.raises(ValueError, match=f"{bad}.*{message}"):
            Policy.load(bad)
    data["gains"]["STE"] = [[0, 0], [0]]
    bad.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"gains STE = .* must be a 3 × 2 list"):
        Policy.load(bad)


def test_the_training_session_learns_over_rounds_and_stores_its_reference(policy_file: Path):
    """The session's rounds start from zero gains: the first round cannot converge, the improved policy
    of the next does, and the transferred policy is the model's optimum within a few per cent."""
    extras = Policy.extras(policy_file)
    rounds = extras["training"]["rounds"]
    assert [r["round"] for r in rounds] == [0, 1]
    assert rounds[0]["distance"] == [1.0] * 4 and rounds[0]["converged"] == 0
    assert rounds[1]["mean_updates"] < rounds[0]["mean_updates"]
    assert rounds[1]["bellman_fit"] > rounds[0]["bellman_fit"]
    reference = np.array([extras["reference"]["gains"][ph] for ph in PHASES])
    J = np.array(extras["reference"]["sensitivity"])
    cfg = TuningConfig()
    np.testing.assert_allclose(reference, optimal_gains(J, cfg.Rx, cfg.Ru, cfg.gamma))
    assert np.all(relative_distance(Policy.load(policy_file).gains, reference) < 0.1)


def test_a_training_trial_that_ended_before_its_first_update_has_no_transitions_and_no_fit():
    """A walk that falls in its first cycles leaves a frame without columns: the round's fit skips it (NaN)
    instead of failing the session, and a trial with transitions still gets its R²."""
    from kneecosim.training import model_bellman_fit, transitions

    cfg = TuningConfig()
    J = np.tile(np.array([[0.01, 0.2, 1.0], [0.002, -0.1, 0.05]]), (4, 1, 1))
    G = np.zeros((4, 3, 2))
    x, u, c, xn = transitions(pd.DataFrame(), "STF")
    assert x.shape == (0, 2) and u.shape == (0, 3) and c.shape == (0,) and xn.shape == (0, 2)
    assert np.isnan(model_bellman_fit(pd.DataFrame(), J, G, cfg))
    rng = np.random.default_rng(0)
    rows = [{"k": k, "phase": ph, "error_peak_deg": e[0], "error_duration_pct": e[1], "dK": 0.0, "dB": 0.0,
             "dtheta_e": 0.0, "cost": float(e @ np.diag(cfg.Rx) @ e)}
            for k in range(6) for ph in PHASES for e in [rng.normal(0, 1, 2)]]
    assert np.isfinite(model_bellman_fit(pd.DataFrame(rows), J, G, cfg))
