"""The tools' ``--params`` argument (walker FMU parameters as a JSON object or ``@file``), and the prosthesis's
nominal table that a parameter set implies."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from kneecosim.models.phases import PHASES
from kneecosim.prosthesis_system import walker_model
from kneecosim.tuner.impedance import ImpedanceTable


def parse_parameters(text: str) -> dict[str, float]:
    """FMU parameters (SI) from ``text``: a JSON object, or ``@PATH`` of a file holding one (a gait search's
    result). Keys starting with ``_`` are the file's notes (a search writes its cost as ``_cost``) and are
    dropped."""
    try:
        raw = json.loads(Path(text[1:]).read_text() if text.startswith("@") else text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"--params {text!r} is not a JSON object of FMU parameters: {exc}") from None
    if not isinstance(raw, dict):
        raise ValueError(f"--params {text!r} must be a JSON object of FMU parameters, got {type(raw).__name__}")
    return {k: v for k, v in raw.items() if not k.startswith("_")}


def nominal_from_params(params: dict[str, float], feet: bool = False) -> ImpedanceTable:
    """The prosthesis's nominal table for a parameter set: the intact knee's impedances (it mirrors them);
    ``feet``: over the 7-segment human's defaults."""
    from kneecosim.models.human_controller import FEET_PARAMETERS, PARAMETERS

    by = {p.name: p.default for p in (FEET_PARAMETERS if feet else PARAMETERS)} | params
    return ImpedanceTable(np.array([[by[f"knee_l_{c}_{ph}"] for c in ("K", "B", "theta_e")]
                                    for ph in PHASES]))


def nominal_for(walker: str, params: dict[str, float]) -> ImpedanceTable:
    """The prosthesis's nominal table on ``walker`` with its human's parameters changed by ``params`` (the intact
    knee's rows, which the nominal is): the walker's own without them."""
    if not params:
        return walker_model(walker).nominal
    return nominal_from_params(params, feet=walker == "walker_feet")
