"""Approximate policy iteration on a quadratic Q-function, one instance per FSM phase.

State ``x = [ΔP (deg), ΔD (% of cycle)]`` (n = 2), action ``u = [ΔK, ΔB, Δθe]`` (m = 3), ``z = [x; u]``,
``Q(x, u) = zᵀ H z (+ a constant)``. The derivation and the design choices are in
``docs/policy-iteration.md``:

- §1 basis and the W <-> H map (:func:`basis`, :func:`weights_to_H`, :func:`H_to_weights`);
- §2 the policy map ``φ(x', G x') = M(G) ψ(x')`` (:func:`policy_map`) and the recursive sums;
- §3 the evaluation: Bellman-residual least squares, LSTD-Q and LSTD-Q under a least-squares linear
  transition model (the default), the constant term, equilibration and ridge (:func:`evaluate`,
  :func:`normal_equations`, :func:`transition_model`, :func:`solve_q`);
- §4 the projection onto ``{H − diag(0, εI) ⪰ 0}`` (:func:`project`);
- §5 readiness (excitation), the inner policy-iteration loop and forgetting (:class:`PolicyIteration`);
- §6 the acceptance test and its measured results (``tests/test_policy_iteration.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike

from kneecosim.checks import check_choice, check_int, check_number

Method = Literal["model", "lstd", "brm"]
_METHODS = ("model", "lstd", "brm")


# ---------------------------------------------------------------------------------------------------
# validation helpers


def _as_finite(name: str, value: ArrayLike, shape: tuple[int | str, ...]) -> np.ndarray:
    """``value`` as a finite float array of ``shape`` (a str entry is a free dimension, named in errors)."""
    arr = np.asarray(value, dtype=float)
    ok = arr.ndim == len(shape) and all(
        isinstance(e, str) or e == s for e, s in zip(shape, arr.shape, strict=True)
    )
    if not ok:
        expected = "(" + ", ".join(str(e) for e in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ValueError(f"{name} has shape {arr.shape}, expected {expected}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    return arr


def _check_gamma(gamma: float) -> float:
    return check_number("gamma", gamma, 0.0, 1.0, low_open=True, what="")


def _check_eps(eps: float) -> float:
    return check_number("eps", eps, 0.0, low_open=True)


def _check_method(method: str) -> Method:
    return check_choice("method", method, _METHODS)  # type: ignore[return-value]


def _check_int(name: str, value: int, low: int) -> int:
    return check_int(name, value, low)


def _check_square_symmetric(H: ArrayLike, name: str = "H") -> np.ndarray:
    H = np.asarray(H, dtype=float)
    if H.ndim != 2 or H.shape[0] != H.shape[1] or H.shape[0] < 2:
        raise ValueError(f"{name} has shape {H.shape}, expected a square (d, d) matrix with d >= 2")
    if not np.all(np.isfinite(H)):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    scale = max(1.0, float(np.max(np.abs(H))))
    asym = float(np.max(np.abs(H - H.T)))
    if asym > 1e-9 * scale:
        raise ValueError(f"{name} is not symmetric (max |H - H^T| = {asym:.3g})")
    return 0.5 * (H + H.T)


def _check_split(n: int, dim: int) -> int:
    if isinstance(n, bool) or int(n) != n or not (1 <= int(n) < dim):
        raise ValueError(f"n = {n} state dimensions is not allowed for a {dim}x{dim} H: need 1 <= n < {dim}")
    return int(n)


@lru_cache(maxsize=32)
def _triu(dim: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.triu_indices(dim)``, cached (read-only): the order of the monomials everywhere."""
    i, j = np.triu_indices(dim)
    i.flags.writeable = False
    j.flags.writeable = False
    return i, j


def n_weights(dim: int) -> int:
    """Number of quadratic monomials of a ``dim``-vector: ``dim (dim + 1) / 2``."""
    return dim * (dim + 1) // 2


# ---------------------------------------------------------------------------------------------------
# basis, the W <-> H map and the policy map M(G)


def basis(z: ArrayLike, constant: bool = False) -> np.ndarray:
    """Quadratic monomials ``[z_i z_j for i <= j]`` (row-major upper triangle) of ``z``, then a 1 if
    ``constant``.

    ``z`` is one vector (d,) -> (L,), or a batch (N, d) -> (N, L), with L = d(d+1)/2 (+ 1).
    """
    z = np.asarray(z, dtype=float)
    if z.ndim not in (1, 2) or z.shape[-1] < 1:
        raise ValueError(f"z has shape {z.shape}, expected (d,) or (N, d)")
    i, j = _triu(z.shape[-1])
    phi = z[..., i] * z[..., j]
    if constant:
        phi = np.concatenate([phi, np.ones(phi.shape[:-1] + (1,))], axis=-1)
    return phi


def weights_to_H(W: ArrayLike, dim: int) -> np.ndarray:
    """Symmetric ``H`` (dim, dim) with ``zᵀ H z = Wᵀ φ(z)``: ``H_ii = W_ii``, ``H_ij = H_ji = W_ij / 2``."""
    W = np.asarray(W, dtype=float)
    L = n_weights(dim)
    if W.shape != (L,):
        raise ValueError(f"W has shape {W.shape}, expected ({L},) for dim = {dim}")
    i, j = _triu(dim)
    H = np.zeros((dim, dim))
    # Off-diagonal monomial z_i z_j appears once in φ but twice (H_ij, H_ji) in zᵀHz.
    H[i, j] = np.where(i == j, W, 0.5 * W)
    H[j, i] = H[i, j]
    return H


