"""The joint learner (issue 20, items 1, 2 and 5): its recursive Bayesian least squares against batch least squares
on the same data and prior, its gain against python-control's ``dlqr`` and a Monte Carlo of the expected cost, its
exploration, the known answer of the linear miniature (``benchmarks/joint_learner.py`` at a smaller size, on the
walker's measured J), and the tuner ``joint-learner`` through the registry, a policy file's prior and a trial."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import control
import numpy as np
import pytest

from kneecosim.models.subjects import load_subject
from kneecosim.training import estimate_full_sensitivity, walk_features
from kneecosim.trial import run_trial
from kneecosim.tuner.joint_learner import (
    JointLearnerRule,
    JointLearnerSettings,
    cautious_gain,
    exploration_covariance,
    joint_prior_from_extras,
)
from kneecosim.tuner.joint_model import JointPosterior, batch_posterior, gaussian_prior, rls_update, vague_prior
from kneecosim.tuner.reference import discounted_lqr, joint_optimal_gain, optimal_gains
from kneecosim.tuner.tuners import BUILT_IN, TunerStart, rule_factory, tuners
from kneecosim.tuner.tuning import Policy, TuningConfig, nominal_scale

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import joint_learner as miniature  # noqa: E402  (the benchmark's loop and rules, run here at a smaller size)

CFG = TuningConfig()
Q, R = np.kron(np.eye(4), np.diag(CFG.Rx)), np.kron(np.eye(4), np.diag(CFG.Ru))


def _random_prior(rng: np.random.Generator) -> JointPosterior:
    return gaussian_prior(rng.normal(size=(8, 12)), rng.uniform(0.2, 2.0, (8, 12)), rng.uniform(0.2, 1.0, 8))


def _data(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    J = rng.normal(size=(8, 12))
    us = rng.normal(size=(n, 12))
    return us, us @ J.T + 0.3 * rng.standard_normal((n, 8))


def _recursive(prior: JointPosterior, us: np.ndarray, dxs: np.ndarray, forgetting: float) -> JointPosterior:
    post = prior
    for u, dx in zip(us, dxs, strict=True):
        post = rls_update(post, u, dx, forgetting)
    return post


@pytest.mark.parametrize("forgetting", [1.0, 0.9])
def test_the_recursion_is_batch_least_squares_on_the_same_prior_and_data(forgetting):
    rng = np.random.default_rng(3)
    prior = _random_prior(rng)
    us, dxs = _data(rng, 30)
    rec, ref = _recursive(prior, us, dxs, forgetting), batch_posterior(prior, us, dxs, forgetting)
    np.testing.assert_allclose(rec.mean, ref.mean, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(rec.information, ref.information, rtol=1e-9, atol=1e-10)
    assert rec.samples == pytest.approx(ref.samples)
    if forgetting == 1.0:
        assert rec.samples == pytest.approx(30.0)


def test_without_a_prior_the_posterior_mean_is_ordinary_least_squares():
    """The vague prior decides nothing: the mean is numpy's ``lstsq`` of the data alone, row by row."""
    rng = np.random.default_rng(4)
    us, dxs = _data(rng, 40)
    post = _recursive(vague_prior(np.full(8, 0.3), np.ones(12)), us, dxs, 1.0)
    ols = np.linalg.lstsq(us, dxs, rcond=None)[0].T
    np.testing.assert_allclose(post.mean, ols, rtol=1e-5, atol=1e-6)


