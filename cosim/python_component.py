"""Controllers written in Python as co-simulation components.

Two ways in:

- subclass :class:`PythonComponent`, declare ``inputs``/``outputs`` (and ``parameters``), and implement
  :meth:`PythonComponent.step`, reading ``self.u`` and writing ``self.y`` (numpy vectors in the order
  of ``inputs`` and ``outputs``); override :meth:`PythonComponent.setup` (calling ``super().setup``)
  to reset internal state for a new trial;
- wrap a plain function ``fn(t, h, u) -> y`` with :class:`FunctionComponent`;
- a prescribed sequence of outputs: :class:`SampledSource` (which the master's native loop steps in C).

Timing contract (the same as an FMU's): ``step(t, h)`` is called with the inputs the master sampled
for time ``t``; the outputs written then are what the master hands on until the next step. A
discrete controller therefore computes its command from the sample at ``t`` and that command is held
(zero-order hold) over ``[t, t + h)``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np

from kneecosim.cosim.native_loop import SamplesBinding


def _names(what: str, owner: str, names: Sequence[str]) -> tuple[str, ...]:
    out = tuple(names)
    bad = [n for n in out if not isinstance(n, str) or not n.isidentifier()]
    if bad:
        raise ValueError(f"component {owner!r}: {what} names {bad} are not identifiers")
    dup = sorted({n for n in out if out.count(n) > 1})
    if dup:
        raise ValueError(f"component {owner!r}: duplicate {what} names {dup}")
    return out


class PythonComponent:
    """Base class of a component implemented in Python (a libcosim "slave" living in this process).

    Class attributes (or constructor arguments) ``inputs``, ``outputs``, ``parameters`` name the
    variables; ``input_start``/``output_start`` give the values before the first step (zeros by
    default): ``input_start`` is what the master holds an unconnected input at.
    """

    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    parameters: tuple[str, ...] = ()
    input_start: tuple[float, ...] | None = None
    output_start: tuple[float, ...] | None = None

    def __init__(
        self,
        name: str,
        *,
        inputs: Sequence[str] | None = None,
        outputs: Sequence[str] | None = None,
        parameters: Sequence[str] | None = None,
        input_start: Sequence[float] | None = None,
        output_start: Sequence[float] | None = None,
    ) -> None:
        if not isinstance(name, str) or not name.isidentifier():
            raise ValueError(f"component name {name!r} must be an identifier (letters, digits, _)")
        self.name = name
        self.inputs = _names("input", name, self.inputs if inputs is None else inputs)
        self.outputs = _names("output", name, self.outputs if outputs is None else outputs)
        self.parameters = _names("parameter", name, self.parameters if parameters is None else parameters)
        clash = sorted(set(self.inputs) & set(self.outputs))
        if clash:
            raise ValueError(f"component {name!r}: names {clash} are both inputs and outputs")
        self.input_start = self._start("input_start", input_start, self.input_start, len(self.inputs))
        self.output_start = self._start("output_start", output_start, self.output_start, len(self.outputs))
        self.u = np.array(self.input_start, dtype=float)
        """Current inputs, in the order of :attr:`inputs`."""
        self.y = np.array(self.output_start, dtype=float)
        """Current outputs, in the order of :attr:`outputs`; written by :meth:`step`."""
        self.parameter_values: dict[str, float] = {}
        """The parameters given to the last :meth:`setup`."""
        self.start_time = 0.0

    def _start(self, what: str, given: Sequence[float] | None, default: Sequence[float] | None,
               n: int) -> tuple[float, ...]:
        vals = given if given is not None else default
        if vals is None:
            return (0.0,) * n
        out = tuple(float(v) for v in vals)
        if len(out) != n:
            raise ValueError(f"component {self.name!r}: {what} has {len(out)} values, expected {n}")
        return out

    def setup(self, start_time: float, parameters: Mapping[str, float]) -> None:
        """Reset inputs/outputs to their start values and store ``parameters`` (checked against names).

        Subclasses that keep state override this, call ``super().setup(start_time, parameters)``
        first and then reset their own state.
        """
        unknown = sorted(set(parameters) - set(self.parameters))
        if unknown:
            raise ValueError(
                f"component {self.name!r} has no parameter {unknown}; its parameters are {list(self.parameters)}"
            )
        self.parameter_values = {k: float(v) for k, v in parameters.items()}
        self.start_time = float(start_time)
        self.u[:] = self.input_start
        self.y[:] = self.output_start

    @property
    def input_buffer(self) -> np.ndarray:
        """:attr:`u` itself: a master may gather the inputs straight into it (see :meth:`set_inputs`)."""
        return self.u

    def set_inputs(self, values: np.ndarray) -> None:
        """Copy the inputs (order of :attr:`inputs`) into :attr:`u` (nothing to do if ``values`` is ``u``)."""
        if values is not self.u:
            self.u[:] = values

    def step(self, t: float, h: float) -> None:
        """Advance from ``t`` by ``h`` [s]: read :attr:`u`, write :attr:`y`. Subclasses implement this."""
        raise NotImplementedError(f"{type(self).__name__} must implement step(t, h)")

    def get_outputs(self) -> np.ndarray:
        """The output vector :attr:`y` itself (the caller copies it)."""
        return self.y

    def close(self) -> None:
        """Nothing to release by default."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"


