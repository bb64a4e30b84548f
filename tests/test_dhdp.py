"""dHDP maths: gradients against finite differences, the critic's fixed point on a toy chain, the actor
learning a scalar linear system, the reinforcement signal's shape, and determinism under a seed; the
pretrained networks' file and the behaviour cloning of the transferred policy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kneecosim.tuner.dhdp import (
    DHDPAgent,
    DHDPConfig,
    DHDPNetworks,
    DHDPRule,
    actor_gradient,
    backward,
    behaviour_clone,
    critic_step,
    critic_value,
    forward,
    init_params,
    reinforcement,
)
from kneecosim.tuner.tuning import TuningConfig


def _numeric_grad(f, params, key, eps=1e-6):
    g = np.zeros_like(params[key])
    for idx in np.ndindex(g.shape):
        p_plus = {k: v.copy() for k, v in params.items()}
        p_minus = {k: v.copy() for k, v in params.items()}
        p_plus[key][idx] += eps
        p_minus[key][idx] -= eps
        g[idx] = (f(p_plus) - f(p_minus)) / (2 * eps)
    return g


def test_backward_matches_finite_differences_for_weights_and_input():
    rng = np.random.default_rng(1)
    params = init_params(5, 4, 1, 0.8, rng)
    z = rng.normal(size=5)
    y, h = forward(params, z)
    grads, g_z = backward(params, z, h, np.array([1.0]))
    for key in params:
        num = _numeric_grad(lambda p: forward(p, z)[0][0], params, key)
        np.testing.assert_allclose(grads[key], num, rtol=1e-6, atol=1e-8)
    num_z = np.array([(forward(params, z + e)[0][0] - forward(params, z - e)[0][0]) / 2e-6
                      for e in np.eye(5) * 1e-6])
    np.testing.assert_allclose(g_z, num_z, rtol=1e-6, atol=1e-8)


def test_actor_gradient_matches_finite_differences_through_the_critic():
    rng = np.random.default_rng(2)
    m = np.array([90.0, 1.1, 2.0])
    actor, critic = init_params(2, 4, 3, 0.8, rng), init_params(5, 4, 1, 0.8, rng)
    s = np.array([0.4, -0.3])

    def e_a(a):
        from kneecosim.tuner.dhdp import actor_action

        u = actor_action(a, s, m)[0]
        return 0.5 * critic_value(critic, s, u, m)[0] ** 2

    grads, _ = actor_gradient(actor, critic, s, m)
    for key in actor:
        np.testing.assert_allclose(grads[key], _numeric_grad(e_a, actor, key), rtol=1e-5, atol=1e-9)


def test_critic_learns_the_value_of_a_cyclic_chain():
    # Four states in a cycle; entering state j gives r_j. The fixed point of e_c = αJ(t) − [J(t−1) − r(t)]
    # is J(s_{j−1}) = r_j + α J(s_j): a linear system with a unique solution.
    alpha, r = 0.8, np.array([-0.1, -0.5, 0.0, -0.3])
    states = [np.array([1.0, 0.0]), np.array([0.0, 1.0]), np.array([-1.0, 0.0]), np.array([0.0, -1.0])]
    n = len(states)
    A = np.eye(n)
    for j in range(n):
        A[j - 1, j] -= alpha
    exact = np.linalg.solve(A, np.roll(r, -1))  # exact[i] = J(s_i) = r_{i+1} + α J(s_{i+1})
    m = np.ones(1)
    critic = init_params(3, 8, 1, 0.3, np.random.default_rng(3))
    u = np.zeros(1)
    for _ in range(3000):
        for j in range(n):
            prev, now = (states[j - 1], u), (states[j], u)
            critic, _ = critic_step(critic, prev, now, r[j], alpha, 0.05, m)
    learned = np.array([critic_value(critic, s, u, m)[0] for s in states])
    np.testing.assert_allclose(learned, exact, atol=0.02)


def test_actor_learns_to_regulate_a_scalar_linear_system():
    # x_{t+1} = x_t + u_t, reinforcement −tanh²(|x|), |u| ≤ 1: the actor must learn u ≈ −x.
    cfg = DHDPConfig(hidden=6, lr_actor=0.1, lr_critic=0.1, alpha=0.9, init_scale=0.2)

    def episode_cost(agent, learn):
        total = 0.0
        for x0 in (2.0, -2.0, 1.0, -1.5):
            x = x0
            agent._prev = None
            for _ in range(15):
                r = -math.tanh(abs(x)) ** 2
                total += r
                u = agent.step(np.array([x]), r) if learn else agent.act(np.array([x]))
                x = x + float(u[0])
        return total

    agent = DHDPAgent(1, np.array([1.0]), cfg, np.random.default_rng(5))
    before = episode_cost(agent, learn=False)
    for _ in range(40):
        episode_cost(agent, learn=True)
    after = episode_cost(agent, learn=False)
    assert after > before + 1.0, (before, after)
    assert abs(agent.act(np.array([1.0]))[0] + 1.0) < 0.5  # close to the dead-beat action


def test_reinforcement_is_zero_within_tolerance_minus_one_beyond_failure_and_graded_between():
    tol, fail = (1.5, 2.0), (30.0, 40.0)
    assert reinforcement(np.array([1.0, -1.9]), tol, fail) == 0.0
    assert reinforcement(np.array([31.0, 0.0]), tol, fail) == -1.0
    assert reinforcement(np.array([0.0, -41.0]), tol, fail) == -1.0
    graded = [reinforcement(np.array([p, 0.0]), tol, fail) for p in (2.0, 5.0, 10.0, 29.9)]
    assert all(-1.0 < g < 0.0 for g in graded) and graded == sorted(graded, reverse=True)
    # At the failure bound the peak term is 0.95 of its weight 0.8 (the authors' smooth reward).
    assert reinforcement(np.array([30.0, 0.0]), tol, fail) == pytest.approx(-0.8 * 0.95)
    with pytest.raises(ValueError, match="reinforcement state"):
        reinforcement(np.array([np.nan, 0.0]), tol, fail)


def test_dhdp_rule_is_deterministic_under_a_seed_and_bounded_by_the_trust_region():
    cfg = TuningConfig()
    x = np.array([[5.0, 1.0], [-3.0, 2.5], [8.0, -1.0], [0.5, 0.2]])
    runs = []
    for _ in range(2):
        rule = DHDPRule(cfg, np.random.default_rng(11))
        runs.append(np.array([rule.decide(k, x * (1 - 0.1 * k), None, None) for k in range(5)]))
    np.testing.assert_array_equal(runs[0], runs[1])
    m = np.abs(rule.agents[0].m)
    assert np.all(np.abs(runs[0][:, 0]) <= m + 1e-12)


def test_bad_dhdp_config_is_a_clear_error():
    with pytest.raises(ValueError, match="alpha = 1.5"):
        DHDPConfig(alpha=1.5)
    with pytest.raises(ValueError, match="hidden = 0"):
        DHDPConfig(hidden=0)


# ------------------------------------------------------------------------------------- pretrained networks

def test_batched_forward_and_backward_agree_with_one_sample_at_a_time():
    rng = np.random.default_rng(4)
    params, z = init_params(2, 5, 3, 0.8, rng), rng.normal(size=(7, 2))
    y, h = forward(params, z)
    g_y = rng.normal(size=(7, 3))
    grads, g_z = backward(params, z, h, g_y)
    singles = [backward(params, z[n], forward(params, z[n])[1], g_y[n]) for n in range(7)]
    np.testing.assert_allclose(y, np.array([forward(params, z[n])[0] for n in range(7)]), rtol=1e-12)
    for k in params:
        np.testing.assert_allclose(grads[k], sum(s[0][k] for s in singles), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(g_z, np.array([s[1] for s in singles]), rtol=1e-12, atol=1e-14)


def _networks(trained_on: str = "transfer") -> DHDPNetworks:
    rng = np.random.default_rng(8)
    cfg = DHDPConfig(hidden=4, lr_actor=0.003, state_scale=(5.0, 7.5))
    return DHDPNetworks(cfg, TuningConfig().max_step, tuple(init_params(2, 4, 3, 0.5, rng) for _ in range(4)),
                        tuple(init_params(5, 4, 1, 0.5, rng) for _ in range(4)), trained_on, {"note": [1, 2]})


def test_networks_save_and_load_round_trip_exactly(tmp_path):
    nets = _networks()
    nets.save(tmp_path / "n.json")
    back = DHDPNetworks.load(tmp_path / "n.json")
    assert back.config == nets.config and back.max_step == nets.max_step
    assert back.trained_on == "transfer" and back.session == {"note": [1, 2]}
    for a, b in zip(nets.actors + nets.critics, back.actors + back.critics, strict=True):
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)  # bit for bit
    # The rules made from either act identically, update after update (learning included).
    x = np.array([[5.0, 1.0], [-3.0, 2.5], [8.0, -1.0], [0.5, 0.2]])
    runs = []
    for n in (nets, back):
        rule = DHDPRule(TuningConfig(), np.random.default_rng(0), networks=n)
        runs.append(np.array([rule.decide(k, x * (1 - 0.1 * k), None, None) for k in range(4)]))
    np.testing.assert_array_equal(runs[0], runs[1])
    # A rule's networks after learning are new weights; the file's are untouched.
    assert not np.array_equal(rule.networks("transfer").critics[0]["W1"], nets.critics[0]["W1"])
    assert np.array_equal(DHDPNetworks.load(tmp_path / "n.json").critics[0]["W1"], nets.critics[0]["W1"])


def test_bad_networks_files_are_clear_errors(tmp_path):
    (tmp_path / "p.json").write_text('{"format": "kneecosim-policy"}')
    with pytest.raises(ValueError, match="is not kneecosim dHDP networks"):
        DHDPNetworks.load(tmp_path / "p.json")
    nets = _networks()
    with pytest.raises(ValueError, match="STF actor W1 must be a finite array of shape \\(4, 2\\)"):
        DHDPNetworks(nets.config, nets.max_step, ({**nets.actors[0], "W1": np.zeros((5, 2))},) + nets.actors[1:],
                     nets.critics, "transfer")
    with pytest.raises(ValueError, match="trained with the trust region max_step"):
        DHDPRule(TuningConfig(max_step=(0.2, 0.1, 2.0)), np.random.default_rng(0), networks=nets)


TRANSFERRED_GAINS = [  # a policy of the training session (kneecosim train-policy), rounded
    [[-0.7113, 0.3316], [0.0115, 0.0038], [-0.166, -0.0375]],
    [[-0.9218, -0.3058], [-0.0048, 0.0084], [-0.1397, 0.0275]],
    [[-0.2819, 0.2288], [0.0943, 0.0117], [-0.0899, -0.0372]],
    [[0.1929, 0.1141], [-0.0812, 0.0105], [-0.0912, -0.0489]]]


def test_behaviour_cloning_reproduces_the_policy_actions_after_the_trust_region():
    from kneecosim.tuner.tuning import Policy, nominal_scale, trust_region

    policy, cfg, tuning = Policy(np.array(TRANSFERRED_GAINS)), DHDPConfig(), TuningConfig()
    actors, worst = behaviour_clone(policy, tuning, cfg, np.random.default_rng(0))
    m = nominal_scale(tuning.max_step)
    x = np.random.default_rng(1).uniform(-1, 1, (400, 2)) * np.array([20.0, 15.0])  # off the fitting grid
    err = np.array([np.abs(m[i] * np.tanh(forward(actors[i], x / np.array(cfg.state_scale))[0])
                           - trust_region(x @ policy.gains[i].T, m[i])) / m[i] for i in range(4)])
    saturated = np.mean(np.max(np.abs(np.array([x @ policy.gains[i].T for i in range(4)])) / m[:, None, :], -1) > 1)
    assert saturated > 0.05  # the trust region shapes the targets: not a linear fit in disguise
    # Tolerance: every action within 10 % of its trust region, RMS within 2 %.
    assert worst <= 0.10 and err.max() <= 0.10 and np.sqrt(np.mean(err ** 2)) <= 0.02, (worst, err.max())
    rule = DHDPRule(tuning, np.random.default_rng(0), networks=DHDPNetworks(
        cfg, tuning.max_step, tuple(actors), tuple(init_params(5, cfg.hidden, 1, 0.3, np.random.default_rng(2))
                                                   for _ in range(4)), "transfer"))
    x4 = np.array([[4.0, -2.0], [-6.0, 3.0], [2.0, 1.0], [-1.0, -5.0]])
    expected = np.array([trust_region(policy.gains[i] @ x4[i], m[i]) for i in range(4)])
    # The rule's first action (nothing learnt yet) is the cloned actor's.
    assert np.all(np.abs(rule.decide(0, x4, None, None) - expected) <= 0.10 * m + 1e-12)
