"""Policy iteration on random linear systems against python-control's dlqr and closed forms.

Systems ``x' = A x + B u`` with 2 states and 3 inputs, stable and unstable ``A``, stage cost
``xᵀQx + uᵀRu``. ``control.dlqr`` returns K for ``u = −K x``; our gains are for ``u = G x``, so the
oracle is ``G* = −K``. The discounted problem ``Σ γ^k U`` is the undiscounted one of
``(√γ A, √γ B)``, so its oracle is ``dlqr(√γ A, √γ B, Q, R)``.
"""

from __future__ import annotations

import json

import control
import numpy as np
import pytest
import scipy.linalg as sla

from kneecosim.tuner.policy_iteration import (
    H_to_weights,
    PolicyIteration,
    basis,
    evaluate,
    explore,
    improve,
    project,
    weights_to_H,
)

N_STATE, N_ACTION = 2, 3
DIM = N_STATE + N_ACTION


def random_system(rng: np.random.Generator, rho: float) -> tuple[np.ndarray, ...]:
    """A (spectral radius ``rho``), B, and SPD weights Q, R."""
    A = rng.standard_normal((2, 2))
    A *= rho / max(abs(np.linalg.eigvals(A)))
    B = rng.standard_normal((2, 3))
    assert np.linalg.matrix_rank(np.hstack([B, A @ B])) == 2  # controllable
    M = rng.standard_normal((2, 2))
    Q = M @ M.T + 0.5 * np.eye(2)
    M = rng.standard_normal((3, 3))
    R = M @ M.T + 0.5 * np.eye(3)
    return A, B, Q, R


def optimal_gain(A, B, Q, R, gamma: float = 1.0) -> np.ndarray:
    K, _, _ = control.dlqr(np.sqrt(gamma) * A, np.sqrt(gamma) * B, Q, R)
    return -np.asarray(K)


def admissible_gain(A, B, gamma: float = 1.0) -> np.ndarray:
    """A stabilising but far from optimal gain: LQR for other weights (cheap state, dear action)."""
    G = optimal_gain(A, B, 0.1 * np.eye(2), 50.0 * np.eye(3), gamma)
    assert max(abs(np.linalg.eigvals(np.sqrt(gamma) * (A + B @ G)))) < 1
    return G


def q_matrix(A, B, Q, R, G, gamma: float = 1.0) -> np.ndarray:
    """Exact Q-function matrix of the policy u = G x: diag(Q, R) + γ [A B]ᵀ P [A B]."""
    Acl = np.sqrt(gamma) * (A + B @ G)
    P = sla.solve_discrete_lyapunov(Acl.T, Q + G.T @ R @ G)
    AB = np.hstack([A, B])
    return sla.block_diag(Q, R) + gamma * AB.T @ P @ AB


def rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def run_online(
    A, B, Q, R, G0, rng, *, gamma=1.0, iterations=10, episodes=30, steps=10, explore_scale=0.5,
    meas_noise=0.0, window=300,
) -> tuple[PolicyIteration, list[float]]:
    """Online PI: episodes from random x0, actions = current gain + exploration, measured states
    (optionally noisy) recorded; one update per ``episodes × steps`` samples. Returns the errors."""
    pi = PolicyIteration(N_STATE, N_ACTION, gamma=gamma, window=window, eps=1e-6, gain0=G0)
    G_star = optimal_gain(A, B, Q, R, gamma)
    errors = []
    for _ in range(iterations):
        for _ in range(episodes):
            x = rng.standard_normal(2)
            y = x + meas_noise * rng.standard_normal(2)
            for _ in range(steps):
                u = pi.act(y, explore_scale, rng)
                x_next = A @ x + B @ u
                y_next = x_next + meas_noise * rng.standard_normal(2)
                pi.record(y, u, y @ Q @ y + u @ R @ u, y_next)
                x, y = x_next, y_next
        pi.update()
        errors.append(rel(pi.gain, G_star))
    return pi, errors


