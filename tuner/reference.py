"""The cost-optimal gains of a linear local model: the reference the learned policies are drawn against.

Near its operating point a phase's error evolves as ``x_{k+1} = x_k + J u_k`` (the state is an error
and the action an impedance increment), with ``J`` the identified sensitivity of the features to the
impedance. The tuner minimises ``Σ γ^k (xᵀ R_x x + uᵀ R_u u)``; for this model the minimiser is the
discounted LQR gain, ``dlqr(√γ I, √γ J, R_x, R_u)``, computed here from scipy's discrete algebraic Riccati
solver (python-control's ``dlqr`` is the tests' oracle; importing it costs seconds, a training session's tenth).
See docs/learning.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from kneecosim.checks import check_number


def optimal_gains(J: ArrayLike, Rx: ArrayLike, Ru: ArrayLike, gamma: float) -> np.ndarray:
    """Per-phase optimal gains (4, 3, 2), ``u = G x``, for sensitivities ``J`` (4, 2, 3) [deg and % per
    N·m/rad, N·m·s/rad, deg], diagonal weights ``Rx`` (2,) and ``Ru`` (3,), and discount ``gamma``."""
    J = np.asarray(J, dtype=float)
    if J.ndim != 3 or J.shape[1:] != (2, 3) or not np.all(np.isfinite(J)):
        raise ValueError(f"sensitivities J must be a finite (phases, 2, 3) array, got shape {J.shape}")
    check_number("gamma", gamma, 0.0, 1.0, low_open=True, what="")
    Q, R = np.diag(np.asarray(Rx, dtype=float)), np.diag(np.asarray(Ru, dtype=float))
    return np.array([discounted_lqr(Jp, Q, R, gamma)[1] for Jp in J])


def joint_optimal_gain(J: ArrayLike, Rx: ArrayLike, Ru: ArrayLike, gamma: float) -> np.ndarray:
    """The joint optimal gain (12, 8), ``u = G x`` over all phases (phase-major: ``x = [ΔP, ΔD]`` of STF, STE,
    SWF, SWE; ``u = [ΔK, ΔB, Δθe]`` of each), for the full sensitivity ``J`` (8, 12) [deg and % per N·m/rad,
    N·m·s/rad, deg]: the per-phase weights ``Rx`` (2,) and ``Ru`` (3,) repeated on every phase, discount
    ``gamma``. With a block-diagonal ``J`` it is :func:`optimal_gains`'s blocks."""
    J = np.asarray(J, dtype=float)
    if J.shape != (8, 12) or not np.all(np.isfinite(J)):
        raise ValueError(f"joint sensitivity J must be a finite (8, 12) array, got shape {J.shape}")
    check_number("gamma", gamma, 0.0, 1.0, low_open=True, what="")
    Q = np.kron(np.eye(4), np.diag(np.asarray(Rx, dtype=float)))
    R = np.kron(np.eye(4), np.diag(np.asarray(Ru, dtype=float)))
    return discounted_lqr(J, Q, R, gamma)[1]


@dataclass(frozen=True)
class Controllability:
    """How fast the joint optimal gain can move each combination of the 8 feature errors
    (:func:`controllability`). ``singular_values``: of ``J R_u^(−1/2)`` (8,), largest first (how much error a unit
    of weighted action moves along each direction); ``contraction``: the moduli of the closed loop ``I + J G``'s
    eigenvalues (8,), largest first (per update, how much of an error along each mode is left)."""

    singular_values: np.ndarray
    contraction: np.ndarray

    def halving_updates(self, skip: int = 1) -> float:
        """Updates for the slowest mode after the ``skip`` largest to halve [updates]: ``ln ½ / ln ρ`` (inf when
        ρ ≥ 1). ``skip`` = 1 passes over the structural mode of the durations' sum, which no gain moves: the four
        phases' durations sum to the cycle on both sides, so their errors sum to about zero whatever the table."""
        rho = float(self.contraction[skip])
        return math.inf if rho >= 1.0 else math.log(0.5) / math.log(rho) if rho > 0.0 else 0.0


