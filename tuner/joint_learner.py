"""The joint learner: one local model of all four phases (:mod:`tuner.joint_model`), its cost-optimal gain kept
cautious where the model is uncertain, and exploration aimed at what the model does not know yet; the tuner
``joint-learner`` of :mod:`kneecosim.tuner.tuners`. Units as :class:`kneecosim.tuner.tuning.DecisionRule`'s:
states [deg, %], actions [N·m/rad, N·m·s/rad, deg]. Design and derivation: docs/learning.md, "The joint learner".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kneecosim.checks import check_number, check_numbers
from kneecosim.tuner.impedance import ImpedanceTable
from kneecosim.tuner.joint_model import JointPosterior, gaussian_prior, rls_update, vague_prior
from kneecosim.tuner.reference import discounted_lqr
from kneecosim.tuner.tuning import N_ACTION, N_STATE, PhaseLearning, Transition, TuningConfig, nominal_scale


@dataclass(frozen=True)
class JointLearnerSettings:
    """What the joint learner adds to :class:`~kneecosim.tuner.tuning.TuningConfig` (whose ``gamma``, ``Rx``,
    ``Ru``, ``forgetting``, ``exploration`` and trust region it uses as every tuner does).

    ``noise_sd``: the SD of the cycle-to-cycle noise of a peak error [deg] and of a duration error [%], the
    weight of a transition against the prior. ``target_samples``: how well a direction of the actions must be
    known before exploring it stops: as well as ``target_samples`` exploration-sized steps along it would tell
    (the SD of the response to such a step is then ``noise_sd / √target_samples``). ``caution`` ∈ [0, 1]: the weight
    of the model's uncertainty in the gain (:func:`cautious_gain`; 1: the expected cost's, 0: certainty
    equivalence)."""

    noise_sd: tuple[float, float] = (0.3, 0.3)
    target_samples: float = 1.0
    caution: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "noise_sd", check_numbers("joint learner noise_sd", self.noise_sd, N_STATE, 0.0,
                                                           low_open=True))
        check_number("joint learner target_samples", self.target_samples, 0.0, low_open=True)
        check_number("joint learner caution", self.caution, 0.0, 1.0)


def cautious_gain(post: JointPosterior, Q: np.ndarray, R: np.ndarray, gamma: float, caution: float = 1.0
                  ) -> np.ndarray:
    """The gain (12, 8), ``u = G x``, that minimises the expected cost of one step over the posterior of ``J``
    with the certainty-equivalent cost-to-go after it: ``min_u xᵀQx + uᵀRu + γ E[(x + Ju)ᵀ P (x + Ju)]``,
    ``P`` the discounted Riccati solution of the posterior mean. As the rows of ``J`` are independent,
    ``E[Jᵀ P J] = J̄ᵀ P J̄ + Σ_i P_ii Σ_i``, so ``G = −(R + γ J̄ᵀPJ̄ + γ Σ_i P_ii Σ_i)⁻¹ γ J̄ᵀP``: the
    certainty-equivalent optimum (:func:`~kneecosim.tuner.reference.discounted_lqr`) when the posterior is
    sharp, an action shrunk towards zero along the directions whose effect is uncertain. ``caution`` weighs the
    uncertainty term (1: as derived; 0: the certainty-equivalent gain of the mean, which ignores it)."""
    P, _ = discounted_lqr(post.mean, Q, R, gamma)
    uncertainty = np.einsum("i,ijk->jk", np.diag(P), post.covariance())
    J = post.mean
    return -np.linalg.solve(R + gamma * (J.T @ P @ J + caution * uncertainty), gamma * J.T @ P)


def exploration_covariance(post: JointPosterior, scale: np.ndarray, target_samples: float) -> np.ndarray:
    """The covariance (12, 12) [action units²] of the next exploration offset: ``scale`` (12,) is an exploration
    step's size per action. In units of ``scale``, each row's posterior covariance against the one of
    ``target_samples`` unit steps in every direction, ``W = mean_i diag(scale) Σ_i diag(scale) · n / σ_i²``;
    along each eigenvector of ``W`` (eigenvalue ``w``) the offset has variance ``1 − 1/w`` (0 once ``w ≤ 1``):
    a full step along what nothing is known of, none along what is known well enough."""
    D = np.diag(scale)
    W = np.mean([D @ S @ D * target_samples / sd ** 2 for S, sd in zip(post.covariance(), post.noise_sd,
                                                                           strict=True)], axis=0)
    w, V = np.linalg.eigh(W)
    share = np.clip(1.0 - 1.0 / np.maximum(w, 1e-12), 0.0, 1.0)
    return D @ (V * share) @ V.T @ D


class JointLearnerRule:
    """The joint learner (:mod:`tuner.joint_learner`): the posterior of the 8 × 12 model from ``prior`` (None:
    :func:`~kneecosim.tuner.joint_model.vague_prior`), updated by every applied transition; the cautious gain of
    the posterior (:func:`cautious_gain`) acts; the impedance is perturbed around the policy's path, as policy
    iteration does, by offsets drawn from :func:`exploration_covariance`. ``learning`` holds per phase its
    diagonal block of the gain (the (3, 2) a per-phase record has room for)."""

    def __init__(self, config: TuningConfig, rng: np.random.Generator, prior: JointPosterior | None = None,
                 settings: JointLearnerSettings | None = None) -> None:
        self.config = cfg = config
        self.settings = st = settings or JointLearnerSettings()
        self.rng = rng
        self._scale = nominal_scale(cfg.exploration, cfg.scale_table).reshape(-1)
        noise = np.tile(st.noise_sd, 4)
        self.posterior = prior if prior is not None else vague_prior(noise, self._scale)
        self._Q = np.kron(np.eye(4), np.diag(cfg.Rx))
        self._R = np.kron(np.eye(4), np.diag(cfg.Ru))
        self._offset = np.zeros(4 * N_ACTION)  # the exploration offset now in the impedance
        self.gain = cautious_gain(self.posterior, self._Q, self._R, cfg.gamma, st.caution)
        self.learning: list[PhaseLearning] = []

    @property
    def exploration_offset(self) -> np.ndarray:
        """The exploration offset now in the impedance (4, 3) [N·m/rad, N·m·s/rad, deg]."""
        return self._offset.reshape(4, N_ACTION).copy()

    @property
    def model(self) -> np.ndarray:
        """The model ``J`` the gain is computed for (8, 12): the posterior's mean."""
        return self.posterior.mean

    def decide(self, k: int, x: np.ndarray, impedance: ImpedanceTable, previous: Transition | None) -> np.ndarray:
        cfg = self.config
        state = np.asarray(x, dtype=float).reshape(-1)
        updated = cfg.learn and previous is not None
        if updated:
            self.posterior = rls_update(self.posterior, previous.u.reshape(-1), state - previous.x.reshape(-1),
                                        cfg.forgetting)
            self.gain = cautious_gain(self.posterior, self._Q, self._R, cfg.gamma, self.settings.caution)
        u = self.gain @ state
        if cfg.learn:
            C = exploration_covariance(self.posterior, self._scale, self.settings.target_samples)
            w, V = np.linalg.eigh(C)
            offset = V @ (np.sqrt(np.clip(w, 0.0, None)) * self.rng.standard_normal(len(w)))
            u = u + offset - self._offset
            self._offset = offset
        self.learning = [PhaseLearning(self.gain[3 * p:3 * p + 3, 2 * p:2 * p + 2], updated, np.nan,
                                       self.posterior.samples) for p in range(4)]
        return u.reshape(4, N_ACTION)


