"""The tuning task's observation and action spaces, shared by the Gymnasium environment
(:mod:`kneecosim.env`) and the agents that act in it (:mod:`kneecosim.tuner.agents`).

Observation: per phase the state ``x = [ΔP (deg), ΔD (% of the cycle)]``, shape (4, 2). Action: per phase
``u = [ΔK (N·m/rad), ΔB (N·m·s/rad), Δθe (deg)]``, shape (4, 3).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # Gymnasium is imported when a space is made: a batch (the tuners' registry) needs only the bounds
    import gymnasium as gym

ACTION_LOW = np.array([-100.0, -2.0, -10.0], dtype=np.float32)
"""Per phase, the smallest action ``[ΔK (N·m/rad), ΔB (N·m·s/rad), Δθe (deg)]`` of the action space."""
ACTION_HIGH = -ACTION_LOW


def observation_space() -> gym.spaces.Box:
    """The observation space: per phase ``[ΔP (deg), ΔD (%)]``, shape (4, 2), float32."""
    import gymnasium as gym

    big = np.float32(1e3)
    return gym.spaces.Box(-big, big, shape=(4, 2), dtype=np.float32)


def action_space() -> gym.spaces.Box:
    """The action space: per phase ``[ΔK, ΔB, Δθe (deg)]``, shape (4, 3), float32."""
    import gymnasium as gym

    return gym.spaces.Box(low=np.tile(ACTION_LOW, (4, 1)), high=np.tile(ACTION_HIGH, (4, 1)), dtype=np.float32)
