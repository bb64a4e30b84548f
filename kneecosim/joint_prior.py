"""The joint learner's prior from the training session's own central differences (docs/learning.md §7.1).

The session measures every phase's features with every impedance value stepped up and down (24 walks about the
nominal table, :func:`kneecosim.training.sensitivity_tables`). Those walks give the full sensitivity ``J`` (8 × 12)
and, from the same data, an uncertainty per entry (no extra walks):

- **noise**: the cycle-to-cycle SD ``s_r`` of feature ``r`` within the walks (pooled over the 24), over the step
  ``h_c`` of action ``c``: ``s_r / h_c``, the slope one cycle's noise alone could fake over one step. It is not
  divided by the √(cycles) the walk's mean averages over, because a walk's cycles are serially correlated (the
  gait settling towards its limit cycle), so the mean's noise is not that much smaller;
- **nonlinearity**: half the disagreement of the forward and backward differences,
  ``|(f⁺ − f₀)/h − (f₀ − f⁻)/h| / 2 = |m_c − f₀| / h_c`` with ``m_c = (f⁺ + f⁻)/2`` the midpoint of the pair: how
  much the slope changes over the step. The base ``f₀`` is not walked; it is the median over the 12 pairs of
  their midpoints (each midpoint is ``f₀`` plus that action's curvature and noise, and most actions barely bend
  most features).

The SD is the root sum of squares of the two, floored at :data:`SD_FLOOR_FRACTION` of the entry's own size (of
1 % of its row's largest, for an entry near 0) so that no entry is known better than to that fraction (every SD > 0,
as the learner's prior needs). Design and measured numbers: docs/learning.md §7.1, "The prior the training session
writes".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_PAIRS = 12
SD_FLOOR_FRACTION = 0.1
"""The smallest prior SD of an entry, as a fraction of its magnitude (and of the row's largest magnitude × 10⁻³ for
an entry near 0): a linear model measured about one table is not trusted to better than 10 % anywhere else."""


@dataclass(frozen=True)
class SensitivityMeasurement:
    """The central differences of the training session: ``plus`` and ``minus`` (12, 4, 2) the mean features
    [deg, % of the cycle] of the walk with action ``c`` (phase-major ``K, B, θe``) stepped up and down, ``steps``
    (4, 3) each step in action units (N·m/rad, N·m·s/rad, deg), ``cycle_sd`` (4, 2) the pooled cycle-to-cycle SD of
    each feature within the walks [deg, %] (zeros when the measure gave means only)."""

    plus: np.ndarray
    minus: np.ndarray
    steps: np.ndarray
    cycle_sd: np.ndarray

    def __post_init__(self) -> None:
        shapes = {"plus": (N_PAIRS, 4, 2), "minus": (N_PAIRS, 4, 2), "steps": (4, 3), "cycle_sd": (4, 2)}
        for name, shape in shapes.items():
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != shape or not np.isfinite(a).all():
                raise ValueError(f"sensitivity measurement {name} must be a finite {shape} array, got shape {a.shape}")
            object.__setattr__(self, name, a)
        if not (self.steps > 0).all() or (self.cycle_sd < 0).any():
            raise ValueError("sensitivity measurement steps must be > 0 and cycle_sd >= 0, got "
                             f"steps {self.steps.tolist()}, cycle_sd {self.cycle_sd.tolist()}")

    @classmethod
    def from_walks(cls, walks: list[np.ndarray], steps: np.ndarray) -> SensitivityMeasurement:
        """From the 24 walks' per-cycle features (each (n, 4, 2); up, then down, action by action phase-major, as
        :func:`kneecosim.training.sensitivity_tables` orders them) and the steps (4, 3)."""
        if len(walks) != 2 * N_PAIRS:
            raise ValueError(f"a sensitivity measurement needs {2 * N_PAIRS} walks, got {len(walks)}")
        means = [np.mean(rows, axis=0) for rows in walks]
        return cls(np.array(means[0::2]), np.array(means[1::2]), steps, pooled_cycle_sd(walks))

    def sensitivity(self) -> np.ndarray:
        """``J`` (4, 2, 4, 3): feature phase, feature, action phase, action; per action unit, the central
        differences ``(f⁺ − f⁻) / 2h``."""
        J = np.zeros((4, 2, 4, 3))
        for i in range(N_PAIRS):
            q, j = divmod(i, 3)
            J[:, :, q, j] = (self.plus[i] - self.minus[i]) / (2 * self.steps[q, j])
        return J

    def sensitivity_sd(self) -> np.ndarray:
        """The SD of each entry of :meth:`sensitivity` as an (8, 12) array (the module docstring), > 0."""
        J = self.sensitivity().reshape(8, 12)
        h = self.steps.reshape(12)
        mid = ((self.plus + self.minus) / 2).reshape(N_PAIRS, 8)  # (pair c, feature r)
        base = np.median(mid, axis=0)
        nonlinear = np.abs(mid - base).T / h  # (8, 12)
        noise = self.cycle_sd.reshape(8)[:, None] / h[None, :]
        floor = SD_FLOOR_FRACTION * np.maximum(np.abs(J), 1e-2 * np.abs(J).max(axis=1, keepdims=True))
        floor = np.maximum(floor, 1e-12)  # a row that nothing moves: still a proper prior
        return np.maximum(np.hypot(noise, nonlinear), floor)


def pooled_cycle_sd(walks: list[np.ndarray]) -> np.ndarray:
    """The pooled within-walk SD (4, 2) of the per-cycle features of ``walks`` (each (n, 4, 2)): the root of the
    degrees-of-freedom weighted mean of each walk's variance (ddof 1); zeros if no walk has 2 cycles."""
    ss, dof = np.zeros((4, 2)), 0
    for rows in walks:
        rows = np.asarray(rows, dtype=float)
        if len(rows) >= 2:
            ss += ((rows - rows.mean(axis=0)) ** 2).sum(axis=0)
            dof += len(rows) - 1
    return np.sqrt(ss / dof) if dof else ss


def joint_prior_record(measurement: SensitivityMeasurement) -> dict[str, list]:
    """The policy file's ``reference.joint_prior`` (:data:`kneecosim.tuner.joint_learner.PRIOR_KEY`): ``sensitivity``
    J and ``sd`` (8 × 12 lists; rows phase-major ΔP, ΔD of STF, STE, SWF, SWE; columns phase-major ΔK, ΔB, Δθe)."""
    return {"sensitivity": measurement.sensitivity().reshape(8, 12).tolist(),
            "sd": measurement.sensitivity_sd().tolist()}