SYSTEMS = [(seed, rho) for seed, rho in enumerate((0.5, 0.8, 0.95, 1.1, 1.3, 1.6))]


# ---------------------------------------------------------------------------------------------------
# basis and weights


def test_basis_and_weight_map_reproduce_quadratic_form() -> None:
    rng = np.random.default_rng(0)
    for _ in range(5):
        M = rng.standard_normal((DIM, DIM))
        H = M + M.T
        W = H_to_weights(H)
        assert W.shape == (15,)
        z = rng.standard_normal((40, DIM))
        np.testing.assert_allclose(basis(z) @ W, np.einsum("ni,ij,nj->n", z, H, z), rtol=1e-12)
        np.testing.assert_allclose(weights_to_H(W, DIM), H, rtol=1e-15)
        np.testing.assert_allclose(H_to_weights(weights_to_H(W, DIM)), W, rtol=1e-15)
    # One off-diagonal entry: z0 z1 monomial carries 2 H_01.
    H = np.zeros((DIM, DIM))
    H[0, 1] = H[1, 0] = 3.0
    W = H_to_weights(H)
    assert W[1] == 6.0 and np.count_nonzero(W) == 1
    assert basis(np.arange(1.0, 6.0))[1] == 2.0  # z0 z1 with z = 1..5


# ---------------------------------------------------------------------------------------------------
# policy evaluation and improvement


