"""The learning measured against the subject's own model (issue 20, item 4): the trace's distances and the
exploration's share of the errors on the linear miniature, where every answer is known, and the subject's model
measured once, cached by subject and FMU hash, recorded by a batch and drawn by its report."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from kneecosim.tuner.agents import AgentRule, LinearAgent
from kneecosim.tuner.impedance import nominal_impedance
from kneecosim.tuner.joint_learner import JointLearnerRule
from kneecosim.tuner.joint_model import gaussian_prior
from kneecosim.tuner.learning_trace import (
    TRACE_COLUMNS,
    LearningTrace,
    exploration_shift,
    held_by_exploration,
    phase_model_distance,
)
from kneecosim.tuner.reference import joint_optimal_gain, optimal_gains
from kneecosim.tuner.rules import PolicyIterationRule
from kneecosim.tuner.tuning import Policy, Transition, TuningConfig, nominal_scale, trust_region

CFG = TuningConfig()


@pytest.fixture(scope="module")
def subject_J(fmu_dir) -> np.ndarray:
    """The nominal subject's own J, measured by the training session's walks (or from the FMUs' cache, where the
    batch below finds it too)."""
    from kneecosim.prosthesis_system import walker_model
    from kneecosim.training import cached_subject_model

    return cached_subject_model(fmu_dir, "walker", None, walker_model("walker").nominal, workers=2)[0].J


def _linear_trial(J: np.ndarray, rule, cfg: TuningConfig, n: int, noise: float, seed: int = 0
                  ) -> tuple[LearningTrace, list[np.ndarray]]:
    """``n`` updates of ``rule`` on ``x' = x + J u + w`` from a ±20 % draw, traced; the states."""
    rng = np.random.default_rng(seed)
    nominal = nominal_impedance().values
    start = nominal * rng.uniform(-0.2, 0.2, nominal.shape)
    start[:, 2] = np.degrees(start[:, 2])
    x = J @ start.reshape(-1)
    trace, previous, states = LearningTrace(J, cfg), None, []
    limit = nominal_scale(cfg.max_step)
    for k in range(n):
        e = x.reshape(4, 2).copy()
        states.append(e)
        trace.before(rule)
        u = trust_region(rule.decide(k, e.copy(), None, previous), limit)
        trace.after(k, e, rule)
        previous = Transition(e.copy(), u, np.zeros(4))
        x = x + J @ u.reshape(-1) + noise * rng.standard_normal(8)
    return trace, states


def test_the_distances_are_zero_at_the_known_answer_and_one_from_nothing():
    rng = np.random.default_rng(3)
    J = rng.normal(0, 0.05, (8, 12))
    assert np.allclose(phase_model_distance(J, J), 0) and np.allclose(phase_model_distance(np.zeros((8, 12)), J), 1)
    doubled = J.copy()
    doubled[2:4] *= 3  # STE's rows only
    np.testing.assert_allclose(phase_model_distance(doubled, J), [0, 2, 0, 0], atol=1e-12)
    # the true model as a sharp prior: the model and the cautious gain are the subject's from the first update on
    sharp = gaussian_prior(J, np.full((8, 12), 1e-9), np.full(8, 0.3))
    trace, _ = _linear_trial(J, JointLearnerRule(CFG, np.random.default_rng(0), sharp), CFG, 20, 0.3)
    d = pd.DataFrame(trace.rows)
    assert d["model_distance"].max() < 1e-6 and d["optimum_distance"].max() < 1e-6
    np.testing.assert_allclose(trace.joint_optimum, joint_optimal_gain(J, CFG.Rx, CFG.Ru, CFG.gamma))
    # policy iteration started at the per-phase optimum of J's diagonal blocks: distance 0 at the first update
    blocks = np.array([J[2 * p:2 * p + 2, 3 * p:3 * p + 3] for p in range(4)])
    optimum = optimal_gains(blocks, CFG.Rx, CFG.Ru, CFG.gamma)
    trace, _ = _linear_trial(J, PolicyIterationRule(Policy(optimum), CFG, np.random.default_rng(0)), CFG, 1, 0.0)
    assert max(r["optimum_distance"] for r in trace.rows) < 1e-12
    assert all(np.isnan(r["model_distance"]) for r in trace.rows)  # no explicit model
    # the same gains frozen, as a Gymnasium agent: at the optimum at every update, and no exploration to hold
    trace, _ = _linear_trial(J, AgentRule(LinearAgent(Policy(optimum))), CFG, 5, 0.3)
    assert max(r["optimum_distance"] for r in trace.rows) < 1e-12
    assert not any(r["held_by_exploration"] for r in trace.rows)


