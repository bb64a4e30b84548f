"""The online tuning loop of the paper (Section III): one impedance update per prosthesis gait cycle.

At each update ``k`` the tuner receives the features of the prosthesis's finished cycle and of the
intact knee's cycle half a gait cycle earlier, and per phase:

1. filters the intact features into a target (a moving average of ``target_window`` samples, moved past
   ``target_peak_threshold_deg``: 10 and 1.5° by default, :class:`tuner.features.TargetFilter`);
2. forms the state ``x_k = [ΔP_k, ΔD_k]`` (deg, % of the gait cycle) and the cost of the previous
   step ``U = x_kᵀ R_x x_k + u_kᵀ R_u u_k``;
3. records the transition ``(x_{k-1}, u_{k-1}, U_{k-1}, x_k)`` in that phase's policy iteration and,
   once enough samples exist, evaluates and improves its policy (:mod:`tuner.policy_iteration`);
4. acts ``u_k = gain · x_k`` (+ exploration noise) and applies ``I_{k+1} = I_k + u_k`` within the
   FSM's safe bounds.

Action units: ``u = [ΔK (N·m/rad), ΔB (N·m·s/rad), Δθe (deg)]``; the policy sees θe in degrees, as
clinicians and the paper do, which keeps the three actions of comparable size.

Bookkeeping: convergence when every phase's |ΔP| ≤ ``tol_peak_deg`` and |ΔD| ≤ ``tol_duration_pct``
for ``required`` of the last ``window`` updates; failure when an error leaves the safety bounds, the
walker falls, or ``max_updates`` pass. :class:`OnlineTuner` holds this state and knows nothing of the
co-simulation; :func:`kneecosim.trial.run_trial` feeds it from one.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from kneecosim.checks import check_int, check_number, check_numbers
from kneecosim.files import read_json, write_json_atomic
from kneecosim.models.phases import PHASES
from kneecosim.tuner.features import CycleFeatures, TargetFilter, feature_errors
from kneecosim.tuner.impedance import DEFAULT_BOUNDS, ImpedanceBounds, ImpedanceTable, nominal_impedance
from kneecosim.tuner.policy_iteration import PolicyIteration

N_STATE, N_ACTION = 2, 3


@dataclass(frozen=True)
class TuningConfig:
    """Settings of a tuning trial. Tolerances in deg and % of the gait cycle (the paper's simulation
    values by default; the human-experiment mode uses 2° and 3 % with 4 cycles per update)."""

    tol_peak_deg: float = 1.5
    tol_duration_pct: float = 2.0
    window: int = 10
    required: int = 8
    max_updates: int = 80
    cycles_per_update: int = 1
    failure_peak_deg: float = 30.0
    failure_duration_pct: float = 40.0
    gamma: float = 0.8
    Rx: tuple[float, float] = (1.0, 1.0)
    """Diagonal of R_x: weights of ΔP² [1/deg²] and ΔD² [1/%²]."""
    Ru: tuple[float, float, float] = (1e-2, 10.0, 1.0)
    """Diagonal of R_u: weights of ΔK², ΔB², Δθe² (units as the actions)."""
    exploration: tuple[float, float, float] = (0.05, 0.05, 1.0)
    """Standard deviation of the exploration added to the impedance while a phase is out of tolerance:
    fractions of the phase's nominal K and B, and degrees of θe (half the trust region by default). It
    perturbs the impedance around the policy's path (the increment carries this update's draw minus the
    last one), so the excitation is white while the table does not random-walk away."""
    forgetting: float = 0.97
    """Forgetting factor λ of each phase's least-squares statistics (weights λ^age; memory about
    1/(1 − λ) ≈ 33 updates): old transitions fade as the target and the human move."""
    min_samples: float = 20.0
    """Effective samples (Σ λ^age) a phase's evaluation needs before its policy may improve; the
    Q-function has 16 unknowns."""
    max_step: tuple[float, float, float] = (0.1, 0.1, 2.0)
    """Trust region of one update: |ΔK| and |ΔB| at most these fractions of the nominal K and B of the
    phase, |Δθe| at most this many degrees. A step the policy proposes beyond it is scaled down
    (direction kept), so one noisy feature never moves the knee far in a single gait cycle."""
    learn: bool = True
    """Whether the policies improve online (False: the initial policy is applied as it is, without
    exploration)."""
    scale_table: tuple[tuple[float, float, float], ...] | None = None
    """The nominal impedance table (4 × 3: K [N·m/rad], B [N·m·s/rad], θe [rad] per phase) whose |K| and |B|
    ``exploration`` and ``max_step`` are fractions of; None: :func:`~kneecosim.tuner.impedance.nominal_impedance`
    (the 5-segment walker's). A trial on another walker sets its walker's (:func:`kneecosim.trial.run_trial`)."""
    target_window: int = 10
    """Samples of the intact knee's features in the target's moving average
    (:class:`~kneecosim.tuner.features.TargetFilter`'s ``window``)."""
    target_peak_threshold_deg: float = 1.5
    """How far [deg] a feature angle's moving average must move from its target before the target jumps to it
    (:class:`~kneecosim.tuner.features.TargetFilter`'s ``peak_threshold_deg``; 0: the target is the average)."""
    settle_cycles: int = 0
    """Gait cycles walked after each new table before the update's ``cycles_per_update`` cycles are measured (0: the
    next cycle is measured). The errors answer a table change over 2–4 cycles, a duration's first cycle sometimes
    with the other sign (``docs/learning.md`` §8), so a learner identifying its model from each update's transition
    sees that transient unless the gait is let settle."""

    def __post_init__(self) -> None:
        for name in ("tol_peak_deg", "tol_duration_pct", "failure_peak_deg", "failure_duration_pct", "min_samples"):
            check_number(f"tuning config {name}", getattr(self, name), 0.0, low_open=True)
        for name in ("window", "required", "max_updates", "cycles_per_update", "target_window"):
            check_int(f"tuning config {name}", getattr(self, name), 1)
        check_int("tuning config settle_cycles", self.settle_cycles, 0, hint="gait cycles")
        if not isinstance(self.learn, bool):
            raise ValueError(f"tuning config learn = {self.learn!r} must be true or false")
        if not (1 <= self.required <= self.window):
            raise ValueError(f"tuning config required = {self.required} must be between 1 and window = {self.window}")
        if self.max_updates < self.window:
            raise ValueError(f"tuning config max_updates = {self.max_updates} must be at least window = {self.window}")
        check_number("tuning config target_peak_threshold_deg", self.target_peak_threshold_deg, 0.0)
        for name in ("gamma", "forgetting"):
            check_number(f"tuning config {name}", getattr(self, name), 0.0, 1.0, low_open=True, what="")
        if self.forgetting < 1 and self.min_samples > 1 / (1 - self.forgetting):
            raise ValueError(f"tuning config min_samples = {self.min_samples} exceeds the memory 1/(1 - forgetting) = "
                             f"{1 / (1 - self.forgetting):.3g} of forgetting = {self.forgetting}")
        for name, n in (("Rx", N_STATE), ("Ru", N_ACTION), ("exploration", N_ACTION), ("max_step", N_ACTION)):
            object.__setattr__(self, name, check_numbers(f"tuning config {name}", getattr(self, name), n, 0.0))
        if self.scale_table is not None:
            object.__setattr__(self, "scale_table", _scale_table(self.scale_table))
        if not all(x > 0 for x in self.Rx + self.Ru):
            raise ValueError("tuning config Rx and Ru must be positive definite (all diagonal entries > 0)")


def _scale_table(table: object) -> tuple[tuple[float, float, float], ...]:
    """``table`` as 4 rows of 3 floats whose K and B are non-zero, else a ValueError naming ``scale_table``."""
    try:
        a = np.array(table, dtype=float)
    except (TypeError, ValueError):
        a = np.array([])
    if a.shape != (4, N_ACTION) or not np.isfinite(a).all() or not (np.abs(a[:, :2]) > 0).all():
        raise ValueError(f"tuning config scale_table = {table!r} must be 4 rows (STF, STE, SWF, SWE) of K, B, "
                         "theta_e: finite numbers, K and B non-zero")
    return tuple(tuple(float(x) for x in row) for row in a)


POLICY_FORMAT = "kneecosim-policy"
POLICY_VERSION = 1
POLICY_STATE = ("dP_deg", "dD_pct")
"""The labels of a policy file's gain columns (its ``state``)."""
POLICY_ACTION = ("dK", "dB", "dtheta_e_deg")
"""The labels of a policy file's gain rows (its ``action``)."""


@dataclass(frozen=True)
class Policy:
    """One gain per phase, ``u = gain[p] @ x`` with shapes (4, 3, 2): rows ΔK [N·m/rad], ΔB [N·m·s/rad],
    Δθe [deg]; columns per deg of ΔP and per % of ΔD."""

    gains: np.ndarray

    def __post_init__(self) -> None:
        g = np.asarray(self.gains, dtype=float)
        if g.shape != (4, N_ACTION, N_STATE):
            raise ValueError(f"policy gains must have shape (4, 3, 2) (phases × actions × states), got {g.shape}")
        bad = np.argwhere(~np.isfinite(g))
        if len(bad):
            p, a, x = bad[0]
            raise ValueError(f"policy gain {PHASES[p]}[{a}][{x}] = {g[p, a, x]} is not a finite number")
        object.__setattr__(self, "gains", g)

    @classmethod
    def zero(cls) -> Policy:
        """The policy that does nothing: learning starts from scratch (``--policy zero``)."""
        return cls(np.zeros((4, N_ACTION, N_STATE)))

    def save(self, path: Path, **extra: object) -> None:
        """Write the policy file (JSON, atomically); ``extra`` keys (e.g. the training session's learning
        curve and its reference gains) are stored beside the gains and ignored by :meth:`load`."""
        data = {"format": POLICY_FORMAT, "version": POLICY_VERSION, "state": list(POLICY_STATE),
                "action": list(POLICY_ACTION),
                "gains": {ph: self.gains[i].tolist() for i, ph in enumerate(PHASES)}, **extra}
        write_json_atomic(path, data)

    @classmethod
    def load(cls, path: Path) -> Policy:
        """Read a policy file; a bad one gets a :class:`ValueError` naming the file, phase and entry."""
        data = read_json(path, "policy file")
        if not isinstance(data, dict) or data.get("format") != POLICY_FORMAT:
            raise ValueError(f"policy file {path} is not a kneecosim policy (format must be {POLICY_FORMAT!r})")
        version = data.get("version")
        if isinstance(version, bool) or version != POLICY_VERSION:
            raise ValueError(f"policy file {path}: version {version!r} is not one this kneecosim reads (it reads "
                             f"version {POLICY_VERSION})")
        for key, labels in (("state", POLICY_STATE), ("action", POLICY_ACTION)):
            # the order of the gains' rows and columns: a file labelled otherwise would be read transposed
            if key in data and data[key] != list(labels):
                raise ValueError(f"policy file {path}: {key} = {data[key]!r} must be {list(labels)} (the gains' "
                                 f"{'columns' if key == 'state' else 'rows'})")
        gains = data.get("gains")
        if not isinstance(gains, dict) or set(gains) != set(PHASES):
            found = sorted(gains) if isinstance(gains, dict) else type(gains).__name__
            raise ValueError(f"policy file {path}: gains need the phases {list(PHASES)}, got {found}")
        out = np.zeros((4, N_ACTION, N_STATE))
        for p, ph in enumerate(PHASES):
            g = gains[ph]
            if not (isinstance(g, list) and len(g) == N_ACTION and all(isinstance(r, list) and len(r) == N_STATE
                                                                       for r in g)):
                raise ValueError(f"policy file {path}: gains {ph} = {g!r} must be a 3 × 2 list of numbers "
                                 "(rows dK, dB, dtheta_e_deg; columns dP_deg, dD_pct)")
            for a in range(N_ACTION):
                for x in range(N_STATE):
                    v = g[a][x]
                    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                        raise ValueError(f"policy file {path}: gains {ph}[{a}][{x}] = {v!r} must be a finite number")
                    out[p, a, x] = v
        return cls(out)

    @staticmethod
    def extras(path: Path) -> dict:
        """The keys of a policy file besides the gains (:meth:`save`'s ``extra``), e.g. ``training``."""
        data = read_json(path, "policy file")
        skip = {"format", "version", "state", "action", "gains"}
        return {k: v for k, v in data.items() if k not in skip} if isinstance(data, dict) else {}


@dataclass(frozen=True)
class UpdateRecord:
    """One update of one phase: a row of the trial's Parquet file (``docs/architecture.md``, "Batch folders")."""

    k: int
    phase: str
    peak_prosthesis_deg: float
    peak_target_deg: float
    duration_prosthesis_s: float
    duration_target_s: float
    error_peak_deg: float
    error_duration_pct: float
    dK: float
    dB: float
    dtheta_e: float
    K: float
    B: float
    theta_e: float
    cost: float
    gain_K_dP: float = math.nan
    gain_K_dD: float = math.nan
    gain_B_dP: float = math.nan
    gain_B_dD: float = math.nan
    gain_theta_dP: float = math.nan
    gain_theta_dD: float = math.nan
    """The phase's policy gain that made this update's action (``u = gain @ x``; NaN for rules without
    one): ΔK, ΔB [N·m/rad, N·m·s/rad] and Δθe [deg] per deg of ΔP and per % of ΔD."""
    improved: bool = False
    """Whether the phase's policy improved at this update (before acting)."""
    bellman_fit: float = math.nan
    """R² of the phase's Bellman equation for the policy evaluated at this update (NaN: not evaluated)."""
    pi_samples: float = 0.0
    """Effective transitions (Σ λ^age) in the phase's least-squares statistics."""


GAIN_COLUMNS = ("gain_K_dP", "gain_K_dD", "gain_B_dP", "gain_B_dD", "gain_theta_dP", "gain_theta_dD")
""":class:`UpdateRecord`'s gain entries, row-major over the (3, 2) gain of a phase."""


@dataclass(frozen=True)
class PhaseLearning:
    """What a learning rule did for one phase at one update: the gain (3, 2) that made its action,
    whether it improved first, the Bellman fit of its evaluation (R², NaN when none) and its effective
    sample count."""

    gain: np.ndarray
    improved: bool = False
    bellman_fit: float = math.nan
    samples: float = 0.0


@dataclass
class TunerStatus:
    """Where the trial stands: ``running``, ``converged`` or ``failed`` (with the reason)."""

    state: str = "running"
    reason: str = ""
    updates_to_converge: int | None = None
    within: deque = field(default_factory=deque)


def _in_tolerance(dp: np.ndarray, dd: np.ndarray, cfg: TuningConfig) -> bool:
    # the arrays' methods: np.all's dispatch costs more than the test on 4 values
    return bool((np.abs(dp) <= cfg.tol_peak_deg).all() and (np.abs(dd) <= cfg.tol_duration_pct).all())


@dataclass(frozen=True)
class Transition:
    """The previous update of every phase as a decision rule sees it at update ``k``: the state it acted
    on (4, 2) [deg, %], the action actually applied after the trust region and bounds (4, 3)
    [N·m/rad, N·m·s/rad, deg], and its cost ``U`` per phase (4,)."""

    x: np.ndarray
    u: np.ndarray
    cost: np.ndarray


class DecisionRule(Protocol):
    """What decides the impedance changes of an update; :class:`OnlineTuner` does the rest (targets,
    errors, trust region, bounds, records, convergence and failure), so every tuner runs the same loop.

    ``decide`` gets the update index ``k``, the state ``x`` (4, 2) = per phase ``[ΔP (deg), ΔD (% of
    the cycle)]``, the impedance table in force, and the previous update (None at ``k = 0``); it
    returns the proposed action ``u`` (4, 3) = per phase ``[ΔK (N·m/rad), ΔB (N·m·s/rad), Δθe (deg)]``."""

    def decide(self, k: int, x: np.ndarray, impedance: ImpedanceTable, previous: Transition | None) -> np.ndarray:
        ...


RuleFactory = Callable[[TuningConfig, np.random.Generator], DecisionRule]
"""``factory(config, rng) -> DecisionRule``: how :func:`kneecosim.trial.run_trial` makes a trial's rule
(``rng`` is the trial's generator, shared with nothing else)."""


def nominal_scale(fractions: tuple[float, float, float],
                  table: tuple[tuple[float, float, float], ...] | None = None) -> np.ndarray:
    """Per phase and action (4, 3): ``fractions[0]`` × |nominal K|, ``fractions[1]`` × |nominal B| and
    ``fractions[2]`` degrees of θe (action units); the nominal is ``table``
    (:attr:`TuningConfig.scale_table`), None: :func:`~kneecosim.tuner.impedance.nominal_impedance`'s."""
    nominal = nominal_impedance().values if table is None else np.array(table, dtype=float)
    return np.column_stack([fractions[0] * np.abs(nominal[:, 0]), fractions[1] * np.abs(nominal[:, 1]),
                            np.full(4, fractions[2])])


def trust_region(u: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """Actions ``u`` (..., 3) scaled down, direction kept, until every component is within ``±limit``
    (same shape or broadcastable; action units): the tuner's per-update trust region."""
    u = np.asarray(u, dtype=float)
    ratio = np.max(np.abs(u) / np.maximum(limit, 1e-12), axis=-1)
    return u / np.maximum(ratio, 1.0)[..., None]


class OnlineTuner:
    """The bookkeeping of a tuning trial around a :class:`DecisionRule` (the paper's is
    :class:`kneecosim.tuner.rules.PolicyIterationRule`; every tuner's: :mod:`kneecosim.tuner.tuners`), fed one
    cycle pair per update. ``initial`` is clipped to ``bounds``; ``rng`` is the trial's generator (the rule's
    own, if it draws, should be the same one)."""

    def __init__(
        self,
        initial: ImpedanceTable,
        rule: DecisionRule,
        config: TuningConfig | None = None,
        *,
        bounds: ImpedanceBounds = DEFAULT_BOUNDS,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.config = cfg = config or TuningConfig()
        self.bounds = bounds
        self.impedance = initial.clipped(bounds)
        self.rng = rng or np.random.default_rng(0)
        if not callable(getattr(rule, "decide", None)):
            raise ValueError(f"OnlineTuner needs a decision rule (an object with decide(k, x, impedance, previous)), "
                             f"got {rule!r}")
        self.rule: DecisionRule = rule
        self.targets = TargetFilter(window=cfg.target_window, peak_threshold_deg=cfg.target_peak_threshold_deg)
        self._step_limit = nominal_scale(cfg.max_step, cfg.scale_table)
        self.Rx, self.Ru = np.diag(cfg.Rx), np.diag(cfg.Ru)
        self.k = 0
        self.status = TunerStatus(within=deque(maxlen=cfg.window))
        self.records: list[UpdateRecord] = []
        self._prev: Transition | None = None
        self._observed: tuple | None = None

    @property
    def previous(self) -> Transition | None:
        """The last update as applied (state, action after trust region and bounds, cost per phase)."""
        return self._prev

    @property
    def policies(self) -> list[PolicyIteration]:
        """The per-phase policy iterations (rules that have them: policy iteration)."""
        policies = getattr(self.rule, "policies", None)
        if policies is None:
            raise AttributeError(f"the tuner's rule {type(self.rule).__name__} has no policy iterations")
        return policies

    @property
    def policy(self) -> Policy:
        return Policy(np.array([p.gain for p in self.policies]))

    def update(self, prosthesis: CycleFeatures, intact: CycleFeatures) -> ImpedanceTable:
        """One update from a finished prosthesis cycle and its intact partner; returns the table to apply:
        :meth:`observe`, the rule's decision, :meth:`act`."""
        x = self.observe(prosthesis, intact)
        return self.act(self.rule.decide(self.k, x, self.impedance, self._prev))

    def observe(self, prosthesis: CycleFeatures, intact: CycleFeatures) -> np.ndarray:
        """The state of update ``k``, ``x`` (4, 2) = per phase ``[ΔP (deg), ΔD (%)]``, from a finished
        prosthesis cycle and its intact partner (the target filter moves); :meth:`act` must follow."""
        if self.status.state != "running":
            raise RuntimeError(f"the trial has ended ({self.status.state}: {self.status.reason})")
        if self._observed is not None:
            raise RuntimeError(f"update {self.k} was observed and not acted on (OnlineTuner.act)")
        tp, td = self.targets.update(intact.peak_deg, intact.phase_duration_s)
        dp, dd = feature_errors(prosthesis, (tp, td))
        x = np.empty((4, 2))  # the columns ΔP, ΔD (as np.column_stack([dp, dd]), without its Python-level work)
        x[:, 0], x[:, 1] = dp, dd
        self._observed = (prosthesis, tp, td, dp, dd, x)
        return x.copy()

    def act(self, proposal: np.ndarray) -> ImpedanceTable:
        """Apply ``proposal`` (4, 3) = per phase ``[ΔK (N·m/rad), ΔB (N·m·s/rad), Δθe (deg)]`` to the observed
        update: the trust region, the bounds, the update's records and the convergence test; returns the
        table to apply."""
        if self._observed is None:
            raise RuntimeError(f"update {self.k} has not been observed (OnlineTuner.observe)")
        prosthesis, tp, td, dp, dd, x = self._observed
        proposal = np.asarray(proposal, dtype=float)
        if proposal.shape != (4, N_ACTION) or not np.isfinite(proposal).all():
            raise ValueError(f"decision rule {type(self.rule).__name__} returned an action of shape "
                             f"{proposal.shape} (finite: {bool(np.all(np.isfinite(proposal)))}); "
                             "it must be a finite (4, 3) array [dK, dB, dtheta_e_deg] per phase")
        self._observed = None
        u = self._trust_region(proposal)
        step = u.copy()
        step[:, 2] = np.radians(u[:, 2])
        proposed = ImpedanceTable(self.impedance.values + step)
        applied = proposed.clipped(self.bounds)
        u_applied = applied.values - self.impedance.values
        u_applied[:, 2] = np.degrees(u_applied[:, 2])
        costs = np.array([self._cost(x[i], u_applied[i]) for i in range(4)])
        self._prev = Transition(x, u_applied, costs)
        learning: list[PhaseLearning] = list(getattr(self.rule, "learning", None) or ())
        # the records' numbers as Python floats, each array converted once (the same doubles as float() of each entry)
        tp_, td_, dp_, dd_, cost_ = tp.tolist(), td.tolist(), dp.tolist(), dd.tolist(), costs.tolist()
        du, now = u_applied.tolist(), self.impedance.values.tolist()
        theta_e_deg = np.degrees(self.impedance.values[:, 2]).tolist()
        for i, ph in enumerate(PHASES):
            lr = learning[i] if len(learning) == 4 else None
            extra = {} if lr is None else dict(
                zip(GAIN_COLUMNS, np.asarray(lr.gain, dtype=float).ravel().tolist(), strict=True),
                improved=bool(lr.improved), bellman_fit=float(lr.bellman_fit), pi_samples=float(lr.samples))
            self.records.append(UpdateRecord(
                k=self.k, phase=ph, peak_prosthesis_deg=prosthesis.peak_deg[i], peak_target_deg=tp_[i],
                duration_prosthesis_s=prosthesis.phase_duration_s[i], duration_target_s=td_[i],
                error_peak_deg=dp_[i], error_duration_pct=dd_[i], dK=du[i][0], dB=du[i][1], dtheta_e=du[i][2],
                K=now[i][0], B=now[i][1], theta_e=theta_e_deg[i], cost=cost_[i], **extra,
            ))
        self._bookkeeping(dp, dd)
        self.impedance = applied
        self.k += 1
        return applied

    def _trust_region(self, u: np.ndarray) -> np.ndarray:
        """Scale each phase's action down into the per-update trust region (``TuningConfig.max_step``)."""
        return trust_region(u, self._step_limit)

    def fail(self, reason: str) -> None:
        """End the trial as failed (the walker fell, the co-simulation errored, ...)."""
        if self.status.state == "running":
            self.status.state, self.status.reason = "failed", reason

    def _cost(self, x: np.ndarray, u: np.ndarray) -> float:
        return float(x @ self.Rx @ x + u @ self.Ru @ u)

    def _bookkeeping(self, dp: np.ndarray, dd: np.ndarray) -> None:
        cfg, st = self.config, self.status
        st.within.append(_in_tolerance(dp, dd, cfg))
        if len(st.within) == cfg.window and sum(st.within) >= cfg.required:
            st.state, st.updates_to_converge = "converged", self.k + 1
            st.reason = f"{sum(st.within)} of the last {cfg.window} updates within tolerance"
        elif (np.abs(dp) > cfg.failure_peak_deg).any() or (np.abs(dd) > cfg.failure_duration_pct).any():
            worst = int(np.argmax(np.maximum(np.abs(dp) / cfg.failure_peak_deg, np.abs(dd) / cfg.failure_duration_pct)))
            st.state = "failed"
            st.reason = (f"{PHASES[worst]} error out of the safety bounds: ΔP = {dp[worst]:.2f}°, "
                         f"ΔD = {dd[worst]:.2f} %")
        elif self.k + 1 >= cfg.max_updates:
            st.state, st.reason = "failed", f"not converged after {cfg.max_updates} updates"
