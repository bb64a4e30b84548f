"""An FMI 2.0 co-simulation FMU as a :class:`kneecosim.cosim.component.Component`, with a lean stepping path.

fmpy's :class:`fmpy.fmi2.FMU2Slave` loads the library and does the life-cycle calls (instantiate, set up,
initialise, free); the per-step calls (``fmi2SetReal``, ``fmi2DoStep``, ``fmi2GetReal``) go straight to
the shared library through our own ctypes function objects on buffers allocated once, so a step costs
three foreign calls and no Python list conversions (``benchmarks/master_overhead.py`` measures the gain).
FMUs built by :mod:`kneecosim.fmus.build` also export ``kneecosim_step`` (those three calls made in C, see
``fmus/c/fmi2_wrapper.c``): :meth:`FMUComponent.step_io` then costs a single foreign call, and falls back
to the three standard calls for any other FMU.

An FMU file is extracted to a temporary folder (``kneecosim-<stem>-*``, :mod:`kneecosim.cosim.fmu_cache`) shared
by the instances of the same unchanged file open at the same time; the last one's :meth:`FMUComponent.close` removes
it.
A component that is never closed releases its hold when it is garbage-collected or at interpreter
exit (``weakref.finalize``), and one whose construction fails holds nothing. A process killed with -9
cleans nothing: each folder names its process (:func:`kneecosim.files.mark_owned`), and the next process
to extract an FMU removes the folders of processes that have ended.

Logging: each instance's FMU messages are routed to it (:mod:`kneecosim.cosim.fmu_log`); the last messages are
kept so that an error can say what the FMU complained about. If other code later registers its own
fmpy logger (``fmpy.simulate_fmu(logger=...)``), our messages go there until the next :meth:`setup`.
"""

from __future__ import annotations

import ctypes
import math
import os
import weakref
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2Component,
    fmi2FMUstate,
    fmi2Real,
    fmi2Status,
    fmi2ValueReference,
)
from fmpy.model_description import ModelDescription

from kneecosim.cosim.component import ComponentError
from kneecosim.cosim.fmu_cache import acquire_fmu, release_fmu
from kneecosim.cosim.fmu_log import close_sink, install_logger_proxy, open_sink
from kneecosim.cosim.native_loop import NativeBinding

_HOT_METHODS = ("step_io", "set_inputs", "step", "get_outputs")
FUSED_STEP_FUNCTION = "kneecosim_step"
"""The wrapper's extra export: ``fmi2SetReal`` + ``fmi2DoStep`` + ``fmi2GetReal`` in one foreign call."""
SUBSTEP_COUNTS_FUNCTION = "kneecosim_substep_counts"
"""The wrapper's diagnostic export: how the doSteps ran their substeps (:meth:`FMUComponent.substep_counts`)."""
_STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")


@dataclass(frozen=True)
class FMUVariable:
    """One scalar variable of the FMU as its model description declares it (values in its ``unit``)."""

    name: str
    value_reference: int
    causality: str
    variability: str
    unit: str | None
    start: float | None
    min: float | None
    max: float | None
    description: str


def _float_or_none(text: str | None) -> float | None:
    return None if text is None else float(text)


def _variables(md: ModelDescription, path: Path) -> dict[str, FMUVariable]:
    out: dict[str, FMUVariable] = {}
    for v in md.modelVariables:
        unit = v.unit if v.unit is not None else getattr(v.declaredType, "unit", None)
        if v.causality in ("input", "output", "parameter") and v.type != "Real":
            raise ValueError(
                f"FMU {str(path)!r}: variable {v.name!r} ({v.causality}) is of type {v.type}; "
                "FMUComponent handles Real inputs, outputs and parameters only"
            )
        out[v.name] = FMUVariable(
            name=v.name,
            value_reference=int(v.valueReference),
            causality=str(v.causality),
            variability=str(v.variability),
            unit=unit,
            start=_float_or_none(v.start) if v.type == "Real" else None,
            min=_float_or_none(v.min) if v.type == "Real" else None,
            max=_float_or_none(v.max) if v.type == "Real" else None,
            description=v.description or "",
        )
    return out


# ---------------------------------------------------------------------------------------------- component


class FMUState:
    """An opaque saved FMU state (``fmi2FMUstate``); valid for the instance that made it until freed."""

    __slots__ = ("_owner", "_ptr")

    def __init__(self, owner: FMUComponent, ptr: fmi2FMUstate) -> None:
        self._owner = owner
        self._ptr = ptr