def test_the_exploration_shift_is_what_the_exploration_moved_the_errors_by():
    """With zero gains and no noise the errors move only by the exploration, so at every update the errors less
    their start are J times the offset in force: the trace's shift, exactly (the small exploration is never cut by
    the trust region). A phase is held where the errors are out of tolerance and the start's are inside."""
    rng = np.random.default_rng(5)
    J = rng.normal(0, 0.05, (8, 12))
    cfg = TuningConfig(exploration=(0.01, 0.01, 0.2))
    rule = PolicyIterationRule(Policy.zero(), cfg, np.random.default_rng(1))
    trace, states = _linear_trial(J, rule, cfg, 30, 0.0, seed=2)
    d = pd.DataFrame(trace.rows)
    for k, e in enumerate(states):
        rows = d[d["k"] == k]
        np.testing.assert_allclose(rows[["exploration_dP", "exploration_dD"]].to_numpy(), e - states[0], atol=1e-9)
    tol = np.array([cfg.tol_peak_deg, cfg.tol_duration_pct])
    inside0 = (np.abs(states[0]) <= tol).all(axis=1)
    for k, e in enumerate(states):
        expected = ~(np.abs(e) <= tol).all(axis=1) & inside0
        np.testing.assert_array_equal(d[d["k"] == k]["held_by_exploration"].to_numpy(), expected)
    # by hand: out only because of the shift, out anyway, inside
    x = np.array([[1.6, 0.0], [2.0, 0.0], [0.5, 0.5], [0.0, 2.5]])
    shift = np.array([[0.2, 0.0], [0.2, 0.0], [0.3, 0.0], [0.0, 1.0]])
    np.testing.assert_array_equal(held_by_exploration(x, shift, cfg), [True, False, False, True])
    np.testing.assert_allclose(exploration_shift(J, np.ones((4, 3))), (J @ np.ones(12)).reshape(4, 2))


def test_the_joint_learner_from_nothing_learns_the_subjects_model(subject_J):
    """On the miniature with the nominal subject's own J: the model's distance starts at 1 (a vague prior's mean
    is zero); after 40 updates, over 3 seeds, it is below 0.5 on average in STE, SWF and SWE. STF's rows are the
    least identified (0.4–1.0 on these seeds; docs/learning.md §9). A rule without exploration holds nothing."""
    last = []
    for seed in range(3):
        trace, _ = _linear_trial(subject_J, JointLearnerRule(CFG, np.random.default_rng(seed)), CFG, 40, 0.3, seed)
        d = pd.DataFrame(trace.rows)
        assert np.allclose(d.loc[d["k"] == 0, "model_distance"], 1.0)
        last.append(d.loc[d["k"] == 39, "model_distance"].to_numpy())
    assert (np.mean(last, axis=0)[1:] < 0.5).all(), last

    class Frozen:
        learning = ()

        def decide(self, k, x, impedance, previous):
            return np.zeros((4, 3))

    trace, _ = _linear_trial(subject_J, Frozen(), CFG, 3, 0.3)
    assert not any(r["held_by_exploration"] for r in trace.rows)
    assert all(np.isnan(r["exploration_dP"]) and np.isnan(r["optimum_distance"]) for r in trace.rows)