def test_forgetting_fades_the_prior_and_the_data_alike():
    """With λ < 1 and no data in a direction, that direction's information decays as λⁿ: a wrong prior is forgotten."""
    prior = gaussian_prior(np.ones((8, 12)), np.full((8, 12), 0.1), np.full(8, 0.3))
    u = np.zeros(12)
    u[0] = 1.0
    post = _recursive(prior, np.tile(u, (10, 1)), np.zeros((10, 8)), 0.9)
    np.testing.assert_allclose(post.information[:, 5, 5], 0.9 ** 10 / 0.1 ** 2)
    # along action 0 the faded prior (mean 1) and ten observations of no response (mean 0) weigh by their information
    prior_info, data_info = 0.9 ** 10 / 0.1 ** 2, sum(0.9 ** age for age in range(10)) / 0.3 ** 2
    np.testing.assert_allclose(post.mean[:, 0], prior_info / (prior_info + data_info))
    np.testing.assert_allclose(post.mean[:, 5], 1.0)


def test_bad_priors_and_transitions_are_named():
    with pytest.raises(ValueError, match=r"prior SD of J must be .* positive"):
        gaussian_prior(np.zeros((8, 12)), np.zeros((8, 12)), np.ones(8))
    with pytest.raises(ValueError, match=r"prior sensitivity J0 must be a finite \(8, 12\)"):
        gaussian_prior(np.zeros((4, 2, 3)), np.ones((8, 12)), np.ones(8))
    post = vague_prior(np.ones(8), np.ones(12))
    with pytest.raises(ValueError, match=r"u \(12,\) and dx \(8,\)"):
        rls_update(post, np.zeros(3), np.zeros(8), 0.97)
    with pytest.raises(ValueError, match=r"forgetting = 0 must be in \(0, 1\]"):
        rls_update(post, np.zeros(12), np.zeros(8), 0)
    with pytest.raises(ValueError, match="target_samples = -1"):
        JointLearnerSettings(target_samples=-1)
    with pytest.raises(ValueError, match="noise_sd"):
        JointLearnerSettings(noise_sd=(0.3,))
    with pytest.raises(ValueError, match=r"caution = 2 must be a number in \[0, 1\]"):
        JointLearnerSettings(caution=2)


def test_the_joint_gain_is_python_controls_dlqr_and_the_per_phase_one_on_a_block_diagonal_model():
    rng = np.random.default_rng(5)
    J = rng.normal(size=(8, 12))
    s = np.sqrt(CFG.gamma)
    K = np.asarray(control.dlqr(s * np.eye(8), s * J, Q, R)[0])
    np.testing.assert_allclose(joint_optimal_gain(J, CFG.Rx, CFG.Ru, CFG.gamma), -K, rtol=1e-7, atol=1e-9)
    blocks = rng.normal(size=(4, 2, 3))
    G = joint_optimal_gain(np.kron(np.eye(4), np.ones((2, 3))) * np.tile(blocks.reshape(8, 3), (1, 4)),
                           CFG.Rx, CFG.Ru, CFG.gamma)
    per_phase = optimal_gains(blocks, CFG.Rx, CFG.Ru, CFG.gamma)
    for p in range(4):
        np.testing.assert_allclose(G[3 * p:3 * p + 3, 2 * p:2 * p + 2], per_phase[p], atol=1e-9)
        G[3 * p:3 * p + 3, 2 * p:2 * p + 2] = 0
    assert np.abs(G).max() < 1e-9


