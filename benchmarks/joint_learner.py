"""Would a learner that sees every phase's action do better from zero? A known-answer test on the local model.

Usage: ``python benchmarks/joint_learner.py [--seeds 30] [--first-seed 0] [--noise 0.3] [--offset]``

The plant is the walker's local model ``x' = x + J u + w``: J the full 8 × 12 error sensitivity measured by
``benchmarks/coupling.py`` on the training subject (errors [deg, % of cycle] per action unit), ``w`` white
with SD ``--noise`` on every error. Each trial starts from the errors of a ±20 % impedance draw (through J),
plus with ``--offset`` the errors the walker's nominal table itself leaves on the nominal subject (walked fixed with
the actuator FMU, 8 cycles: the mirror is not exact, and a trial on the walker starts from that residual too), and
runs the tuner's loop in miniature: its cost (R_x, R_u, γ), its per-phase trust region, its exploration
(offset dither while a phase is out of tolerance), its convergence test (8 of 10 updates within 1.5° and 2 %)
and 80 updates at most. Rules:

- *frozen optimum*: the discounted LQR gain of the true J, fixed: the joint one (12 × 8) and the per-phase one
  (the four diagonal blocks, what a per-phase policy can be at best);
- *learning from zero*: certainty-equivalent LQR on a recursive least-squares estimate of the model (forgetting
  λ, from 20 effective samples on): per phase (each phase's 2 × 3 block from its own actions, as the tuner's
  learner models it) against joint (the whole 8 × 12 from all 12 actions);
- *the joint learner*: the tuner ``joint-learner`` itself (:class:`kneecosim.tuner.joint_learner.JointLearnerRule`,
  its noise SD set to ``--noise``), from zero and with the true J as its prior.

Every rule is a :class:`~kneecosim.tuner.tuning.DecisionRule` driven by one loop (:func:`trial`), which
``tests/test_joint_learner.py`` runs at a smaller size. The earlier learners are not the tuner (its Q-function
learner would need 211 samples for a joint 20-dimensional quadratic); they ask whether the per-phase model, the
coupling left out, is what keeps learning from zero from converging.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import math
from collections.abc import Callable

import control
import numpy as np
from coupling import full_sensitivity

from kneecosim.tuner.impedance import ImpedanceTable, nominal_impedance
from kneecosim.tuner.joint_learner import JointLearnerRule, JointLearnerSettings
from kneecosim.tuner.joint_model import JointPosterior, gaussian_prior
from kneecosim.tuner.tuning import DecisionRule, Transition, TuningConfig, nominal_scale, trust_region

CFG = TuningConfig()
LIMIT = nominal_scale(CFG.max_step)
NOMINAL_TABLE = ImpedanceTable(nominal_impedance().values)  # the rules here do not read the table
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


class FrozenGain:
    """A fixed joint gain ``u = G x`` (12, 8): the frozen optima."""

    def __init__(self, gain: np.ndarray) -> None:
        self.gain = gain

    def decide(self, k: int, x: np.ndarray, impedance: object, previous: Transition | None) -> np.ndarray:
        return (self.gain @ x.reshape(-1)).reshape(4, 3)


class CertaintyEquivalentRLS:
    """Certainty-equivalent LQR on a plain least-squares estimate (forgetting λ, from 20 effective samples on),
    per phase or joint, with the tuner's offset dither while a phase is out of tolerance: the earlier rows."""

    def __init__(self, rng: np.random.Generator, per_phase: bool) -> None:
        self.rng, self.per_phase = rng, per_phase
        self.G, self.offset = np.zeros((12, 8)), np.zeros(12)
        self.S_uu, self.S_udx, self.n = np.zeros((12, 12)), np.zeros((12, 8)), 0.0

    def decide(self, k: int, x: np.ndarray, impedance: object, previous: Transition | None) -> np.ndarray:
        if previous is not None:
            u, dx, lam = previous.u.reshape(-1), (x - previous.x).reshape(-1), CFG.forgetting
            self.S_uu, self.S_udx = lam * self.S_uu + np.outer(u, u), lam * self.S_udx + np.outer(u, dx)
            self.n = lam * self.n + 1.0
            if self.n >= MIN_SAMPLES:
                self.G = self._gain()
        e = x
        u = self.G @ x.reshape(-1)
        outside = np.maximum(np.abs(e[:, 0]) / CFG.tol_peak_deg, np.abs(e[:, 1]) / CFG.tol_duration_pct) - 1.0
        dither = (EXPLORE * np.clip(outside, 0.0, 1.0)[:, None] * self.rng.standard_normal((4, 3))).reshape(-1)
        u = u + dither - self.offset
        self.offset = dither
        return u.reshape(4, 3)

    def _gain(self) -> np.ndarray:
        B = np.zeros((8, 12))
        if self.per_phase:
            for p in range(4):
                sl = slice(3 * p, 3 * p + 3)
                B[2 * p:2 * p + 2, sl] = np.linalg.solve(self.S_uu[sl, sl] + 1e-9 * np.eye(3),
                                                         self.S_udx[sl, 2 * p:2 * p + 2]).T
        else:
            B = np.linalg.solve(self.S_uu + 1e-9 * np.eye(12), self.S_udx).T
        try:
            return lqr_gain(B, self.per_phase)
        except (ValueError, np.linalg.LinAlgError, control.ControlArgument):
            return self.G  # an estimate without a stabilising solution: keep the last gain


