"""Gymnasium agents as tuners: any agent of :class:`kneecosim.env.TuningEnv` runs in the benchmark.

An agent is an object with ``predict(obs) -> action`` (Stable-Baselines3's ``predict`` returns
``(action, state)``; the first element is taken) or a plain callable ``obs -> action``. It sees what it
sees in :class:`kneecosim.env.TuningEnv`: the observation ``(4, 2)`` float32 ``[ΔP (deg), ΔD (%)]`` per
phase, and answers an action of the environment's action space ``(4, 3)`` ``[ΔK (N·m/rad),
ΔB (N·m·s/rad), Δθe (deg)]``, clipped to that space. :class:`AgentRule` makes it a
:class:`kneecosim.tuner.tuning.DecisionRule`, so that in the benchmark it runs the very trials the other tuners
run (same initial impedances, subjects, trust region, bounds and convergence test). Driven through
:class:`kneecosim.env.TuningEnv` instead (``reset(options={"initial": table})``, then ``step``), the same
agent gets the same trial, update for update (``tests/test_tuning_cosim.py``).

Built in: :class:`LinearAgent`, the transferred initial policy frozen (``u = G x`` per phase, no
learning, no exploration).
"""

from __future__ import annotations

import importlib
from typing import Any

import numpy as np

from kneecosim.tuner.impedance import ImpedanceTable
from kneecosim.tuner.spaces import ACTION_HIGH, ACTION_LOW
from kneecosim.tuner.tuning import Policy, Transition


class LinearAgent:
    """``action = gains[p] @ obs[p]`` per phase: a policy as a frozen Gymnasium agent."""

    def __init__(self, policy: Policy) -> None:
        self.policy = policy

    def predict(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=float).reshape(4, 2)
        return np.einsum("pij,pj->pi", self.policy.gains, obs).astype(np.float32)


def agent_action(agent: Any, obs: np.ndarray) -> np.ndarray:
    """The action of ``agent`` (``predict`` or callable) for ``obs``, as a (4, 3) float array clipped to
    the environment's action space; a :class:`ValueError` when the agent answers something else."""
    if hasattr(agent, "predict"):
        out = agent.predict(obs)
        if isinstance(out, tuple):  # Stable-Baselines3: (action, recurrent state)
            out = out[0]
    elif callable(agent):
        out = agent(obs)
    else:
        raise ValueError(f"agent {agent!r} must have predict(obs) -> action or be a callable obs -> action")
    a = np.asarray(out, dtype=float)
    if a.size != 12 or not np.all(np.isfinite(a)):
        raise ValueError(f"agent {type(agent).__name__} answered an action of shape {a.shape}; it must be 12 finite "
                         "numbers, (4, 3) = per phase [dK, dB, dtheta_e_deg]")
    return np.clip(a.reshape(4, 3), ACTION_LOW, ACTION_HIGH)


class AgentRule:
    """A Gymnasium agent as a :class:`kneecosim.tuner.tuning.DecisionRule` (see the module docstring)."""

    def __init__(self, agent: Any) -> None:
        if not (hasattr(agent, "predict") or callable(agent)):
            raise ValueError(f"agent {agent!r} must have predict(obs) -> action or be a callable obs -> action")
        self.agent = agent

    @property
    def policy(self) -> Policy | None:
        """The agent's linear policy if it is one (:class:`LinearAgent`), else None."""
        policy = getattr(self.agent, "policy", None)
        return policy if isinstance(policy, Policy) else None

    def decide(self, k: int, x: np.ndarray, impedance: ImpedanceTable, previous: Transition | None) -> np.ndarray:
        return agent_action(self.agent, np.asarray(x, dtype=np.float32))


def load_agent(ref: str) -> Any:
    """The agent named ``module:attr`` (an importable module and an attribute of it: an agent object or
    a callable ``obs -> action``)."""
    module, sep, attr = ref.partition(":")
    if not sep or not module or not attr:
        raise ValueError(f"agent {ref!r} must be given as module:attr (e.g. my_agents:agent)")
    try:
        obj: Any = importlib.import_module(module)
    except ImportError as exc:
        raise ValueError(f"agent {ref!r}: cannot import module {module!r}: {exc}") from exc
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"agent {ref!r}: module {module!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    if not (hasattr(obj, "predict") or callable(obj)):
        raise ValueError(f"agent {ref!r} is a {type(obj).__name__}: it must have predict(obs) or be callable")
    return obj