def H_to_weights(H: ArrayLike) -> np.ndarray:
    """Inverse of :func:`weights_to_H`: ``W_ii = H_ii``, ``W_ij = 2 H_ij`` (i < j)."""
    H = _check_square_symmetric(H)
    i, j = _triu(H.shape[0])
    return np.where(i == j, H[i, j], 2.0 * H[i, j])


def monomial_map(T: ArrayLike) -> np.ndarray:
    """``(p_out, p_in)`` matrix with ``basis(T @ v) = monomial_map(T) @ basis(v)`` for every v, T (out, in).

    ``(T v)_a (T v)_b = Σ_ij T_ai T_bj v_i v_j``, so the entry for the output monomial ``a ≤ b`` and the
    input monomial ``i ≤ j`` is ``T_ai T_bj + T_aj T_bi`` (i < j) or ``T_ai T_bi`` (i = j).
    """
    T = np.asarray(T, dtype=float)
    if T.ndim != 2 or min(T.shape) < 1:
        raise ValueError(f"T has shape {T.shape}, expected (out, in) with out, in >= 1")
    a, b = _triu(T.shape[0])
    i, j = _triu(T.shape[1])
    Ta, Tb = T[a], T[b]
    M = Ta[:, i] * Tb[:, j]
    M += np.where(i < j, Ta[:, j] * Tb[:, i], 0.0)
    return M


def policy_map(gain: ArrayLike) -> np.ndarray:
    """``M(G)`` (L, p) with ``basis([x; G x]) = M(G) @ basis(x)`` for every x: L = d(d+1)/2 monomials of
    ``z = [x; u]``, p = n(n+1)/2 of x alone, d = n + m; ``gain`` G is (m, n), u = G x. It is
    :func:`monomial_map` of ``T = [I; G]``: the entry for ``z_i z_j`` and ``x_a x_b`` is
    ``T_ia T_jb + T_ib T_ja`` (a < b) or ``T_ia T_ja`` (a = b).
    """
    G = np.asarray(gain, dtype=float)
    if G.ndim != 2 or min(G.shape) < 1:
        raise ValueError(f"gain has shape {G.shape}, expected (m, n) with m, n >= 1")
    return monomial_map(np.vstack([np.eye(G.shape[1]), G]))


# ---------------------------------------------------------------------------------------------------
# projection onto C_eps = {H - diag(0, eps I) ⪰ 0}


def _clip_psd(M: np.ndarray) -> np.ndarray:
    """Frobenius-nearest PSD matrix to the symmetric ``M``; ``M`` itself if already PSD."""
    lam, V = np.linalg.eigh(M)
    if lam[0] >= 0.0:
        return M  # untouched: avoids the rounding of a needless V Λ Vᵀ reconstruction
    out = (V * np.maximum(lam, 0.0)) @ V.T
    return 0.5 * (out + out.T)


def project(H: ArrayLike, n: int, eps: float = 1e-6, scale: ArrayLike | None = None) -> np.ndarray:
    """Nearest matrix to ``H`` with ``H - diag(0_n, eps I) ⪰ 0`` (so ``H ⪰ 0``, ``H_uu ⪰ eps I``).

    ``H`` is (d, d) symmetric, the action block is rows/columns ``n:``; ``eps`` > 0 in H's units (cost
    per unit action squared). "Nearest" is in the Frobenius norm of ``S H S``, ``S = diag(scale)``
    (default: all ones, the plain Frobenius norm): with ``scale`` the typical size of each z component,
    the distance is measured in cost units rather than in the components' units (docs §4). The set does
    not depend on ``scale``. A matrix already in the set is returned unchanged (as a copy).
    """
    H = _check_square_symmetric(H)
    d = H.shape[0]
    n = _check_split(n, d)
    eps = _check_eps(eps)
    if scale is not None:
        scale = _as_finite("scale", scale, (d,))
        if np.any(scale <= 0):
            raise ValueError(f"scale = {scale} must be positive")
    return _project(H, n, eps, scale)


def _project(H: np.ndarray, n: int, eps: float, scale: np.ndarray | None) -> np.ndarray:
    """:func:`project` without the argument checks (H symmetric (d, d), 1 <= n < d, eps > 0)."""
    E = np.zeros_like(H)
    E[n:, n:] = eps * np.eye(H.shape[0] - n)
    shifted = H - E
    if scale is None:
        clipped = _clip_psd(shifted)
        return H if clipped is shifted else E + clipped
    ss = np.outer(scale, scale)
    scaled = shifted * ss
    clipped = _clip_psd(scaled)
    return H if clipped is scaled else E + clipped / ss


# ---------------------------------------------------------------------------------------------------
# evaluation from normal equations