@pytest.mark.parametrize("seed, rho", SYSTEMS)
def test_evaluate_recovers_exact_q_function_of_policy(seed: int, rho: float) -> None:
    """Noise-free data from any behaviour: H equals the Lyapunov-based Q-matrix of the evaluated gain."""
    rng = np.random.default_rng(100 + seed)
    A, B, Q, R = random_system(rng, rho)
    for gamma in (1.0, 0.9):
        G = admissible_gain(A, B, gamma)
        x = rng.standard_normal((60, 2))
        u = x @ G.T + 0.5 * rng.standard_normal((60, 3))
        x_next = x @ A.T + u @ B.T
        cost = np.einsum("ni,ij,nj->n", x, Q, x) + np.einsum("ni,ij,nj->n", u, R, u)
        H = evaluate(x, u, x_next, cost, G, gamma)
        np.testing.assert_allclose(H, q_matrix(A, B, Q, R, G, gamma), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("seed, rho", SYSTEMS)
def test_policy_iteration_converges_to_dlqr_without_noise(seed: int, rho: float) -> None:
    rng = np.random.default_rng(seed)
    A, B, Q, R = random_system(rng, rho)
    G0 = admissible_gain(A, B)
    G_star = optimal_gain(A, B, Q, R)
    assert rel(G0, G_star) > 0.1  # the start is genuinely suboptimal
    _, errors = run_online(A, B, Q, R, G0, rng, iterations=10)
    assert errors[-1] < 1e-4


def test_functional_loop_is_monotone_and_admissible() -> None:
    """evaluate + improve by hand: every policy stabilises and its value matrix P decreases."""
    rng = np.random.default_rng(11)
    for rho in (0.9, 1.4):
        A, B, Q, R = random_system(rng, rho)
        G = admissible_gain(A, B)
        _, P_star, _ = control.dlqr(A, B, Q, R)
        traces = []
        for _ in range(8):
            x = rng.standard_normal((40, 2))
            u = explore(x @ G.T, 0.3, rng)
            x_next = x @ A.T + u @ B.T
            cost = np.einsum("ni,ij,nj->n", x, Q, x) + np.einsum("ni,ij,nj->n", u, R, u)
            G = improve(evaluate(x, u, x_next, cost, G), N_STATE)
            assert max(abs(np.linalg.eigvals(A + B @ G))) < 1
            traces.append(np.trace(sla.solve_discrete_lyapunov((A + B @ G).T, Q + G.T @ R @ G)))
        assert all(b <= a * (1 + 1e-9) for a, b in zip(traces, traces[1:], strict=False))
        assert traces[-1] == pytest.approx(np.trace(P_star), rel=1e-9)
        assert rel(G, optimal_gain(A, B, Q, R)) < 1e-6


@pytest.mark.parametrize(
    "seed, rho, gamma", [(20, 0.8, 0.9), (21, 1.2, 0.8), (22, 1.05, 0.85), (23, 1.5, 0.6)]
)
def test_discounted_policy_iteration_matches_scaled_dlqr(seed: int, rho: float, gamma: float) -> None:
    rng = np.random.default_rng(seed)
    A, B, Q, R = random_system(rng, rho)
    G0 = admissible_gain(A, B, gamma)
    G_gamma = optimal_gain(A, B, Q, R, gamma)
    assert rel(G_gamma, optimal_gain(A, B, Q, R)) > 1e-2  # the discount matters for this oracle
    _, errors = run_online(A, B, Q, R, G0, rng, gamma=gamma, iterations=10)
    assert errors[-1] < 1e-4


def value_excess(A, B, Q, R, G) -> float:
    """Relative excess cost of u = G x over the optimum: tr P_G / tr P* − 1 (inf if not stabilising)."""
    if max(abs(np.linalg.eigvals(A + B @ G))) >= 1:
        return float("inf")
    P = sla.solve_discrete_lyapunov((A + B @ G).T, Q + G.T @ R @ G)
    _, P_star, _ = control.dlqr(A, B, Q, R)
    return float(np.trace(P) / np.trace(P_star) - 1)


@pytest.mark.parametrize("seed, rho", SYSTEMS)
def test_policy_iteration_with_measurement_noise(seed: int, rho: float) -> None:
    """States measured with σ = 1 % of their scale (unit-variance starts): errors-in-variables bias
    and variance of the least squares. Stated tolerances: median gain error over the last four
    updates below 10 % (measured 0.4-6.7 %, the worst on an ill-conditioned H_uu), and the learned
    policy's cost within 0.1 % of the optimum (measured ≤ 0.04 %) and below 1 % of the initial excess."""
    rng = np.random.default_rng(200 + seed)
    A, B, Q, R = random_system(rng, rho)
    G0 = admissible_gain(A, B)
    pi, errors = run_online(A, B, Q, R, G0, rng, iterations=10, episodes=40, meas_noise=0.01, window=400)
    assert np.median(errors[-4:]) < 0.10
    excess = value_excess(A, B, Q, R, pi.gain)
    assert excess < 1e-3
    assert excess < 0.01 * value_excess(A, B, Q, R, G0)


# ---------------------------------------------------------------------------------------------------
# projection


def _min_eig(M: np.ndarray) -> float:
    return float(np.linalg.eigvalsh(M)[0])


def _assert_feasible(H: np.ndarray, eps: float) -> None:
    tol = 1e-10 * max(1.0, np.linalg.norm(H))
    np.testing.assert_array_equal(H, H.T)
    assert _min_eig(H) >= -tol
    assert _min_eig(H[N_STATE:, N_STATE:]) >= eps - tol


def test_projection_feasible_nearest_and_idempotent() -> None:
    """On random indefinite symmetric matrices: feasible; the optimality certificate of the Frobenius
    projection onto E + PSD holds (S = P − H is PSD and S (P − E) = 0); projecting again changes
    nothing; no random feasible matrix is closer."""
    rng = np.random.default_rng(5)
    eps = 1e-2
    E = np.zeros((DIM, DIM))
    E[N_STATE:, N_STATE:] = eps * np.eye(N_ACTION)
    for _ in range(20):
        M = rng.standard_normal((DIM, DIM))
        H = M + M.T
        assert _min_eig(H) < 0
        P = project(H, N_STATE, eps)
        _assert_feasible(P, eps)
        S = P - H
        assert _min_eig(S) >= -1e-10
        assert np.linalg.norm(S @ (P - E)) < 1e-10
        np.testing.assert_allclose(project(P, N_STATE, eps), P, atol=1e-12)
        d = np.linalg.norm(H - P)
        for _ in range(200):
            Y = rng.standard_normal((DIM, DIM))
            Y = P + 0.3 * (Y @ Y.T) + E * rng.uniform(0, 1)  # feasible points around P
            assert np.linalg.norm(H - Y) >= d - 1e-12


def test_projection_is_identity_on_feasible_q_matrices() -> None:
    rng = np.random.default_rng(6)
    for seed_rho in (0.7, 1.3):
        A, B, Q, R = random_system(rng, seed_rho)
        H = q_matrix(A, B, Q, R, admissible_gain(A, B))
        H = 0.5 * (H + H.T)  # project works on the symmetric part; make it exact here
        np.testing.assert_array_equal(project(H, N_STATE, 1e-6), H)


def _adversarial_windows(rng: np.random.Generator):
    """(x, u, x_next, cost, gain) windows that break plain least squares."""
    A, B, Q, R = random_system(rng, 1.2)
    G = admissible_gain(A, B)
    x = rng.standard_normal((30, 2))
    quad = lambda x, u: np.einsum("ni,ij,nj->n", x, Q, x) + np.einsum("ni,ij,nj->n", u, R, u)  # noqa: E731
    # 1. no exploration: u = G x exactly, the u-monomials are linear in the x-ones (rank deficient)
    u = x @ G.T
    yield "no exploration", x, u, x @ A.T + u @ B.T, quad(x, u), G
    # 2. fewer samples than unknowns
    u = explore(x[:6] @ G.T, 0.5, rng)
    yield "6 samples", x[:6], u, x[:6] @ A.T + u @ B.T, quad(x[:6], u), G
    # 3. all states zero, actions only
    xz = np.zeros((30, 2))
    u = rng.standard_normal((30, 3))
    yield "zero states", xz, u, u @ B.T, quad(xz, u), G
    # 4. heavy noise: states and costs swamped
    u = explore(x @ G.T, 0.5, rng)
    xn = x @ A.T + u @ B.T + 3.0 * rng.standard_normal((30, 2))
    yield "heavy noise", x, u, xn, quad(x, u) + 20.0 * rng.standard_normal(30), G
    # 5. negative costs: the least-squares Q-function is negative definite
    yield "negative costs", x, u, x @ A.T + u @ B.T, -quad(x, u), G
    # 6. random costs unrelated to the data
    yield "random costs", x, u, x @ A.T + u @ B.T, rng.standard_normal(30) * 10, G


def test_projection_on_adversarial_data_keeps_h_psd_with_pd_action_block() -> None:
    rng = np.random.default_rng(8)
    indefinite = 0
    for _ in range(4):
        for name, x, u, x_next, cost, G in _adversarial_windows(rng):
            # The raw least-squares solution (independent of evaluate) is often indefinite...
            X = basis(np.hstack([x, u])) - basis(np.hstack([x_next, x_next @ G.T]))
            W_raw = np.linalg.pinv(X) @ cost
            H_raw = weights_to_H(W_raw, DIM)
            indefinite += _min_eig(H_raw) < -1e-9 or _min_eig(H_raw[N_STATE:, N_STATE:]) < 1e-3
            # ... the projected one never is, and improvement is defined and finite.
            for eps in (1e-6, 1e-3):
                H = evaluate(x, u, x_next, cost, G, 1.0, eps)
                _assert_feasible(H, eps)
                gain = improve(H, N_STATE)
                assert gain.shape == (N_ACTION, N_STATE) and np.all(np.isfinite(gain)), name
    assert indefinite >= 12  # the adversarial cases did exercise the projection


# ---------------------------------------------------------------------------------------------------
# improvement


def test_improve_gives_analytic_gain() -> None:
    # Hand case: H_uu diagonal, so gain = −H_ux / diag.
    H = np.eye(DIM)
    H[2:, 2:] = np.diag([2.0, 4.0, 5.0])
    H_ux = np.array([[1.0, -0.5], [2.0, 0.0], [0.0, 1.0]])
    H[2:, :2] = H_ux
    H[:2, 2:] = H_ux.T
    H[:2, :2] = 10 * np.eye(2)
    np.testing.assert_allclose(improve(H, N_STATE), -H_ux / np.array([[2.0], [4.0], [5.0]]), rtol=1e-14)
    # Riccati case: H built from the DARE solution gives the dlqr gain.
    rng = np.random.default_rng(9)
    for rho in (0.6, 1.4):
        A, B, Q, R = random_system(rng, rho)
        P = sla.solve_discrete_are(A, B, Q, R)
        AB = np.hstack([A, B])
        H = sla.block_diag(Q, R) + AB.T @ P @ AB
        np.testing.assert_allclose(improve(H, N_STATE), optimal_gain(A, B, Q, R), rtol=1e-8, atol=1e-10)


def test_improve_rejects_indefinite_action_block() -> None:
    H = np.eye(DIM)
    H[4, 4] = -1.0
    with pytest.raises(ValueError, match="H_uu is not positive definite"):
        improve(H, N_STATE)


# ---------------------------------------------------------------------------------------------------
# exploration


def test_explore_zero_mean_with_given_scale() -> None:
    rng = np.random.default_rng(12)
    u = np.array([1.0, -2.0, 0.5])
    scale = np.array([0.1, 1.0, 3.0])
    draws = np.array([explore(u, scale, rng) for _ in range(20000)])
    assert np.all(np.abs(draws.mean(axis=0) - u) < 4 * scale / np.sqrt(len(draws)))
    np.testing.assert_allclose(draws.std(axis=0), scale, rtol=0.03)
    np.testing.assert_array_equal(explore(u, 0.0, rng), u)
    a = explore(u, 0.5, np.random.default_rng(1))
    b = explore(u, 0.5, np.random.default_rng(1))
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="scale"):
        explore(u, -1.0, rng)
    with pytest.raises(ValueError, match="scale has shape"):
        explore(u, [1.0, 2.0], rng)
    with pytest.raises(TypeError, match="Generator"):
        explore(u, 1.0, np.random.RandomState(0))  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------------