class FunctionComponent(PythonComponent):
    """A component made of a plain function ``fn(t, h, u) -> y``.

    ``u`` is the input vector (order of ``inputs``, do not keep it); ``y`` must have one value per
    output. ``t``, ``h`` in seconds. A function of a different shape or non-numeric result raises
    a :class:`ValueError` naming the component.
    """

    def __init__(
        self,
        name: str,
        fn: Callable[[float, float, np.ndarray], Sequence[float] | np.ndarray],
        *,
        inputs: Sequence[str],
        outputs: Sequence[str],
        input_start: Sequence[float] | None = None,
        output_start: Sequence[float] | None = None,
    ) -> None:
        if not callable(fn):
            raise TypeError(f"component {name!r}: fn {fn!r} is not callable")
        super().__init__(name, inputs=inputs, outputs=outputs, parameters=(), input_start=input_start,
                         output_start=output_start)
        self.fn = fn

    def step(self, t: float, h: float) -> None:
        y = self.fn(t, h, self.u)
        try:
            arr = np.asarray(y, dtype=float)
        except (ValueError, TypeError):
            arr = None
        # a scalar would broadcast silently over several outputs, so the shape is checked exactly
        if arr is None or not (arr.shape == self.y.shape or (arr.ndim == 0 and self.y.size == 1)):
            raise ValueError(
                f"component {self.name!r}: fn returned {y!r} at t = {t} s; expected {len(self.outputs)} "
                f"numbers for outputs {list(self.outputs)}"
            )
        self.y[:] = arr


class SampledSource(PythonComponent):
    """A source of tabulated outputs: at its k-th step (k = 0, 1, ... since :meth:`setup`) its outputs
    become ``samples[k]`` (the last row once past the end), held until its next step; e.g. a prescribed
    torque sequence, one row per step of the component (units as its outputs).

    ``samples``: shape (steps, outputs), or (steps,) for one output. The master's native loop steps it in C
    (:meth:`native_binding`), so a system of FMUs fed by it runs without Python between its steps."""

    def __init__(self, name: str, samples: Sequence[Sequence[float]] | Sequence[float] | np.ndarray, *,
                 outputs: Sequence[str], output_start: Sequence[float] | None = None) -> None:
        super().__init__(name, inputs=(), outputs=outputs, parameters=(), output_start=output_start)
        try:
            table = np.array(samples, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"component {name!r}: samples are not numbers") from None
        if table.ndim == 1 and len(self.outputs) == 1:
            table = table[:, None]
        if table.ndim != 2 or table.shape[1] != len(self.outputs) or table.shape[0] < 1:
            raise ValueError(f"component {name!r}: samples have shape {table.shape}; expected (steps >= 1, "
                             f"{len(self.outputs)}) for outputs {list(self.outputs)}")
        self.samples = np.ascontiguousarray(table)
        self.samples.flags.writeable = False
        self._count = np.zeros(1, dtype=np.int64)  # steps taken: shared with the native loop

    def setup(self, start_time: float, parameters: Mapping[str, float]) -> None:
        super().setup(start_time, parameters)
        self._count[0] = 0

    def step(self, t: float, h: float) -> None:
        k = int(self._count[0])
        self.y[:] = self.samples[min(k, len(self.samples) - 1)]
        self._count[0] = k + 1

    def native_binding(self) -> SamplesBinding | None:
        """The table for the master's native loop, which then takes the rows as :meth:`step` does; ``None``
        when ``step`` or ``get_outputs`` is replaced (on the instance or by a subclass)."""
        for name in ("step", "get_outputs", "set_inputs"):
            if name in vars(self) or getattr(type(self), name) is not getattr(SampledSource, name):
                return None
        return SamplesBinding(samples=self.samples.ctypes.data, n_samples=len(self.samples),
                              n_out=len(self.outputs), y=self.y.ctypes.data, count=self._count.ctypes.data)