def test_the_cautious_gain_is_the_optimum_when_sharp_and_minimises_the_expected_cost_when_not():
    rng = np.random.default_rng(6)
    J = rng.normal(size=(8, 12))
    sharp = gaussian_prior(J, np.full((8, 12), 1e-6), np.ones(8))
    np.testing.assert_allclose(cautious_gain(sharp, Q, R, CFG.gamma), joint_optimal_gain(J, CFG.Rx, CFG.Ru, CFG.gamma),
                               rtol=1e-6, atol=1e-8)
    # wide: the expected one-step cost over draws of J, minimised by least squares over the draws' sample moments
    wide = gaussian_prior(J, rng.uniform(0.1, 1.0, (8, 12)), np.ones(8))
    G = cautious_gain(wide, Q, R, CFG.gamma)
    P = discounted_lqr(J, Q, R, CFG.gamma)[0]
    draws = J + rng.standard_normal((20000, 8, 12)) * np.sqrt(1 / np.diagonal(wide.information, axis1=1, axis2=2))
    EJPJ = np.einsum("nia,ij,njb->ab", draws, P, draws) / len(draws)
    EJ = draws.mean(axis=0)
    G_mc = -np.linalg.solve(R + CFG.gamma * EJPJ, CFG.gamma * EJ.T @ P)
    assert np.linalg.norm(G - G_mc) / np.linalg.norm(G) < 0.05
    assert np.linalg.norm(G) < 0.9 * np.linalg.norm(joint_optimal_gain(J, CFG.Rx, CFG.Ru, CFG.gamma))
    # without caution the uncertainty is ignored: the certainty-equivalent optimum of the mean
    np.testing.assert_allclose(cautious_gain(wide, Q, R, CFG.gamma, caution=0.0),
                               joint_optimal_gain(J, CFG.Rx, CFG.Ru, CFG.gamma), rtol=1e-6, atol=1e-8)
    # an action nothing is known of is not used
    unknown = gaussian_prior(J, np.where(np.arange(12) == 4, 1e4, 1e-6)[None].repeat(8, 0), np.ones(8))
    assert np.abs(cautious_gain(unknown, Q, R, CFG.gamma)[4]).max() < 1e-6


def test_exploration_spreads_over_all_actions_while_the_posterior_is_wide_and_stops_once_sharp():
    scale = nominal_scale(CFG.exploration).reshape(-1)
    vague = vague_prior(np.full(8, 0.3), scale)
    np.testing.assert_allclose(exploration_covariance(vague, scale, 1.0), np.diag(scale ** 2), rtol=1e-5)
    rng = np.random.default_rng(7)
    us = scale * rng.standard_normal((200, 12))
    sharp = _recursive(vague, us, np.zeros((200, 8)), 1.0)
    assert np.abs(exploration_covariance(sharp, scale, 1.0)).max() == 0.0
    # known along action 0 only: every other direction is still explored in full, action 0 not at all
    one = _recursive(vague, np.outer(np.eye(12)[0], scale * 100).T[:1].repeat(5, 0), np.zeros((5, 8)), 1.0)
    C = exploration_covariance(one, scale, 1.0) / np.outer(scale, scale)
    assert C[0, 0] < 1e-6 and np.allclose(np.diag(C)[1:], 1.0, atol=1e-6)


# ------------------------------------------------------------------------------------------- the known answer


@pytest.fixture(scope="module")
def walker_J(fmu_dir) -> np.ndarray:
    """The walker's 8 × 12 sensitivity on the training subject, measured as ``benchmarks/coupling.py`` does."""
    return estimate_full_sensitivity(walk_features(fmu_dir, 6, load_subject("transfer"), against_intact=True)
                                     ).reshape(8, 12)


SEEDS = range(10)


def _sweep(J: np.ndarray, make_rule, seeds: range) -> list[int | None]:
    return [miniature.trial(J, s, 0.3, make_rule) for s in seeds]


@pytest.mark.parametrize("seeds", [
    pytest.param(range(3), id="3-seeds"),  # make test: the three learners' paths, a third of the time
    pytest.param(SEEDS, marks=pytest.mark.acceptance, id="10-seeds"),  # the claim over seeds
])
def test_the_miniature_learner_from_zero_converges_and_with_the_true_prior_as_fast_as_the_joint_optimum(walker_J,
                                                                                                        seeds):
    """Issue 20, item 5, at a third of the benchmark's size (its 30 seeds: ``python benchmarks/joint_learner.py``):
    from zero at least 9 of 10 converge within 80 updates; with the true J as the prior, the mean updates are within
    one of the frozen joint optimum's on the same seeds. The 10 seeds are the acceptance tier's (a statistical
    claim); ``make test`` runs the first 3, of which all but one must converge from zero."""
    frozen = _sweep(walker_J, lambda rng: miniature.FrozenGain(joint_optimal_gain(walker_J, CFG.Rx, CFG.Ru,
                                                                                CFG.gamma)), seeds)
    assert all(r is not None for r in frozen)
    zero = _sweep(walker_J, lambda rng: JointLearnerRule(CFG, rng), seeds)
    assert sum(r is not None for r in zero) >= len(seeds) - 1, zero
    prior = miniature.true_prior(walker_J, 0.05, 0.3)
    informed = _sweep(walker_J, lambda rng: JointLearnerRule(CFG, rng, prior), seeds)
    assert all(r is not None for r in informed), informed
    assert np.mean(informed) <= np.mean(frozen) + 1.0, (informed, frozen)