# online class, persistence


def test_online_class_waits_for_enough_samples_and_slides_window() -> None:
    rng = np.random.default_rng(13)
    A, B, Q, R = random_system(rng, 0.9)
    G0 = admissible_gain(A, B)
    pi = PolicyIteration(N_STATE, N_ACTION, gamma=1.0, window=20, gain0=G0)
    x = rng.standard_normal(2)
    for _ in range(14):
        u = pi.act(x, 0.5, rng)
        pi.record(x, u, x @ Q @ x + u @ R @ u, A @ x + B @ u)
        x = A @ x + B @ u
        np.testing.assert_array_equal(pi.update(), G0)  # fewer than the 15 unknowns: no change
        assert pi.H is None and not pi.ready
    for _ in range(30):
        u = pi.act(x, 0.5, rng)
        pi.record(x, u, x @ Q @ x + u @ R @ u, A @ x + B @ u)
        x = A @ x + B @ u
    assert pi.n_samples == 20
    G1 = pi.update()
    # One exact Hewer step: the greedy gain of G0's Q-function.
    np.testing.assert_allclose(G1, improve(q_matrix(A, B, Q, R, G0), N_STATE), rtol=1e-8)


def test_save_load_round_trip_and_transfer(tmp_path) -> None:
    rng = np.random.default_rng(14)
    A, B, Q, R = random_system(rng, 1.2)
    trained, _ = run_online(A, B, Q, R, admissible_gain(A, B), rng, iterations=6)
    path = tmp_path / "policy.json"
    trained.save(path)
    loaded = PolicyIteration.load(path)
    np.testing.assert_array_equal(loaded.gain, trained.gain)
    np.testing.assert_array_equal(loaded.H, trained.H)
    assert (loaded.gamma, loaded.window, loaded.eps, loaded.n_samples) == (1.0, 300, 1e-6, 0)
    # Transfer: a nearby "subject" (perturbed A, B) starts from the loaded gain, which stabilises it
    # and is closer to its optimum than the generic start; policy iteration finishes the job.
    A2 = A + 0.03 * rng.standard_normal((2, 2))
    B2 = B + 0.03 * rng.standard_normal((2, 3))
    G2 = optimal_gain(A2, B2, Q, R)
    assert rel(loaded.gain, G2) < rel(admissible_gain(A2, B2), G2)
    _, errors = run_online(A2, B2, Q, R, loaded.gain, rng, iterations=6)
    assert errors[-1] < 1e-4

    data = json.loads(path.read_text())
    data["format"] = "something else"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="is not a kneecosim.policy_iteration file"):
        PolicyIteration.load(bad)
    data["format"] = "kneecosim.policy_iteration"
    data["gain"] = [[1.0, 2.0]]
    bad.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"gain0 has shape \(1, 2\), expected \(3, 2\)"):
        PolicyIteration.load(bad)


