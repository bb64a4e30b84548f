"""Direct heuristic dynamic programming (dHDP), the benchmark's main competitor of the paper's policy
iteration: per phase an actor and a critic network updated online at every update (Si & Wang 2001).

The updates, the one deliberate difference from Si & Wang, the reinforcement signal and the references:
``docs/tuners.md``, "dHDP".
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kneecosim.checks import check_int, check_number
from kneecosim.files import read_json, write_json_atomic
from kneecosim.models.phases import PHASES
from kneecosim.tuner.impedance import ImpedanceTable
from kneecosim.tuner.tuning import N_ACTION, N_STATE, Policy, Transition, TuningConfig, nominal_scale, trust_region

Params = dict[str, np.ndarray]
"""One network's weights: ``W1`` (hidden × inputs), ``b1`` (hidden), ``W2`` (outputs × hidden), ``b2``."""

SMOOTH_AT_FAILURE = 0.95
"""The graded penalty ``tanh²(w |e|)`` reaches this value at the failure bound (the authors' code)."""


@dataclass(frozen=True)
class DHDPConfig:
    """Settings of the dHDP tuner (dimensionless unless stated)."""

    hidden: int = 6
    """Hidden neurons of the actor and of the critic."""
    alpha: float = 0.95
    """Discount ``α`` of the critic."""
    lr_critic: float = 0.05
    lr_actor: float = 0.05
    critic_iterations: int = 5
    """Gradient steps of the critic per update (Si & Wang iterate each network within a time step)."""
    actor_iterations: int = 5
    """Gradient steps of the actor per update; 0 freezes the actor (only the critic learns)."""
    init_scale: float = 0.3
    """Initial weights uniform in ±``init_scale`` (drawn from the trial's generator)."""
    actor_output_scale: float = 0.01
    """Initial weights of the actor's output layer uniform in ±this: the untrained actor barely moves
    the impedance (random output weights of ``init_scale`` would take random steps of up to half the
    trust region at every update while the critic has learnt nothing)."""
    state_scale: tuple[float, float] = (10.0, 10.0)
    """Divisors of ΔP [deg] and ΔD [%] before the networks."""
    peak_weight: float = 0.8
    """Weight of the peak feature in the reinforcement (duration: 1 − this), as in the authors' code."""

    def __post_init__(self) -> None:
        for name, least in (("hidden", 1), ("critic_iterations", 1), ("actor_iterations", 0)):
            check_int(f"dHDP config {name}", getattr(self, name), least)
        check_number("dHDP config alpha", self.alpha, 0.0, 1.0, low_open=True)
        for name in ("lr_critic", "lr_actor", "init_scale", "actor_output_scale"):
            check_number(f"dHDP config {name}", getattr(self, name), 0.0, low_open=True)
        if len(self.state_scale) != 2 or not all(math.isfinite(s) and s > 0 for s in self.state_scale):
            raise ValueError(f"dHDP config state_scale = {self.state_scale!r} must be two positive numbers")
        object.__setattr__(self, "state_scale", tuple(float(s) for s in self.state_scale))
        check_number("dHDP config peak_weight", self.peak_weight, 0.0, 1.0)


# ------------------------------------------------------------------------------------- the maths

def init_params(n_in: int, n_hidden: int, n_out: int, scale: float, rng: np.random.Generator) -> Params:
    """A network's weights, uniform in ±``scale``."""
    return {"W1": rng.uniform(-scale, scale, (n_hidden, n_in)), "b1": rng.uniform(-scale, scale, n_hidden),
            "W2": rng.uniform(-scale, scale, (n_out, n_hidden)), "b2": rng.uniform(-scale, scale, n_out)}


