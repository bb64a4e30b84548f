"""``modelDescription.xml`` (FMI 2.0, co-simulation) for a :class:`kneecosim.fmus.spec.ModelSpec`.

Choices, so that every FMU of the project reads the same way:

- Value reference = index in ``spec.variables`` (inputs, outputs, parameters), as in ``model_config.h``.
- Inputs and outputs are ``continuous``; outputs have ``initial="calculated"`` and appear in
  ``ModelStructure/Outputs`` and ``InitialUnknowns`` (no ``dependencies``: each may depend on all).
- Parameters are ``variability="fixed"`` with ``initial="exact"``: they enter ``init(p)``, the initial
  state, so a change after initialization would leave the state inconsistent with the parameters the
  user sees. "fixed" lets the FMU refuse such a change with an error instead of accepting it silently.
- Units: every unit string used gets a ``Unit`` element; when the string is an SI expression this module
  understands (``N.m``, ``N·m·s/rad``, ``m/s2``, ``V/(rad/s)``, ...) it carries the ``BaseUnit`` exponents.
- Nothing time-dependent goes into the file (no generation date), so its text can be part of the build's
  cache key.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass

from kneecosim.fmus.spec import ModelSpec, Variable

DEFAULT_STEP_SIZE = 1e-3
"""DefaultExperiment stepSize [s]: the master's communication step."""

LOG_CATEGORIES: tuple[tuple[str, str], ...] = (
    ("logStatusError", "Errors: refused values, non-finite states, misuse of the FMI calls"),
    ("logStatusWarning", "Warnings"),
    ("logEvents", "Life-cycle events of the instance"),
)
"""Must match ``category_names`` in ``fmus/c/fmi2_wrapper.c``."""

BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")

# Exponents over BASE_UNITS and factor to SI of each known unit symbol.
_SYMBOLS: dict[str, tuple[dict[str, int], float]] = {
    "1": ({}, 1.0),
    "kg": ({"kg": 1}, 1.0),
    "g": ({"kg": 1}, 1e-3),
    "m": ({"m": 1}, 1.0),
    "s": ({"s": 1}, 1.0),
    "A": ({"A": 1}, 1.0),
    "K": ({"K": 1}, 1.0),
    "mol": ({"mol": 1}, 1.0),
    "cd": ({"cd": 1}, 1.0),
    "rad": ({"rad": 1}, 1.0),
    "deg": ({"rad": 1}, math.pi / 180.0),
    "Hz": ({"s": -1}, 1.0),
    "N": ({"kg": 1, "m": 1, "s": -2}, 1.0),
    "Pa": ({"kg": 1, "m": -1, "s": -2}, 1.0),
    "J": ({"kg": 1, "m": 2, "s": -2}, 1.0),
    "W": ({"kg": 1, "m": 2, "s": -3}, 1.0),
    "C": ({"A": 1, "s": 1}, 1.0),
    "V": ({"kg": 1, "m": 2, "s": -3, "A": -1}, 1.0),
    "Ohm": ({"kg": 1, "m": 2, "s": -3, "A": -2}, 1.0),
    "Ω": ({"kg": 1, "m": 2, "s": -3, "A": -2}, 1.0),
    "H": ({"kg": 1, "m": 2, "s": -2, "A": -2}, 1.0),
    "F": ({"kg": -1, "m": -2, "s": 4, "A": 2}, 1.0),
    "Wb": ({"kg": 1, "m": 2, "s": -2, "A": -1}, 1.0),
    "T": ({"kg": 1, "s": -2, "A": -1}, 1.0),
}

_TOKEN = re.compile(r"\s*(?:(?P<sym>[A-Za-zΩ]+|1)(?:\^?(?P<exp>-?\d+))?|(?P<op>[./*·()]))")


@dataclass(frozen=True)
class BaseUnit:
    """SI decomposition of a unit: ``value_SI = factor * value`` and exponents over :data:`BASE_UNITS`."""

    exponents: tuple[tuple[str, int], ...]
    factor: float = 1.0


class _UnitParser:
    """Recursive descent over ``term (/ term)*``, ``term = factor ((.|*|·) factor)*``."""

    def __init__(self, text: str) -> None:
        self.tokens: list[tuple[str, str, int]] = []
        pos = 0
        text = text.strip()
        while pos < len(text):
            m = _TOKEN.match(text, pos)
            if not m or m.end() == pos:
                raise ValueError(text)
            if m.group("sym"):
                self.tokens.append(("sym", m.group("sym"), int(m.group("exp") or 1)))
            else:
                self.tokens.append(("op", m.group("op"), 0))
            pos = m.end()
        self.i = 0

    def peek(self) -> tuple[str, str, int] | None:
        return self.tokens[self.i] if self.i < len(self.tokens) else None

    def parse(self) -> tuple[dict[str, int], float]:
        result = self.expr()
        if self.peek() is not None:
            raise ValueError("trailing tokens")
        return result

    def expr(self) -> tuple[dict[str, int], float]:
        exps, factor = self.term()
        while (tok := self.peek()) is not None and tok[:2] == ("op", "/"):
            self.i += 1
            e2, f2 = self.term()
            exps = _combine(exps, e2, -1)
            factor /= f2
        return exps, factor

    def term(self) -> tuple[dict[str, int], float]:
        exps, factor = self.factor()
        while (tok := self.peek()) is not None and tok[0] == "op" and tok[1] in ".*·":
            self.i += 1
            e2, f2 = self.factor()
            exps = _combine(exps, e2, 1)
            factor *= f2
        return exps, factor

    def factor(self) -> tuple[dict[str, int], float]:
        tok = self.peek()
        if tok is None:
            raise ValueError("unexpected end")
        self.i += 1
        if tok[0] == "sym":
            if tok[1] not in _SYMBOLS:
                raise ValueError(tok[1])
            exps, factor = _SYMBOLS[tok[1]]
            return {k: v * tok[2] for k, v in exps.items()}, factor ** tok[2]
        if tok[1] == "(":
            inner = self.expr()
            close = self.peek()
            if close is None or close[:2] != ("op", ")"):
                raise ValueError("missing )")
            self.i += 1
            return inner
        raise ValueError(tok[1])