# ---------------------------------------------------------------------------------------- the tuner


def test_joint_learner_is_registered_beside_the_papers_tuner_and_reads_a_policy_files_prior(tmp_path):
    assert "joint-learner" in tuners() and "joint-learner" not in BUILT_IN and BUILT_IN[0] == "policy-iteration"
    rule = rule_factory("joint-learner", Policy.zero())(CFG, np.random.default_rng(0))
    assert isinstance(rule, JointLearnerRule) and np.all(rule.posterior.mean == 0)
    J = np.arange(96.0).reshape(8, 12) / 96
    extras = {"reference": {"joint_prior": {"sensitivity": J.tolist(), "sd": np.full((8, 12), 0.1).tolist()}}}
    path = tmp_path / "policy.json"
    Policy.zero().save(path, **extras)
    prior = joint_prior_from_extras(Policy.extras(path), path)
    rule = rule_factory("joint-learner", Policy.zero(), joint_prior=prior)(CFG, np.random.default_rng(0))
    np.testing.assert_array_equal(rule.posterior.mean, J)
    assert TunerStart(Policy.zero()).joint_prior is None
    assert joint_prior_from_extras({"reference": {"sensitivity": []}}) is None  # a file without one: no prior
    bad = {"reference": {"joint_prior": {"sensitivity": J.tolist(), "sd": np.zeros((8, 12)).tolist()}}}
    with pytest.raises(ValueError, match=r"policy.json: reference.joint_prior.sd must be 8 rows of 12 .* > 0"):
        joint_prior_from_extras(bad, path)
    with pytest.raises(ValueError, match=r"joint_prior must have the keys"):
        joint_prior_from_extras({"reference": {"joint_prior": json.loads("[]")}}, path)


def test_joint_learner_runs_a_trial_through_the_tuners_loop(fmu_dir):
    cfg = TuningConfig(window=2, required=2, max_updates=4)
    result = run_trial(fmu_dir, seed=0, config=cfg, rule=rule_factory("joint-learner", Policy.zero()))
    d = result.updates
    assert result.summary["status"] in ("converged", "failed") and d["k"].nunique() >= 2, result.summary
    assert d.loc[d["k"] > 0, "improved"].all() and not d.loc[d["k"] == 0, "improved"].any()
    assert (d.groupby("k")["pi_samples"].first().diff().dropna() > 0).all()
    limit = nominal_scale(cfg.max_step)
    for _, r in d.iterrows():  # the trust region of the tuner holds
        p = ["STF", "STE", "SWF", "SWE"].index(r["phase"])
        assert abs(r["dK"]) <= limit[p, 0] + 1e-9 and abs(r["dB"]) <= limit[p, 1] + 1e-9
        assert abs(r["dtheta_e"]) <= limit[p, 2] + 1e-9