def forward(params: Params, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The network's output ``y = W2 tanh(W1 z + b1) + b2`` and its hidden layer; ``z`` is one input
    (n_in,) or a batch (N, n_in), and so are the results."""
    h = np.tanh(z @ params["W1"].T + params["b1"])
    return h @ params["W2"].T + params["b2"], h


def backward(params: Params, z: np.ndarray, h: np.ndarray, g_y: np.ndarray) -> tuple[Params, np.ndarray]:
    """Gradients of a scalar ``E`` with respect to the weights and to the input ``z``, given
    ``g_y = ∂E/∂y`` at the point where :func:`forward` gave the hidden layer ``h``. For a batch
    (leading dimension N) ``E`` is the sum over the batch: weight gradients summed, input gradients per row."""
    g_pre = (g_y @ params["W2"]) * (1.0 - h ** 2)
    if np.ndim(z) == 1:
        grads = {"W1": np.outer(g_pre, z), "b1": g_pre, "W2": np.outer(g_y, h), "b2": np.array(g_y, dtype=float)}
    else:
        grads = {"W1": g_pre.T @ z, "b1": g_pre.sum(axis=0), "W2": g_y.T @ h, "b2": g_y.sum(axis=0)}
    return grads, g_pre @ params["W1"]


def descend(params: Params, grads: Params, lr: float) -> Params:
    """One gradient-descent step."""
    return {k: params[k] - lr * grads[k] for k in params}


def actor_action(actor: Params, s: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The action ``u = m ⊙ tanh(y)`` of the normalised state ``s``, with ``y`` and the hidden layer."""
    y, h = forward(actor, s)
    return m * np.tanh(y), y, h


def critic_value(critic: Params, s: np.ndarray, u: np.ndarray, m: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """``J(s, u)`` (the critic sees the action as ``u / m``), its input and hidden layer."""
    z = np.concatenate([s, u / m])
    y, h = forward(critic, z)
    return float(y[0]), z, h


def critic_step(critic: Params, prev: tuple[np.ndarray, np.ndarray], now: tuple[np.ndarray, np.ndarray],
                r: float, alpha: float, lr: float, m: np.ndarray, terminal: bool = False) -> tuple[Params, float]:
    """One critic step on the transition ``prev = (s(t−1), u(t−1)) → now = (s(t), u(t))`` with
    reinforcement ``r(t)``: descends ``½ e_c²``, ``e_c = α J(t) − [J(t−1) − r(t)]``, through ``J(t−1)``
    (see the module docstring; ``terminal``: ``J(t)`` is 0). Returns the new weights and ``e_c``."""
    j_now = 0.0 if terminal else critic_value(critic, *now, m)[0]
    j_prev, z, h = critic_value(critic, *prev, m)
    e_c = alpha * j_now - (j_prev - r)
    grads, _ = backward(critic, z, h, np.array([-e_c]))  # ∂E_c/∂J(t−1) = −e_c
    return descend(critic, grads, lr), e_c


def actor_gradient(actor: Params, critic: Params, s: np.ndarray, m: np.ndarray,
                   u_c: float = 0.0) -> tuple[Params, float]:
    """Gradient of ``E_a = ½ (J(s, actor(s)) − U_c)²`` with respect to the actor's weights, and ``e_a``."""
    u, y, h_a = actor_action(actor, s, m)
    j, z, h_c = critic_value(critic, s, u, m)
    e_a = j - u_c
    _, g_z = backward(critic, z, h_c, np.array([e_a]))
    g_u = g_z[len(s):] / m
    g_y = g_u * m * (1.0 - np.tanh(y) ** 2)
    grads, _ = backward(actor, s, h_a, g_y)
    return grads, e_a


def reinforcement(x: np.ndarray, tolerance: tuple[float, float], failure: tuple[float, float],
                  peak_weight: float = 0.8) -> float:
    """The reinforcement ``r ∈ [−1, 0]`` of one phase's state ``x = [ΔP (deg), ΔD (%)]`` (module
    docstring): 0 within the tolerance, −1 beyond a failure bound, graded ``−Σ w_f tanh²(w |e_f|)`` between."""
    a = np.abs(np.asarray(x, dtype=float))
    tol, fail = np.asarray(tolerance, dtype=float), np.asarray(failure, dtype=float)
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        raise ValueError(f"reinforcement state x = {x!r} must be two finite numbers [dP_deg, dD_pct]")
    if np.any(a > fail):
        return -1.0
    c = np.tanh(a * math.atanh(math.sqrt(SMOOTH_AT_FAILURE)) / fail) ** 2
    c[a <= tol] = 0.0
    return -float(peak_weight * c[0] + (1.0 - peak_weight) * c[1])


# ------------------------------------------------------------------------------------- the state

class DHDPAgent:
    """One phase's actor and critic, updated online: :meth:`step` takes the new normalised state and its
    reinforcement and returns the next action (dimensions generic: ``m`` sets the action size)."""

    def __init__(self, n_state: int, m: np.ndarray, config: DHDPConfig, rng: np.random.Generator,
                 weights: tuple[Params, Params] | None = None) -> None:
        """``weights``: the initial ``(actor, critic)`` (copied; e.g. pretrained networks), else random
        from ``rng`` (see :class:`DHDPConfig`)."""
        self.config = config
        self.m = np.asarray(m, dtype=float)
        n_action = self.m.size
        if weights is not None:
            self.actor = {k: np.array(v, dtype=float) for k, v in weights[0].items()}
            self.critic = {k: np.array(v, dtype=float) for k, v in weights[1].items()}
        else:
            self.actor = init_params(n_state, config.hidden, n_action, config.init_scale, rng)
            self.actor["W2"] *= config.actor_output_scale / config.init_scale
            self.actor["b2"] *= config.actor_output_scale / config.init_scale
            self.critic = init_params(n_state + n_action, config.hidden, 1, config.init_scale, rng)
        self._prev: tuple[np.ndarray, np.ndarray] | None = None

    def act(self, s: np.ndarray) -> np.ndarray:
        return actor_action(self.actor, np.asarray(s, dtype=float), self.m)[0]

    def value(self, s: np.ndarray, u: np.ndarray) -> float:
        return critic_value(self.critic, np.asarray(s, dtype=float), np.asarray(u, dtype=float), self.m)[0]

    def step(self, s: np.ndarray, r: float, terminal: bool = False) -> np.ndarray:
        """Learn from the transition into ``s`` (reinforcement ``r``), then act from ``s``."""
        cfg = self.config
        s = np.asarray(s, dtype=float)
        if self._prev is not None:
            u = self.act(s)
            for _ in range(cfg.critic_iterations):
                self.critic, _ = critic_step(self.critic, self._prev, (s, u), r, cfg.alpha, cfg.lr_critic, self.m,
                                             terminal)
            if not terminal:
                for _ in range(cfg.actor_iterations):
                    grads, _ = actor_gradient(self.actor, self.critic, s, self.m)
                    self.actor = descend(self.actor, grads, cfg.lr_actor)
        u = self.act(s)
        self._prev = None if terminal else (s, u)
        return u


class DHDPRule:
    """The dHDP tuner as a :class:`kneecosim.tuner.tuning.DecisionRule`: one :class:`DHDPAgent` per phase,
    actions bounded by the tuner's trust region (``TuningConfig.max_step``)."""

    def __init__(self, config: TuningConfig, rng: np.random.Generator, dhdp: DHDPConfig | None = None,
                 networks: DHDPNetworks | None = None) -> None:
        """From scratch (random weights from ``rng``, settings ``dhdp``) or from pretrained ``networks``
        (their weights and settings; ``dhdp`` may then override the settings, e.g. to freeze the actor)."""
        self.config = config
        m = nominal_scale(config.max_step, config.scale_table)
        if networks is not None:
            networks.check_trust_region(config)
            self.dhdp = dhdp or networks.config
            if self.dhdp.hidden != networks.config.hidden:
                raise ValueError(f"dHDP config hidden = {self.dhdp.hidden} differs from the networks' "
                                 f"{networks.config.hidden}")
            self.agents = [DHDPAgent(N_STATE, m[i], self.dhdp, rng, (networks.actors[i], networks.critics[i]))
                           for i in range(4)]
        else:
            self.dhdp = dhdp or DHDPConfig()
            self.agents = [DHDPAgent(N_STATE, m[i], self.dhdp, rng) for i in range(4)]
        self._scale = np.array(self.dhdp.state_scale, dtype=float)

    def networks(self, trained_on: str, session: dict[str, Any] | None = None) -> DHDPNetworks:
        """The agents' current weights as :class:`DHDPNetworks` (``trained_on``: the subject they learnt on)."""
        return DHDPNetworks(self.dhdp, tuple(self.config.max_step), tuple(a.actor for a in self.agents),
                            tuple(a.critic for a in self.agents), trained_on, dict(session or {}))

    def decide(self, k: int, x: np.ndarray, impedance: ImpedanceTable, previous: Transition | None) -> np.ndarray:
        cfg = self.config
        u = np.zeros((4, N_ACTION))
        for i, agent in enumerate(self.agents):
            r = reinforcement(x[i], (cfg.tol_peak_deg, cfg.tol_duration_pct),
                              (cfg.failure_peak_deg, cfg.failure_duration_pct), self.dhdp.peak_weight)
            u[i] = agent.step(x[i] / self._scale, r)
        return u


# ------------------------------------------------------------------------------------- pretrained networks

NETWORKS_FORMAT = "kneecosim-dhdp-networks"


def _shapes(hidden: int) -> dict[str, dict[str, tuple[int, ...]]]:
    return {"actor": {"W1": (hidden, N_STATE), "b1": (hidden,), "W2": (N_ACTION, hidden), "b2": (N_ACTION,)},
            "critic": {"W1": (hidden, N_STATE + N_ACTION), "b1": (hidden,), "W2": (1, hidden), "b2": (1,)}}


@dataclass(frozen=True, eq=False)
class DHDPNetworks:
    """Per phase (:data:`kneecosim.tuner.impedance.PHASES` order) the actor's and the critic's weights, the dHDP
    settings they go with, the trust region ``max_step`` their actions are scaled by (``m``, see the
    module docstring), the subject they were trained on and a free-form record of the session."""

    config: DHDPConfig
    max_step: tuple[float, float, float]
    actors: tuple[Params, ...]
    critics: tuple[Params, ...]
    trained_on: str
    session: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        shapes = _shapes(self.config.hidden)
        for what, nets in (("actor", self.actors), ("critic", self.critics)):
            if len(nets) != len(PHASES):
                raise ValueError(f"dHDP networks need one {what} per phase {list(PHASES)}, got {len(nets)}")
            for ph, net in zip(PHASES, nets, strict=True):
                if set(net) != set(shapes[what]):
                    raise ValueError(f"dHDP networks: {ph} {what} has weights {sorted(net)}, "
                                     f"needs {sorted(shapes[what])}")
                for k, shape in shapes[what].items():
                    a = np.asarray(net[k], dtype=float)
                    if a.shape != shape or not np.all(np.isfinite(a)):
                        raise ValueError(f"dHDP networks: {ph} {what} {k} must be a finite array of shape {shape} "
                                         f"(hidden = {self.config.hidden}), got shape {a.shape}")
        if len(self.max_step) != N_ACTION:
            raise ValueError(f"dHDP networks max_step = {self.max_step!r} must be {N_ACTION} numbers")
        object.__setattr__(self, "max_step", tuple(float(v) for v in self.max_step))
        copy = lambda nets: tuple({k: np.array(v, dtype=float) for k, v in n.items()} for n in nets)  # noqa: E731
        object.__setattr__(self, "actors", copy(self.actors))
        object.__setattr__(self, "critics", copy(self.critics))

    def check_trust_region(self, config: TuningConfig) -> None:
        """A :class:`ValueError` unless ``config`` has the trust region the networks were trained with (their
        actions are fractions of it)."""
        if tuple(float(v) for v in config.max_step) != self.max_step:
            raise ValueError(f"dHDP networks were trained with the trust region max_step = {self.max_step}; "
                             f"the tuning config has {tuple(config.max_step)}")

    def save(self, path: Path | str) -> Path:
        """Write the networks as JSON (atomically; every weight as its exact float64 value)."""
        nets = lambda p: {k: v.tolist() for k, v in p.items()}  # noqa: E731
        data = {"format": NETWORKS_FORMAT, "version": 1, "trained_on": self.trained_on,
                "state": ["dP_deg", "dD_pct"], "action": ["dK", "dB", "dtheta_e_deg"],
                "config": dataclasses.asdict(self.config), "max_step": list(self.max_step),
                "session": self.session,
                "phases": {ph: {"actor": nets(self.actors[i]), "critic": nets(self.critics[i])}
                           for i, ph in enumerate(PHASES)}}
        return write_json_atomic(path, data)

    @classmethod
    def load(cls, path: Path | str) -> DHDPNetworks:
        """Networks written by :meth:`save` (errors name the file and what is wrong)."""
        data = read_json(path, "dHDP networks file")
        if not isinstance(data, dict) or data.get("format") != NETWORKS_FORMAT:
            raise ValueError(f"dHDP networks file {path} is not kneecosim dHDP networks "
                             f"(format must be {NETWORKS_FORMAT!r})")
        phases = data.get("phases", {})
        if not isinstance(phases, dict) or set(phases) != set(PHASES):
            raise ValueError(f"dHDP networks file {path}: phases must be {list(PHASES)}, got {sorted(phases)}")
        try:
            raw = dict(data["config"])
            raw["state_scale"] = tuple(raw["state_scale"])
            config = DHDPConfig(**raw)
            arrays = lambda p: {k: np.array(v, dtype=float) for k, v in p.items()}  # noqa: E731
            return cls(config, tuple(data["max_step"]), tuple(arrays(phases[ph]["actor"]) for ph in PHASES),
                       tuple(arrays(phases[ph]["critic"]) for ph in PHASES), str(data["trained_on"]),
                       dict(data.get("session", {})))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"dHDP networks file {path} is incomplete or malformed: {exc!r}") from exc


def behaviour_clone(policy: Policy, tuning: TuningConfig, dhdp: DHDPConfig, rng: np.random.Generator, *,
                    span: tuple[float, float] = (20.0, 15.0), points: int = 21, iterations: int = 10_000,
                    lr: float = 0.02) -> tuple[list[Params], float]:
    """Per phase an actor fitted to ``policy``'s actions after the trust region, ``trust_region(gain x)``,
    on a ``points`` × ``points`` grid of states ``|ΔP| ≤ span[0]`` deg, ``|ΔD| ≤ span[1]`` %: mean
    squared error of ``u / m`` (the action as a fraction of the trust region), full-batch Adam from
    :func:`init_params` weights (``rng``). Returns the actors and the worst error on the grid,
    ``max |u_actor − u_policy| / m`` (dimensionless)."""
    if points < 2 or iterations < 1 or not (lr > 0) or not all(v > 0 for v in span):
        raise ValueError(f"behaviour cloning needs points >= 2, iterations >= 1, lr > 0 and a positive span; "
                         f"got points = {points}, iterations = {iterations}, lr = {lr}, span = {span}")
    m = nominal_scale(tuning.max_step, tuning.scale_table)
    grid = np.stack(np.meshgrid(np.linspace(-span[0], span[0], points), np.linspace(-span[1], span[1], points)),
                    axis=-1).reshape(-1, N_STATE)
    s = grid / np.array(dhdp.state_scale)
    n = len(PHASES)
    target = np.stack([trust_region(grid @ policy.gains[i].T, m[i]) / m[i] for i in range(n)])
    # The four phases' fits are independent; they run as one stack (leading axis: the phase), each phase's weights
    # one row of a flat array, so that each of the 10 000 steps is a few dozen numpy calls instead of four times
    # as many: 2.2x faster, and bit for bit the per-phase loop's numbers (the same element-wise operations in the
    # same order, the same matrix products per phase, the initial weights drawn in the same order from ``rng``).
    initial = [init_params(N_STATE, dhdp.hidden, N_ACTION, dhdp.init_scale, rng) for _ in range(n)]
    keys = list(initial[0])
    shapes = {k: initial[0][k].shape for k in keys}
    ends = np.cumsum([initial[0][k].size for k in keys])
    cuts = dict(zip(keys, zip((0, *ends[:-1]), ends, strict=True), strict=True))
    flat = np.stack([np.concatenate([a[k].ravel() for k in keys]) for a in initial])
    grad = np.empty_like(flat)
    w = {k: flat[:, a:b].reshape(n, *shapes[k]) for k, (a, b) in cuts.items()}  # views: updated with ``flat``
    g = {k: grad[:, a:b].reshape(n, *shapes[k]) for k, (a, b) in cuts.items()}
    moment, second = np.zeros_like(flat), np.zeros_like(flat)
    for t in range(1, iterations + 1):
        # forward and backward as :func:`forward` and :func:`backward` for a batch, per phase
        h = np.tanh(s @ w["W1"].transpose(0, 2, 1) + w["b1"][:, None, :])
        ty = np.tanh(h @ w["W2"].transpose(0, 2, 1) + w["b2"][:, None, :])
        g_y = (ty - target) * (1.0 - ty ** 2) / len(s)
        g_pre = (g_y @ w["W2"]) * (1.0 - h ** 2)
        g["W1"][...] = g_pre.transpose(0, 2, 1) @ s
        g["b1"][...] = g_pre.sum(axis=1)
        g["W2"][...] = g_y.transpose(0, 2, 1) @ h
        g["b2"][...] = g_y.sum(axis=1)
        # Adam (β1 0.9, β2 0.999)
        moment = 0.9 * moment + 0.1 * grad
        second = 0.999 * second + 0.001 * grad ** 2
        flat -= lr * (moment / (1 - 0.9 ** t) / (np.sqrt(second / (1 - 0.999 ** t)) + 1e-8))
    actors = [{k: w[k][i].copy() for k in keys} for i in range(n)]
    worst = max(float(np.max(np.abs(np.tanh(forward(actors[i], s)[0]) - target[i]))) for i in range(n))
    return actors, worst
