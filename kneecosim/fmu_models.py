"""The project's FMUs: which models the FMU pipeline builds (each model module declares its own spec), and
building them into the FMU folder."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from kneecosim.fmus.build import SpecFactory, build_all
from kneecosim.fmus.locations import DEFAULT_FMU_DIR
from kneecosim.models import actuator, walker

MODELS: dict[str, SpecFactory] = {"actuator": actuator.fmu_spec, "walker": walker.fmu_spec,
                                   "walker_feet": walker.fmu_spec_feet}
"""The models built into FMUs, by FMU name."""


def build_fmus(out_dir: Path | str = DEFAULT_FMU_DIR, names: Iterable[str] | None = None) -> dict[str, Path]:
    """Build (or take from cache) the project's FMUs, or only ``names``, into ``out_dir``: name -> FMU path."""
    return build_all(Path(out_dir), MODELS, names)
