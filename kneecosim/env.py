"""A Gymnasium environment of one tuning trial: one ``step`` is one impedance update.

Observation: the four phases' states ``x = [ΔP (deg), ΔD (% of the cycle)]``, shape (4, 2), as the
paper's tuner sees them (errors against the filtered intact target). Action: the four phases'
``u = [ΔK (N·m/rad), ΔB (N·m·s/rad), Δθe (deg)]``, shape (4, 3). Reward: ``−Σ_phases U(x, u)`` with the
paper's quadratic cost of the observed state and the action as applied.

The episode is :func:`kneecosim.trial.run_trial`'s trial with the agent in place of the decision rule: the
same co-simulation (:class:`kneecosim.trial.GaitCycles`, ``cycles_per_update`` cycles per update) and the
same bookkeeping (:class:`kneecosim.tuner.tuning.OnlineTuner`: target filter, the per-update trust region, the
FSM's safe bounds, the update records, the convergence and failure tests), so an agent driven through
``reset``/``step`` sees exactly what a tuner of ``kneecosim compare`` sees and gets the same numbers.
``terminated`` when the trial converged (8 of 10 updates within tolerance), an error left the safety
bounds, or the walker fell; ``truncated`` after ``max_updates``. ``reset(options=...)`` may fix the
trial: ``initial`` (an :class:`~kneecosim.tuner.impedance.ImpedanceTable` or a (4, 3) array, SI) instead of the
±``spread`` draw from the episode's seed. ``walker``: the walker FMU (``"walker_feet"``: the 7-segment walker).
``info`` carries the impedance in force, ``k``, the
trial's ``records`` so far, the last observed cycle's gait ``symmetry`` (both legs' measures and the
indices of :mod:`kneecosim.tuner.symmetry`, for a reward of one's own) and, at the end, ``status`` and ``reason``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from kneecosim.checks import check_number
from kneecosim.fmus.locations import DEFAULT_FMU_DIR
from kneecosim.gym_registration import register_envs
from kneecosim.prosthesis_system import DEFAULT_WALKER, check_walker, walker_model
from kneecosim.trial import GaitCycles, Unpaired, WalkerFell, perturbed_impedance, scaled_by
from kneecosim.tuner.impedance import ImpedanceTable
from kneecosim.tuner.spaces import action_space, observation_space
from kneecosim.tuner.symmetry import symmetry_row
from kneecosim.tuner.tuning import OnlineTuner, Transition, TuningConfig


class _AgentActs:
    """The decision rule of an environment's tuner: the agent decides, through ``step``."""

    def decide(self, k: int, x: np.ndarray, impedance: ImpedanceTable, previous: Transition | None) -> np.ndarray:
        raise RuntimeError("in TuningEnv the agent decides: call step(action)")


class TuningEnv(gym.Env):
    """One tuning trial as an episode (see the module docstring)."""

    metadata = {"render_modes": []}

    def __init__(self, fmu_dir: Path | str = DEFAULT_FMU_DIR, config: TuningConfig | None = None,
                 walker_parameters: dict[str, float] | None = None, spread: float = 0.2, *,
                 intact=None, walker: str = DEFAULT_WALKER) -> None:
        check_number("TuningEnv spread", spread, 0.0, 1.0, high_open=True)
        self.fmu_dir = Path(fmu_dir)
        self.walker = check_walker(walker)
        """The walker FMU of the episodes (:func:`~kneecosim.prosthesis_system.walkers`): the ±``spread`` draw is
        around its nominal table, and the trust region is scaled by it, as in :func:`kneecosim.trial.run_trial`."""
        self._nominal = walker_model(walker).nominal
        self.config = scaled_by(config or TuningConfig(), self._nominal)
        self.walker_parameters = walker_parameters
        self.spread = spread
        self.intact = intact
        """How the intact knee is measured (:class:`kneecosim.trial.IntactMeasurement`; None: the
        simulation's)."""
        self.observation_space = observation_space()
        self.action_space = action_space()
        self._cycles: GaitCycles | None = None
        self._symmetry: dict[str, float] = symmetry_row(None)
        self.tuner: OnlineTuner | None = None

    @property
    def impedance(self) -> ImpedanceTable:
        if self.tuner is None:
            raise RuntimeError("TuningEnv has no trial before reset()")
        return self.tuner.impedance

    def _info(self, **extra: Any) -> dict[str, Any]:
        t = self.tuner
        assert t is not None
        return {"impedance": t.impedance.values.copy(), "k": t.k, "records": list(t.records),
                "symmetry": dict(self._symmetry), **extra}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.close()
        options = dict(options or {})
        unknown = sorted(set(options) - {"initial"})
        if unknown:
            raise ValueError(f"TuningEnv.reset options {unknown} are not known; allowed: initial")
        trial_seed = int(self.np_random.integers(0, 2**31 - 1))
        initial = options.get("initial")
        if initial is None:
            table = perturbed_impedance(trial_seed, self.spread, base=self._nominal)
        else:
            table = initial if isinstance(initial, ImpedanceTable) else ImpedanceTable(np.asarray(initial, float))
        self.tuner = OnlineTuner(table, config=self.config, rule=_AgentActs())
        self._cycles = GaitCycles(self.fmu_dir, self.tuner.impedance, walker_parameters=self.walker_parameters,
                                  intact=self.intact, walker=self.walker)
        self._cycles.warm_up()
        pair = self._cycles.next_pair(self.config.cycles_per_update, settle=self.config.settle_cycles)
        self._symmetry = pair.symmetry
        obs = self.tuner.observe(pair.prosthesis, pair.intact).astype(np.float32)
        return obs, self._info(trial_seed=trial_seed)

    def step(self, action):
        if self._cycles is None or self.tuner is None:
            raise RuntimeError("TuningEnv.step before reset()")
        tuner = self.tuner
        table = tuner.act(np.asarray(action, dtype=float).reshape(4, 3))
        self._cycles.apply(table)
        prev = tuner.previous
        assert prev is not None
        reward = -float(np.sum(prev.cost))
        obs = prev.x.astype(np.float32)
        if tuner.status.state == "running":
            try:
                pair = self._cycles.next_pair(self.config.cycles_per_update, settle=self.config.settle_cycles)
                self._symmetry = pair.symmetry
                obs = tuner.observe(pair.prosthesis, pair.intact).astype(np.float32)
            except (WalkerFell, Unpaired) as exc:
                tuner.fail(str(exc))
        st = tuner.status
        info = self._info(converged=st.state == "converged")
        if st.state == "running":
            return obs, reward, False, False, info
        info.update(status=st.state, reason=st.reason)
        truncated = st.state == "failed" and st.reason.startswith("not converged after")
        return obs, reward, not truncated, truncated, info

    def close(self) -> None:
        if self._cycles is not None:
            self._cycles.close()
            self._cycles = None


register_envs()  # gymnasium.make("kneecosim/Tuning-v0", **kwargs) builds TuningEnv(**kwargs)