def trial(J: np.ndarray, seed: int, noise: float, make_rule: Callable[[np.random.Generator], DecisionRule],
          max_updates: int = MAX_UPDATES, offset: np.ndarray | None = None, lag: float = 0.0,
          settle: int = 0) -> int | None:
    """Updates to converge (None: not within ``max_updates``) of the rule ``make_rule(rng)`` on the miniature:
    the errors start at ``J`` times a ±20 % impedance draw of ``seed``, each update's proposal goes through the
    tuner's trust region (:func:`~kneecosim.tuner.tuning.trust_region`), then ``x' = x + J u + w``, ``w`` of SD
    ``noise``; the trial's generator draws the start, then per update the rule's draws and the noise. ``offset``
    (8): errors added to the start (the nominal table's own residual). ``lag`` [gait cycles]: the errors measured
    at an update relax towards those ``x + J u + w`` of the new table with that time constant, one step per cycle
    (0: at once, the plain miniature), and ``settle`` cycles are walked on each new table before it is measured
    (:attr:`~kneecosim.tuner.tuning.TuningConfig.settle_cycles`). ``J`` of shape (3, 8, 12), a response kernel
    (:func:`response_kernel`): the errors answer each change with ``J[0]`` in the first cycle after it, ``J[1]`` in
    the second and ``J[2]`` from the third on, the noise a random walk as above."""
    kernel = J if J.ndim == 3 else None
    rng = np.random.default_rng(seed)
    nominal = nominal_impedance().values
    start = nominal * rng.uniform(-0.2, 0.2, nominal.shape)
    start[:, 2] = np.degrees(start[:, 2])
    x = (J[2] if kernel is not None else J) @ start.reshape(-1) + (0.0 if offset is None else offset)
    settled = x.copy()  # the errors the current table settles to (the gait starts settled on its table)
    base, walk, cycle = x.copy(), np.zeros(8), 0
    actions: list[tuple[int, np.ndarray]] = []  # a kernel's: (the cycle a table was applied in, its change)
    relax = math.exp(-1.0 / lag) if lag > 0 else 0.0
    rule = make_rule(rng)
    previous: Transition | None = None
    within: list[bool] = []
    for k in range(max_updates):
        e = x.reshape(4, 2)
        within.append(bool(np.all(np.abs(e[:, 0]) <= CFG.tol_peak_deg)
                           and np.all(np.abs(e[:, 1]) <= CFG.tol_duration_pct)))
        if len(within) >= CFG.window and sum(within[-CFG.window:]) >= CFG.required:
            return k
        u = trust_region(rule.decide(k, e.copy(), NOMINAL_TABLE, previous), LIMIT)
        if kernel is not None:
            actions.append((cycle, u.reshape(-1)))
            cycle += 1 + settle
            walk = walk + noise * rng.standard_normal(8)
            x_next = base + walk + sum((kernel[min(cycle - c, 3) - 1] @ a for c, a in actions), np.zeros(8))
        elif lag == 0:
            x_next = x + J @ u.reshape(-1) + noise * rng.standard_normal(8)
        else:
            settled = settled + J @ u.reshape(-1) + noise * rng.standard_normal(8)
            x_next = x
            for _ in range(1 + settle):
                x_next = relax * x_next + (1.0 - relax) * settled
        previous = Transition(e.copy(), u, np.zeros(4))  # the rules here do not read the cost
        x = x_next
    return None


