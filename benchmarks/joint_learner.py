"""Would a learner that sees every phase's action do better from zero? A known-answer test on the local model.

Usage: ``python benchmarks/joint_learner.py [--seeds 30] [--noise 0.3]``

The plant is the walker's local model ``x' = x + J u + w``: J the full 8 × 12 error sensitivity measured by
``benchmarks/coupling.py`` on the training subject (errors [deg, % of cycle] per action unit), ``w`` white
with SD ``--noise`` on every error. Each trial starts from the errors of a ±20 % impedance draw (through J)
and runs the tuner's loop in miniature: its cost (R_x, R_u, γ), its per-phase trust region, its exploration
(offset dither while a phase is out of tolerance), its convergence test (8 of 10 updates within 1.5° and 2 %)
and 80 updates at most. Rules:

- *frozen optimum*: the discounted LQR gain of the true J, fixed: the joint one (12 × 8) and the per-phase one
  (the four diagonal blocks, what a per-phase policy can be at best);
- *learning from zero*: certainty-equivalent LQR on a recursive least-squares estimate of the model (forgetting
  λ, from 20 effective samples on): per phase (each phase's 2 × 3 block from its own actions, as the tuner's
  learner models it) against joint (the whole 8 × 12 from all 12 actions).

This is not the tuner (its Q-function learner would need 211 samples for a joint 20-dimensional quadratic);
it asks whether the per-phase model, the coupling left out, is what keeps learning from zero from converging.
"""

from __future__ import annotations

import argparse

import control
import numpy as np
from coupling import full_sensitivity

from kneecosim.tuner.impedance import nominal_impedance
from kneecosim.tuner.tuning import TuningConfig, nominal_scale

CFG = TuningConfig()
LIMIT = nominal_scale(CFG.max_step).reshape(-1)
EXPLORE = nominal_scale(CFG.exploration)
RX, RU = np.diag(CFG.Rx), np.diag(CFG.Ru)
MIN_SAMPLES = 20.0
MAX_UPDATES = 80


def lqr_gain(B: np.ndarray, per_phase: bool) -> np.ndarray:
    """The (12, 8) gain ``u = G x``: the discounted LQR of ``x' = x + B u``, whole or block by block."""
    g = np.sqrt(CFG.gamma)
    if not per_phase:
        return -np.asarray(control.dlqr(g * np.eye(8), g * B, np.kron(np.eye(4), RX), np.kron(np.eye(4), RU))[0])
    G = np.zeros((12, 8))
    for p in range(4):
        rows, cols = slice(2 * p, 2 * p + 2), slice(3 * p, 3 * p + 3)
        G[cols, rows] = -np.asarray(control.dlqr(g * np.eye(2), g * B[rows, cols], RX, RU)[0])
    return G


def trial(J: np.ndarray, seed: int, noise: float, *, gain: np.ndarray | None = None,
          per_phase: bool = True) -> int | None:
    """Updates to converge (None: not within ``MAX_UPDATES``); ``gain`` given: frozen, else learned from zero."""
    rng = np.random.default_rng(seed)
    nominal = nominal_impedance().values
    start = nominal * rng.uniform(-0.2, 0.2, nominal.shape)
    start[:, 2] = np.degrees(start[:, 2])
    x = J @ start.reshape(-1)
    G = np.zeros((12, 8)) if gain is None else gain
    offset = np.zeros(12)
    S_uu, S_udx, n = np.zeros((12, 12)), np.zeros((12, 8)), 0.0
    within: list[bool] = []
    for k in range(MAX_UPDATES):
        e = x.reshape(4, 2)
        within.append(bool(np.all(np.abs(e[:, 0]) <= CFG.tol_peak_deg)
                           and np.all(np.abs(e[:, 1]) <= CFG.tol_duration_pct)))
        if len(within) >= CFG.window and sum(within[-CFG.window:]) >= CFG.required:
            return k
        u = G @ x
        if gain is None:
            outside = np.maximum(np.abs(e[:, 0]) / CFG.tol_peak_deg, np.abs(e[:, 1]) / CFG.tol_duration_pct) - 1.0
            dither = (EXPLORE * np.clip(outside, 0.0, 1.0)[:, None] * rng.standard_normal((4, 3))).reshape(-1)
            u = u + dither - offset
            offset = dither
        for p in range(4):
            sl = slice(3 * p, 3 * p + 3)
            u[sl] /= max(1.0, float(np.max(np.abs(u[sl]) / LIMIT[sl])))
        x_next = x + J @ u + noise * rng.standard_normal(8)
        if gain is None:
            lam = CFG.forgetting
            S_uu, S_udx, n = lam * S_uu + np.outer(u, u), lam * S_udx + np.outer(u, x_next - x), lam * n + 1.0
            if n >= MIN_SAMPLES:
                B = np.zeros((8, 12))
                if per_phase:
                    for p in range(4):
                        sl = slice(3 * p, 3 * p + 3)
                        B[2 * p:2 * p + 2, sl] = np.linalg.solve(S_uu[sl, sl] + 1e-9 * np.eye(3),
                                                                 S_udx[sl, 2 * p:2 * p + 2]).T
                else:
                    B = np.linalg.solve(S_uu + 1e-9 * np.eye(12), S_udx).T
                try:
                    G = lqr_gain(B, per_phase)
                except (ValueError, np.linalg.LinAlgError, control.ControlArgument):
                    pass  # an estimate without a stabilising solution: keep the last gain
        x = x_next
    return None


def row(name: str, results: list[int | None]) -> str:
    conv = [r for r in results if r is not None]
    mean = f"{np.mean(conv):.1f}" if conv else "–"
    everything = np.mean([r if r is not None else MAX_UPDATES for r in results])
    return f"| {name} | {len(conv)}/{len(results)} | {mean} | {everything:.1f} |"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=30, help="trials per rule (default: %(default)s)")
    ap.add_argument("--noise", type=float, default=0.3,
                    help="SD of every error's noise [deg or %%] (default: %(default)s)")
    args = ap.parse_args()
    J = full_sensitivity().reshape(8, 12)
    seeds = range(args.seeds)
    print(f"local model of the training subject, noise SD {args.noise:g}, seeds 0–{args.seeds - 1}\n")
    print(f"| rule | converged | updates, mean of converged | mean of all (failures = {MAX_UPDATES}) |")
    print("|---|---|---|---|")
    for name, per_phase in (("frozen joint optimum", False), ("frozen per-phase optimum", True)):
        G = lqr_gain(J, per_phase)
        print(row(name, [trial(J, s, args.noise, gain=G) for s in seeds]))
    for name, per_phase in (("learned from zero, per-phase model", True),
                            ("learned from zero, joint 8 × 12 model", False)):
        print(row(name, [trial(J, s, args.noise, per_phase=per_phase) for s in seeds]))


if __name__ == "__main__":
    main()