def controllability(J: ArrayLike, Rx: ArrayLike, Ru: ArrayLike, gamma: float) -> Controllability:
    """The :class:`Controllability` of the joint model ``x' = x + J u`` (``J`` (8, 12), as
    :func:`joint_optimal_gain`) under its optimal gain for the tuner's weights ``Rx``, ``Ru`` and discount
    ``gamma``: where the errors stall whatever the learner (docs/walker-feet-study.md, "The study as a batch")."""
    G = joint_optimal_gain(J, Rx, Ru, gamma)
    J = np.asarray(J, dtype=float)
    scale = np.tile(1.0 / np.sqrt(np.asarray(Ru, dtype=float)), 4)
    singular = np.linalg.svd(J * scale, compute_uv=False)
    moduli = np.sort(np.abs(np.linalg.eigvals(np.eye(8) + J @ G)))[::-1]
    return Controllability(singular, moduli)


def discounted_lqr(J: np.ndarray, Q: np.ndarray, R: np.ndarray, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """``(P, G)`` of ``x' = x + J u`` with stage cost ``xᵀQx + uᵀRu`` discounted by ``gamma``: the cost-to-go
    ``V(x) = xᵀ P x`` of the optimum and its gain ``u = G x`` (python-control's ``dlqr(√γ I, √γ J, Q, R)`` with
    the sign of the gain turned). The discount makes ``√γ I`` stable, so a solution exists for any ``J``."""
    s = np.sqrt(gamma)
    A, B = s * np.eye(J.shape[0]), s * J
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return P, -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def relative_distance(G: ArrayLike, G_ref: ArrayLike) -> np.ndarray:
    """``‖G_p − G*_p‖ / ‖G*_p‖`` per phase (Frobenius norms over the last two axes) of gains (..., 3, 2) against
    (..., 3, 2), or of any matrices stacked alike (a model's rows of a phase, :mod:`tuner.learning_trace`)."""
    G, G_ref = np.asarray(G, dtype=float), np.asarray(G_ref, dtype=float)
    return np.linalg.norm(G - G_ref, axis=(-2, -1)) / np.linalg.norm(G_ref, axis=(-2, -1))


def improvement_step(J: ArrayLike, G: ArrayLike, Rx: ArrayLike, Ru: ArrayLike, gamma: float) -> np.ndarray:
    """One exact policy-iteration step (Hewer's) per phase on the model ``x' = x + J u``: evaluate the
    gains ``G`` (4, 3, 2) by the discounted Lyapunov equation, return the greedy gains (4, 3, 2). ``G``
    must stabilise the discounted loop (ρ(√γ (I + J G)) < 1; zero gains do for γ < 1)."""
    J, G = np.asarray(J, dtype=float), np.asarray(G, dtype=float)
    if G.shape != J.shape[:1] + (3, 2):
        raise ValueError(f"gains G must have shape {J.shape[:1] + (3, 2)} for J of shape {J.shape}, got {G.shape}")
    Q, R = np.diag(np.asarray(Rx, dtype=float)), np.diag(np.asarray(Ru, dtype=float))
    out = []
    for Jp, Gp in zip(J, G, strict=True):
        P = cost_to_go(Jp, Gp, Q, R, gamma)
        out.append(-np.linalg.solve(R + gamma * Jp.T @ P @ Jp, gamma * Jp.T @ P))
    return np.array(out)


def cost_to_go(Jp: np.ndarray, Gp: np.ndarray, Q: np.ndarray, R: np.ndarray, gamma: float) -> np.ndarray:
    """``P`` (2, 2) with ``V(x) = xᵀ P x`` the discounted cost of the gain ``Gp`` (3, 2) on ``x' = x + Jp u``
    for stage weights ``Q``, ``R`` (the discounted Lyapunov equation); an error if ``Gp`` does not
    stabilise the discounted loop."""
    Acl = np.sqrt(gamma) * (np.eye(2) + Jp @ Gp)
    rho = max(abs(np.linalg.eigvals(Acl)))
    if rho >= 1:
        raise ValueError(f"gain {Gp.tolist()} does not stabilise the discounted loop (spectral radius {rho:.3g})")
    return scipy.linalg.solve_discrete_lyapunov(Acl.T, Q + Gp.T @ R @ Gp)
