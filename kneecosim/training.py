"""The training session that gives a new subject its initial policy (the paper: "initialized from a
training session with a different subject using a policy iteration based approach").

On the training subject the prosthesis's feature sensitivities are identified by central differences
(the local model ``x' = x + J u``); rounds of policy iteration from zero gains on that model give the
transferred policy, each round's policy measured by tuning trials on the subject, and the model's
optimum is the reference every report draws. See docs/learning.md.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import scipy.linalg

from kneecosim.checks import check_number
from kneecosim.cosim.executors import LocalExecutor, check_workers, map_jobs
from kneecosim.joint_prior import SensitivityMeasurement, joint_prior_record
from kneecosim.models.phases import PHASES
from kneecosim.prosthesis_system import DEFAULT_WALKER, walker_model
from kneecosim.subject_model import SubjectModel, default_cache_dir, read_cached, subject_model_key, write_cached
from kneecosim.tuner.impedance import DEFAULT_BOUNDS, ImpedanceBounds, ImpedanceTable, nominal_impedance
from kneecosim.tuner.joint_learner import PRIOR_KEY
from kneecosim.tuner.reference import cost_to_go, improvement_step, optimal_gains, relative_distance
from kneecosim.tuner.tuning import Policy, TuningConfig

Measure = Callable[[ImpedanceTable], np.ndarray]
"""``measure(table) -> (4, 2)`` array of the prosthesis features per phase: peak [deg], duration [% of cycle]."""

# Steps per column: a 10 % change of K and B and 1.5° of θe, large enough to rise above the gait's
# cycle-to-cycle noise and small enough to stay in the linear range.
REL_STEP = (0.10, 0.10)
THETA_STEP_DEG = 1.5

FMU_NAMES = ("walker.fmu", "actuator.fmu")
"""The FMUs a training walk or trial on the 5-segment walker needs (:func:`fmu_names` for any walker)."""


def fmu_names(walker: str = DEFAULT_WALKER) -> tuple[str, str]:
    """The FMUs a training walk or trial on ``walker`` needs: its walker FMU and the actuator."""
    return (walker_model(walker).fmu, "actuator.fmu")


def sensitivity_tables(base: ImpedanceTable,
                       bounds: ImpedanceBounds = DEFAULT_BOUNDS) -> tuple[list[ImpedanceTable], np.ndarray]:
    """The 24 impedance tables of the central differences about ``base`` (each value up, then down, phase by
    phase and value by value) and each value's half-span in action units (4, 3). A step that would leave
    ``bounds`` stops at the bound, and its half-span is what is left: a table at its bound (as the walker with
    feet's mirroring tables are) gets a one-sided difference, not one of half the slope (the controller would
    clip the step and the walks would measure a smaller change than the step says)."""
    tables, steps = [], np.zeros((4, 3))
    for q in range(4):
        for j in range(3):
            h = REL_STEP[j] * max(abs(base.values[q, j]), 1e-3) if j < 2 else np.radians(THETA_STEP_DEG)
            lo, hi = bounds.lower[q, j], bounds.upper[q, j]
            v = base.values[q, j]
            plus, minus = base.values.copy(), base.values.copy()
            plus[q, j], minus[q, j] = min(v + h, hi), max(v - h, lo)
            if v + h <= hi and v - h >= lo:  # inside: the step itself, so the numbers are the same as ever
                steps[q, j] = h if j < 2 else THETA_STEP_DEG
            else:
                half = (plus[q, j] - minus[q, j]) / 2
                if not half > 0:
                    raise ValueError(f"sensitivity about {PHASES[q]}.{('K', 'B', 'theta_e')[j]} = {v:g}: no room for "
                                     f"a difference within its bounds [{lo:g}, {hi:g}]")
                steps[q, j] = half if j < 2 else np.degrees(half)
            tables += [ImpedanceTable(plus), ImpedanceTable(minus)]
    return tables, steps


def walk_cycles(measure: WalkFeatures, tables: list[ImpedanceTable], workers: int = 1,
                executor: LocalExecutor | None = None) -> list[np.ndarray]:
    """Each table's walk as its cycles' features (n, 2, 4, 2): prosthesis and its intact partner
    (:meth:`WalkFeatures.cycle_pairs`), on ``workers`` local processes (those of ``executor`` if given; the same
    numbers for any number)."""
    if workers > 1:
        return map_jobs(_cycles_in_worker, [(measure, t) for t in tables], measure.fmu_dir, fmu_names(measure.walker),
                        workers, executor)
    return [measure.cycle_pairs(t) for t in tables]


def measure_sensitivity(measure: Measure, base: ImpedanceTable | None = None, workers: int = 1,
                        executor: LocalExecutor | None = None) -> SensitivityMeasurement:
    """The 24 walks of the central differences about ``base`` (default: the walker's nominal table) as a
    :class:`~kneecosim.joint_prior.SensitivityMeasurement` of what ``measure`` measures, with the pooled
    cycle-to-cycle SD when it gives its cycles (a :class:`WalkFeatures`). With ``workers`` > 1 the walks of a
    :class:`WalkFeatures` run on that many local processes (the same numbers), those of ``executor`` if given
    (:func:`~kneecosim.cosim.executors.map_jobs`)."""
    if base is None:  # a walk's nominal is its walker's (each walker's human has its own intact knee)
        base = walker_model(measure.walker).nominal if isinstance(measure, WalkFeatures) else nominal_impedance()
    tables, steps = sensitivity_tables(base)
    if isinstance(measure, WalkFeatures):
        walks = [measure.rows(pairs) for pairs in walk_cycles(measure, tables, workers, executor)]
    elif workers > 1:
        raise ValueError(f"workers = {workers} needs a WalkFeatures measure (walks in worker processes), "
                         f"got {measure!r}")
    else:  # a plain measure gives one mean per walk, no cycles: no noise estimate
        walks = [np.asarray(measure(t), dtype=float)[None] for t in tables]
    return SensitivityMeasurement.from_walks(walks, steps)


def measure_walks(fmu_dir: Path, nominal: ImpedanceTable, cycles: int = 6,
                  walker_parameters: dict[str, float] | None = None, walker: str = DEFAULT_WALKER, workers: int = 1,
                  executor: LocalExecutor | None = None) -> tuple[SensitivityMeasurement, SensitivityMeasurement]:
    """The training session's 24 walks of ``cycles`` cycles about ``nominal`` as two central-difference
    measurements: of the prosthesis features (policy iteration's model and the training subject's optimum) and of
    the errors, prosthesis minus intact (the joint learner's state: its prior, and a subject's own model,
    :mod:`kneecosim.subject_model`)."""
    tables, steps = sensitivity_tables(nominal)
    walks = walk_cycles(walk_features(fmu_dir, cycles, walker_parameters, walker=walker), tables, workers, executor)
    return (SensitivityMeasurement.from_walks([w[:, 0] for w in walks], steps),
            SensitivityMeasurement.from_walks([w[:, 0] - w[:, 1] for w in walks], steps))


def cached_subject_model(fmu_dir: Path, walker: str, walker_parameters: dict[str, float] | None,
                         nominal: ImpedanceTable, *, cycles: int = 6, cache_dir: Path | None = None,
                         workers: int = 1) -> tuple[SubjectModel, bool]:
    """The subject's own model about ``nominal`` (:mod:`kneecosim.subject_model`): from the cache (``cache_dir``,
    default :func:`~kneecosim.subject_model.default_cache_dir`) if it holds it, else measured by the training
    session's 24 walks of ``cycles`` cycles on ``workers`` processes (:func:`measure_walks`) and cached. Returns the
    model and whether it was measured now."""
    cache_dir = default_cache_dir(fmu_dir) if cache_dir is None else Path(cache_dir)
    key = subject_model_key(fmu_dir, walker, walker_parameters, nominal, cycles)
    found = read_cached(cache_dir, key)
    if found is not None:
        return found, False
    _, errors = measure_walks(Path(fmu_dir), nominal, cycles, walker_parameters, walker, workers)
    model = SubjectModel.from_measurement(errors, key)
    write_cached(cache_dir, model)
    return model, True


def estimate_full_sensitivity(measure: Measure, base: ImpedanceTable | None = None, workers: int = 1,
                              executor: LocalExecutor | None = None) -> np.ndarray:
    """The sensitivities of every phase's features to every phase's impedance, shape (4, 2, 4, 3): feature
    phase, feature, impedance phase, impedance value; per action unit (K in N·m/rad, B in N·m·s/rad, θe in
    degrees), by central differences of ``measure`` (24 measurements, :func:`measure_sensitivity`)."""
    return measure_sensitivity(measure, base, workers, executor).sensitivity()


def estimate_sensitivity(measure: Measure, base: ImpedanceTable | None = None, workers: int = 1,
                         executor: LocalExecutor | None = None) -> np.ndarray:
    """Per-phase sensitivities J of shape (4, 2, 3): each phase's features to its own impedance, the
    diagonal blocks of :func:`estimate_full_sensitivity` (what the per-phase local model uses)."""
    J = estimate_full_sensitivity(measure, base, workers, executor)
    return np.array([J[p, :, p, :] for p in range(4)])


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
    check_number("alpha", alpha, 0.0, 1.0, low_open=True, what="")
    check_number("damping", damping, 0.0)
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


@dataclass(frozen=True)
class WalkFeatures:
    """A :data:`Measure` from walks of the co-simulation: mean prosthesis features over ``cycles`` cycles after
    a warm-up of 3, duration in percent of each cycle; ``against_intact``: the errors instead, prosthesis
    minus its intact partner (the tuner's state). Plain data, so that worker processes can run it."""

    fmu_dir: Path
    cycles: int = 6
    walker_parameters: dict[str, float] | None = None
    against_intact: bool = False
    walker: str = DEFAULT_WALKER
    """The walker FMU walked (:func:`~kneecosim.prosthesis_system.walkers`)."""

    def __call__(self, table: ImpedanceTable) -> np.ndarray:
        return np.mean(self.rows(self.cycle_pairs(table)), axis=0)

    def rows(self, pairs: np.ndarray) -> np.ndarray:
        """What this measure measures of each cycle (n, 4, 2) from :meth:`cycle_pairs`: the prosthesis features,
        or with ``against_intact`` the errors, prosthesis minus intact."""
        return pairs[:, 0] - pairs[:, 1] if self.against_intact else pairs[:, 0]

    def cycle_pairs(self, table: ImpedanceTable) -> np.ndarray:
        """The features of each complete prosthesis cycle of the walk with ``table`` after the warm-up and of its
        intact partner: (n, 2, 4, 2), ``[:, 0]`` the prosthesis's, ``[:, 1]`` the intact leg's."""
        from kneecosim.trial import GaitCycles

        def features(c) -> np.ndarray:
            return np.column_stack([c.peak_deg, 100 * np.asarray(c.phase_duration_s) / c.duration_s])

        g = GaitCycles(self.fmu_dir, table, walker_parameters=self.walker_parameters, walker=self.walker)
        try:
            g.warm_up(3)
            rows = []
            for _ in range(self.cycles):
                pair = g.next_cycle()
                if pair is None:
                    continue
                rows.append([features(pair.prosthesis), features(pair.intact)])
        finally:
            g.close()
        if not rows:
            raise RuntimeError("no complete prosthesis cycle in the sensitivity walk")
        return np.array(rows)


def walk_features(fmu_dir: Path, cycles: int = 6, walker_parameters: dict[str, float] | None = None, *,
                  against_intact: bool = False, walker: str = DEFAULT_WALKER) -> WalkFeatures:
    """The :class:`WalkFeatures` measure of ``fmu_dir``'s FMUs on ``walker``."""
    return WalkFeatures(Path(fmu_dir), cycles, walker_parameters, against_intact, walker)


def _cycles_in_worker(fmu_dir: Path, arg: tuple[WalkFeatures, ImpedanceTable]) -> np.ndarray:
    measure, table = arg
    return dataclasses.replace(measure, fmu_dir=fmu_dir).cycle_pairs(table)


def _frozen_trial_in_worker(fmu_dir: Path, arg: tuple) -> object:
    from kneecosim.trial import run_trial

    seed, gains, config, walker_parameters, walker, nominal = arg
    return run_trial(fmu_dir, seed, policy=Policy(gains), config=config, walker_parameters=walker_parameters,
                     walker=walker, nominal=nominal)


def transitions(updates: pd.DataFrame, phase: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(x, u, cost, x_next)`` of one phase from a trial's update rows (consecutive k only; none from a trial
    that ended before its first update, whose frame has no columns)."""
    if updates.empty:
        return np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 2))
    d = updates[updates["phase"] == phase].sort_values("k")
    x = d[["error_peak_deg", "error_duration_pct"]].to_numpy()
    u = d[["dK", "dB", "dtheta_e"]].to_numpy()
    c = d["cost"].to_numpy()
    k = d["k"].to_numpy()
    ok = np.flatnonzero(np.diff(k) == 1)
    return x[ok], u[ok], c[ok], x[ok + 1]


@dataclass(frozen=True)
class TrainingRound:
    """One round of the training session: the round's policy measured by tuning trials on the training
    subject (frozen, as it would be transferred), before policy iteration improves it.

    ``mean_updates`` counts a trial that did not converge as ``max_updates``; ``bellman_fit`` is the mean
    over phases and trials of the R² with which the round's transitions satisfy the Bellman equation of
    the policy's Q-function on the identified model (NaN where a phase had too few transitions);
    ``distance`` the per-phase relative distance of the policy to the optimum of that model."""

    round: int
    converged: int
    trials: int
    mean_updates: float
    bellman_fit: float
    distance: tuple[float, float, float, float]

    def line(self) -> str:
        return (f"training round {self.round}: {self.converged}/{self.trials} converged, mean updates "
                f"{self.mean_updates:.1f}, Bellman fit {self.bellman_fit:.2f}, distance to the optimum "
                f"{np.round(self.distance, 3).tolist()}")


def model_bellman_fit(updates: pd.DataFrame, J: np.ndarray, G: np.ndarray, config: TuningConfig) -> float:
    """Mean over phases of the R² of the Bellman equation ``Q(x, u) − γ Q(x', G x') = U(x, u)`` on a
    trial's transitions, with ``Q`` the exact Q-function of the gains ``G`` (4, 3, 2) on the model
    ``x' = x + J u`` (NaN where no phase has 3 transitions with spread in their costs)."""
    fits = []
    Q, R = np.diag(config.Rx), np.diag(config.Ru)
    for i, ph in enumerate(PHASES):
        x, u, c, xn = transitions(updates, ph)
        if len(x) < 3:
            continue
        P = cost_to_go(J[i], G[i], Q, R, config.gamma)
        AB = np.hstack([np.eye(2), J[i]])
        H = scipy.linalg.block_diag(Q, R) + config.gamma * AB.T @ P @ AB
        z, zn = np.hstack([x, u]), np.hstack([xn, xn @ G[i].T])
        pred = np.einsum("ni,ij,nj->n", z, H, z) - config.gamma * np.einsum("ni,ij,nj->n", zn, H, zn)
        spread = float(np.sum((c - c.mean()) ** 2))
        if spread > 0:
            fits.append(1.0 - float(np.sum((c - pred) ** 2)) / spread)
    return float(np.mean(fits)) if fits else float("nan")


def train_policy(fmu_dir: Path, out: Path, walker_parameters: dict[str, float] | None = None,
                 cycles: int = 6, rounds: int = 4, trials: int = 4, seed: int = 10_000,
                 config: TuningConfig | None = None, progress=print, workers: int | None = None,
                 walker: str = DEFAULT_WALKER, subject: str | None = None,
                 nominal: ImpedanceTable | None = None) -> Policy:
    """The training session on the subject ``walker_parameters`` of ``walker`` (its FMU's parameters, SI); saves
    the policy to ``out`` with its learning curve and the optimum it approaches, and ``subject`` (the subject's name
    or file, as given; None: not named, e.g. the FMU's defaults) as ``training.subject``.

    1. Identify the sensitivities ``J`` (the per-phase blocks of the central differences, 24 walks): the local
       model ``x' = x + J u``. The same walks give the joint learner's prior, the full 8 × 12 sensitivity of the
       errors (prosthesis minus intact) with an SD per entry (:mod:`kneecosim.joint_prior`), written as
       ``reference.joint_prior``.
    2. ``rounds`` rounds of policy iteration from zero gains: the round's policy is measured by
       ``trials`` frozen tuning trials (seeds from ``seed``), then evaluated exactly on the model (the
       discounted Lyapunov equation) and improved (:func:`tuner.reference.improvement_step`). The last
       improvement is the result, not the best of noisy rounds; the rounds converge to the model's
       optimum (:func:`tuner.reference.optimal_gains`), the reference of every report. docs/learning.md.

    The rounds' policies depend on the model alone, not on the trials that measure them, so the 24 walks of
    step 1 and then every round's trials run at once on ``workers`` local processes (default: one per core);
    the numbers are the same for any ``workers``. The sensitivities are taken about ``nominal`` (default:
    ``walker``'s nominal table), and its trials are drawn about it, their trust region a fraction of it
    (:func:`kneecosim.trial.run_trial`).
    """
    fmu_dir = Path(fmu_dir)
    walker_nominal = walker_model(walker).nominal  # checks the walker's name before any walk
    given = nominal.checked_inside("training session's nominal table") if nominal is not None else None
    nominal = given if given is not None else walker_nominal
    # checked before the walks, which run in this process when there is one worker
    workers = check_workers(workers if workers is not None else (os.cpu_count() or 1))
    cfg = config or TuningConfig(max_updates=60)
    frozen = dataclasses.replace(cfg, learn=False)
    # One pool of workers for the walks and then the trials: spawning and importing them twice was about a
    # second of each core of a 2-core machine.
    with LocalExecutor(workers, keep_pool=True) as executor:
        prosthesis, errors = measure_walks(fmu_dir, nominal, cycles, walker_parameters, walker, workers, executor)
        # the same walks are the training subject's own model: cached, so a batch on it does not walk them again
        key = subject_model_key(fmu_dir, walker, walker_parameters, nominal, cycles)
        write_cached(default_cache_dir(fmu_dir), SubjectModel.from_measurement(errors, key))
        full = prosthesis.sensitivity()
        J = np.array([full[p, :, p, :] for p in range(4)])  # the per-phase model of policy iteration
        optimum = optimal_gains(J, cfg.Rx, cfg.Ru, cfg.gamma)
        policies = [Policy.zero()]
        for _ in range(rounds):
            policies.append(Policy(improvement_step(J, policies[-1].gains, cfg.Rx, cfg.Ru, cfg.gamma)))
        jobs = [(seed + r * trials + j, policies[r].gains, frozen, walker_parameters, walker, given)
                for r in range(rounds) for j in range(trials)]
        measured = map_jobs(_frozen_trial_in_worker, jobs, fmu_dir, fmu_names(walker), workers, executor)
    curve: list[TrainingRound] = []
    for r in range(rounds):
        policy = policies[r]
        results = measured[r * trials:(r + 1) * trials]
        updates = [res.summary["updates_to_converge"] if res.summary["status"] == "converged" else cfg.max_updates
                   for res in results]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a round without transitions has no fit
            fit = float(np.nanmean([model_bellman_fit(res.updates, J, policy.gains, cfg) for res in results]))
        rnd = TrainingRound(r, sum(res.summary["status"] == "converged" for res in results), trials,
                            float(np.mean(updates)), fit,
                            tuple(relative_distance(policy.gains, optimum).round(4).tolist()))
        curve.append(rnd)
        if progress is not None:
            progress(rnd.line())
    policy = policies[rounds]
    about = {"nominal": given.to_json()} if given is not None else {}  # the walker's own table is not repeated
    policy.save(out, training={"walker": walker, "subject": subject, **about,
                               "rounds": [dataclasses.asdict(c) for c in curve],
                               "final_distance": relative_distance(policy.gains, optimum).round(6).tolist()},
                reference={"sensitivity": J.tolist(), "Rx": list(cfg.Rx), "Ru": list(cfg.Ru), "gamma": cfg.gamma,
                           "gains": {ph: optimum[i].tolist() for i, ph in enumerate(PHASES)},
                           PRIOR_KEY: joint_prior_record(errors)})
    return policy