# ---------------------------------------------------------------------------------------------------
# bad input


def test_bad_shapes_raise_clear_errors() -> None:
    x = np.zeros((20, 2))
    u = np.zeros((20, 3))
    c = np.zeros(20)
    G = np.zeros((3, 2))
    with pytest.raises(ValueError, match=r"u has shape \(19, 3\), expected \(20, m\)"):
        evaluate(x, u[:-1], x, c, G)
    with pytest.raises(ValueError, match=r"x_next has shape \(20, 3\), expected \(20, 2\)"):
        evaluate(x, u, np.zeros((20, 3)), c, G)
    with pytest.raises(ValueError, match=r"cost has shape \(20, 1\), expected \(20,\)"):
        evaluate(x, u, x, c[:, None], G)
    with pytest.raises(ValueError, match=r"gain has shape \(2, 3\), expected \(3, 2\)"):
        evaluate(x, u, x, c, G.T)
    with pytest.raises(ValueError, match=r"x has shape \(20,\), expected \(N, n\)"):
        evaluate(x[:, 0], u, x, c, G)
    xn = x.copy()
    xn[3, 1] = np.nan
    with pytest.raises(ValueError, match="x_next contains non-finite"):
        evaluate(x, u, xn, c, G)
    with pytest.raises(ValueError, match="gamma = 1.5"):
        evaluate(x, u, x, c, G, gamma=1.5)
    with pytest.raises(ValueError, match=r"W has shape \(14,\), expected \(15,\)"):
        weights_to_H(np.zeros(14), 5)
    with pytest.raises(ValueError, match="not symmetric"):
        H_to_weights(np.triu(np.ones((5, 5))))
    with pytest.raises(ValueError, match="n = 5 state dimensions"):
        improve(np.eye(5), 5)
    with pytest.raises(ValueError, match=r"H has shape \(5, 4\)"):
        project(np.zeros((5, 4)), 2)
    with pytest.raises(ValueError, match="eps = 0.0"):
        project(np.eye(5), 2, 0.0)
    pi = PolicyIteration()
    with pytest.raises(ValueError, match=r"x has shape \(3,\), expected \(2,\)"):
        pi.record(np.zeros(3), np.zeros(3), 0.0, np.zeros(2))
    with pytest.raises(ValueError, match="window = 10"):
        PolicyIteration(window=10)
    with pytest.raises(ValueError, match=r"gain0 has shape \(2, 3\)"):
        PolicyIteration(gain0=np.zeros((2, 3)))
