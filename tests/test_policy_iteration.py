"""Policy iteration against python-control's dlqr, scipy's Lyapunov solver and closed forms.

Systems ``x' = A x + B u + w`` with 2 states and 3 inputs, stage cost ``xᵀRx x + uᵀRu u``.
``control.dlqr`` returns K for ``u = −K x``; our gains are for ``u = G x``, so the oracle is ``G* = −K``.
The discounted problem ``Σ γ^k U`` is the undiscounted one of ``(√γ A, √γ B)``, so its oracle is
``dlqr(√γ A, √γ B, Rx, Ru)``.

The acceptance test of issue 11 (item 6) is ``test_acceptance_*``; ``python -m tests.test_policy_iteration``
(from the repository root) prints the measured table of ``docs/policy-iteration.md`` §6.
"""

from __future__ import annotations

import sys

import control
import numpy as np
import pytest
import scipy.linalg as sla

from kneecosim.tuner.policy_iteration import (
    H_to_weights,
    PolicyIteration,
    PolicyUpdate,
    basis,
    bellman_fit,
    evaluate,
    explore,
    improve,
    monomial_map,
    n_weights,
    normal_equations,
    policy_map,
    project,
    solve_normal_equations,
    sums_from_samples,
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


def value_matrix(A, B, Q, R, G, gamma: float = 1.0) -> np.ndarray:
    """P of the policy u = G x: P = Q + GᵀRG + γ (A + BG)ᵀ P (A + BG)."""
    Acl = np.sqrt(gamma) * (A + B @ G)
    return sla.solve_discrete_lyapunov(Acl.T, Q + G.T @ R @ G)


def q_matrix(A, B, Q, R, G, gamma: float = 1.0) -> np.ndarray:
    """Exact Q-function matrix of the policy u = G x: diag(Q, R) + γ [A B]ᵀ P [A B]."""
    P = value_matrix(A, B, Q, R, G, gamma)
    AB = np.hstack([A, B])
    return sla.block_diag(Q, R) + gamma * AB.T @ P @ AB


def rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def quad(x: np.ndarray, u: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    return np.einsum("ni,ij,nj->n", x, Q, x) + np.einsum("ni,ij,nj->n", u, R, u)


def random_batch(rng, A, B, G, N, explore_sd=0.5, noise_sd=0.0):
    """N transitions from random states, behaviour u = G x + exploration, process noise w."""
    x = rng.standard_normal((N, A.shape[0]))
    u = x @ G.T + explore_sd * rng.standard_normal((N, B.shape[1]))
    x_next = x @ A.T + u @ B.T + noise_sd * rng.standard_normal((N, A.shape[0]))
    return x, u, x_next


SYSTEMS = [(seed, rho) for seed, rho in enumerate((0.5, 0.8, 0.95, 1.1, 1.3, 1.6))]


# ---------------------------------------------------------------------------------------------------
# basis, weights, the policy map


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
    # The constant option appends a 1, for one vector and for a batch.
    np.testing.assert_array_equal(basis(np.arange(1.0, 6.0), constant=True)[-1], 1.0)
    assert basis(np.ones((7, DIM)), constant=True).shape == (7, 16)


def test_policy_map_and_monomial_map_are_exact_linear_maps_of_monomials() -> None:
    """φ([x; Gx]) = M(G) ψ(x) and φ(T v) = monomial_map(T) φ(v), for random G, T, x, v."""
    rng = np.random.default_rng(1)
    for _ in range(5):
        G = rng.standard_normal((N_ACTION, N_STATE))
        x = rng.standard_normal((30, N_STATE))
        M = policy_map(G)
        assert M.shape == (n_weights(DIM), n_weights(N_STATE))
        np.testing.assert_allclose(basis(np.hstack([x, x @ G.T])), basis(x) @ M.T, rtol=1e-12, atol=1e-12)
        T = rng.standard_normal((3, 4))
        v = rng.standard_normal((30, 4))
        np.testing.assert_allclose(basis(v @ T.T), basis(v) @ monomial_map(T).T, rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------------------------------------
# policy evaluation (batch) and the choice of estimator


@pytest.mark.parametrize("method, constant", [("brm", False), ("lstd", False), ("lstd", True), ("model", True)])
@pytest.mark.parametrize("seed, rho", SYSTEMS)
def test_evaluate_recovers_exact_q_function_of_policy(seed: int, rho: float, method: str, constant: bool) -> None:
    """Noise-free data from any behaviour: H equals the Lyapunov-based Q-matrix of the evaluated gain,
    for every estimator (they differ only with noise), discounted and undiscounted."""
    rng = np.random.default_rng(100 + seed)
    A, B, Q, R = random_system(rng, rho)
    for gamma in (1.0, 0.9):
        G = admissible_gain(A, B, gamma)
        x, u, x_next = random_batch(rng, A, B, G, 60)
        H = evaluate(x, u, x_next, quad(x, u, Q, R), G, gamma, method=method, constant=constant)
        np.testing.assert_allclose(H, q_matrix(A, B, Q, R, G, gamma), rtol=1e-8, atol=1e-8)


def test_bellman_residual_is_biased_under_noise_lstd_and_model_are_consistent() -> None:
    """Why not the paper's W = X†Y: with process noise the Bellman-residual regressor φ(x', Gx') is
    noisy (errors in variables), and its least squares converges to a wrong H. LSTD-Q (instrument
    φ(z)) and the model form are consistent; without the constant LSTD-Q keeps a bias (the noise's
    constant γ/(1−γ) tr(PΣ) leaks into H). 100000 transitions, w SD 0.3, exploration SD 1."""
    rng = np.random.default_rng(3)
    A, B, Q, R = random_system(rng, 0.9)
    gamma = 0.8
    G = optimal_gain(A, B, Q, R, gamma)
    x, u, x_next = random_batch(rng, A, B, np.zeros((3, 2)), 100000, explore_sd=1.0, noise_sd=0.3)
    c = quad(x, u, Q, R)
    H_true = q_matrix(A, B, Q, R, G, gamma)
    errors = {
        (m, k): rel(evaluate(x, u, x_next, c, G, gamma, method=m, constant=k), H_true)
        for m, k in (("brm", False), ("brm", True), ("lstd", False), ("lstd", True), ("model", True))
    }
    assert errors["brm", False] > 0.5 and errors["brm", True] > 0.5  # measured 0.81, 0.84
    assert errors["lstd", False] > 0.03  # measured 0.043
    assert errors["lstd", True] < 0.01  # measured 0.005
    assert errors["model", True] < 0.01


def test_constant_term_is_the_noise_offset_and_handles_gamma_one() -> None:
    """With noise, Q_G = zᵀHz + γ/(1−γ) tr(P_G Σ_w): the estimated cost per step ρ = (1 − γ) × constant
    equals γ tr(P_G Σ_w); at γ = 1 the same column estimates the average cost tr(P_G Σ_w) of the
    average-cost Bellman equation (the discounted constant's column (1 − γ) would vanish)."""
    rng = np.random.default_rng(4)
    A, B, Q, R = random_system(rng, 0.7)
    sigma = 0.3
    for gamma in (0.8, 1.0):
        G = admissible_gain(A, B, gamma)
        pi = PolicyIteration(gamma=gamma, gain0=G)
        x = rng.standard_normal(2)
        for _ in range(5000):
            u = pi.act(x, 1.0, rng)
            x_next = A @ x + B @ u + sigma * rng.standard_normal(2)
            pi.record(x, u, x @ Q @ x + u @ R @ u, x_next)
            x = x_next
        H, rho = pi.evaluate(G)
        P = value_matrix(A, B, Q, R, G, gamma)
        assert rho == pytest.approx(gamma * sigma**2 * np.trace(P), rel=0.03)  # measured 0.5 %, 0.7 %
        assert rel(H, q_matrix(A, B, Q, R, G, gamma)) < 0.02  # measured 0.3 %, 0.8 %


def test_solve_normal_equations_is_scale_invariant_and_reports_conditioning() -> None:
    """Equilibration: rescaling the unknowns (units) changes θ by exactly that scaling, and the
    condition number reported is that of the equilibrated matrix, not of the units."""
    rng = np.random.default_rng(5)
    A = rng.standard_normal((6, 6)) + 6 * np.eye(6)
    b = rng.standard_normal(6)
    s = 10.0 ** rng.uniform(-4, 4, 6)
    theta, cond = solve_normal_equations(A, b, np.ones(6), np.ones(6), ridge=0.0)
    np.testing.assert_allclose(theta, np.linalg.solve(A, b), rtol=1e-12)
    theta_s, cond_s = solve_normal_equations(A / s, b, np.ones(6), 1 / s, ridge=0.0)
    np.testing.assert_allclose(theta_s, theta * s, rtol=1e-10)
    assert cond_s == pytest.approx(cond, rel=1e-10) and cond < 10
    # A singular system gives a finite, ridge-regularised answer and an infinite-ish condition number.
    Z = np.zeros((6, 6))
    Z[:3, :3] = np.eye(3)
    theta, cond = solve_normal_equations(Z, np.ones(6), np.ones(6), np.ones(6))
    assert np.all(np.isfinite(theta)) and cond > 1e12


@pytest.mark.parametrize("seed, rho", SYSTEMS)
def test_functional_loop_is_monotone_and_admissible(seed: int, rho: float) -> None:
    """evaluate + improve by hand (Hewer's algorithm): every policy stabilises, P decreases."""
    rng = np.random.default_rng(11 + seed)
    A, B, Q, R = random_system(rng, rho)
    G = admissible_gain(A, B)
    _, P_star, _ = control.dlqr(A, B, Q, R)
    traces = []
    for _ in range(8):
        x, u, x_next = random_batch(rng, A, B, G, 40, explore_sd=0.3)
        G = improve(evaluate(x, u, x_next, quad(x, u, Q, R), G), N_STATE)
        assert max(abs(np.linalg.eigvals(A + B @ G))) < 1
        traces.append(np.trace(value_matrix(A, B, Q, R, G)))
    assert all(b <= a * (1 + 1e-9) for a, b in zip(traces, traces[1:], strict=False))
    assert traces[-1] == pytest.approx(np.trace(P_star), rel=1e-9)
    assert rel(G, optimal_gain(A, B, Q, R)) < 1e-6


# ---------------------------------------------------------------------------------------------------
# the recursive statistics


def _feed(pi: PolicyIteration, rng, A, B, Q, R, N: int, noise_sd: float = 0.3):
    """N transitions of one trajectory into ``pi`` (behaviour: its gain + exploration); returns them."""
    xs, us, xns, cs = [], [], [], []
    x = rng.standard_normal(2)
    for _ in range(N):
        u = pi.act(x, 1.0, rng)
        x_next = A @ x + B @ u + noise_sd * rng.standard_normal(2)
        c = float(x @ Q @ x + u @ R @ u)
        pi.record(x, u, c, x_next)
        xs.append(x)
        us.append(u)
        xns.append(x_next)
        cs.append(c)
        x = x_next
    return np.array(xs), np.array(us), np.array(xns), np.array(cs)


@pytest.mark.parametrize("forgetting", [1.0, 0.97])
def test_recursive_statistics_equal_batch_weighted_least_squares(forgetting: float) -> None:
    """The running sums give, for any gain, the normal equations, solution and Bellman fit of the
    batch weighted least squares on the stored samples with weights λ^age, to ~1e-10."""
    rng = np.random.default_rng(21)
    A, B, Q, R = random_system(rng, 0.9)
    gamma = 0.8
    pi = PolicyIteration(gamma=gamma, forgetting=forgetting, gain0=admissible_gain(A, B, gamma))
    x, u, x_next, c = _feed(pi, rng, A, B, Q, R, 120)
    w = forgetting ** np.arange(len(c))[::-1]
    assert pi.effective_samples == pytest.approx(w.sum(), rel=1e-12)
    batch = sums_from_samples(x, u, x_next, c, w)
    mine = pi.sums
    for name in ("zz", "zp", "pp", "zc", "pc", "cc", "xz"):
        np.testing.assert_allclose(getattr(mine, name), getattr(batch, name), rtol=1e-11, err_msg=name)
    Z = basis(np.hstack([x, u]), constant=True)
    for G in (np.zeros((3, 2)), admissible_gain(A, B, gamma), optimal_gain(A, B, Q, R, gamma),
              rng.standard_normal((3, 2))):
        X = Z - gamma * basis(np.hstack([x_next, x_next @ G.T]), constant=True)
        X[:, -1] = 1.0
        A_lstd, b_lstd = normal_equations(mine, G, gamma, "lstd")
        np.testing.assert_allclose(A_lstd, (Z * w[:, None]).T @ X, rtol=1e-10, atol=1e-10 * np.abs(A_lstd).max())
        np.testing.assert_allclose(b_lstd, (Z * w[:, None]).T @ c, rtol=1e-10)
        A_brm, b_brm = normal_equations(mine, G, gamma, "brm")
        np.testing.assert_allclose(A_brm, (X * w[:, None]).T @ X, rtol=1e-10, atol=1e-10 * np.abs(A_brm).max())
        np.testing.assert_allclose(b_brm, (X * w[:, None]).T @ c, rtol=1e-10)
        # LSTD solution from the sums = the weighted instrumental-variable solution on the samples
        theta = np.linalg.solve((Z * w[:, None]).T @ X, (Z * w[:, None]).T @ c)
        np.testing.assert_allclose(
            np.linalg.solve(A_lstd, b_lstd), theta, rtol=1e-8, atol=1e-10 * np.abs(theta).max()
        )
        # Bellman R² from the sums = the weighted R² on the samples
        r = c - X @ theta
        cbar = (w @ c) / w.sum()
        r2 = 1 - (w @ r**2) / (w @ (c - cbar) ** 2)
        assert bellman_fit(mine, G, gamma, theta) == pytest.approx(r2, abs=1e-10)
        # The model form: its regressor E[X | z] under the weighted least-squares linear model
        zx = np.hstack([x, u])
        F = np.linalg.lstsq(zx * np.sqrt(w)[:, None], x_next * np.sqrt(w)[:, None], rcond=None)[0].T
        res = x_next - zx @ F.T
        Sw = (res * w[:, None]).T @ res / (w.sum() - DIM)
        mean_next = zx @ F.T
        i, j = np.triu_indices(2)
        Epsi = basis(mean_next) + Sw[i, j]
        Xm = Z - gamma * np.hstack([Epsi @ policy_map(G).T, np.zeros((len(c), 1))])
        A_model, _ = normal_equations(mine, G, gamma, "model")
        np.testing.assert_allclose(A_model, (Z * w[:, None]).T @ Xm, rtol=1e-9, atol=1e-9 * np.abs(A_model).max())


def test_record_is_constant_time_and_stores_no_samples() -> None:
    """The state is a fixed set of arrays whatever the number of samples (no growing lists)."""
    pi = PolicyIteration()
    rng = np.random.default_rng(22)
    sizes = []
    for k in range(300):
        pi.record(rng.standard_normal(2), rng.standard_normal(3), 1.0, rng.standard_normal(2))
        if k in (10, 299):
            sizes.append(sum(np.asarray(v).nbytes for v in vars(pi).values() if isinstance(v, np.ndarray)))
    assert sizes[0] == sizes[1] and pi.n_samples == 300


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
# improvement and exploration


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
# the online class


@pytest.mark.parametrize("method", ["model", "lstd"])
@pytest.mark.parametrize("seed, rho", SYSTEMS)
def test_online_policy_iteration_converges_to_dlqr_on_general_systems(seed: int, rho: float, method: str) -> None:
    """Stable and unstable A (unknown to the learner), from an admissible start, episodes of 10 steps:
    one update per sample, and the gain is the (discounted and undiscounted) dlqr gain to 1e-6."""
    rng = np.random.default_rng(seed)
    A, B, Q, R = random_system(rng, rho)
    for gamma in (1.0, 0.9):
        G0 = admissible_gain(A, B, gamma)
        G_star = optimal_gain(A, B, Q, R, gamma)
        assert rel(G0, G_star) > 0.1  # the start is genuinely suboptimal
        pi = PolicyIteration(gamma=gamma, gain0=G0, method=method)
        for _ in range(6):
            _feed(pi, rng, A, B, Q, R, 10, noise_sd=0.0)
            for _ in range(10):
                pi.update()
        assert rel(pi.gain, G_star) < 1e-6


def test_update_waits_for_samples_and_excitation_then_improves_at_once() -> None:
    rng = np.random.default_rng(13)
    A, B, Q, R = random_system(rng, 0.9)
    G0 = admissible_gain(A, B)
    pi = PolicyIteration(gamma=1.0, gain0=G0)
    assert pi.n_unknowns == 16 and pi.min_samples == 16
    # Without exploration u = G0 x: the u-monomials are combinations of the x-ones, nothing to learn.
    x = rng.standard_normal(2)
    for _ in range(30):
        u = pi.act(x)
        pi.record(x, u, x @ Q @ x + u @ R @ u, A @ x + B @ u)
        x = A @ x + B @ u + 0.1 * rng.standard_normal(2)
        report = pi.update()
        assert not report.improved and report.proposed is None
        np.testing.assert_array_equal(report.gain, G0)
    assert report.reason == "too little excitation" and report.excitation < pi.min_excitation
    pi.clear()
    assert pi.n_samples == 0 and pi.effective_samples == 0
    for k in range(1, 21):
        u = pi.act(x, 0.5, rng)
        pi.record(x, u, x @ Q @ x + u @ R @ u, A @ x + B @ u)
        x = A @ x + B @ u
        report = pi.update()
        if k < 16:
            assert report.reason == "too few samples" and not report.improved
            np.testing.assert_array_equal(pi.gain, G0)
    # From the 16th sample on (as many as unknowns), noise-free: policy iteration to the optimum at once.
    assert isinstance(report, PolicyUpdate) and report.improved and report.converged
    assert report.effective_samples == 20 and report.excitation >= pi.min_excitation
    assert report.bellman_r2 == pytest.approx(1.0, abs=1e-9)
    assert rel(pi.gain, optimal_gain(A, B, Q, R)) < 1e-8
    np.testing.assert_allclose(pi.H, q_matrix(A, B, Q, R, pi.gain), rtol=1e-7, atol=1e-8)
    assert pi.bellman_r2(pi.H) == pytest.approx(1.0, abs=1e-9)


def test_accept_hook_can_veto_and_set_gain_follows_the_caller() -> None:
    rng = np.random.default_rng(14)
    A, B, Q, R = random_system(rng, 0.8)
    pi = PolicyIteration(gamma=0.8)
    _feed(pi, rng, A, B, Q, R, 30, noise_sd=0.0)
    seen = []
    report = pi.update(accept=lambda old, new: seen.append((old, new)) or False)
    G_star = optimal_gain(A, B, Q, R, 0.8)
    assert not report.improved and report.reason == "rejected by the caller"
    np.testing.assert_array_equal(report.gain, np.zeros((3, 2)))
    np.testing.assert_array_equal(pi.gain, np.zeros((3, 2)))
    assert rel(report.proposed, G_star) < 1e-8 and report.change == pytest.approx(1.0)
    np.testing.assert_array_equal(seen[0][0], np.zeros((3, 2)))
    np.testing.assert_array_equal(seen[0][1], report.proposed)
    # The caller takes half the step (its trust region); the statistics stay valid for the next update.
    pi.set_gain(0.5 * report.proposed)
    report = pi.update()
    assert report.improved and rel(pi.gain, G_star) < 1e-8 and report.iterations <= 6


# ---------------------------------------------------------------------------------------------------
# THE acceptance test (issue 11, item 6)
#
# x' = x + B u + w, n = 2, m = 3, one sample per update: act with the current gain + exploration,
# observe x', record, update. From a zero gain (admissible for γ < 1: the spectral radius of √γ·I is
# √γ < 1, so the discounted cost of u = 0 is finite; at γ = 1 it is not, and zero is no start).
#
# Cases: four random B (standard normal) with random SPD Rx, Ru, and the tuner's case: Rx = diag(1, 1),
# Ru = diag(1e-4, 1, 0.1) and a B with the tuner's column scales (deg or % per N·m/rad ~ 0.02-0.03, per
# N·m·s/rad ~ 0.5-0.8, per deg of θe ~ 0.5-1.2): its gain entries span 3 orders of magnitude, so
# equilibration matters, and the error is asserted both in raw units (where the ΔK row dominates) and
# with each row in units of its exploration. Exploration: SD 1/‖B_j‖ on action j, i.e. each action
# moves the state by SD 1 along its column (exploration of order 1 in state units). x0 ~ N(0, I).
#
# Noise: w SD 0.1 per state (an exploration-to-noise ratio of about 12 per state component). This is
# the largest of the levels we measured (0.05, 0.1, 0.2, 0.3) at which *every* seed is within 10 % at
# sample 40; at SD 0.2 the median error at sample 40 is 3 % but 7 of 100 runs (γ = 0.8) exceed 10 %,
# the worst 20 % (docs §6). That is a statistical limit, not a defect: the gain error of a least-squares
# estimate from N samples scales as σ_w / (σ_explore √N), and with the 6 unknowns of B the least-squares
# estimate is already the minimum-variance unbiased one for Gaussian noise. The learner is told the
# known structure of the error dynamics, A = I (``state_matrix``), as the tuner can be; without it,
# and for the model-free LSTD-Q, the measured limits are in docs §6.

TUNER_CASE = (
    np.array([[0.03, -0.5, 1.2], [-0.02, 0.8, 0.5]]),
    np.diag([1.0, 1.0]),
    np.diag([1e-4, 1.0, 0.1]),
)
ACCEPT_SEEDS = range(20)
ACCEPT_NOISE_SD = 0.1
ACCEPT_AT, ACCEPT_UNTIL, ACCEPT_TOL = 40, 60, 0.10


def acceptance_case(index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Case 0-3: random B ~ N(0, 1), Rx = MMᵀ + I/2, Ru = MMᵀ + I/2; case 4: the tuner's."""
    if index == 4:
        return TUNER_CASE
    rng = np.random.default_rng(index)
    B = rng.standard_normal((2, 3))
    M = rng.standard_normal((2, 2))
    Rx = M @ M.T + 0.5 * np.eye(2)
    M = rng.standard_normal((3, 3))
    Ru = M @ M.T + 0.5 * np.eye(3)
    return B, Rx, Ru


def online_from_zero(
    B, Rx, Ru, gamma: float, noise_sd: float, seed: int, horizon: int = ACCEPT_UNTIL, **options
) -> tuple[np.ndarray, np.ndarray]:
    """Relative Frobenius error of the gain in use after each of ``horizon`` samples (one update each),
    in the actions' units and with each action's row in units of its exploration SD (row j × ‖B_j‖),
    where the tuner case's ΔB and Δθe rows weigh as much as its ΔK row."""
    rng = np.random.default_rng(seed)
    G_star = optimal_gain(np.eye(2), B, Rx, Ru, gamma)
    explore_sd = 1.0 / np.linalg.norm(B, axis=0)
    row = 1.0 / explore_sd[:, None]
    pi = PolicyIteration(N_STATE, N_ACTION, gamma=gamma, **options)
    x = rng.standard_normal(2)
    errors, scaled = np.empty(horizon), np.empty(horizon)
    for k in range(horizon):
        u = pi.act(x, explore_sd, rng)
        x_next = x + B @ u + noise_sd * rng.standard_normal(2)
        pi.record(x, u, x @ Rx @ x + u @ Ru @ u, x_next)
        pi.update()
        errors[k] = rel(pi.gain, G_star)
        scaled[k] = rel(row * pi.gain, row * G_star)
        x = x_next
    return errors, scaled


def samples_to_tolerance(errors: np.ndarray, tol: float = ACCEPT_TOL) -> int | None:
    """First sample count from which the error stays within ``tol`` to the end (None if never)."""
    ok = errors <= tol
    for k in range(len(ok)):
        if ok[k:].all():
            return k + 1
    return None


MAKE_TEST_SEEDS = range(4)
"""The seeds of the one case ``make test`` runs (the claim, every one of the 20 seeds, is the acceptance tier's)."""


def _acceptance_cases() -> list:
    """Every (case, γ, noise) of the sweep with its 20 seeds, in ``make check`` (the acceptance tier: the claim is
    about every seed); ``make test`` runs the tuner's case, noisy, at the tuner's γ, on its first
    :data:`MAKE_TEST_SEEDS` (the same path, a fifth of the samples: 2 s instead of 11 on this machine)."""
    cases = [pytest.param(4, 0.8, ACCEPT_NOISE_SD, MAKE_TEST_SEEDS,
                          id=f"4-0.8-noisy-first-{len(MAKE_TEST_SEEDS)}-seeds")]
    for case in range(5):
        for gamma in (0.8, 0.95):
            for noise_sd, noise in ((0.0, "noise-free"), (ACCEPT_NOISE_SD, "noisy")):
                cases.append(pytest.param(case, gamma, noise_sd, ACCEPT_SEEDS, marks=pytest.mark.acceptance,
                                          id=f"{case}-{gamma}-{noise}"))
    return cases


@pytest.mark.parametrize("case, gamma, noise_sd, seeds", _acceptance_cases())
def test_acceptance_online_pi_from_zero_reaches_dlqr_within_40_samples(case: int, gamma: float, noise_sd: float,
                                                                       seeds: range):
    B, Rx, Ru = acceptance_case(case)
    late, late_scaled = [], []
    for seed in seeds:
        errors, scaled = online_from_zero(B, Rx, Ru, gamma, noise_sd, 1000 * case + seed, state_matrix=np.eye(2))
        late.append(errors[ACCEPT_AT - 1 :].max())  # within 10 % at sample 40 and up to sample 60
        late_scaled.append(scaled[ACCEPT_AT - 1 :].max())
    assert max(late) <= ACCEPT_TOL, f"seeds beyond 10 % from sample 40 on: {np.round(late, 3)}"
    assert max(late_scaled) <= ACCEPT_TOL, f"seeds beyond 10 % (scaled rows): {np.round(late_scaled, 3)}"


@pytest.mark.acceptance
def test_acceptance_model_free_lstd_without_noise() -> None:
    """The model-free LSTD-Q (no transition model, no known A) meets the same test noise-free (it is
    exact with the 16 samples that determine the 16 unknowns); with noise it does not (docs §6)."""
    for case in range(5):
        B, Rx, Ru = acceptance_case(case)
        for seed in range(10):
            errors, _ = online_from_zero(B, Rx, Ru, 0.8, 0.0, 1000 * case + seed, method="lstd")
            assert errors[ACCEPT_AT - 1 :].max() < 1e-6


@pytest.mark.parametrize("seeds", [
    pytest.param(range(1), id="one-seed"),  # make test: the path, both forgettings, 3 s
    pytest.param(range(5), marks=pytest.mark.acceptance, id="five-seeds"),  # the claim over seeds: 14 s
])
def test_forgetting_follows_a_plant_change(seeds: range) -> None:
    """B changes at sample 100 (the moving target): with λ = 0.95 (memory ~20 samples) the gain is
    within 10 % of the new dlqr gain 100 samples later, with λ = 1 the old data keep it far away; for every one
    of five seeds in the acceptance tier, the first in ``make test``."""
    B1, Rx, Ru = acceptance_case(1)
    B2 = B1 + 0.6 * np.random.default_rng(77).standard_normal((2, 3))
    gamma = 0.8
    G2 = optimal_gain(np.eye(2), B2, Rx, Ru, gamma)
    assert rel(optimal_gain(np.eye(2), B1, Rx, Ru, gamma), G2) > 0.5
    final = {}
    for lam in (1.0, 0.95):
        final[lam] = []
        for seed in seeds:
            rng = np.random.default_rng(seed)
            pi = PolicyIteration(gamma=gamma, forgetting=lam, state_matrix=np.eye(2))
            x = rng.standard_normal(2)
            for k in range(200):
                B = B1 if k < 100 else B2
                u = pi.act(x, 1.0 / np.linalg.norm(B, axis=0), rng)
                x_next = x + B @ u + ACCEPT_NOISE_SD * rng.standard_normal(2)
                pi.record(x, u, x @ Rx @ x + u @ Ru @ u, x_next)
                pi.update()
                x = x_next
            final[lam].append(rel(pi.gain, G2))
    assert max(final[0.95]) < 0.10
    assert min(final[1.0]) > 0.5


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
    with pytest.raises(ValueError, match=r"gamma = 1.5 must be in \(0, 1\]"):
        evaluate(x, u, x, c, G, gamma=1.5)
    with pytest.raises(ValueError, match=r"method = 'svd' must be one of model, lstd, brm"):
        evaluate(x, u, x, c, G, method="svd")  # type: ignore[arg-type]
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
    with pytest.raises(ValueError, match=r"scale = \[ 1. -1.  1.  1.  1.\] must be positive"):
        project(np.eye(5), 2, 1e-6, scale=[1, -1, 1, 1, 1])
    with pytest.raises(ValueError, match=r"gain has shape \(3,\), expected \(m, n\)"):
        policy_map(np.zeros(3))


def test_bad_online_arguments_name_the_thing_its_value_and_what_is_allowed() -> None:
    pi = PolicyIteration()
    with pytest.raises(ValueError, match=r"x has shape \(3,\), expected \(2,\)"):
        pi.record(np.zeros(3), np.zeros(3), 0.0, np.zeros(2))
    with pytest.raises(ValueError, match="cost contains non-finite"):
        pi.record(np.zeros(2), np.zeros(3), np.inf, np.zeros(2))
    with pytest.raises(ValueError, match=r"gain has shape \(2, 3\), expected \(3, 2\)"):
        pi.set_gain(np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"gain0 has shape \(2, 3\)"):
        PolicyIteration(gain0=np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"forgetting = 1.2 must be in \(0, 1\]"):
        PolicyIteration(forgetting=1.2)
    with pytest.raises(ValueError, match=r"forgetting = 0.9 keeps at most 1/\(1 - forgetting\) = 10 effective "
                       r"samples, fewer than min_samples = 16"):
        PolicyIteration(forgetting=0.9)
    with pytest.raises(ValueError, match="min_samples = 10 is below the 16 unknowns"):
        PolicyIteration(min_samples=10)
    with pytest.raises(ValueError, match=r"min_excitation = 1.5 must be in \[0, 1\)"):
        PolicyIteration(min_excitation=1.5)
    with pytest.raises(ValueError, match="n = 0 must be a positive integer"):
        PolicyIteration(n=0)
    with pytest.raises(ValueError, match="max_iterations = 0 must be a positive integer"):
        PolicyIteration(max_iterations=0)
    with pytest.raises(ValueError, match=r"state_matrix has shape \(3, 3\), expected \(2, 2\)"):
        PolicyIteration(state_matrix=np.eye(3))
    with pytest.raises(ValueError, match="state_matrix is used by method 'model' only, not by method = 'lstd'"):
        PolicyIteration(method="lstd", state_matrix=np.eye(2))
    with pytest.raises(ValueError, match=r"gamma = 0.0 must be in \(0, 1\]"):
        PolicyIteration(gamma=0.0)


# ---------------------------------------------------------------------------------------------------
# the measured table of docs/policy-iteration.md §6: python -m tests.test_policy_iteration


def _table() -> None:  # pragma: no cover - a report, run by hand
    variants = {
        "model, A = I known": {"state_matrix": np.eye(2)},
        "model, A estimated": {},
        "LSTD-Q (model-free)": {"method": "lstd"},
    }
    print("## Acceptance configuration (model, A = I known): samples until the error stays within 10 %")
    print("(to sample 60; median and worst of 20 seeds; error at sample 40: median / worst)\n")
    print("| case | γ | noise SD | samples to 10 %: median | worst | error at 40: median | worst |")
    print("|---|---|---|---|---|---|---|")
    for case in range(5):
        B, Rx, Ru = acceptance_case(case)
        for gamma in (0.8, 0.95):
            for noise in (0.0, ACCEPT_NOISE_SD):
                runs = [online_from_zero(B, Rx, Ru, gamma, noise, 1000 * case + s, state_matrix=np.eye(2))[0]
                        for s in ACCEPT_SEEDS]
                n = [samples_to_tolerance(e) or 99 for e in runs]
                e40 = [e[ACCEPT_AT - 1] for e in runs]
                name = "tuner" if case == 4 else f"random {case}"
                print(f"| {name} | {gamma} | {noise} | {int(np.median(n))} | {max(n) if max(n) < 99 else '> 60'} "
                      f"| {np.median(e40):.3f} | {max(e40):.3f} |", flush=True)
    print("\n## Noise sweep (γ = 0.8, 5 cases × 20 seeds): runs within 10 % from sample 40 to 60\n")
    print("(in parentheses: median and worst error at sample 40)\n")
    print("| estimator | " + " | ".join(f"noise SD {s}" for s in (0.0, 0.05, 0.1, 0.2, 0.3)) + " |")
    print("|---|" + "---|" * 5)
    for label, options in variants.items():
        cells = []
        for noise in (0.0, 0.05, 0.1, 0.2, 0.3):
            late, e40 = [], []
            for case in range(5):
                B, Rx, Ru = acceptance_case(case)
                for s in ACCEPT_SEEDS:
                    with np.errstate(all="ignore"):
                        e = online_from_zero(B, Rx, Ru, 0.8, noise, 1000 * case + s, **options)[0]
                    late.append(np.nan_to_num(e[ACCEPT_AT - 1 :].max(), nan=np.inf))
                    e40.append(e[ACCEPT_AT - 1])
            e40 = np.nan_to_num(np.array(e40), nan=np.inf)
            cells.append(f"{sum(v <= ACCEPT_TOL for v in late)}/100 ({np.median(e40):.3f}, {np.max(e40):.3g})")
        print(f"| {label} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":  # pragma: no cover
    _table()
    sys.exit(0)