class FMUComponent:
    """An FMI 2.0 co-simulation FMU as a co-simulation component.

    ``path``: the ``.fmu`` file; ``name``: the component's name in a system (``walker``);
    ``instance_name``: the FMU instance name (default ``name``). ``allow_warnings``: accept
    ``fmi2Warning`` from the FMU (the message is kept in :attr:`messages`) instead of raising.

    Inputs, outputs and parameters are the model description's Real variables of that causality, in
    value-reference order. Times in seconds; values in the units the FMU declares (see :attr:`variables`).
    """

    def __init__(self, path: str | os.PathLike[str], name: str, *, instance_name: str | None = None,
                 allow_warnings: bool = False) -> None:
        if not isinstance(name, str) or not name.isidentifier():
            raise ValueError(f"component name {name!r} must be an identifier (letters, digits, _)")
        self.path = Path(path).expanduser().resolve()
        self.name = name
        self.instance_name = instance_name or name
        self.allow_warnings = allow_warnings
        unpacked = acquire_fmu(self.path)
        # released by close(), else when this object is collected or the interpreter exits
        self._release_extraction = weakref.finalize(self, release_fmu, unpacked)
        self._unzip_dir, self.model_description = unpacked.directory, unpacked.model_description
        try:
            self.variables: dict[str, FMUVariable] = _variables(self.model_description, self.path)
        except BaseException:
            self._release_extraction()
            raise

        def of(causality: str) -> tuple[FMUVariable, ...]:
            return tuple(sorted((v for v in self.variables.values() if v.causality == causality),
                                key=lambda v: v.value_reference))

        ins, outs, pars = of("input"), of("output"), of("parameter")
        self.inputs: tuple[str, ...] = tuple(v.name for v in ins)
        self.outputs: tuple[str, ...] = tuple(v.name for v in outs)
        self.parameters: tuple[str, ...] = tuple(v.name for v in pars)
        self.input_start: tuple[float, ...] = tuple(v.start if v.start is not None else 0.0 for v in ins)
        """Start value of each input: what an unconnected input is held at by the master."""

        # buffers shared between numpy (the master's side) and C (the FMU's side)
        n_in, n_out = len(ins), len(outs)
        self._vr_in = (fmi2ValueReference * max(n_in, 1))(*[v.value_reference for v in ins])
        self._vr_out = (fmi2ValueReference * max(n_out, 1))(*[v.value_reference for v in outs])
        self._buf_in = (fmi2Real * max(n_in, 1))()
        self._buf_out = (fmi2Real * max(n_out, 1))()
        self._u = np.ctypeslib.as_array(self._buf_in)[:n_in]
        self._y = np.ctypeslib.as_array(self._buf_out)[:n_out]
        self._n_in = ctypes.c_size_t(n_in)
        self._n_out = ctypes.c_size_t(n_out)
        self._t_c = ctypes.c_double(0.0)  # doStep's arguments, reused every step
        self._h_c = ctypes.c_double(0.0)
        self._true_c = ctypes.c_int(1)
        self._no_inputs_c = ctypes.c_size_t(0)
        self._failed_call = (ctypes.c_int * 1)()  # kneecosim_step's report of which call failed

        self.messages: deque[tuple[int, str, str]] = deque(maxlen=64)
        """The FMU's last logger messages as ``(status, category, message)``."""
        self._env_id, self._callbacks = open_sink(self.messages)
        self._slave: FMU2Slave | None = None
        self._c: ctypes.c_void_p | None = None
        self._states: list[FMUState] = []
        self._initialized = False
        self._closed = False
        self._time = math.nan
        self._t = 0.0  # time of the last call, for error messages
        self._unbind_fast_path()

    # -- life cycle ------------------------------------------------------------------------------

    def setup(self, start_time: float, parameters: Mapping[str, float]) -> None:
        """Instantiate (first call) or reset (later calls) the FMU, set ``parameters`` by name, initialise.

        ``start_time`` [s]. After this call the outputs are those of the initialised FMU.
        """
        if self._closed:
            raise ComponentError(f"FMU {self.name!r}: setup() after close()")
        unknown = sorted(set(parameters) - set(self.parameters))
        if unknown:
            raise ValueError(
                f"FMU {self.name!r} ({self.path.name}) has no parameter {unknown}; "
                f"its parameters are {list(self.parameters)}"
            )
        values: list[tuple[int, float]] = []
        for k, val in parameters.items():
            try:
                x = float(val)
            except (TypeError, ValueError):
                raise ValueError(f"FMU {self.name!r}: parameter {k!r} = {val!r} is not a number") from None
            values.append((self.variables[k].value_reference, x))

        install_logger_proxy()
        self._t = float(start_time)
        if self._slave is None:
            self._instantiate()
        else:
            if self._initialized:
                self._check(self._fmi("fmi2Terminate")(self._c), "fmi2Terminate")
            self._check(self._fmi("fmi2Reset")(self._c), "fmi2Reset")
            self._initialized = False
        self._free_states()
        fmi = self._fmi
        if values:
            vr = (fmi2ValueReference * len(values))(*[v for v, _ in values])
            x = (fmi2Real * len(values))(*[x for _, x in values])
            n = ctypes.c_size_t(len(values))
            self._check(fmi("fmi2SetReal")(self._c, vr, n, x), "fmi2SetReal (parameters)")
        zero = ctypes.c_double(0.0)
        self._check(fmi("fmi2SetupExperiment")(self._c, 0, zero, ctypes.c_double(self._t), 0, zero),
                    "fmi2SetupExperiment")
        self._check(fmi("fmi2EnterInitializationMode")(self._c), "fmi2EnterInitializationMode")
        self._check(fmi("fmi2ExitInitializationMode")(self._c), "fmi2ExitInitializationMode")
        self._initialized = True
        self._time = self._t
        self._bind_fast_path()

    def _instantiate(self) -> None:
        md = self.model_description
        self._slave = FMU2Slave(
            guid=md.guid,
            unzipDirectory=str(self._unzip_dir),
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName=self.instance_name,
        )
        inst = self._fmi("fmi2Instantiate")
        inst.restype = fmi2Component
        resources = (self._unzip_dir / "resources").as_uri().encode()
        c = inst(self.instance_name.encode(), 1, md.guid.encode(), resources, ctypes.byref(self._callbacks),
                 0, 0)
        if not c:
            self._slave.freeLibrary()
            self._slave = None
            raise ComponentError(
                f"FMU {self.name!r} ({self.path.name}): fmi2Instantiate failed; last FMU message: "
                f"{self._last_message()!r}"
            )
        self._c = ctypes.c_void_p(c)
        self._slave.component = c

    def _fmi(self, fname: str) -> ctypes._CFuncPtr:
        """A fresh ctypes function object for ``fname`` (``dll[name]`` is not cached, so we own its types)."""
        assert self._slave is not None
        f = self._slave.dll[fname]
        f.restype = fmi2Status
        return f

    def _bind_fast_path(self) -> None:
        # No argtypes on purpose: every argument is passed as a ready ctypes object of the exact C type
        # (pointer, arrays, size_t, double), which skips ctypes' per-argument conversion and halves the
        # cost of a call. doStep's times go through two preallocated doubles. kneecosim_step (our wrapper's
        # extension, absent from other FMUs) takes the same objects, so step_io is one such call.
        self._set_real = self._fmi("fmi2SetReal")
        self._get_real = self._fmi("fmi2GetReal")
        self._do_step = self._fmi("fmi2DoStep")
        try:
            self._fused_step = self._fmi(FUSED_STEP_FUNCTION)
        except AttributeError:  # not one of our FMUs: step_io makes the three standard calls
            self._fused_step = None

    def _unbind_fast_path(self) -> None:
        # before setup and after close the raw calls would hit no instance (or a freed one): refuse
        def not_ready(*_args: object) -> int:
            state = "closed" if self._closed else "not set up"
            raise ComponentError(f"FMU {self.name!r}: stepping or exchanging values while {state} "
                                 "(call setup() first)")

        self._set_real = self._get_real = self._do_step = self._fused_step = not_ready

    def close(self) -> None:
        """Terminate and free the instance and release the extraction folder (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._unbind_fast_path()
        try:
            if self._slave is not None:
                self._free_states()
                if self._initialized:
                    self._fmi("fmi2Terminate")(self._c)
                free = self._slave.dll["fmi2FreeInstance"]
                free.restype = None
                free.argtypes = [ctypes.c_void_p]
                free(self._c)
                self._slave.freeLibrary()
                self._slave = None
                self._c = None
        finally:
            self._initialized = False
            close_sink(self._env_id)
            self._release_extraction()

    def __enter__(self) -> FMUComponent:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        # a forgotten close() must not leak the instance; errors at interpreter exit are moot
        try:
            self.close()
        except Exception:
            pass

    # -- the hot path ----------------------------------------------------------------------------

    @property
    def input_buffer(self) -> np.ndarray:
        """The input vector shared with C: a master may gather inputs straight into it, then pass it to
        :meth:`set_inputs` (which then skips the copy)."""
        return self._u

    def set_inputs(self, values: np.ndarray) -> None:
        """Set all inputs (in the order of :attr:`inputs`, FMU units) with one ``fmi2SetReal``."""
        if values is not self._u:
            self._u[:] = values
        s = self._set_real(self._c, self._vr_in, self._n_in, self._buf_in)
        if s:
            self._t = self._time
            self._status_error("fmi2SetReal", s)

    def step(self, t: float, h: float) -> None:
        """``fmi2DoStep`` from ``t`` by ``h`` [s]."""
        self._t_c.value = t
        self._h_c.value = h
        s = self._do_step(self._c, self._t_c, self._h_c, self._true_c)
        if s:
            self._t = t
            self._status_error("fmi2DoStep", s)
        self._time = t + h

    def get_outputs(self) -> np.ndarray:
        """All outputs via one ``fmi2GetReal``; the returned array is a view the next call overwrites."""
        s = self._get_real(self._c, self._vr_out, self._n_out, self._buf_out)
        if s:
            self._t = self._time
            self._status_error("fmi2GetReal", s)
        return self._y

    def substep_counts(self) -> tuple[int, int] | None:
        """How this instance's steps ran their internal substeps since it was instantiated, as the wrapper's
        ``kneecosim_substep_counts`` reports them: (composed calls, each covering a group of substeps in one,
        substeps run one by one); ``None`` for an FMU without that extension."""
        if self._c is None:
            raise ComponentError(f"FMU {self.name!r}: no instance (call setup() first)")
        try:
            counts = self._fmi(SUBSTEP_COUNTS_FUNCTION)
        except AttributeError:
            return None
        composed, explicit = ctypes.c_longlong(0), ctypes.c_longlong(0)
        self._check(counts(self._c, ctypes.byref(composed), ctypes.byref(explicit)), SUBSTEP_COUNTS_FUNCTION)
        return composed.value, explicit.value

    @property
    def has_fused_step(self) -> bool:
        """Whether the set-up FMU exports ``kneecosim_step``, i.e. :meth:`step_io` is one foreign call
        (``False`` before :meth:`setup` and after :meth:`close`)."""
        return self._initialized and self._fused_step is not None

    def step_io(self, values: np.ndarray | None, t: float, h: float) -> np.ndarray:
        """:meth:`set_inputs` (``values``; ``None``: keep the inputs as they are), :meth:`step` from ``t``
        by ``h`` [s] and :meth:`get_outputs`, in one foreign call when the FMU exports ``kneecosim_step``.

        Same results, same errors (raised as :meth:`set_inputs`, :meth:`step` or :meth:`get_outputs` would
        raise them) and the same returned view as the three methods called one after another.
        """
        fused = self._fused_step
        if fused is None:
            if values is not None:
                self.set_inputs(values)
            self.step(t, h)
            return self.get_outputs()
        if values is None:
            n_in = self._no_inputs_c
        else:
            if values is not self._u:
                self._u[:] = values
            n_in = self._n_in
        self._t_c.value = t
        self._h_c.value = h
        s = fused(self._c, self._vr_in, n_in, self._buf_in, self._t_c, self._h_c, self._vr_out, self._n_out,
                  self._buf_out, self._failed_call)
        if s:
            return self._fused_step_failed(s, t, h)
        self._time = t + h
        return self._y

    def _fused_step_failed(self, status: int, t: float, h: float) -> np.ndarray:
        """``kneecosim_step`` stopped at a call that did not return fmi2OK: raise as that call's method
        would, or (an accepted warning) make the remaining calls as the three-call path would."""
        failed = self._failed_call[0]
        if failed == 1:
            self._t = self._time
            self._status_error("fmi2SetReal", status)
            self.step(t, h)
            return self.get_outputs()
        if failed == 2:
            self._t = t
            self._status_error("fmi2DoStep", status)
            self._time = t + h
            return self.get_outputs()
        self._time = t + h
        self._t = self._time
        self._status_error("fmi2GetReal", status)
        return self._y

    # -- the master's native loop ------------------------------------------------------------------

    def native_binding(self) -> NativeBinding | None:
        """The addresses the master's native loop (:mod:`kneecosim.cosim.native_loop`) steps this FMU with,
        making the very calls :meth:`step_io` makes on the same buffers; ``None`` before :meth:`setup`,
        after :meth:`close`, and when :meth:`step_io`, :meth:`set_inputs`, :meth:`step` or
        :meth:`get_outputs` is replaced (on the instance or by a subclass), since the loop would bypass it."""
        if not self._initialized or self._closed or self._slave is None:
            return None
        cls = type(self)
        for name in _HOT_METHODS:
            if name in self.__dict__ or getattr(cls, name) is not getattr(FMUComponent, name):
                return None

        def addr(obj: object) -> int:
            return ctypes.cast(obj, ctypes.c_void_p).value or 0

        return NativeBinding(
            instance=self._c.value or 0, set_real=addr(self._set_real), do_step=addr(self._do_step),
            get_real=addr(self._get_real), fused=addr(self._fused_step) if self._fused_step is not None else 0,
            vr_in=ctypes.addressof(self._vr_in), n_in=self._n_in.value, u=ctypes.addressof(self._buf_in),
            vr_out=ctypes.addressof(self._vr_out), n_out=self._n_out.value, y=ctypes.addressof(self._buf_out),
            failed_call=ctypes.addressof(self._failed_call), allow_warnings=bool(self.allow_warnings))

    @property
    def ready(self) -> bool:
        """Whether the FMU is set up and not closed (a native binding is valid only while it is)."""
        return self._initialized and not self._closed

    def native_stepped(self, time: float) -> None:
        """The native loop stepped this FMU up to ``time`` [s] (what :attr:`time` reports)."""
        self._time = time

    def native_failed(self, call: int, status: int, t: float, h: float) -> None:
        """Raise, for a step from ``t`` by ``h`` [s] the native loop made, the error :meth:`step_io` raises
        when its ``call`` (1 ``fmi2SetReal``, 2 ``fmi2DoStep``, 3 ``fmi2GetReal``) returned ``status``."""
        if call not in (1, 2, 3):
            raise ValueError(f"FMU {self.name!r}: native call {call!r} is not 1, 2 or 3")
        self._time = t + h if call == 3 else t
        self._t = self._time
        self._status_error(("fmi2SetReal", "fmi2DoStep", "fmi2GetReal")[call - 1], status)
        raise ComponentError(f"FMU {self.name!r}: the native loop reported status {status} of call {call}, "
                             "which this component accepts")

    # -- state -----------------------------------------------------------------------------------

    def get_state(self) -> FMUState:
        """Save the FMU's full state (``fmi2GetFMUstate``); restore it with :meth:`set_state`."""
        self._require_initialized("get_state")
        ptr = fmi2FMUstate()
        get = self._fmi("fmi2GetFMUstate")
        self._check(get(self._c, ctypes.byref(ptr)), "fmi2GetFMUstate")
        st = FMUState(self, ptr)
        self._states.append(st)
        return st

    def set_state(self, state: FMUState) -> None:
        """Restore a state saved by :meth:`get_state` of this instance (``fmi2SetFMUstate``)."""
        self._require_initialized("set_state")
        if not isinstance(state, FMUState) or state._owner is not self or state not in self._states:
            raise ValueError(f"FMU {self.name!r}: set_state needs a live state saved by this instance")
        self._check(self._fmi("fmi2SetFMUstate")(self._c, state._ptr), "fmi2SetFMUstate")

    def free_state(self, state: FMUState) -> None:
        """Release a saved state (also done for all states by :meth:`setup` and :meth:`close`)."""
        if state in self._states:
            self._states.remove(state)
            self._fmi("fmi2FreeFMUstate")(self._c, ctypes.byref(state._ptr))

    def _free_states(self) -> None:
        for st in list(self._states):
            self.free_state(st)

    # -- errors ----------------------------------------------------------------------------------

    @property
    def time(self) -> float:
        """Time the FMU has reached [s] (NaN before :meth:`setup`)."""
        return self._time

    def _require_initialized(self, what: str) -> None:
        if not self._initialized:
            raise ComponentError(f"FMU {self.name!r}: {what}() before setup()")

    def _last_message(self) -> str:
        return self.messages[-1][2] if self.messages else "(none)"

    def _check(self, status: int, function: str) -> None:
        if status:
            self._status_error(function, status)

    def _status_error(self, function: str, status: int) -> None:
        if status == 1 and self.allow_warnings:
            return
        label = _STATUS[status] if 0 <= status < len(_STATUS) else f"illegal status {status}"
        raise ComponentError(
            f"FMU {self.name!r} ({self.path.name}): {function} returned {label} at t = {self._t:.9g} s; "
            f"last FMU message: {self._last_message()!r}"
        )

    def __repr__(self) -> str:
        return f"FMUComponent({str(self.path)!r}, {self.name!r})"