def solve_normal_equations(
    A: ArrayLike, b: ArrayLike, row_scale: ArrayLike, col_scale: ArrayLike, ridge: float = 1e-9
) -> tuple[np.ndarray, float]:
    """Solve the square system ``A θ = b`` after equilibration, with a Tikhonov ridge; returns ``(θ, cond)``.

    ``Ã = diag(1/r) A diag(1/c)`` with ``r = row_scale``, ``c = col_scale`` (positive; zero entries are
    treated as 1), ``θ̃ = argmin ‖Ã θ̃ − b̃‖² + ridge² ‖θ̃‖²`` (``b̃ = b / r``), ``θ = θ̃ / c``; ``cond``
    is the 2-norm condition number of ``Ã``. With r, c the RMS sizes of the rows' and columns' basis
    functions times √(sum of weights), Ã has entries of order one and ``ridge`` is relative to them.
    """
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float)
    r = np.where(np.asarray(row_scale, dtype=float) > 0, row_scale, 1.0)
    c = np.where(np.asarray(col_scale, dtype=float) > 0, col_scale, 1.0)
    U, s, Vt = np.linalg.svd(A / np.outer(r, c))
    filt = s / (s * s + ridge * ridge)
    theta = Vt.T @ (filt * (U.T @ (b / r)))
    cond = float(s[0] / s[-1]) if s[-1] > 0 else float("inf")
    return theta / c, cond


def evaluate(
    x: ArrayLike,
    u: ArrayLike,
    x_next: ArrayLike,
    cost: ArrayLike,
    gain: ArrayLike,
    gamma: float = 1.0,
    eps: float = 1e-6,
    *,
    method: Method = "brm",
    constant: bool = False,
) -> np.ndarray:
    """Least-squares Q-function ``H`` ((n+m)×(n+m), symmetric, projected) of the policy ``u = gain @ x``.

    ``x`` (N, n) and ``x_next`` (N, n) are the states before/after action ``u`` (N, m) with stage cost
    ``cost`` (N,); ``gain`` is (m, n); ``gamma`` in (0, 1] the discount. Units are the caller's (the
    tuner uses deg, % of cycle and the impedance units); H carries cost per (unit of z)².

    ``method`` "brm" (default) is the paper's Bellman-residual least squares ``W = X† Y`` (minimum-norm,
    column-equilibrated; biased when x_next is noisy); "lstd" its instrumental-variable form LSTD-Q
    ``Σ φ (φ − γ φ')ᵀ W = Σ φ c``, consistent under noise; "model" LSTD-Q with the successor monomials
    replaced by their expectation under a least-squares linear model of x_next (docs §3).
    ``constant`` adds an unknown cost-per-step offset ρ to the Bellman equation; it absorbs the noise's
    constant and is not returned.
    """
    x = _as_finite("x", x, ("N", "n"))
    N, n = x.shape
    if N < 1 or n < 1:
        raise ValueError(f"x has shape {x.shape}, expected (N, n) with N >= 1 and n >= 1")
    u = _as_finite("u", u, (N, "m"))
    m = u.shape[1]
    if m < 1:
        raise ValueError(f"u has shape {u.shape}, expected (N, m) with m >= 1")
    x_next = _as_finite("x_next", x_next, (N, n))
    cost = _as_finite("cost", cost, (N,))
    gain = _as_finite("gain", gain, (m, n))
    gamma = _check_gamma(gamma)
    method = _check_method(method)

    L = n_weights(n + m)
    if method == "brm":
        X = basis(np.hstack([x, u]), constant) - gamma * basis(np.hstack([x_next, x_next @ gain.T]), constant)
        if constant:
            X[:, -1] = 1.0  # the offset ρ enters the Bellman equation with coefficient 1 (docs §3)
        # Column equilibration: the monomials span many orders of magnitude (deg² vs. (N·m/rad)²), and
        # the SVD cut-off of the pseudo-inverse should act on information, not on units.
        col = np.linalg.norm(X, axis=0)
        col[col == 0.0] = 1.0
        theta, *_ = np.linalg.lstsq(X / col, cost, rcond=None)
        theta /= col
    else:
        theta, _ = solve_q(sums_from_samples(x, u, x_next, cost), gain, gamma, method, constant)
    return project(weights_to_H(theta[:L], n + m), n, eps)


def improve(H: ArrayLike, n: int) -> np.ndarray:
    """Greedy gain ``-H_uu⁻¹ H_ux`` (m, n) of the quadratic Q-function ``zᵀ H z``, ``z = [x; u]``.

    ``H_uu`` must be positive definite (``project`` guarantees it), otherwise ``argmin_u`` is undefined.
    """
    H = _check_square_symmetric(H)
    return _greedy(H, _check_split(n, H.shape[0]))


def _greedy(H: np.ndarray, n: int) -> np.ndarray:
    """:func:`improve` without the argument checks."""
    H_uu = H[n:, n:]
    H_ux = H[n:, :n]
    try:
        c = np.linalg.cholesky(H_uu)
    except np.linalg.LinAlgError:
        lam = np.linalg.eigvalsh(H_uu)[0]
        raise ValueError(
            f"H_uu is not positive definite (smallest eigenvalue {lam:.3g}); project H first"
        ) from None
    y = sla.solve_triangular(c, H_ux, lower=True, check_finite=False)
    return -sla.solve_triangular(c.T, y, lower=False, check_finite=False)


def explore(u: ArrayLike, scale: ArrayLike, rng: np.random.Generator) -> np.ndarray:
    """``u`` plus zero-mean Gaussian exploration noise of standard deviation ``scale`` (scalar or per action).

    ``u`` has the action's units; ``scale`` the same units, broadcastable to ``u``'s shape.
    """
    u = np.asarray(u, dtype=float)
    if not np.all(np.isfinite(u)):
        raise ValueError("u contains non-finite values (NaN or inf)")
    scale = np.asarray(scale, dtype=float)
    try:
        scale = np.broadcast_to(scale, u.shape)
    except ValueError:
        raise ValueError(
            f"scale has shape {scale.shape}, which does not broadcast to u's shape {u.shape}"
        ) from None
    if not np.all(np.isfinite(scale)) or np.any(scale < 0):
        raise ValueError(f"scale = {scale} must be finite and >= 0")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    return u + scale * rng.standard_normal(u.shape)