def _combine(a: dict[str, int], b: dict[str, int], sign: int) -> dict[str, int]:
    out = dict(a)
    for k, v in b.items():
        out[k] = out.get(k, 0) + sign * v
    return {k: v for k, v in out.items() if v != 0}


def base_unit(unit: str) -> BaseUnit | None:
    """SI decomposition of the unit string ``unit``, or ``None`` when it is not an expression this module reads.

    Grammar: symbols of :data:`_SYMBOLS` with optional integer exponents (``m2``, ``s^-2``), joined by
    ``.``, ``*`` or ``·`` and divided by ``/`` (left to right), with parentheses.
    """
    try:
        exps, factor = _UnitParser(unit).parse()
    except ValueError:
        return None
    return BaseUnit(exponents=tuple((k, exps[k]) for k in BASE_UNITS if exps.get(k)), factor=factor)


def _num(x: float) -> str:
    return repr(float(x))


def _scalar_variable(parent: ET.Element, v: Variable, vr: int) -> None:
    attrs = {"name": v.name, "valueReference": str(vr)}
    if v.description:
        attrs["description"] = v.description
    attrs["causality"] = v.causality
    if v.causality == "parameter":
        attrs["variability"] = "fixed"
        attrs["initial"] = "exact"
    else:
        attrs["variability"] = "continuous"
        if v.causality == "output":
            attrs["initial"] = "calculated"
    sv = ET.SubElement(parent, "ScalarVariable", attrs)
    real: dict[str, str] = {}
    if v.unit:
        real["unit"] = v.unit
    if v.causality != "output" and v.start is not None:
        real["start"] = _num(v.start)
    for which in ("min", "max"):
        bound = getattr(v, which)
        if bound is not None and math.isfinite(bound):
            real[which] = _num(bound)
    ET.SubElement(sv, "Real", real)


def model_description_xml(
    spec: ModelSpec, guid: str, source_files: tuple[str, ...] = (), step_size: float = DEFAULT_STEP_SIZE
) -> str:
    """The text of ``modelDescription.xml`` for ``spec``.

    ``guid`` must be the one compiled into the binary; ``source_files`` (names under ``sources/``) are
    listed so that a tool can rebuild the binary; ``step_size`` [s] is the DefaultExperiment step.
    """
    if not (step_size > 0 and math.isfinite(step_size)):
        raise ValueError(f"model_description_xml: step_size {step_size!r} must be positive and finite")
    root = ET.Element(
        "fmiModelDescription",
        {
            "fmiVersion": "2.0",
            "modelName": spec.name,
            "guid": guid,
            "description": spec.description,
            "generationTool": "kneecosim fmus pipeline",
            "variableNamingConvention": "flat",
            "numberOfEventIndicators": "0",
        },
    )
    cs = ET.SubElement(
        root,
        "CoSimulation",
        {
            "modelIdentifier": spec.name,
            "needsExecutionTool": "false",
            "canHandleVariableCommunicationStepSize": "true",
            "canInterpolateInputs": "false",
            "maxOutputDerivativeOrder": "0",
            "canRunAsynchronuously": "false",
            "canBeInstantiatedOnlyOncePerProcess": "false",
            "canNotUseMemoryManagementFunctions": "false",
            "canGetAndSetFMUstate": "true",
            "canSerializeFMUstate": "true",
            "providesDirectionalDerivative": "false",
        },
    )
    if source_files:
        files = ET.SubElement(cs, "SourceFiles")
        for name in source_files:
            ET.SubElement(files, "File", {"name": name})

    units = sorted({v.unit for v in spec.variables if v.unit})
    if units:
        defs = ET.SubElement(root, "UnitDefinitions")
        for name in units:
            unit = ET.SubElement(defs, "Unit", {"name": name})
            base = base_unit(name)
            if base is not None:
                attrs = {k: str(e) for k, e in base.exponents}
                if base.factor != 1.0:
                    attrs["factor"] = _num(base.factor)
                ET.SubElement(unit, "BaseUnit", attrs)

    cats = ET.SubElement(root, "LogCategories")
    for name, description in LOG_CATEGORIES:
        ET.SubElement(cats, "Category", {"name": name, "description": description})

    ET.SubElement(root, "DefaultExperiment", {"startTime": "0.0", "stepSize": _num(step_size)})

    mv = ET.SubElement(root, "ModelVariables")
    for vr, v in enumerate(spec.variables):
        _scalar_variable(mv, v, vr)

    ms = ET.SubElement(root, "ModelStructure")
    first_output = len(spec.inputs) + 1  # ModelStructure indices are 1-based positions in ModelVariables
    if spec.outputs:
        outs = ET.SubElement(ms, "Outputs")
        inits = ET.SubElement(ms, "InitialUnknowns")
        for k in range(len(spec.outputs)):
            ET.SubElement(outs, "Unknown", {"index": str(first_output + k)})
            ET.SubElement(inits, "Unknown", {"index": str(first_output + k)})

    ET.indent(root, space="  ")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
