"""A clinician's hand tuning, the benchmark's baseline: per visit, one proportional turn of one knob in each of
the phases with the largest errors.

The rules and their gains: ``docs/tuners.md``, "Hand tuning".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kneecosim.checks import check_choice, check_number
from kneecosim.models.phases import PHASES
from kneecosim.tuner.impedance import DEFAULT_BOUNDS, ImpedanceBounds, ImpedanceTable, nominal_impedance
from kneecosim.tuner.tuning import N_ACTION, Transition, TuningConfig

K, B, THETA = 0, 1, 2
DURATION_KNOB = {"STF": (THETA, -1.0), "STE": (THETA, +1.0), "SWF": (K, +1.0), "SWE": (K, +1.0)}
"""Per phase: the parameter a duration error turns and the sign of ``ΔD → change``."""


@dataclass(frozen=True)
class HandTuningConfig:
    """The rule gains: ``g_peak`` [deg of θe per deg], ``g_duration`` [deg of θe per %],
    ``g_stiffness`` [fraction of the nominal K per %], and how many phases one visit adjusts."""

    g_peak: float = 0.5
    g_duration: float = 1.0
    g_stiffness: float = 0.05
    phases_per_visit: int = 1

    def __post_init__(self) -> None:
        for name in ("g_peak", "g_duration", "g_stiffness"):
            check_number(f"hand tuning {name}", getattr(self, name), 0.0, low_open=True)
        check_choice("hand tuning phases_per_visit", self.phases_per_visit, (1, 2, 3, 4))


def _change(p: int, feature: int, x: np.ndarray, rules: HandTuningConfig, k_nominal: np.ndarray) -> np.ndarray:
    """The one-knob change (3,) of phase ``p`` for its feature ``feature`` (0 peak, 1 duration)."""
    u = np.zeros(N_ACTION)
    if feature == 0:
        u[THETA] = -rules.g_peak * x[p, 0]
    else:
        knob, sign = DURATION_KNOB[PHASES[p]]
        if knob == THETA:
            u[THETA] = sign * rules.g_duration * x[p, 1]
        else:
            u[K] = sign * rules.g_stiffness * x[p, 1] * abs(k_nominal[p])
    return u


def _movable(u: np.ndarray, values: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> bool:
    """Whether the change ``u`` (3,) [K, B, θe deg] can move a phase's ``values`` (3,) (SI) at all."""
    j = int(np.argmax(np.abs(u)))
    if u[j] > 0:
        return bool(values[j] < upper[j] - 1e-12)
    return bool(values[j] > lower[j] + 1e-12)


def hand_tuning_action(x: np.ndarray, config: TuningConfig, rules: HandTuningConfig | None = None,
                       impedance: ImpedanceTable | None = None, bounds: ImpedanceBounds = DEFAULT_BOUNDS) -> np.ndarray:
    """The visit's changes ``u`` (4, 3) [ΔK N·m/rad, ΔB N·m·s/rad, Δθe deg] from the errors ``x`` (4, 2)
    [ΔP deg, ΔD %] (module docstring). With the ``impedance`` in force, a knob already at its bound in
    the wanted direction is passed over for the next worst error, as a clinician would."""
    rules = rules or HandTuningConfig()
    x = np.asarray(x, dtype=float)
    if x.shape != (4, 2) or not np.all(np.isfinite(x)):
        raise ValueError(f"hand tuning errors x must be a finite (4, 2) array [dP_deg, dD_pct], got {x.shape}")
    normalised = np.abs(x) / np.array([config.tol_peak_deg, config.tol_duration_pct])
    u = np.zeros((4, N_ACTION))
    k_nominal = nominal_impedance().values[:, K]
    # Candidates: every (phase, feature) out of tolerance, worst first; at most one per phase.
    order = sorted(((normalised[p, f], p, f) for p in range(4) for f in range(2) if normalised[p, f] > 1.0),
                   key=lambda c: -c[0])
    done: set[int] = set()
    for _, p, f in order:
        if len(done) == rules.phases_per_visit:
            break
        if p in done:
            continue
        change = _change(p, f, x, rules, k_nominal)
        if impedance is not None and not _movable(change, impedance.values[p], bounds.lower[p], bounds.upper[p]):
            continue
        u[p] = change
        done.add(p)
    return u


class HandTuningRule:
    """:func:`hand_tuning_action` as a :class:`kneecosim.tuner.tuning.DecisionRule` (no learning, no randomness)."""

    def __init__(self, config: TuningConfig, rules: HandTuningConfig | None = None) -> None:
        self.config = config
        self.rules = rules or HandTuningConfig()

    def decide(self, k: int, x: np.ndarray, impedance: ImpedanceTable, previous: Transition | None) -> np.ndarray:
        return hand_tuning_action(x, self.config, self.rules, impedance)