# ---------------------------------------------------------------------------------------------------
# the recursive sums and what they give for any gain (pure functions on the sums)


@dataclass(frozen=True, eq=False)
class Sums:
    """Gain-independent weighted sums over transitions ``(z, x', c)`` (weights ``λ^age``), ζ = [φ(z), 1]
    (L + 1), ψ = φ(x') (p): ``zz = Σ ζζᵀ``, ``zp = Σ ζψᵀ``, ``pp = Σ ψψᵀ``, ``zc = Σ ζ c``,
    ``pc = Σ ψ c``, ``cc = Σ c²``, ``xz = Σ x' zᵀ`` (n, d). ``zz[-1, -1]`` is the effective sample count
    Σ λ^age, ``zc[-1]`` the weighted cost sum, ``zz[:-1, -1]`` holds Σ z zᵀ and ``zp[-1]`` Σ x'x'ᵀ.
    Costs in cost units, monomials in products of z's units."""

    zz: np.ndarray
    zp: np.ndarray
    pp: np.ndarray
    zc: np.ndarray
    pc: np.ndarray
    cc: float
    xz: np.ndarray


def sums_from_samples(
    x: ArrayLike, u: ArrayLike, x_next: ArrayLike, cost: ArrayLike, weights: ArrayLike | None = None
) -> Sums:
    """The :class:`Sums` of a batch of N transitions (x (N, n), u (N, m), x_next (N, n), cost (N,)) with
    per-sample ``weights`` (N,) (default ones): what :meth:`PolicyIteration.record` accumulates."""
    x = _as_finite("x", x, ("N", "n"))
    N, n = x.shape
    u = _as_finite("u", u, (N, "m"))
    x_next = _as_finite("x_next", x_next, (N, n))
    cost = _as_finite("cost", cost, (N,))
    w = np.ones(N) if weights is None else _as_finite("weights", weights, (N,))
    z = np.hstack([x, u])
    Z = basis(z, constant=True)
    P = basis(x_next)
    Zw, Pw = Z * w[:, None], P * w[:, None]
    return Sums(
        Zw.T @ Z, Zw.T @ P, Pw.T @ P, Zw.T @ cost, Pw.T @ cost, float(cost @ (w * cost)),
        (x_next * w[:, None]).T @ z,
    )


def _sym_from_monomials(v: np.ndarray, dim: int) -> np.ndarray:
    """Symmetric (dim, dim) S with ``S_ij = v[(i, j)]`` for the monomial index of i ≤ j."""
    i, j = _triu(dim)
    S = np.zeros((dim, dim))
    S[i, j] = v
    S[j, i] = v
    return S