PRIOR_KEY = "joint_prior"
"""Where a policy file holds the joint learner's prior: ``reference.joint_prior = {"sensitivity": J (8 × 12),
"sd": its SD (8 × 12)}`` [deg and % per N·m/rad, N·m·s/rad, deg; rows phase-major ΔP, ΔD; columns phase-major
ΔK, ΔB, Δθe]. A policy file without it gives no prior: the learner starts as from ``--policy zero``."""


def joint_prior_from_extras(extras: dict, source: object = "policy file") -> tuple | None:
    """The prior ``(J, sd)`` as nested tuples (plain data, for a trial's specification) from a policy file's extra
    keys (:meth:`kneecosim.tuner.tuning.Policy.extras`), None when it has none; a malformed one is a
    :class:`ValueError` naming ``source``, the key and what is allowed."""
    reference = extras.get("reference") if isinstance(extras, dict) else None
    if not isinstance(reference, dict) or PRIOR_KEY not in reference:
        return None
    data = reference[PRIOR_KEY]
    if not isinstance(data, dict) or set(data) != {"sensitivity", "sd"}:
        found = sorted(data) if isinstance(data, dict) else type(data).__name__
        raise ValueError(f"{source}: reference.{PRIOR_KEY} must have the keys ['sd', 'sensitivity'], got {found}")
    out = []
    for key in ("sensitivity", "sd"):
        try:
            a = np.array(data[key], dtype=float)
        except (TypeError, ValueError):
            a = np.array([])
        ok = a.shape == (8, 12) and np.isfinite(a).all() and (key != "sd" or (a > 0).all())
        if not ok:
            raise ValueError(f"{source}: reference.{PRIOR_KEY}.{key} must be 8 rows of 12 finite numbers"
                             + (", all > 0" if key == "sd" else "") + f" (got shape {a.shape})")
        out.append(tuple(tuple(float(v) for v in row) for row in a))
    return tuple(out)


def joint_learner_rule(config: TuningConfig, rng: np.random.Generator, joint_prior: tuple | None = None,
                       settings: JointLearnerSettings | None = None) -> JointLearnerRule:
    """The rule of the tuner ``joint-learner``: from the prior ``(J, sd)`` (:func:`joint_prior_from_extras`) if
    given, else without one."""
    settings = settings or JointLearnerSettings()
    prior = None
    if joint_prior is not None:
        J0, sd = joint_prior
        prior = gaussian_prior(J0, sd, np.tile(settings.noise_sd, 4))
    return JointLearnerRule(config, rng, prior, settings)