def test_the_subject_model_is_measured_once_cached_by_subject_and_fmu_hash(fmu_dir, tmp_path, monkeypatch):
    from kneecosim.models.subjects import training_subject
    from kneecosim.prosthesis_system import walker_model
    from kneecosim.subject_model import read_cached, subject_model_key
    from kneecosim.training import cached_subject_model, train_policy

    nominal = walker_model("walker").nominal
    params = training_subject()
    key = subject_model_key(fmu_dir, "walker", params, nominal, 6)
    assert key != subject_model_key(fmu_dir, "walker", {**params, "v_target": params["v_target"] + 0.01}, nominal, 6)
    assert key != subject_model_key(fmu_dir, "walker", params, nominal, 4)
    # the training session's own walks are the training subject's model: it caches them
    cache = tmp_path / "subject-models"
    policy = tmp_path / "policy.json"
    monkeypatch.setattr("kneecosim.training.default_cache_dir", lambda _fmu_dir: cache)
    train_policy(fmu_dir, policy, walker_parameters=params, rounds=1, trials=1, progress=None, workers=2)
    model, measured = cached_subject_model(fmu_dir, "walker", params, nominal, cache_dir=cache)
    assert not measured and model.key == key
    prior = json.loads(policy.read_text())["reference"]["joint_prior"]["sensitivity"]
    np.testing.assert_array_equal(model.J, np.array(prior))
    # a cache file of another key (or broken) is not taken
    (cache / f"{key[:24]}.json").write_text("{broken")
    assert read_cached(cache, key) is None


def test_a_batch_with_subject_model_records_the_trace_and_its_report_draws_it(fmu_dir, tmp_path):
    from kneecosim.batch import resolve, run_batch
    from kneecosim.batch_config import BatchConfig
    from kneecosim.report import cli_report
    from kneecosim.report_learning import FIGURE
    from kneecosim.trial_store import read_trial, trial_path

    tuning = TuningConfig(window=3, required=3, max_updates=5)
    plain = BatchConfig(trials=1, fmu_dir=fmu_dir, tuning=tuning, tuner="joint-learner")
    assert "subject_model" not in resolve(plain).record()  # a default batch's config.json as before
    config = BatchConfig(trials=1, fmu_dir=fmu_dir, tuning=tuning, tuner="joint-learner", subject_model=True)
    run_batch(tmp_path / "traced", config, workers=1, progress=False)
    run_batch(tmp_path / "plain", plain, workers=1, progress=False)
    record = json.loads((tmp_path / "traced" / "config.json").read_text())
    assert len(record["subject_model"]) == 64
    for i in range(1):
        traced = read_trial(trial_path(tmp_path / "traced", i)).updates
        untraced = read_trial(trial_path(tmp_path / "plain", i)).updates
        assert set(TRACE_COLUMNS) <= set(traced.columns) and not set(TRACE_COLUMNS) & set(untraced.columns)
        # the trace adds columns, it changes no number
        pd.testing.assert_frame_equal(traced[untraced.columns], untraced)
        assert np.allclose(traced.loc[traced["k"] == 0, "model_distance"], 1.0)  # from zero: a vague prior
    import argparse

    cli_report(argparse.Namespace(dir=tmp_path / "traced", link_thresholds=None))
    text = (tmp_path / "traced" / "report.md").read_text()
    assert "## Learning against the subject's own model" in text and FIGURE in text
    assert "the subject's model's own relative SD" in text  # read back from the cache by config.json's key
    assert (tmp_path / "traced" / FIGURE).stat().st_size > 10_000
    cli_report(argparse.Namespace(dir=tmp_path / "plain", link_thresholds=None))
    assert "own model" not in (tmp_path / "plain" / "report.md").read_text()
    with pytest.raises(ValueError, match="batch config subject_model = 'yes' must be true or false"):
        BatchConfig(subject_model="yes")
    with pytest.raises(ValueError, match=r"subject_model = true measures .* default actuator .* compensation = False"):
        BatchConfig(subject_model=True, compensation=False)
    with pytest.raises(ValueError, match=r"actuator = 'udp://127.0.0.1:5555'"):
        BatchConfig(subject_model=True, actuator="udp://127.0.0.1:5555")


@pytest.mark.parametrize(("command", "message"), [
    (("tune", "--mode", "human", "--subject", "AB1"), "--subject-model belongs to --mode sim"),
    (("compare", "--mode", "human", "--subjects", "AB1", "--seeds", "1"), "belongs to --mode sim"),
])
def test_the_human_mode_refuses_the_trace_before_any_trial(tmp_path, command, message, capsys):
    from kneecosim.cli import main

    assert main([*command, "--subject-model", "--policy", "zero", "--out", str(tmp_path / "t")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err, err
    assert not (tmp_path / "t").exists()