def nominal_residual() -> np.ndarray:
    """The errors (8: STF..SWE, peak [deg] and duration [%]) the 5-segment walker's nominal table leaves on the
    nominal subject, walked fixed with the actuator FMU over 8 paired cycles."""
    from kneecosim.fmus.locations import DEFAULT_FMU_DIR
    from kneecosim.models.subjects import load_subject
    from kneecosim.tools.mirror_errors import mirror_errors

    e = mirror_errors(DEFAULT_FMU_DIR, nominal_impedance(), "walker", cycles=8,
                      walker_parameters=load_subject("nominal", "walker"))
    if e.mean is None:
        raise SystemExit("joint_learner: the nominal table's walk fell: no residual to start from")
    return np.asarray(e.mean, dtype=float).reshape(-1)


def response_kernel(before: int = 4, after: int = 6) -> np.ndarray:
    """The walker's errors' response to a table change, cycle by cycle (3, 8, 12): J in the first and the second
    cycle after the change and settled (the mean of cycles 4 to ``after``), by central differences of the training
    session's steps (:func:`kneecosim.training.sensitivity_tables`), each walk settled ``before`` cycles on the
    nominal table first; the 5-segment walker, the nominal subject (``docs/learning.md`` §8)."""
    from kneecosim.fmus.locations import DEFAULT_FMU_DIR
    from kneecosim.models.subjects import load_subject
    from kneecosim.tools.step_response import step_response
    from kneecosim.training import sensitivity_tables

    params = load_subject("nominal", "walker")
    tables, steps = sensitivity_tables(nominal_impedance())
    walks = []
    for table in tables:
        r = step_response(DEFAULT_FMU_DIR, nominal_impedance(), table, "walker", params, before, after)
        walks.append(np.stack([r[0], r[1], np.nanmean(r[3:], axis=0)]))
    h = steps.reshape(-1)
    return np.stack([(walks[2 * c] - walks[2 * c + 1]) / (2 * h[c]) for c in range(12)], axis=-1)


def true_prior(J: np.ndarray, relative_sd: float, noise: float) -> JointPosterior:
    """The true ``J`` as the joint learner's prior, each entry's SD ``relative_sd`` of its size (+ 1e-3)."""
    return gaussian_prior(J, relative_sd * np.abs(J) + 1e-3, np.full(8, noise))


