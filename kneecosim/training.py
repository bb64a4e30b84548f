"""The training session that gives a new subject its initial policy (the paper: "initialized from a
training session with a different subject").

On the training subject the tuner first identifies, per phase, how the prosthesis's features respond
to its own impedance: the sensitivity ``J_p = ∂[P, D]/∂[K, B, θe]`` (deg and % of the cycle per
N·m/rad, N·m·s/rad and deg) by central differences around the nominal impedance, each point the
mean of several gait cycles. The initial gain is the damped Gauss-Newton step ``−α J_p⁺``: it
removes a fraction ``α`` of the error per update on the training subject, so it is admissible (it
stabilises the error dynamics) wherever the subject's sensitivities are within a factor
``2/α − 1`` of the training subject's. Policy iteration then improves it online.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from kneecosim.models.phases import PHASES
from kneecosim.tuner.impedance import ImpedanceTable, nominal_impedance
from kneecosim.tuner.policy_iteration import evaluate, improve, n_weights
from kneecosim.tuner.tuning import Policy, TuningConfig

if TYPE_CHECKING:
    from kneecosim.trial import TrialResult

Measure = Callable[[ImpedanceTable], np.ndarray]
"""``measure(table) -> (4, 2)`` array of the prosthesis features per phase: peak [deg], duration [% of cycle]."""

# Steps per column: a 10 % change of K and B and 1.5° of θe, large enough to rise above the gait's
# cycle-to-cycle noise and small enough to stay in the linear range.
REL_STEP = (0.10, 0.10)
THETA_STEP_DEG = 1.5


def estimate_sensitivity(measure: Measure, base: ImpedanceTable | None = None) -> np.ndarray:
    """Per-phase sensitivities J of shape (4, 2, 3) by central differences of ``measure``."""
    base = base or nominal_impedance()
    J = np.zeros((4, 2, 3))
    for p in range(4):
        for j in range(3):
            if j < 2:
                h = REL_STEP[j] * max(abs(base.values[p, j]), 1e-3)
                h_action = h
            else:
                h = np.radians(THETA_STEP_DEG)
                h_action = THETA_STEP_DEG
            plus, minus = base.values.copy(), base.values.copy()
            plus[p, j] += h
            minus[p, j] -= h
            J[p, :, j] = (measure(ImpedanceTable(plus))[p] - measure(ImpedanceTable(minus))[p]) / (2 * h_action)
    return J


def gauss_newton_policy(J: np.ndarray, alpha: float = 0.5, scale: np.ndarray | None = None,
                        damping: float = 1e-2) -> Policy:
    """The damped Gauss-Newton gain per phase (``u = gain · x``), see the module docstring.

    The actions are compared in units of ``scale`` (per phase and action; default: 10 % of the
    nominal K and B and 2° of θe), so that no parameter is preferred for its units alone, and the
    inverse is Levenberg-Marquardt damped by ``damping`` × the largest squared singular value, so
    that a feature the impedance barely moves (a near-singular direction) does not get a huge gain:
    ``gain = −α S (J_sᵀJ_s + λI)⁻¹ J_sᵀ`` with ``J_s = J S``."""
    J = np.asarray(J, dtype=float)
    if J.shape != (4, 2, 3) or not np.all(np.isfinite(J)):
        raise ValueError(f"sensitivity J must be a finite (4, 2, 3) array, got shape {J.shape}")
    if not (0 < alpha <= 1):
        raise ValueError(f"alpha = {alpha} must be in (0, 1]")
    if not (damping >= 0 and np.isfinite(damping)):
        raise ValueError(f"damping = {damping} must be a finite number >= 0")
    if scale is None:
        nominal = nominal_impedance().values
        scale = np.column_stack([0.1 * np.abs(nominal[:, 0]), 0.1 * np.abs(nominal[:, 1]), np.full(4, 2.0)])
    scale = np.asarray(scale, dtype=float)
    if scale.shape != (4, 3) or not np.all(scale > 0):
        raise ValueError(f"action scale must be a positive (4, 3) array, got {scale!r}")
    gains = []
    for p in range(4):
        S = np.diag(scale[p])
        Js = J[p] @ S
        lam = damping * float(np.linalg.norm(Js, 2)) ** 2
        gains.append(-alpha * S @ np.linalg.solve(Js.T @ Js + lam * np.eye(3), Js.T))
    return Policy(np.array(gains))


def walk_features(fmu_dir: Path, cycles: int = 6, walker_parameters: dict[str, float] | None = None) -> Measure:
    """A :data:`Measure` from walks of the co-simulation: mean prosthesis features over ``cycles``
    cycles after a warm-up, duration in percent of each cycle."""
    from kneecosim.trial import GaitCycles

    def measure(table: ImpedanceTable) -> np.ndarray:
        g = GaitCycles(fmu_dir, table, walker_parameters=walker_parameters)
        try:
            g.warm_up(3)
            rows = []
            for _ in range(cycles):
                pair = g.next_cycle()
                if pair is None:
                    continue
                c = pair.prosthesis
                rows.append(np.column_stack([c.peak_deg, 100 * np.asarray(c.phase_duration_s) / c.duration_s]))
        finally:
            g.close()
        if not rows:
            raise RuntimeError("no complete prosthesis cycle in the sensitivity walk")
        return np.mean(rows, axis=0)

    return measure


def transitions(updates: pd.DataFrame, phase: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(x, u, cost, x_next)`` of one phase from a trial's update rows (consecutive k only)."""
    d = updates[updates["phase"] == phase].sort_values("k")
    x = d[["error_peak_deg", "error_duration_pct"]].to_numpy()
    u = d[["dK", "dB", "dtheta_e"]].to_numpy()
    c = d["cost"].to_numpy()
    k = d["k"].to_numpy()
    ok = np.flatnonzero(np.diff(k) == 1)
    return x[ok], u[ok], c[ok], x[ok + 1]


