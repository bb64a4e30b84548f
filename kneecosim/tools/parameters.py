"""The tools' ``--params`` argument (walker FMU parameters as a JSON object or ``@file``), and the prosthesis's
nominal table that a parameter set implies."""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path

from kneecosim.prosthesis_system import walker_model
from kneecosim.tuner.impedance import ImpedanceTable, nominal_impedance

SUBJECT_PREFIX = "subject:"
"""``--params subject:NAME``: a subject's FMU parameters (a name of models/subjects or a subject file)."""


def parse_parameters(text: str, walker: str = "walker_feet") -> dict[str, float]:
    """FMU parameters (SI) from ``text``: a JSON object, ``@PATH`` of a file holding one (a gait search's
    result), or ``subject:NAME``, the parameters of ``walker``'s subject ``NAME`` (as
    :func:`kneecosim.models.subjects.load_subject` reads them). Keys starting with ``_`` are the file's notes (a
    search writes its cost as ``_cost``) and are dropped."""
    if text.startswith(SUBJECT_PREFIX):
        from kneecosim.models.subjects import load_subject

        return load_subject(text[len(SUBJECT_PREFIX):], walker)
    try:
        raw = json.loads(Path(text[1:]).read_text() if text.startswith("@") else text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"--params {text!r} is not a JSON object of FMU parameters: {exc}") from None
    if not isinstance(raw, dict):
        raise ValueError(f"--params {text!r} must be a JSON object of FMU parameters, got {type(raw).__name__}")
    return {k: v for k, v in raw.items() if not k.startswith("_")}


def parameter_setting(text: str) -> tuple[str, float]:
    """One ``--param NAME=VALUE`` (SI): the name and the finite value; a clear error for anything else (the FMU
    itself refuses a name it does not have and a value outside its range, naming both)."""
    name, sep, value = text.partition("=")
    try:
        number = float(value)
    except ValueError:
        number = math.nan
    if not sep or not name.strip() or not math.isfinite(number):
        raise argparse.ArgumentTypeError(f"--param {text!r}: expected NAME=VALUE with a finite number (SI), "
                                         "e.g. ankle_r_parent_y=-0.44")
    return name.strip(), number


def add_param_option(ap: argparse.ArgumentParser) -> None:
    """Add ``--param NAME=VALUE`` (repeatable) to a tool: FMU parameters set over ``--params``'s."""
    ap.add_argument("--param", action="append", type=parameter_setting, default=[], metavar="NAME=VALUE",
                    help="a walker FMU parameter (SI) set over --params's, repeatable")


def parameters_of(args: argparse.Namespace) -> dict[str, float]:
    """A tool's walker FMU parameters: ``--params`` (:func:`parse_parameters` for ``--walker``) with each ``--param``
    (:func:`add_param_option`) set over them."""
    return parse_parameters(args.params, args.walker) | dict(args.param)


def nominal_from_params(params: dict[str, float], feet: bool = False) -> ImpedanceTable:
    """The intact knee's impedance rows for a parameter set (:func:`~kneecosim.tuner.impedance.nominal_impedance` of
    the human's parameters with ``params`` as their values); ``feet``: over the 7-segment human's defaults."""
    from kneecosim.models.human_controller import FEET_PARAMETERS, PARAMETERS

    human = FEET_PARAMETERS if feet else PARAMETERS
    return nominal_impedance(tuple(replace(p, default=params[p.name]) if p.name in params else p for p in human))


def nominal_for(walker: str, params: dict[str, float]) -> ImpedanceTable:
    """The prosthesis's nominal table on ``walker`` with its human's parameters changed by ``params``: the walker's
    registered prosthesis table if it has one (:attr:`~kneecosim.prosthesis_system.WalkerModel.nominal`; a
    prosthesis's table does not follow the human), else the intact knee's rows of those parameters."""
    model = walker_model(walker)
    if not params or model.prosthesis is not None:
        return model.nominal
    return nominal_from_params(params, feet=walker == "walker_feet")