def row(name: str, results: list[int | None]) -> str:
    conv = [r for r in results if r is not None]
    mean = f"{np.mean(conv):.1f}" if conv else "–"
    everything = np.mean([r if r is not None else MAX_UPDATES for r in results])
    return f"| {name} | {len(conv)}/{len(results)} | {mean} | {everything:.1f} |"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=30, help="trials per rule (default: %(default)s)")
    ap.add_argument("--first-seed", type=int, default=0, help="seed of the first trial (default: %(default)s)")
    ap.add_argument("--noise", type=float, default=0.3,
                    help="SD of every error's noise [deg or %%] (default: %(default)s)")
    ap.add_argument("--offset", action="store_true",
                    help="start from the nominal table's own residual errors on the walker as well (walked once)")
    ap.add_argument("--lag", type=float, default=0.0,
                    help="the errors settle on a new table with this time constant [gait cycles] (default: at once)")
    ap.add_argument("--settle", type=int, default=0,
                    help="cycles walked on each new table before it is measured (default: %(default)s)")
    ap.add_argument("--kernel", action="store_true",
                    help="instead: the plant answering with the walker's measured first-, second- and settled-cycle "
                         "J (24 step walks), the joint learner from zero and the frozen per-phase optimum of the "
                         "settled J, at 0, 1 and 2 settling cycles")
    args = ap.parse_args()
    if args.kernel:
        K = response_kernel()
        seeds = range(args.first_seed, args.first_seed + args.seeds)
        learner = JointLearnerSettings(noise_sd=(args.noise, args.noise))
        G = lqr_gain(K[2], True)
        print(f"the walker's response kernel (5-segment walker, nominal subject), noise SD {args.noise:g}; "
              f"|J first − J settled| / |J settled| = {np.linalg.norm(K[0] - K[2]) / np.linalg.norm(K[2]):.2f}\n")
        print(f"| rule | settling cycles | converged | updates, mean of converged | mean of all (failures = "
              f"{MAX_UPDATES}) |")
        print("|---|---|---|---|---|")
        for settle in (0, 1, 2):
            for name, make in (("joint learner from zero", lambda rng: JointLearnerRule(CFG, rng, settings=learner)),
                               ("frozen per-phase optimum of the settled J", lambda rng: FrozenGain(G))):
                cells = row(name, [trial(K, s, args.noise, make, settle=settle) for s in seeds]).split(" | ")
                print(" | ".join([cells[0], str(settle), *cells[1:]]))
        return
    J = full_sensitivity().reshape(8, 12)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    offset = nominal_residual() if args.offset else None
    print(f"local model of the training subject, noise SD {args.noise:g}, seeds {seeds[0]}–{seeds[-1]}")
    if offset is not None:
        print("start offset (the nominal table's residual, STF..SWE, peak deg and duration %):",
              np.array2string(offset, precision=2))
    print()
    if args.lag:
        print(f"the errors settle with a time constant of {args.lag:g} cycles; {args.settle} settling cycle(s) an "
              "update\n")
    # every rule on the same plant, from the same errors
    run = functools.partial(trial, offset=offset, lag=args.lag, settle=args.settle)

    print(f"| rule | converged | updates, mean of converged | mean of all (failures = {MAX_UPDATES}) |")
    print("|---|---|---|---|")
    for name, per_phase in (("frozen joint optimum", False), ("frozen per-phase optimum", True)):
        G = lqr_gain(J, per_phase)
        print(row(name, [run(J, s, args.noise, lambda rng, G=G: FrozenGain(G)) for s in seeds]))
    for name, per_phase in (("learned from zero, per-phase model", True),
                            ("learned from zero, joint 8 × 12 model", False)):
        print(row(name, [run(J, s, args.noise, lambda rng, p=per_phase: CertaintyEquivalentRLS(rng, p))
                         for s in seeds]))
    learner = JointLearnerSettings(noise_sd=(args.noise, args.noise))
    print(row("joint learner (`joint-learner`) from zero",
              [run(J, s, args.noise, lambda rng: JointLearnerRule(CFG, rng, settings=learner)) for s in seeds]))
    certain = dataclasses.replace(learner, caution=0.0)
    print(row("joint learner from zero, certainty-equivalent (caution 0)",
              [run(J, s, args.noise, lambda rng: JointLearnerRule(CFG, rng, settings=certain)) for s in seeds]))
    for sd in (0.05, 0.5):
        prior = true_prior(J, sd, args.noise)
        print(row(f"joint learner, the true J as prior (SD {sd:g} of each entry)",
                  [run(J, s, args.noise, lambda rng, p=prior: JointLearnerRule(CFG, rng, p, learner))
                   for s in seeds]))


if __name__ == "__main__":
    main()
