"""What the FMU pipeline needs from a model: its variables and three CasADi functions.

A model (``models/actuator.py``, ``models/walker.py``) describes itself as a :class:`ModelSpec`; the
pipeline in :mod:`kneecosim.fmus.build` turns any spec into an FMI 2.0 co-simulation FMU, so one wrapper serves
every model. The contract of the three functions:

- ``init(p) -> x0``: the initial state (length ``n_states``) from the parameter vector ``p``.
- ``step(x, u, p, h) -> x_next``: one internal integration step of ``h`` seconds. The model owns the
  integration scheme (semi-implicit Euler, RK4, ...) and any discrete state (FSM phases are just
  entries of ``x``), so the wrapper only loops this function inside ``doStep``.
- ``output(x, u, p) -> y``: the outputs (length ``len(outputs)``) at the current state and inputs.
- optionally ``multistep(x, u, p, h) -> (x_next, explicit)``: ``multistep_substeps`` steps of ``step`` in one
  call (the inputs are held over a ``doStep``), equal to them up to rounding wherever ``explicit`` is 0. Where
  the model cannot vouch for that (``explicit`` non-zero: e.g. a limit could act within the steps) the wrapper
  discards the result and runs the steps one by one with ``step``, so ``step`` stays the definition.

Inputs, outputs and parameters are ordered as listed; that order is the vector layout of ``u``, ``y``
and ``p`` in the three functions and it also fixes the FMI value references (see :func:`value_references`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import casadi as ca

Causality = Literal["input", "output", "parameter"]


@dataclass(frozen=True)
class Variable:
    """One scalar FMU variable (always ``Real``).

    ``start`` is required for inputs and parameters. ``min``/``max`` bound what a user may set: the
    FMU refuses a parameter or input outside them with ``fmi2Error`` and a logger message.
    """

    name: str
    causality: Causality
    unit: str
    description: str
    start: float | None = None
    min: float | None = None
    max: float | None = None

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"variable name {self.name!r} is not a C identifier")
        if self.causality not in ("input", "output", "parameter"):
            raise ValueError(
                f"variable {self.name!r}: causality {self.causality!r} is not one of input, output, parameter"
            )
        if self.causality != "output":
            if self.start is None or not math.isfinite(self.start):
                raise ValueError(f"variable {self.name!r}: an {self.causality} needs a finite start value")
            if self.min is not None and self.start < self.min:
                raise ValueError(f"variable {self.name!r}: start {self.start} is below min {self.min}")
            if self.max is not None and self.start > self.max:
                raise ValueError(f"variable {self.name!r}: start {self.start} is above max {self.max}")
        if self.min is not None and self.max is not None and self.min > self.max:
            raise ValueError(f"variable {self.name!r}: min {self.min} is above max {self.max}")


@dataclass(frozen=True)
class ModelSpec:
    """A model as the FMU pipeline sees it. See the module docstring for the function contract."""

    name: str
    description: str
    inputs: tuple[Variable, ...]
    outputs: tuple[Variable, ...]
    parameters: tuple[Variable, ...]
    state_names: tuple[str, ...]
    init: ca.Function
    step: ca.Function
    output: ca.Function
    internal_step: float
    """Largest internal integration step [s]; ``doStep`` uses ``ceil(H / internal_step)`` equal substeps."""
    version: str = "1"
    """Bumped by the model when its equations change in a way the spec's text does not show."""
    sources: tuple[str, ...] = field(default_factory=tuple)
    """Files whose content the FMU depends on beyond the spec (e.g. the ``.osim``); part of the cache key."""
    multistep: ca.Function | None = None
    """Optional: ``multistep_substeps`` internal steps in one call (see the module docstring)."""
    multistep_substeps: int = 0
    """Internal steps one ``multistep`` call covers (0 when there is none)."""

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"model name {self.name!r} is not a C identifier")
        names = [v.name for v in self.variables]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"model {self.name!r}: duplicate variable names {dup}")
        for v, want in [(v, "input") for v in self.inputs] + [(v, "output") for v in self.outputs] + [
            (v, "parameter") for v in self.parameters
        ]:
            if v.causality != want:
                raise ValueError(f"model {self.name!r}: {v.name!r} is listed as {want} but is {v.causality}")
        if not (self.internal_step > 0 and math.isfinite(self.internal_step)):
            raise ValueError(f"model {self.name!r}: internal_step {self.internal_step} must be positive")
        if (self.multistep is None) != (self.multistep_substeps == 0) or self.multistep_substeps < 0:
            raise ValueError(
                f"model {self.name!r}: multistep and multistep_substeps go together (a function and a count >= 1; "
                f"or None and 0); got {self.multistep!r} and {self.multistep_substeps!r}"
            )
        n, nu, ny, npar = len(self.state_names), len(self.inputs), len(self.outputs), len(self.parameters)
        expect = {
            "init": ([npar], [n]),
            "step": ([n, nu, npar, 1], [n]),
            "output": ([n, nu, npar], [ny]),
        }
        if self.multistep is not None:
            expect["multistep"] = ([n, nu, npar, 1], [n, 1])
        for fname, (ins, outs) in expect.items():
            f: ca.Function = getattr(self, fname)
            got_in = [f.size1_in(i) * f.size2_in(i) for i in range(f.n_in())]
            got_out = [f.size1_out(i) * f.size2_out(i) for i in range(f.n_out())]
            if got_in != ins or got_out != outs:
                raise ValueError(
                    f"model {self.name!r}: function {fname} has input sizes {got_in} and output sizes "
                    f"{got_out}; expected {ins} and {outs}"
                )

    @property
    def variables(self) -> tuple[Variable, ...]:
        """All variables in value-reference order: inputs, outputs, parameters."""
        return self.inputs + self.outputs + self.parameters

    @property
    def n_states(self) -> int:
        return len(self.state_names)


def value_references(spec: ModelSpec) -> dict[str, int]:
    """FMI value reference of each variable: its index in :attr:`ModelSpec.variables`."""
    return {v.name: i for i, v in enumerate(spec.variables)}