def test_a_batch_runs_the_tuner_it_names_and_records_it_only_when_not_the_papers(fmu_dir, tmp_path):
    from kneecosim.batch import resolve
    from kneecosim.batch_config import BatchConfig

    base = BatchConfig(trials=2, fmu_dir=fmu_dir)
    record = resolve(base).record()
    assert "tuner" not in record and "joint_prior" not in record  # a default batch's config.json as before
    assert all(spec.rule() is None for spec in resolve(base).specs())  # the trial's own policy iteration
    J = np.linspace(-1, 1, 96).reshape(8, 12)
    path = tmp_path / "policy.json"
    Policy.zero().save(path, reference={"joint_prior": {"sensitivity": J.tolist(), "sd": np.ones((8, 12)).tolist()}})
    resolved = resolve(BatchConfig(trials=2, fmu_dir=fmu_dir, policy=path, tuner="joint-learner"))
    record = resolved.record()
    assert record["tuner"] == "joint-learner" and np.array_equal(record["joint_prior"][0], J)
    rule = resolved.specs()[1].rule()(CFG, np.random.default_rng(0))
    assert isinstance(rule, JointLearnerRule)
    np.testing.assert_array_equal(rule.posterior.mean, J)
    with pytest.raises(ValueError, match="tuner 'nope' is not known"):
        BatchConfig(tuner="nope")
    with pytest.raises(ValueError, match="tuner = 'dhdp' starts from pretrained dHDP networks"):
        BatchConfig(tuner="dhdp")


def test_controllability_is_the_scalar_riccati_closed_loop_of_each_weighted_singular_direction():
    """With ``R_x = I`` the joint problem separates along the singular directions of ``J R_u^(−1/2)``: each is a scalar
    ``y' = y + σ v`` whose discounted Riccati solution ``p = 1 + γp − γ²σ²p²/(1 + γσ²p)`` gives the closed loop
    ``1 − γσ²p/(1 + γσ²p)``. A model with a structural zero (the durations' sum) and one weak direction: the
    contraction is those closed forms, python-control's closed loop agrees, and the halving time skips the
    zero."""
    from kneecosim.tuner.reference import controllability

    assert CFG.Rx == (1.0, 1.0)
    rng = np.random.default_rng(8)
    U, _ = np.linalg.qr(rng.normal(size=(8, 8)))
    V, _ = np.linalg.qr(rng.normal(size=(12, 12)))
    sigma = np.array([3.0, 2.0, 1.5, 1.0, 0.7, 0.4, 0.03, 0.0])
    scaled = U @ np.column_stack([np.diag(sigma), np.zeros((8, 4))]) @ V.T
    J = scaled * np.tile(np.sqrt(CFG.Ru), 4)  # J R_u^(-1/2) = scaled
    c = controllability(J, CFG.Rx, CFG.Ru, CFG.gamma)
    np.testing.assert_allclose(c.singular_values, sigma, atol=1e-12)
    g = CFG.gamma
    closed = []
    for s2 in sigma ** 2:
        # the scalar DARE's positive root: γ s² p² + (1 − γ − γ s²) p − 1 = 0 (p = 1/(1 − γ) when s = 0)
        p = 1 / (1 - g) if s2 == 0 else (-(1 - g - g * s2) + np.sqrt((1 - g - g * s2) ** 2 + 4 * g * s2)) / (2 * g * s2)
        closed.append(1 - g * s2 * p / (1 + g * s2 * p))
    np.testing.assert_allclose(c.contraction, np.sort(closed)[::-1], atol=1e-9)
    s = np.sqrt(g)
    K = np.asarray(control.dlqr(s * np.eye(8), s * J, Q, R)[0])
    np.testing.assert_allclose(c.contraction, np.sort(np.abs(np.linalg.eigvals(np.eye(8) - J @ K)))[::-1], atol=1e-9)
    assert c.contraction[0] == pytest.approx(1.0) and c.halving_updates(skip=0) == float("inf")
    assert c.halving_updates() == pytest.approx(np.log(0.5) / np.log(np.sort(closed)[::-1][1]))
    assert c.halving_updates() > 100  # the weak direction (σ = 0.03) takes a whole trial and more to halve
