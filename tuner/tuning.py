"""The online tuning loop of the paper (Section III): one impedance update per prosthesis gait cycle.

At each update ``k`` the tuner receives the features of the prosthesis's finished cycle and of the
intact knee's cycle half a gait cycle earlier, and per phase:

1. filters the intact features into a target (10-sample moving average, 1.5° threshold:
   :class:`tuner.features.TargetFilter`);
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
    Ru: tuple[float, float, float] = (1e-4, 1.0, 0.1)
    """Diagonal of R_u: weights of ΔK², ΔB², Δθe² (units as the actions)."""
    exploration: tuple[float, float, float] = (0.01, 0.01, 0.1)
    """Standard deviation of the exploration noise added to each action: fractions of the phase's nominal
    K and B, and degrees of θe (the excitation that lets policy evaluation see the action's effect)."""
    blend: float = 0.1
    """Fraction of the way from the followed gain to the improved one taken per update: the evaluation
    of a 15-to-30-sample window is noisy, so the policy moves toward its improvement gradually."""
    min_fit: float = 0.7
    """Least share of the window's cost variance the evaluated Q-function must explain (Bellman R²)
    before its improvement is trusted; a poorer fit is noise, and the policy stays."""
    max_gain_growth: float = 3.0
    """An improved gain larger than this many times the initial policy's (in norm) is rejected as an
    artefact of a poorly excited window."""
    max_step: tuple[float, float, float] = (0.1, 0.1, 2.0)
    """Trust region of one update: |ΔK| and |ΔB| at most these fractions of the nominal K and B of the
    phase, |Δθe| at most this many degrees. A step the policy proposes beyond it is scaled down
    (direction kept), so one noisy feature never moves the knee far in a single gait cycle."""
    pi_window: int = 30
    learn: bool = True
    """Whether the policies improve online (False: the initial policy is applied as it is)."""

    def __post_init__(self) -> None:
        for name in ("tol_peak_deg", "tol_duration_pct", "failure_peak_deg", "failure_duration_pct"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"tuning config {name} = {v!r} must be a positive number")
        if not (1 <= self.required <= self.window):
            raise ValueError(f"tuning config required = {self.required} must be between 1 and window = {self.window}")
        if self.max_updates < self.window:
            raise ValueError(f"tuning config max_updates = {self.max_updates} must be at least window = {self.window}")
        if self.cycles_per_update < 1:
            raise ValueError(f"tuning config cycles_per_update = {self.cycles_per_update} must be at least 1")
        if not (0 < self.gamma <= 1):
            raise ValueError(f"tuning config gamma = {self.gamma} must be in (0, 1]")
        for name, n in (("Rx", N_STATE), ("Ru", N_ACTION), ("exploration", N_ACTION), ("max_step", N_ACTION)):
            v = getattr(self, name)
            if len(v) != n or not all(math.isfinite(x) and x >= 0 for x in v):
                raise ValueError(f"tuning config {name} = {v!r} must be {n} finite numbers >= 0")
        if not all(x > 0 for x in self.Rx + self.Ru):
            raise ValueError("tuning config Rx and Ru must be positive definite (all diagonal entries > 0)")


@dataclass(frozen=True)
class Policy:
    """One gain per phase, ``u = gain[p] @ x`` with shapes (4, 3, 2)."""

    gains: np.ndarray

    def __post_init__(self) -> None:
        g = np.asarray(self.gains, dtype=float)
        if g.shape != (4, N_ACTION, N_STATE) or not np.all(np.isfinite(g)):
            raise ValueError(f"policy gains must be a finite (4, 3, 2) array, got shape {g.shape}")
        object.__setattr__(self, "gains", g)

    def save(self, path: Path) -> None:
        data = {"format": "kneecosim-policy", "version": 1, "state": ["dP_deg", "dD_pct"],
                "action": ["dK", "dB", "dtheta_e_deg"],
                "gains": {ph: self.gains[i].tolist() for i, ph in enumerate(PHASES)}}
        write_json_atomic(path, data)

    @classmethod
    def load(cls, path: Path) -> Policy:
        """Read a policy file; a bad one gets a :class:`ValueError` naming the file, phase and entry."""
        data = read_json(path, "policy file")
        if not isinstance(data, dict) or data.get("format") != "kneecosim-policy":
            raise ValueError(f"policy file {path} is not a kneecosim policy (format must be 'kneecosim-policy')")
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


@dataclass
class TunerStatus:
    """Where the trial stands: ``running``, ``converged`` or ``failed`` (with the reason)."""

    state: str = "running"
    reason: str = ""
    updates_to_converge: int | None = None
    within: deque = field(default_factory=deque)


def _in_tolerance(dp: np.ndarray, dd: np.ndarray, cfg: TuningConfig) -> bool:
    return bool(np.all(np.abs(dp) <= cfg.tol_peak_deg) and np.all(np.abs(dd) <= cfg.tol_duration_pct))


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


def nominal_scale(fractions: tuple[float, float, float]) -> np.ndarray:
    """Per phase and action (4, 3): ``fractions[0]`` × |nominal K|, ``fractions[1]`` × |nominal B| and
    ``fractions[2]`` degrees of θe (action units)."""
    nominal = nominal_impedance().values
    return np.column_stack([fractions[0] * np.abs(nominal[:, 0]), fractions[1] * np.abs(nominal[:, 1]),
                            np.full(4, fractions[2])])


def trust_region(u: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """Actions ``u`` (..., 3) scaled down, direction kept, until every component is within ``±limit``
    (same shape or broadcastable; action units): the tuner's per-update trust region."""
    u = np.asarray(u, dtype=float)
    ratio = np.max(np.abs(u) / np.maximum(limit, 1e-12), axis=-1)
    return u / np.maximum(ratio, 1.0)[..., None]


class PolicyIterationRule:
    """The paper's rule: per phase online approximate policy iteration (:mod:`tuner.policy_iteration`)
    from the transferred ``policy``, its evaluation and improvement gated and blended as
    :class:`TuningConfig` says, and exploration noise only while a phase is out of tolerance."""

    def __init__(self, policy: Policy, config: TuningConfig, rng: np.random.Generator) -> None:
        self.config = cfg = config
        self.rng = rng
        self._gain0_norm = np.array([max(float(np.linalg.norm(g)), 1e-9) for g in policy.gains])
        self._noise_scale = nominal_scale(cfg.exploration)
        self.policies = [
            PolicyIteration(N_STATE, N_ACTION, gamma=cfg.gamma, window=cfg.pi_window, gain0=policy.gains[i])
            for i in range(4)
        ]

    @property
    def policy(self) -> Policy:
        return Policy(np.array([p.gain for p in self.policies]))

    def decide(self, k: int, x: np.ndarray, impedance: ImpedanceTable, previous: Transition | None) -> np.ndarray:
        cfg = self.config
        actions = []
        for i, pi in enumerate(self.policies):
            if previous is not None:
                pi.record(previous.x[i], previous.u[i], float(previous.cost[i]), x[i])
                # Evaluate only on a full window: fewer samples than twice the unknowns fit noise.
                if cfg.learn and pi.n_samples >= cfg.pi_window:
                    self._improve(i, pi)
            # Explore only while the phase is out of tolerance: noise inside it would only push the
            # errors out again and delay convergence, and there is nothing left to learn there.
            outside = max(abs(x[i, 0]) / cfg.tol_peak_deg, abs(x[i, 1]) / cfg.tol_duration_pct) - 1.0
            noise = self._noise_scale[i] * float(np.clip(outside, 0.0, 1.0)) if cfg.learn else 0.0
            actions.append(pi.act(x[i], noise_scale=noise, rng=self.rng if cfg.learn else None))
        return np.array(actions)

    def _improve(self, i: int, pi: PolicyIteration) -> None:
        """Policy evaluation and improvement for phase ``i``, blended and sanity-checked."""
        old = pi.gain
        try:
            new = pi.update()
        except (ValueError, np.linalg.LinAlgError):
            pi.set_gain(old)  # a degenerate window keeps the previous policy
            return
        fit = pi.bellman_r2(pi.H, old) if pi.H is not None else float("nan")
        if not (fit >= self.config.min_fit):
            pi.set_gain(old)
            return
        if not np.all(np.isfinite(new)) or np.linalg.norm(new) > self.config.max_gain_growth * self._gain0_norm[i]:
            pi.set_gain(old)
            return
        pi.set_gain(old + self.config.blend * (new - old))


class OnlineTuner:
    """The bookkeeping of a tuning trial around a :class:`DecisionRule` (default: the paper's policy
    iteration from ``policy``), fed one cycle pair per update."""

    def __init__(
        self,
        initial: ImpedanceTable,
        policy: Policy | None = None,
        config: TuningConfig | None = None,
        *,
        rule: DecisionRule | None = None,
        bounds: ImpedanceBounds = DEFAULT_BOUNDS,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.config = cfg = config or TuningConfig()
        self.bounds = bounds
        self.impedance = initial.clipped(bounds)
        self.rng = rng or np.random.default_rng(0)
        if (policy is None) == (rule is None):
            raise ValueError(f"OnlineTuner needs exactly one of policy (for policy iteration) and rule, "
                             f"got policy = {policy!r} and rule = {rule!r}")
        self.rule: DecisionRule = rule if rule is not None else PolicyIterationRule(policy, cfg, self.rng)
        self.targets = TargetFilter(window=10, peak_threshold_deg=1.5)
        self._step_limit = nominal_scale(cfg.max_step)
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
        """The per-phase policy iterations (policy-iteration rule only)."""
        if not isinstance(self.rule, PolicyIterationRule):
            raise AttributeError(f"the tuner's rule {type(self.rule).__name__} has no policy iterations")
        return self.rule.policies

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
        x = np.column_stack([dp, dd])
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
        if proposal.shape != (4, N_ACTION) or not np.all(np.isfinite(proposal)):
            raise ValueError(f"decision rule {type(self.rule).__name__} returned an action of shape "
                             f"{proposal.shape} (finite: {bool(np.all(np.isfinite(proposal)))}); "
                             "it must be a finite (4, 3) array [dK, dB, dtheta_e_deg] per phase")
        self._observed = None
        u = self._trust_region(proposal)
        step = np.column_stack([u[:, 0], u[:, 1], np.radians(u[:, 2])])
        proposed = ImpedanceTable(self.impedance.values + step)
        applied = proposed.clipped(self.bounds)
        u_applied = applied.values - self.impedance.values
        u_applied[:, 2] = np.degrees(u_applied[:, 2])
        costs = np.array([self._cost(x[i], u_applied[i]) for i in range(4)])
        self._prev = Transition(x, u_applied, costs)
        for i, ph in enumerate(PHASES):
            self.records.append(UpdateRecord(
                k=self.k, phase=ph, peak_prosthesis_deg=prosthesis.peak_deg[i], peak_target_deg=float(tp[i]),
                duration_prosthesis_s=prosthesis.phase_duration_s[i], duration_target_s=float(td[i]),
                error_peak_deg=float(dp[i]), error_duration_pct=float(dd[i]),
                dK=float(u_applied[i, 0]), dB=float(u_applied[i, 1]), dtheta_e=float(u_applied[i, 2]),
                K=float(self.impedance.values[i, 0]), B=float(self.impedance.values[i, 1]),
                theta_e=float(np.degrees(self.impedance.values[i, 2])),
                cost=float(costs[i]),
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
        elif np.any(np.abs(dp) > cfg.failure_peak_deg) or np.any(np.abs(dd) > cfg.failure_duration_pct):
            worst = int(np.argmax(np.maximum(np.abs(dp) / cfg.failure_peak_deg, np.abs(dd) / cfg.failure_duration_pct)))
            st.state = "failed"
            st.reason = (f"{PHASES[worst]} error out of the safety bounds: ΔP = {dp[worst]:.2f}°, "
                         f"ΔD = {dd[worst]:.2f} %")
        elif self.k + 1 >= cfg.max_updates:
            st.state, st.reason = "failed", f"not converged after {cfg.max_updates} updates"