@dataclass(frozen=True)
class TrainingRound:
    """One policy of the training session, its trials' outcome (converged count, mean updates)."""

    policy: Policy
    converged: int
    mean_updates: float

    def better_than(self, other: TrainingRound) -> bool:
        return (self.converged, -self.mean_updates) > (other.converged, -other.mean_updates)


def policy_iteration_round(results: list[TrialResult], policy: Policy, config: TuningConfig) -> Policy:
    """One step of batch policy iteration on the training subject: evaluate ``policy`` (per phase) on
    every transition its trials produced, then improve it. A phase whose evaluation is degenerate or
    whose improved gain grows beyond ``config.max_gain_growth`` keeps its gain."""
    gains = policy.gains.copy()
    for i, ph in enumerate(PHASES):
        parts = [transitions(r.updates, ph) for r in results if len(r.updates)]
        if not parts:
            continue
        x, u, c, xn = (np.concatenate([p[j] for p in parts]) for j in range(4))
        if len(x) < 2 * n_weights(5):
            continue
        try:
            new = improve(evaluate(x, u, xn, c, gains[i], config.gamma), 2)
        except (ValueError, np.linalg.LinAlgError):
            continue
        if np.all(np.isfinite(new)) and np.linalg.norm(new) <= config.max_gain_growth * np.linalg.norm(gains[i]):
            gains[i] = new
    return Policy(gains)


def train_policy(fmu_dir: Path, out: Path, walker_parameters: dict[str, float] | None = None,
                 cycles: int = 6, alpha: float = 0.4, damping: float = 1.0, iterations: int = 2,
                 trials: int = 4, seed: int = 10_000, progress=print) -> Policy:
    """The training session on the subject ``walker_parameters``; saves the policy to ``out``.

    1. Identify the sensitivities and take the damped Gauss-Newton policy (see the module docstring).
    2. ``iterations`` rounds of batch policy iteration: run ``trials`` exploring tuning trials with the
       current policy (seeds from ``seed``; online learning off, exploration on), evaluate its
       Q-function on all their transitions, improve it.
    3. Keep the round's policy whose trials converged most often (then fastest): an improvement step
       on noisy data is accepted only when it does better on the training subject.
    """
    from kneecosim.trial import run_trial

    fmu_dir = Path(fmu_dir)
    J = estimate_sensitivity(walk_features(fmu_dir, cycles, walker_parameters))
    policy = gauss_newton_policy(J, alpha, damping=damping)
    # Explore on every update, but never improve inside a trial: the session improves between rounds.
    cfg = TuningConfig(learn=True, pi_window=10_000, max_updates=40)
    best: TrainingRound | None = None
    for it in range(iterations + 1):
        results = [run_trial(fmu_dir, seed + it * trials + j, policy=policy, config=cfg,
                             walker_parameters=walker_parameters) for j in range(trials)]
        done = [r.summary["updates_to_converge"] for r in results if r.summary["status"] == "converged"]
        rnd = TrainingRound(policy, len(done), float(np.mean(done)) if done else np.inf)
        if progress is not None:
            progress(f"training round {it}: {rnd.converged}/{trials} converged, mean updates {rnd.mean_updates:.1f}")
        if best is None or rnd.better_than(best):
            best = rnd
        if it < iterations:
            policy = policy_iteration_round(results, policy, cfg)
    assert best is not None
    best.policy.save(out)
    return best.policy
