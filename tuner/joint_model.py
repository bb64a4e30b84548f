"""The joint local model of the tuning loop, ``x' = x + J u + w``, learned by recursive Bayesian least squares.

All four phases at once: ``x`` (8,) the errors ``[ΔP (deg), ΔD (% of the cycle)]`` of STF, STE, SWF, SWE
(phase-major, as ``x.reshape(-1)`` of the tuner's (4, 2) state), ``u`` (12,) the impedance increments
``[ΔK (N·m/rad), ΔB (N·m·s/rad), Δθe (deg)]`` of each phase (phase-major), ``J`` (8, 12) the sensitivity of
every error to every action and ``w`` white noise of SD ``noise_sd`` per error.

Each row ``J_i`` (the response of error ``i`` to the 12 actions) has a Gaussian posterior, kept in
information form: ``Λ_i`` (12, 12) [1 / (error unit per action unit)²] and the mean. The rows share the
regressor ``u`` but have their own prior and noise, so a prior with a separate SD for every entry is
represented exactly. One transition ``(u, Δx = x' − x)`` updates every row (:func:`rls_update`):

    Λ_i ← λ Λ_i + u uᵀ / σ_i²,     m_i ← m_i + Λ_i⁻¹ u (Δx_i − m_i·u) / σ_i²,

the recursive form of the weighted least-squares problem whose weights are ``λ^age`` and whose first rows
are the prior (:func:`batch_posterior` solves it directly: the tests' check). The forgetting ``λ`` discounts
the prior as the data: what was true of the human some 1/(1 − λ) updates ago fades, whether it came from the
training session or from the trial. See docs/learning.md, "The joint learner".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from kneecosim.checks import check_number

N_FEATURES, N_ACTIONS = 8, 12
VAGUE_SD = 1e3
"""The prior SD of a row's entries "without a prior", in noise SDs per action scale (:func:`vague_prior`): so wide
that the first few transitions decide the estimate, and still a proper Gaussian, so every quantity is defined
from the first update on (the unexcited directions have a huge variance, not an undefined one)."""


@dataclass(frozen=True)
class JointPosterior:
    """The Gaussian posterior of ``J``: ``mean`` (8, 12) [error unit per action unit], ``information`` (8, 12, 12)
    (row ``i``'s precision, noise-weighted), ``noise_sd`` (8,) [deg or %] the SD of ``w`` the rows are weighted
    by, and ``samples`` the effective transitions (Σ λ^age) that entered it."""

    mean: np.ndarray
    information: np.ndarray
    noise_sd: np.ndarray
    samples: float = 0.0

    def __post_init__(self) -> None:
        m, info, sd = (np.asarray(a, dtype=float) for a in (self.mean, self.information, self.noise_sd))
        if m.shape != (N_FEATURES, N_ACTIONS) or not np.isfinite(m).all():
            raise ValueError(f"joint posterior mean must be a finite (8, 12) array, got shape {m.shape}")
        if info.shape != (N_FEATURES, N_ACTIONS, N_ACTIONS) or not np.isfinite(info).all():
            raise ValueError(f"joint posterior information must be a finite (8, 12, 12) array, got shape {info.shape}")
        if sd.shape != (N_FEATURES,) or not (np.isfinite(sd).all() and (sd > 0).all()):
            raise ValueError(f"joint posterior noise_sd = {sd.tolist()} must be 8 positive numbers [deg or %]")
        for name, a in (("mean", m), ("information", info), ("noise_sd", sd)):
            object.__setattr__(self, name, a)

    def covariance(self) -> np.ndarray:
        """Each row's posterior covariance (8, 12, 12): ``Λ_i⁻¹``."""
        return np.linalg.inv(self.information)


def gaussian_prior(J0: ArrayLike, sd: ArrayLike, noise_sd: ArrayLike) -> JointPosterior:
    """The prior ``J ~ N(J0, diag(sd²))`` entry by entry: ``J0`` and ``sd`` (8, 12) [error unit per action unit],
    ``sd`` > 0; ``noise_sd`` (8,) the SD of each error's noise [deg or %]."""
    J0, sd = np.asarray(J0, dtype=float), np.asarray(sd, dtype=float)
    if J0.shape != (N_FEATURES, N_ACTIONS) or not np.isfinite(J0).all():
        raise ValueError(f"prior sensitivity J0 must be a finite (8, 12) array, got shape {J0.shape}")
    if sd.shape != (N_FEATURES, N_ACTIONS) or not (np.isfinite(sd).all() and (sd > 0).all()):
        raise ValueError(f"prior SD of J must be an (8, 12) array of positive numbers, got shape {sd.shape}"
                         + (f" with minimum {sd.min():g}" if sd.size else ""))
    info = np.zeros((N_FEATURES, N_ACTIONS, N_ACTIONS))
    info[:, np.arange(N_ACTIONS), np.arange(N_ACTIONS)] = 1.0 / sd ** 2
    return JointPosterior(J0, info, np.broadcast_to(np.asarray(noise_sd, dtype=float), (N_FEATURES,)).copy())


def vague_prior(noise_sd: ArrayLike, action_scale: ArrayLike) -> JointPosterior:
    """No prior knowledge: mean zero, SD :data:`VAGUE_SD` noise SDs per ``action_scale`` (12,) [action units, e.g.
    the trust region], i.e. the response to one such action is unknown to a thousand noise SDs."""
    noise_sd = np.broadcast_to(np.asarray(noise_sd, dtype=float), (N_FEATURES,))
    scale = np.asarray(action_scale, dtype=float)
    if scale.shape != (N_ACTIONS,) or not (np.isfinite(scale).all() and (scale > 0).all()):
        raise ValueError(f"action_scale = {scale.tolist()} must be 12 positive numbers (action units)")
    return gaussian_prior(np.zeros((N_FEATURES, N_ACTIONS)), VAGUE_SD * np.outer(noise_sd, 1.0 / scale), noise_sd)


def rls_update(post: JointPosterior, u: ArrayLike, dx: ArrayLike, forgetting: float) -> JointPosterior:
    """The posterior after one transition: action ``u`` (12,) applied, errors moved by ``dx`` (8,) = ``x' − x``;
    everything known before is discounted by ``forgetting`` λ ∈ (0, 1] (1: none)."""
    u, dx = np.asarray(u, dtype=float), np.asarray(dx, dtype=float)
    if u.shape != (N_ACTIONS,) or dx.shape != (N_FEATURES,) or not (np.isfinite(u).all() and np.isfinite(dx).all()):
        raise ValueError(f"a transition needs finite u (12,) and dx (8,), got shapes {u.shape} and {dx.shape}")
    check_number("forgetting", forgetting, 0.0, 1.0, low_open=True, what="")
    w = 1.0 / post.noise_sd ** 2
    info = forgetting * post.information + w[:, None, None] * np.outer(u, u)[None]
    gain = np.linalg.solve(info, np.broadcast_to(u, (N_FEATURES, N_ACTIONS))[..., None])[..., 0]  # Λ_i⁻¹ u
    innovation = dx - post.mean @ u
    mean = post.mean + (w * innovation)[:, None] * gain
    return JointPosterior(mean, info, post.noise_sd, forgetting * post.samples + 1.0)


def batch_posterior(prior: JointPosterior, us: ArrayLike, dxs: ArrayLike, forgetting: float) -> JointPosterior:
    """The posterior of :func:`rls_update` applied to the transitions ``us`` (n, 12), ``dxs`` (n, 8) in order, solved
    at once: per row, the least-squares problem of the prior's rows (``Λ^{1/2}`` against ``Λ^{1/2} m``) and the data
    rows ``u_k / σ`` against ``Δx_k / σ``, each weighted by ``λ^age`` (the prior's age is ``n``). The reference the
    recursion is tested against; it keeps every transition, the recursion none."""
    us, dxs = np.atleast_2d(np.asarray(us, dtype=float)), np.atleast_2d(np.asarray(dxs, dtype=float))
    n = len(us)
    age = forgetting ** ((n - 1 - np.arange(n)) / 2.0)  # sqrt of the weights: least squares squares them
    mean = np.zeros_like(prior.mean)
    info = np.zeros_like(prior.information)
    for i in range(N_FEATURES):
        root = np.linalg.cholesky(prior.information[i]).T * forgetting ** (n / 2.0)  # rootᵀ root = λⁿ Λ_i
        A = np.vstack([root, us * (age / prior.noise_sd[i])[:, None]])
        b = np.concatenate([root @ prior.mean[i], dxs[:, i] * age / prior.noise_sd[i]])
        mean[i] = np.linalg.lstsq(A, b, rcond=None)[0]
        info[i] = A.T @ A
    samples = forgetting ** n * prior.samples + float(np.sum(age ** 2))
    return JointPosterior(mean, info, prior.noise_sd, samples)
