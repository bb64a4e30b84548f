"""The paper's decision rule: per phase online approximate policy iteration (:mod:`tuner.policy_iteration`)
on the transitions :class:`kneecosim.tuner.tuning.OnlineTuner` records; the tuner ``policy-iteration`` of
:mod:`kneecosim.tuner.tuners`. Units as :class:`kneecosim.tuner.tuning.DecisionRule`'s: states [deg, %],
actions [N·m/rad, N·m·s/rad, deg]."""

from __future__ import annotations

import math

import numpy as np

from kneecosim.tuner.impedance import ImpedanceTable
from kneecosim.tuner.policy_iteration import PolicyIteration
from kneecosim.tuner.tuning import N_ACTION, N_STATE, PhaseLearning, Policy, Transition, TuningConfig, nominal_scale


class PolicyIterationRule:
    """The paper's rule: per phase online approximate policy iteration (:mod:`tuner.policy_iteration`)
    from ``policy``. Every transition enters the phase's recursive least-squares statistics (forgetting
    ``config.forgetting``); as soon as they are informative enough the policy is improved by policy
    iteration on them, and acts at once. While a phase is out of tolerance its impedance is perturbed
    around the policy's path (``config.exploration``) for persistent excitation. ``learning`` holds what
    each phase did at the last decision. See docs/learning.md."""

    def __init__(self, policy: Policy, config: TuningConfig, rng: np.random.Generator) -> None:
        self.config = cfg = config
        self.rng = rng
        self._noise_scale = nominal_scale(cfg.exploration, cfg.scale_table)
        self._offset = np.zeros((4, N_ACTION))  # the exploration offset now in the impedance
        self.policies = [
            PolicyIteration(N_STATE, N_ACTION, gamma=cfg.gamma, forgetting=cfg.forgetting, gain0=policy.gains[i],
                            min_samples=cfg.min_samples, state_matrix=np.eye(N_STATE))
            for i in range(4)
        ]
        self.learning: list[PhaseLearning] = []

    @property
    def policy(self) -> Policy:
        return Policy(np.array([p.gain for p in self.policies]))

    @property
    def exploration_offset(self) -> np.ndarray:
        """The exploration offset now in the impedance (4, 3) [N·m/rad, N·m·s/rad, deg]: what the last decision
        added on top of the policy's path."""
        return self._offset.copy()

    def decide(self, k: int, x: np.ndarray, impedance: ImpedanceTable, previous: Transition | None) -> np.ndarray:
        cfg = self.config
        actions, learning = [], []
        for i, pi in enumerate(self.policies):
            improved, fit = False, math.nan
            if cfg.learn and previous is not None:
                pi.record(previous.x[i], previous.u[i], float(previous.cost[i]), x[i])
                step = pi.update()
                improved, fit = step.improved, step.bellman_r2
            u = pi.act(x[i])
            if cfg.learn:
                # Explore only while the phase is out of tolerance: inside it there is nothing to learn,
                # and noise would only push the errors out again.
                outside = max(abs(x[i, 0]) / cfg.tol_peak_deg, abs(x[i, 1]) / cfg.tol_duration_pct) - 1.0
                offset = self._noise_scale[i] * float(np.clip(outside, 0.0, 1.0)) * self.rng.standard_normal(N_ACTION)
                u = u + offset - self._offset[i]
                self._offset[i] = offset
            actions.append(u)
            learning.append(PhaseLearning(pi.gain, improved, fit, pi.effective_samples))
        self.learning = learning
        return np.array(actions)
