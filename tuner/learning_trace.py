"""The learning measured against a reference model of the plant being tuned (docs/learning.md §9).

Given the true local model ``J`` (8 × 12, errors against actions, as :mod:`tuner.joint_model`'s; e.g. the tuned
subject's own, measured by central differences), each update of a trial gets per phase:

- ``model_distance``: how far the rule's own model is from ``J``, ``‖Ĵ_p − J_p‖ / ‖J_p‖`` over the phase's two
  error rows (Frobenius; NaN for a rule without an explicit model, e.g. policy iteration, whose model is implicit
  in its Q-function);
- ``optimum_distance``: how far the gain in use is from the cost-optimal gain of ``J`` for the tuner's weights, in
  the rule's own class: a per-phase gain (3 × 2) against the per-phase optimum of ``J``'s diagonal blocks, the joint
  learner's (12 × 8) against the joint optimum, over the phase's three action rows (a frozen linear policy's
  gains too, :class:`~kneecosim.tuner.agents.AgentRule` of a :class:`~kneecosim.tuner.agents.LinearAgent`);
- ``exploration_dP``, ``exploration_dD``: the part of this update's errors the exploration put there, ``J`` times
  the exploration offset in the impedance while the cycle was walked [deg, %] (the offset as the rule drew it,
  before the trust region and the safe bounds, which rarely cut it);
- ``held_by_exploration``: the phase is out of tolerance, and would be inside without that part.

Units as :class:`~kneecosim.tuner.tuning.DecisionRule`'s: states [deg, %], actions [N·m/rad, N·m·s/rad, deg].
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from kneecosim.models.phases import PHASES
from kneecosim.tuner.reference import joint_optimal_gain, optimal_gains, relative_distance
from kneecosim.tuner.tuning import Policy, TuningConfig

TRACE_COLUMNS = ("model_distance", "optimum_distance", "exploration_dP", "exploration_dD", "held_by_exploration")
"""The columns :class:`LearningTrace` adds to a trial's update rows."""


def phase_model_distance(J_hat: np.ndarray, J: np.ndarray) -> np.ndarray:
    """Per phase (4,): ``‖Ĵ − J‖ / ‖J‖`` over that phase's two error rows of the (8, 12) models."""
    return relative_distance(np.reshape(J_hat, (4, 2, 12)), np.reshape(J, (4, 2, 12)))


def joint_gain_distance(G: np.ndarray, G_ref: np.ndarray) -> np.ndarray:
    """Per phase (4,): ``‖G_p − G*_p‖ / ‖G*_p‖`` over that phase's three action rows of the (12, 8) gains."""
    return relative_distance(np.reshape(G, (4, 3, 8)), np.reshape(G_ref, (4, 3, 8)))


def exploration_shift(J: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """The errors (4, 2) [deg, %] that the exploration ``offset`` (4, 3) in the impedance causes, by ``J``."""
    return (np.asarray(J, dtype=float) @ np.asarray(offset, dtype=float).reshape(12)).reshape(4, 2)


def held_by_exploration(x: np.ndarray, shift: np.ndarray, config: TuningConfig) -> np.ndarray:
    """Per phase (4,): out of tolerance with the errors ``x`` (4, 2), inside it without the exploration's
    ``shift`` (4, 2)."""
    tol = np.array([config.tol_peak_deg, config.tol_duration_pct])
    inside = (np.abs(x) <= tol).all(axis=1)
    return ~inside & (np.abs(np.asarray(x) - shift) <= tol).all(axis=1)


class LearningTrace:
    """The columns :data:`TRACE_COLUMNS` of a trial's updates, against the reference model ``J`` (8, 12).
    Call :meth:`before` before each update's decision (the exploration in force while the cycle was walked) and
    :meth:`after` once it has acted."""

    def __init__(self, J: np.ndarray, config: TuningConfig) -> None:
        self.J = np.asarray(J, dtype=float)
        if self.J.shape != (8, 12) or not np.isfinite(self.J).all():
            raise ValueError(f"the learning trace's reference J must be a finite (8, 12) array, got {self.J.shape}")
        self.config = config
        blocks = np.array([self.J[2 * p:2 * p + 2, 3 * p:3 * p + 3] for p in range(4)])
        self.optimum = optimal_gains(blocks, config.Rx, config.Ru, config.gamma)
        self.joint_optimum = joint_optimal_gain(self.J, config.Rx, config.Ru, config.gamma)
        self._offset: np.ndarray | None = None
        self.rows: list[dict] = []

    def before(self, rule: object) -> None:
        """Note the exploration offset now in the impedance: the rule's ``exploration_offset`` (4, 3), None for a rule
        that has none (it does not explore, or does not say what it added, as dHDP's actor)."""
        offset = getattr(rule, "exploration_offset", None)
        self._offset = None if offset is None else np.array(offset, dtype=float)

    def after(self, k: int, x: np.ndarray, rule: object) -> None:
        """Add update ``k``'s rows from its state ``x`` (4, 2) and the rule after its decision."""
        model = getattr(rule, "model", None)
        m_dist = phase_model_distance(model, self.J) if model is not None else np.full(4, np.nan)
        gain = getattr(rule, "gain", None)
        learning = getattr(rule, "learning", None) or ()
        if gain is not None and np.shape(gain) == (12, 8):
            g_dist = joint_gain_distance(gain, self.joint_optimum)
        elif len(learning) == 4 or isinstance(getattr(rule, "policy", None), Policy):
            # a learner's gains as they made this update's action, else a frozen linear policy's
            G = (np.array([lr.gain for lr in learning], dtype=float) if len(learning) == 4
                 else np.asarray(rule.policy.gains, dtype=float))
            g_dist = relative_distance(G, self.optimum)
        else:
            g_dist = np.full(4, np.nan)
        if self._offset is None:
            shift, held = np.full((4, 2), np.nan), np.zeros(4, dtype=bool)
        else:
            shift = exploration_shift(self.J, self._offset)
            held = held_by_exploration(np.asarray(x, dtype=float), shift, self.config)
        for p, ph in enumerate(PHASES):
            self.rows.append({"k": int(k), "phase": ph, "model_distance": float(m_dist[p]),
                              "optimum_distance": float(g_dist[p]), "exploration_dP": float(shift[p, 0]),
                              "exploration_dD": float(shift[p, 1]), "held_by_exploration": bool(held[p])})

    def joined(self, updates: pd.DataFrame) -> pd.DataFrame:
        """``updates`` with the trace's columns (by ``k`` and phase)."""
        if not len(updates):
            return updates
        trace = pd.DataFrame(self.rows, columns=["k", "phase", *TRACE_COLUMNS])
        return updates.merge(trace, on=["k", "phase"], how="left", sort=False)