def transition_model(sums: Sums, state_matrix: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares linear model ``x' = F z + w`` of the sums: ``F = [A B]`` (n, d) and the covariance
    of w (n, n) (residual sum over ``Σλ^age − k`` degrees of freedom, k the regressors, or over
    ``Σλ^age`` when fewer). With ``state_matrix`` A (n, n) known, only B is fitted, to ``x' − A x``."""
    n, d = sums.xz.shape
    n_eff = float(sums.zz[-1, -1])
    Szz = _sym_from_monomials(sums.zz[:-1, -1], d)
    Sxx = _sym_from_monomials(sums.zp[-1], n)  # Σ x' x'ᵀ
    if state_matrix is None:
        S_in, S_out, S_yy, k = Szz, sums.xz, Sxx, d
    else:
        A = np.asarray(state_matrix, dtype=float)
        S_xpx = sums.xz[:, :n]  # Σ x' xᵀ
        S_in = Szz[n:, n:]
        S_out = sums.xz[:, n:] - A @ Szz[:n, n:]  # Σ (x' − A x) uᵀ
        S_yy = Sxx - A @ S_xpx.T - S_xpx @ A.T + A @ Szz[:n, :n] @ A.T
        k = d - n
    scale = np.sqrt(np.diag(S_in))
    scale[scale <= 0] = 1.0
    Fs, *_ = np.linalg.lstsq(S_in / np.outer(scale, scale), (S_out / scale).T, rcond=None)
    F = (Fs / scale[:, None]).T
    resid = S_yy - F @ S_out.T
    resid = 0.5 * (resid + resid.T)
    if state_matrix is not None:
        F = np.hstack([np.asarray(state_matrix, dtype=float), F])
    dof = n_eff - k if n_eff > k else max(n_eff, 1.0)
    return F, resid / dof


def _successor(M: np.ndarray) -> np.ndarray:
    """``N`` (L + 1, p): the regressor is ``X = ζ − γ N ψ`` (the offset's column stays 1)."""
    return np.vstack([M, np.zeros((1, M.shape[1]))])


def expected_successor(
    sums: Sums,
    gain: ArrayLike,
    gamma: float,
    state_matrix: ArrayLike | None = None,
    model: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """``K`` (L + 1, L + 1) with ``E[X | z] = K ζ(z)`` under the :func:`transition_model` (docs §3):
    ``E[ψ(x') | z] = Γ ζ``, ``Γ = [monomial_map(F), vech Σ_w]``, ``K = I − γ N Γ``. ``model`` is
    ``(F, Σ_w)`` when already computed (it does not depend on the gain)."""
    F, Sw = transition_model(sums, state_matrix) if model is None else model
    a, b = _triu(F.shape[0])
    Gam = np.hstack([monomial_map(F), Sw[a, b][:, None]])
    Nm = _successor(policy_map(gain))
    return np.eye(Nm.shape[0]) - gamma * Nm @ Gam


def normal_equations(
    sums: Sums,
    gain: ArrayLike,
    gamma: float,
    method: Method = "model",
    constant: bool = True,
    state_matrix: ArrayLike | None = None,
    model: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``(A, b)`` of the evaluation of ``gain`` (m, n) from the sums, unknowns ``θ = [W; ρ]`` (or W).

    LSTD-Q: ``A = Σ ζ Xᵀ = zz − γ zp Nᵀ``, ``b = Σ ζ c``; BRM: ``A = Σ X Xᵀ``, ``b = Σ X c`` with
    ``X = ζ − γ N ψ``, ``N = [M(G); 0]``; model: LSTD-Q with X replaced by its expectation ``K ζ``
    under the least-squares linear transition model (:func:`transition_model`, A known if
    ``state_matrix`` is given, ``model`` its result if already computed), ``A = zz Kᵀ`` (docs §2-3).
    Without ``constant`` the offset's row and column are dropped.
    """
    if method == "model":
        A, b = _model_system(sums, expected_successor(sums, gain, gamma, state_matrix, model))
    else:
        Nm = _successor(policy_map(gain))
        if method == "lstd":
            A = sums.zz - gamma * sums.zp @ Nm.T
            b = sums.zc.copy()
        else:
            ZPN = sums.zp @ Nm.T
            A = sums.zz - gamma * (ZPN + ZPN.T) + gamma**2 * Nm @ sums.pp @ Nm.T
            b = sums.zc - gamma * Nm @ sums.pc
    if not constant:
        A, b = A[:-1, :-1], b[:-1]
    return A, b


def _model_system(sums: Sums, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The model evaluation's ``(A, b) = (zz Kᵀ, zc)`` for the expected successor features ``K`` (docs §3): the
    one place both :func:`normal_equations` and :func:`solve_q` form it."""
    return sums.zz @ K.T, sums.zc.copy()


def solve_q(
    sums: Sums,
    gain: ArrayLike,
    gamma: float,
    method: Method = "model",
    constant: bool = True,
    ridge: float = 1e-9,
    state_matrix: ArrayLike | None = None,
    model: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, float]:
    """``(θ, cond)``: the evaluation of ``gain`` from the sums, ``θ = [W; ρ]`` (L + 1; ρ = 0 without
    ``constant``), equilibrated and ridge-regularised (:func:`solve_normal_equations`; docs §3).
    Rows are scaled by the RMS of the instruments ζ, columns by that of the regressors (X, or K ζ)."""
    if method == "model":
        if model is None:
            model = transition_model(sums, state_matrix)
        K = expected_successor(sums, gain, gamma, model=model)
        A, b = _model_system(sums, K)
        XX = np.einsum("ij,jk,ik->i", K, sums.zz, K)  # Σ (Kζ)_i²
    else:
        A, b = normal_equations(sums, gain, gamma, method, True)
        XX = np.diag(A) if method == "brm" else np.diag(normal_equations(sums, gain, gamma, "brm", True)[0])
    rows = np.sqrt(np.maximum(np.diag(A), 0.0)) if method == "brm" else np.sqrt(np.diag(sums.zz))
    cols = np.sqrt(np.maximum(XX, 0.0))
    if not constant:
        A, b, rows, cols = A[:-1, :-1], b[:-1], rows[:-1], cols[:-1]
    theta, cond = solve_normal_equations(A, b, rows, cols, ridge)
    if not constant:
        theta = np.append(theta, 0.0)
    return theta, cond


def bellman_fit(sums: Sums, gain: ArrayLike, gamma: float, theta: ArrayLike) -> float:
    """R² of the weighted Bellman residual ``c − θᵀX`` of ``θ = [W; ρ]`` (L + 1) for policy ``gain``
    against the weighted cost variance: ``1 − Σ(c − θᵀX)² / Σ(c − c̄)²``; nan if the costs do not vary."""
    A, b = normal_equations(sums, gain, gamma, "brm", True)
    theta = np.asarray(theta, dtype=float)
    rss = float(theta @ A @ theta - 2.0 * theta @ b + sums.cc)
    n_eff = sums.zz[-1, -1]
    spread = sums.cc - sums.zc[-1] ** 2 / n_eff if n_eff > 0 else 0.0
    if not spread > 1e-300:
        return float("nan")
    return 1.0 - max(rss, 0.0) / spread


def excitation(sums: Sums, constant: bool = True) -> float:
    """Persistent-excitation measure: the smallest eigenvalue of ``F = D⁻¹ Σζζᵀ D⁻¹``, ``D = √diag``
    (unit diagonal, unit-free; 0 when a basis function never moved, at most 1). It is the smallest
    fraction of the average "energy" of the basis that any unit combination of them keeps (docs §5)."""
    S = sums.zz if constant else sums.zz[:-1, :-1]
    d = np.sqrt(np.diag(S))
    if np.any(d <= 0):
        return 0.0
    return max(float(np.linalg.eigvalsh(S / np.outer(d, d))[0]), 0.0)


# ---------------------------------------------------------------------------------------------------
# online use


@dataclass(frozen=True, eq=False)
class PolicyUpdate:
    """What one :meth:`PolicyIteration.update` did.

    ``gain`` (m, n): the gain in use after the update (action units per state unit); ``improved``: a new
    gain was taken; ``proposed``: the inner policy iteration's gain (None when not ready); ``H``: the
    projected Q-matrix the proposal is greedy for (None when not ready); ``offset``: its cost per step ρ
    (cost units; ρ/(1−γ) is the Q-function's constant for γ < 1); ``bellman_r2``: fit of the Q-function
    of the gain in use before the update (R² of the weighted Bellman residual); ``effective_samples``:
    Σ λ^age; ``excitation``: :func:`excitation`; ``condition``: condition number of the equilibrated
    normal matrix of the last evaluation; ``iterations``: inner policy-iteration steps; ``converged``:
    the gain stopped changing (relative scaled change ≤ ``tol``); ``change``: relative scaled change of
    the proposal against the gain before the update; ``reason``: a short word on the outcome.
    """

    gain: np.ndarray
    improved: bool
    proposed: np.ndarray | None
    H: np.ndarray | None
    offset: float
    bellman_r2: float
    effective_samples: float
    excitation: float
    condition: float
    iterations: int
    converged: bool
    change: float
    reason: str


AcceptHook = Callable[[np.ndarray, np.ndarray], bool]
"""``accept(gain_in_use, proposed) -> bool``: the caller's veto of an improvement (trust region, bounds)."""


class PolicyIteration:
    """Online policy iteration for one phase on recursive least-squares statistics of every transition.

    ``record`` adds a transition to gain-independent running sums (O(L²), no samples stored; weights
    ``forgetting^age``); ``update`` runs policy iteration to convergence on those sums as soon as they
    are informative enough (effective samples ≥ ``min_samples`` and :func:`excitation` ≥
    ``min_excitation``) and takes the resulting gain unless the caller's ``accept`` hook refuses it.

    Parameters: ``n``, ``m`` state and action dimensions; ``gamma`` discount in (0, 1]; ``forgetting`` λ
    in (0, 1] (memory 1/(1−λ) samples, at least ``min_samples``); ``gain0`` (m, n) initial gain (zeros;
    action units per state unit); ``eps`` projection margin (H units, cost per action unit², below the
    smallest action weight); ``method`` "model" (LSTD-Q under a least-squares linear transition model),
    "lstd" (model-free LSTD-Q) or "brm" (Bellman-residual least squares, biased under noise);
    ``constant`` estimate the cost-per-step offset ρ; ``ridge`` relative Tikhonov ridge of the
    equilibrated solve; ``min_samples`` (default: the number of unknowns, 16); ``min_excitation``
    (unit-free, in [0, 1)); ``max_iterations`` and ``tol`` of the inner loop (relative change of the
    gain in units of the data's RMS state and action); ``state_matrix`` A (n, n) when known (method
    "model" only; the tuner's error dynamics have A = I). See docs/policy-iteration.md §3 and §5.
    """

    def __init__(
        self,
        n: int = 2,
        m: int = 3,
        *,
        gamma: float = 0.8,
        forgetting: float = 1.0,
        gain0: ArrayLike | None = None,
        eps: float = 1e-6,
        method: Method = "model",
        constant: bool = True,
        ridge: float = 1e-9,
        min_samples: float | None = None,
        min_excitation: float = 1e-6,
        max_iterations: int = 30,
        tol: float = 1e-8,
        state_matrix: ArrayLike | None = None,
    ) -> None:
        self.n = _check_int("n", n, 1)
        self.m = _check_int("m", m, 1)
        self.gamma = _check_gamma(gamma)
        forgetting = check_number("forgetting", forgetting, 0.0, 1.0, low_open=True, what="")
        self.forgetting = forgetting
        self.eps = _check_eps(eps)
        self.method = _check_method(method)
        if state_matrix is not None:
            if self.method != "model":
                raise ValueError(f"state_matrix is used by method 'model' only, not by method = {method!r}")
            state_matrix = _as_finite("state_matrix", state_matrix, (self.n, self.n)).copy()
        self.state_matrix: np.ndarray | None = state_matrix
        self.constant = bool(constant)
        self.ridge = check_number("ridge", ridge, 0.0)
        d = self.n + self.m
        self._L = n_weights(d)
        self.n_unknowns = self._L + int(self.constant)
        if min_samples is None:
            min_samples = float(self.n_unknowns)
        self.min_samples = float(min_samples)
        if not (self.min_samples >= self.n_unknowns):
            raise ValueError(
                f"min_samples = {min_samples} is below the {self.n_unknowns} unknowns of the Q-function"
            )
        if forgetting < 1.0 and 1.0 / (1.0 - forgetting) < self.min_samples:
            raise ValueError(
                f"forgetting = {forgetting} keeps at most 1/(1 - forgetting) = {1 / (1 - forgetting):.3g} "
                f"effective samples, fewer than min_samples = {self.min_samples:g}: it could never update"
            )
        self.min_excitation = check_number("min_excitation", min_excitation, 0.0, 1.0, high_open=True, what="")
        self.max_iterations = _check_int("max_iterations", max_iterations, 1)
        self.tol = check_number("tol", tol, 0.0, low_open=True)
        if gain0 is None:
            self._gain = np.zeros((self.m, self.n))
        else:
            self._gain = _as_finite("gain0", gain0, (self.m, self.n)).copy()
        self._iz, self._jz = _triu(d)
        self._ix, self._jx = _triu(self.n)
        # positions of the squares z_i² among the monomials, for the RMS size of each component
        self._square = np.flatnonzero(self._iz == self._jz)
        self.clear()
        self._H: np.ndarray | None = None

    # -- state ----------------------------------------------------------------------------------------

    @property
    def gain(self) -> np.ndarray:
        """Current policy gain (m, n): ``u = gain @ x`` (action units per state unit)."""
        return self._gain.copy()

    def set_gain(self, gain: ArrayLike) -> None:
        """Replace the policy being followed (and improved from next), e.g. a clipped or blended gain.
        The statistics stay valid: the evaluation is off-policy."""
        self._gain = _as_finite("gain", gain, (self.m, self.n)).copy()

    @property
    def H(self) -> np.ndarray | None:
        """Q-matrix of the last evaluation that ``update`` made (None before the first)."""
        return None if self._H is None else self._H.copy()

    @property
    def n_samples(self) -> int:
        """Transitions recorded since construction or :meth:`clear` (all are in the sums)."""
        return self._count

    @property
    def effective_samples(self) -> float:
        """``Σ λ^age`` over the recorded transitions (= n_samples without forgetting)."""
        return float(self._zz[-1, -1])

    @property
    def sums(self) -> Sums:
        """A copy of the running sums."""
        return Sums(
            self._zz.copy(), self._zp.copy(), self._pp.copy(), self._zc.copy(), self._pc.copy(), self._cc,
            self._xz.copy(),
        )

    def _view(self) -> Sums:
        """The running sums without copying (for the pure functions, which do not modify them)."""
        return Sums(self._zz, self._zp, self._pp, self._zc, self._pc, self._cc, self._xz)

    def clear(self) -> None:
        """Forget every recorded transition (the gain and H are kept)."""
        L1, p = self._L + 1, n_weights(self.n)
        self._zz = np.zeros((L1, L1))
        self._zp = np.zeros((L1, p))
        self._pp = np.zeros((p, p))
        self._zc = np.zeros(L1)
        self._pc = np.zeros(p)
        self._cc = 0.0
        self._xz = np.zeros((self.n, self.n + self.m))
        self._count = 0

    # -- data -----------------------------------------------------------------------------------------

    def act(
        self, x: ArrayLike, noise_scale: ArrayLike = 0.0, rng: np.random.Generator | None = None
    ) -> np.ndarray:
        """Action ``gain @ x``, plus exploration noise of ``noise_scale`` (action units) when ``rng`` is given."""
        x = _as_finite("x", x, (self.n,))
        u = self._gain @ x
        return u if rng is None else explore(u, noise_scale, rng)

    def record(self, x: ArrayLike, u: ArrayLike, cost: float, x_next: ArrayLike) -> None:
        """Add the transition ``(x, u) -> x_next`` with its stage cost (cost units) to the sums; older
        transitions' weights are multiplied by ``forgetting``. O(L²), nothing is stored per sample."""
        x, u, x_next, c_arr = (np.asarray(v, dtype=float) for v in (x, u, x_next, cost))
        shapes_ok = x.shape == x_next.shape == (self.n,) and u.shape == (self.m,) and c_arr.shape == ()
        z = np.concatenate([x.ravel(), u.ravel(), x_next.ravel(), c_arr.ravel()])
        if not (shapes_ok and np.isfinite(z).all()):  # the slow path names the culprit
            for name, v, shape in (("x", x, (self.n,)), ("u", u, (self.m,)), ("x_next", x_next, (self.n,)),
                                   ("cost", c_arr, ())):
                _as_finite(name, v, shape)
        c = float(c_arr)
        z = z[: self.n + self.m]
        zeta = np.empty(self._L + 1)
        np.multiply(z[self._iz], z[self._jz], out=zeta[:-1])
        zeta[-1] = 1.0
        psi = x_next[self._ix] * x_next[self._jx]
        lam = self.forgetting
        if lam != 1.0:
            for s in (self._zz, self._zp, self._pp, self._zc, self._pc, self._xz):
                s *= lam
            self._cc *= lam
        self._zz += np.outer(zeta, zeta)
        self._zp += np.outer(zeta, psi)
        self._pp += np.outer(psi, psi)
        self._zc += c * zeta
        self._pc += c * psi
        self._cc += c * c
        self._xz += np.outer(x_next, z)
        self._count += 1

    # -- evaluation -----------------------------------------------------------------------------------

    def excitation(self) -> float:
        """:func:`excitation` of the recorded data (unit-free, in [0, 1])."""
        return excitation(self._view(), self.constant)

    def _scales(self) -> np.ndarray:
        """RMS size of each component of z over the weighted data (ones where it never moved)."""
        n_eff = self._zz[-1, -1]
        if n_eff <= 0:
            return np.ones(self.n + self.m)
        s = np.sqrt(np.maximum(self._zz[self._square, -1], 0.0) / n_eff)  # √(Σ λ^age z_i² / Σ λ^age)
        return np.where(s > 0, s, 1.0)

    def _solve(
        self, gain: np.ndarray, model: tuple[np.ndarray, np.ndarray] | None = None
    ) -> tuple[np.ndarray, float]:
        """θ = [W; ρ] (ρ = 0 without the constant) of ``gain`` on the sums, and the condition number."""
        return solve_q(
            self._view(), gain, self.gamma, self.method, self.constant, self.ridge, self.state_matrix, model
        )

    def evaluate(self, gain: ArrayLike | None = None) -> tuple[np.ndarray, float]:
        """Projected Q-matrix ``H`` (d, d) and cost per step ρ of ``gain`` (default: the gain in use)
        from the recorded transitions (off-policy: any gain can be evaluated on the same data)."""
        gain = self._gain if gain is None else _as_finite("gain", gain, (self.m, self.n))
        theta, _ = self._solve(gain)
        return self._project(theta), float(theta[-1])

    def _project(self, theta: np.ndarray, scale: np.ndarray | None = None) -> np.ndarray:
        """Projected H of θ, nearest in the norm of the data's RMS sizes of z (docs §4)."""
        scale = self._scales() if scale is None else scale
        return _project(weights_to_H(theta[:-1], self.n + self.m), self.n, self.eps, scale)

    def bellman_r2(self, H: ArrayLike, gain: ArrayLike | None = None) -> float:
        """How much of the recorded costs the quadratic Q ``H`` explains through the Bellman equation of
        ``gain`` (default: the gain in use): weighted ``1 − Σ(c − Wᵀ(φ − γφ') − ρ)² / Σ(c − c̄)²``, with
        the best offset ρ for that H when the constant is estimated (ρ = 0 otherwise); nan without data."""
        if self._count == 0:
            return float("nan")
        gain = self._gain if gain is None else _as_finite("gain", gain, (self.m, self.n))
        W = H_to_weights(_as_finite("H", H, (self.n + self.m, self.n + self.m)))
        sums = self.sums
        rho = 0.0
        if self.constant:
            A, b = normal_equations(sums, gain, self.gamma, "brm", True)
            rho = float((b[-1] - A[-1, :-1] @ W) / A[-1, -1])
        return bellman_fit(sums, gain, self.gamma, np.append(W, rho))

    def _gain_change(self, new: np.ndarray, old: np.ndarray, scale: np.ndarray | None = None) -> float:
        """Relative change of the gain with each entry in units of (RMS action) / (RMS state)."""
        s = self._scales() if scale is None else scale
        w = s[None, : self.n] / s[self.n :, None]
        num = float(np.linalg.norm((new - old) * w))
        den = max(float(np.linalg.norm(new * w)), float(np.linalg.norm(old * w)), 1e-300)
        return num / den if num > 0 else 0.0

    # -- improvement ----------------------------------------------------------------------------------

    @property
    def ready(self) -> bool:
        """True once the data support an evaluation: enough effective samples and excitation."""
        return self.effective_samples >= self.min_samples and self.excitation() >= self.min_excitation

    def update(self, accept: AcceptHook | None = None) -> PolicyUpdate:
        """Policy iteration to convergence on the recorded statistics, when they are informative enough.

        From the gain in use G₀: evaluate Gₖ on the sums, project, improve to Gₖ₊₁, repeat until the
        relative scaled change is ≤ ``tol`` or ``max_iterations``. The result is taken unless
        ``accept(gain_in_use, proposed)`` returns False. Returns a :class:`PolicyUpdate`.
        """
        old = self._gain.copy()
        n_eff = self.effective_samples
        nan = float("nan")
        if not (np.all(np.isfinite(self._zz)) and np.all(np.isfinite(self._zp)) and np.isfinite(self._cc)):
            return PolicyUpdate(
                old, False, None, None, nan, nan, n_eff, nan, nan, 0, False, 0.0,
                "the statistics overflowed (states or costs too large for float64); clear() them",
            )
        exc_measure = self.excitation() if self._count else 0.0
        if n_eff < self.min_samples or exc_measure < self.min_excitation:
            reason = "too few samples" if n_eff < self.min_samples else "too little excitation"
            return PolicyUpdate(old, False, None, None, nan, nan, n_eff, exc_measure, nan, 0, False, 0.0, reason)
        G = old
        r2 = cond = nan
        converged = False
        H = theta = None
        it = 0
        stopped = ""
        sums = self._view()
        scale = self._scales()
        try:
            model = None
            if self.method == "model":  # the transition model does not depend on the gain: fit it once
                model = transition_model(sums, self.state_matrix)
            for it in range(1, self.max_iterations + 1):  # noqa: B007 (it is reported)
                theta_k, cond = self._solve(G, model)
                H_k = self._project(theta_k, scale)
                G_next = _greedy(H_k, self.n)
                if not np.all(np.isfinite(G_next)):
                    raise ValueError("non-finite gain")
                if it == 1:
                    r2 = bellman_fit(sums, G, self.gamma, theta_k)
                H, theta = H_k, theta_k
                step = self._gain_change(G_next, G, scale)
                G = G_next
                if step <= self.tol:
                    converged = True
                    break
        except (ValueError, np.linalg.LinAlgError) as exc:
            stopped = f" (inner loop stopped at step {it}: {exc})"
            if H is None:  # not even the gain in use could be evaluated: nothing to propose
                return PolicyUpdate(
                    old, False, None, None, nan, r2, n_eff, exc_measure, cond, it, False, 0.0,
                    f"evaluation failed ({exc})",
                )
        assert H is not None and theta is not None
        self._H = H
        change = self._gain_change(G, old, scale)
        taken = accept is None or bool(accept(old.copy(), G.copy()))
        if taken:
            self._gain = G.copy()
        reason = ("improved" if taken else "rejected by the caller") + stopped
        return PolicyUpdate(
            self._gain.copy(), taken, G.copy(), H.copy(), float(theta[-1]), r2, n_eff, exc_measure, cond, it,
            converged, change, reason,
        )
