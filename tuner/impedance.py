"""The prosthesis impedance table: 4 phases × (K, B, θe), its safe bounds, and its file format.

Units inside: K [N·m/rad], B [N·m·s/rad], θe [rad]. The JSON file a user edits shows θe in degrees
(as clinicians and the paper do) under the key ``theta_e_deg``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from kneecosim.files import read_json, write_json_atomic
from kneecosim.models.phases import PHASES

if TYPE_CHECKING:
    from kneecosim.models.human_controller import Param

COLUMNS = ("K", "B", "theta_e")


@dataclass(frozen=True)
class ImpedanceBounds:
    """Per-column limits that no applied impedance may leave (rows: phases; shape (4, 3) each)."""

    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self) -> None:
        for name in ("lower", "upper"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != (4, 3) or not np.all(np.isfinite(a)):
                raise ValueError(f"impedance bounds {name} must be a finite (4, 3) array, got shape {a.shape}")
            object.__setattr__(self, name, a)
        if np.any(self.lower > self.upper):
            raise ValueError("impedance bounds: a lower bound is above its upper bound")

    @classmethod
    def load(cls, path: Path) -> ImpedanceBounds:
        """An envelope file: ``{"lower": TABLE, "upper": TABLE}``, each in the impedance table format (K [N·m/rad],
        B [N·m·s/rad], ``theta_e_deg`` per phase); clear errors naming the file."""
        data = read_json(path, "bounds file")
        if not isinstance(data, dict) or set(data) != {"lower", "upper"}:
            raise ValueError(f"bounds file {path}: expected the keys ['lower', 'upper'], got "
                             f"{sorted(data) if isinstance(data, dict) else type(data).__name__}")
        lower, upper = (ImpedanceTable.from_json(data[k], source=f"bounds file {path}, {k}").values
                        for k in ("lower", "upper"))
        try:
            return cls(lower, upper)
        except ValueError as exc:
            raise ValueError(f"bounds file {path}: {exc}") from None


# Safe envelope of a knee prosthesis, per phase (rows STF, STE, SWF, SWE; columns K [N·m/rad],
# B [N·m·s/rad], θe [deg → rad]): stance stiff enough to bear weight, swing soft enough to swing,
# equilibria in each phase's anatomical range (stance near straight, swing flexion 30–80°, late swing
# extending). Every ±20 % draw around the nominal lies inside; the tuner can never leave it. STE's θe
# reaches 25°: a stance knee held near its stance-flexion peak (the knee does not extend in mid-stance)
# is an untuned but walkable setting, the start of the paper's human experiments (STE peak error 10°).
_LOWER = np.array([[200.0, 0.0, 0.0], [100.0, 0.0, -5.0], [10.0, 0.0, 30.0], [10.0, 0.0, -5.0]])
_UPPER = np.array([[1500.0, 40.0, 30.0], [1500.0, 40.0, 25.0], [300.0, 30.0, 80.0], [300.0, 40.0, 15.0]])
DEFAULT_BOUNDS = ImpedanceBounds(
    lower=np.column_stack([_LOWER[:, :2], np.radians(_LOWER[:, 2])]),
    upper=np.column_stack([_UPPER[:, :2], np.radians(_UPPER[:, 2])]),
)


@dataclass(frozen=True)
class ImpedanceTable:
    """Impedance parameters per phase, rows in the order STF, STE, SWF, SWE; columns K, B, θe."""

    values: np.ndarray

    def __post_init__(self) -> None:
        a = np.array(self.values, dtype=float)
        if a.shape != (4, 3):
            raise ValueError(f"impedance table must have shape (4, 3) (phases × K, B, theta_e), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"impedance table has non-finite entries: {a.tolist()}")
        a.setflags(write=False)
        object.__setattr__(self, "values", a)

    @property
    def K(self) -> np.ndarray:
        return self.values[:, 0]

    @property
    def B(self) -> np.ndarray:
        return self.values[:, 1]

    @property
    def theta_e(self) -> np.ndarray:
        return self.values[:, 2]

    def violations(self, bounds: ImpedanceBounds = DEFAULT_BOUNDS) -> list[str]:
        """Human-readable list of entries outside ``bounds`` (empty when inside); θe in degrees, as
        impedance files and clinicians give it."""
        if ((bounds.lower <= self.values) & (self.values <= bounds.upper)).all():  # (the usual case: all inside)
            return []
        out = []
        for i, ph in enumerate(PHASES):
            for j, col in enumerate(COLUMNS):
                v, lo, hi = self.values[i, j], bounds.lower[i, j], bounds.upper[i, j]
                if not lo <= v <= hi:
                    if col == "theta_e":
                        v, lo, hi = math.degrees(v), math.degrees(lo), math.degrees(hi)
                        out.append(f"theta_e of {ph} = {v:.6g}° outside [{lo:.6g}°, {hi:.6g}°]")
                    else:
                        out.append(f"{col} of {ph} = {v:.6g} outside [{lo:.6g}, {hi:.6g}]")
        return out

    def checked_inside(self, what: str, bounds: ImpedanceBounds = DEFAULT_BOUNDS) -> ImpedanceTable:
        """This table, or a :class:`ValueError` naming ``what`` and every entry outside ``bounds``: for a table
        that stands for a nominal (draws and trust regions are about it), which clipping would silently move."""
        bad = self.violations(bounds)
        if bad:
            raise ValueError(f"{what} is outside the safe bounds: " + "; ".join(bad))
        return self

    def clipped(self, bounds: ImpedanceBounds = DEFAULT_BOUNDS) -> ImpedanceTable:
        return ImpedanceTable(np.clip(self.values, bounds.lower, bounds.upper))

    def to_json(self) -> dict:
        return {
            ph: {"K": float(k), "B": float(b), "theta_e_deg": math.degrees(float(th))}
            for ph, (k, b, th) in zip(PHASES, self.values, strict=True)
        }

    @classmethod
    def from_json(cls, data: dict, source: str = "impedance table") -> ImpedanceTable:
        if not isinstance(data, dict) or set(data) != set(PHASES):
            got = sorted(data) if isinstance(data, dict) else type(data).__name__
            raise ValueError(f"{source}: expected the phases {list(PHASES)} as keys, got {got}")
        rows = []
        for ph in PHASES:
            row = data[ph]
            if not isinstance(row, dict) or set(row) != {"K", "B", "theta_e_deg"}:
                raise ValueError(f"{source}: phase {ph} needs exactly the keys K, B, theta_e_deg, got {row!r}")
            for key in ("K", "B", "theta_e_deg"):
                v = row[key]
                if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                    raise ValueError(f"{source}: {ph}.{key} = {v!r} must be a finite number")
            rows.append([float(row["K"]), float(row["B"]), math.radians(float(row["theta_e_deg"]))])
        return cls(np.array(rows))

    def save(self, path: Path) -> None:
        """Write the table as JSON, atomically."""
        write_json_atomic(path, self.to_json())

    @classmethod
    def load(cls, path: Path) -> ImpedanceTable:
        data = read_json(path, "impedance file")
        return cls.from_json(data, source=f"impedance file {path}")


def nominal_impedance(parameters: Sequence[Param] | None = None) -> ImpedanceTable:
    """The prosthesis's nominal impedances: the intact knee's own, so that a well-tuned prosthesis
    can mirror it (read from the walker's human-controller defaults, the one source of these numbers).
    ``parameters``: another human's (e.g. the 7-segment walker's ``FEET_PARAMETERS``); default the 5-segment
    walker's ``PARAMETERS``."""
    from kneecosim.models.human_controller import PARAMETERS

    by_name = {p.name: p.default for p in (PARAMETERS if parameters is None else parameters)}
    return ImpedanceTable(
        np.array([[by_name[f"knee_l_{c}_{ph}"] for c in COLUMNS] for ph in PHASES])
    )
