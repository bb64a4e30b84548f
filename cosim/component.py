"""The one interface every co-simulation component implements (libcosim's "slave").

The master owns the data flow: before a component steps it writes the component's inputs with
:meth:`Component.set_inputs` (a float vector in the order of :attr:`Component.inputs`), calls
:meth:`Component.step`, and reads :meth:`Component.get_outputs` (in the order of
:attr:`Component.outputs`). Vectors instead of per-name calls keep the master's hot loop free of
dictionary look-ups; names are resolved once, when the system is built.

Implementations: :class:`kneecosim.cosim.fmu_component.FMUComponent` (an FMI 2.0 co-simulation FMU through
fmpy), :class:`kneecosim.cosim.python_component.PythonComponent` (a controller written in Python) and
:class:`kneecosim.cosim.hil.HILAdapter` (hardware over UDP).

Optional: a component may also offer ``step_io(values | None, t, h) -> outputs``, the three calls in one
(``set_inputs`` skipped for ``None``), with the same results and errors; the master then steps it with
that (:meth:`kneecosim.cosim.fmu_component.FMUComponent.step_io`: one foreign call instead of three). It is not
part of the protocol: components without it are stepped with the three methods.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol, runtime_checkable

import numpy as np


class ComponentError(RuntimeError):
    """A component failed in a way the trial cannot continue from (the message says which and why)."""


class DeviceUnavailable(ComponentError):
    """No device answered when a hardware adapter opened its session: the bench is away (not a wrong setting), as
    a device lost later is; a run cannot be done now, and may be once it is back."""


class SystemConfigError(ValueError):
    """A system description that cannot be run (the message names the offending item)."""


@runtime_checkable
class Component(Protocol):
    """A co-simulation slave. Times in seconds."""

    name: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]

    def setup(self, start_time: float, parameters: Mapping[str, float]) -> None:
        """Prepare to step from ``start_time`` with the given parameter values (names as the component's)."""

    def set_inputs(self, values: np.ndarray) -> None:
        """Set all inputs at once, in the order of :attr:`inputs`."""

    def step(self, t: float, h: float) -> None:
        """Advance from time ``t`` by ``h`` seconds."""

    def get_outputs(self) -> np.ndarray:
        """All outputs, in the order of :attr:`outputs` (a fresh array or one the caller must not keep)."""

    def close(self) -> None:
        """Release resources; the component cannot be stepped afterwards."""
