"""The co-simulation master: a fixed-step, multi-rate execution of a :class:`kneecosim.cosim.system.System`
(Gauss-Seidel or Jacobi), with observers, stop conditions and optional real-time pacing.

What each component sees when (the time grid, the data flow, initialisation, observers), and the native
loop that runs the FMU-to-FMU exchange between Python's turns in C (:mod:`kneecosim.cosim.native_loop`,
bit-identical to this module's Python loop): ``docs/architecture.md``, "The master's stepping".
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

import numpy as np

from kneecosim.checks import check_choice, check_int, check_number
from kneecosim.cosim.native_loop import (
    END,
    ERROR,
    FULL,
    NATIVE_LOOP_ENV,
    PENDING,
    PYTHON_STEP,
    STOP,
    NativeBinding,
    NativeLoop,
    RecorderBuffers,
    SlotSpec,
    load_native_loop,
    native_loop_default,
)
from kneecosim.cosim.realtime import RealTimePacer, realtime_scheduling
from kneecosim.cosim.system import System, SystemConfigError, split_signal

Algorithm = Literal["gauss-seidel", "jacobi"]
StopCondition = Callable[["Execution"], bool]

_MAX_SCHEDULE = 100_000  # longest precomputed cycle of "who steps when" (lcm of the step multiples)
_MAX_SPAN = 10_000  # most base steps in one call of the native loop (Ctrl-C is seen between calls)


@runtime_checkable
class Observer(Protocol):
    """Sees the value vector after steps (libcosim's observer)."""

    def attach(self, execution: Execution) -> None:
        """Called once by :meth:`Execution.add_observer`: resolve signal names to indices here."""

    def observe(self, step: int, t: float, values: np.ndarray) -> None:
        """``step`` base steps done, time ``t`` [s]; ``values`` is live: copy what you keep."""


@dataclass(frozen=True)
class RunResult:
    """How a :meth:`Execution.run_until` call ended: ``reason`` is ``"t_end"`` or ``"stop"``."""

    time: float
    steps: int
    reason: Literal["t_end", "stop"]


@dataclass(frozen=True)
class NativeStop:
    """How a stop condition lets the native loop run between its calls (its ``native_stop(execution)``,
    asked at the start of every run; ``None`` there: call it after every base step, in Python).

    ``above``: ``(signal, level)`` pairs; ``call_after``: a component name or ``None``. The promise: after a
    base step in which ``call_after`` did not step (any base step, for ``None``), calling the stop
    condition has no effect and returns whether some ``signal`` exceeds its ``level`` (``value > level``,
    false for NaN). The master then calls it only after the base steps in which ``call_after`` stepped
    (and after any base step Python handles anyway) and tests the thresholds itself after the others, so
    a run stops after the same base step, with the same state, as when it is called after every one."""

    above: tuple[tuple[str, float], ...] = ()
    call_after: str | None = None


@dataclass(frozen=True, slots=True)
class _Slot:
    """One component in the hot loop: everything resolved once to integers, views and bound methods."""

    component: object
    multiple: int
    step: float
    offset: int  # where its outputs start in the value vector
    inputs: np.ndarray | None  # indices into the value vector, one per input; None if no inputs
    gather: bool  # some input is connected, so the inputs must be gathered before every step
    buffer: np.ndarray  # where the inputs are gathered (no allocation per step)
    out: np.ndarray  # this component's outputs: a view of the value vector
    set_inputs: Callable[[np.ndarray], None]
    step_fn: Callable[[float, float], None]
    get_outputs: Callable[[], np.ndarray]
    step_io: StepIO | None  # set_inputs + step + get_outputs in one call, if the component offers it

    def plan(self) -> _Plan:
        """This slot as the hot loop's flat tuple (unpacked in one go instead of attribute by attribute)."""
        return (self.gather, self.inputs, self.buffer, self.set_inputs, self.step_fn, self.step,
                self.get_outputs, self.out, self, self.step_io)


StepIO = Callable[["np.ndarray | None", float, float], np.ndarray]
"""A component's ``step_io(inputs or None, t, h) -> outputs``: its ``set_inputs`` (skipped for ``None``),
``step`` and ``get_outputs`` in one call (:meth:`kneecosim.cosim.fmu_component.FMUComponent.step_io`)."""

_Plan = tuple[bool, "np.ndarray | None", np.ndarray, Callable[[np.ndarray], None], Callable[[float, float], None],
              float, Callable[[], np.ndarray], np.ndarray, _Slot, "StepIO | None"]
"""A slot in the hot loop: (gather, inputs, buffer, set_inputs, step_fn, step, get_outputs, out, slot, step_io)."""


def _step_io_of(comp: object) -> StepIO | None:
    """``comp.step_io`` if it has one and it is equivalent to the three methods: not when any of
    ``set_inputs``/``step``/``get_outputs`` is replaced on the instance (a wrapper that logs or checks the
    calls, as tests and benchmarks do) or overridden by a subclass, since ``step_io`` would bypass it."""
    fn = getattr(comp, "step_io", None)
    if not callable(fn):
        return None
    own = getattr(comp, "__dict__", {})
    if any(name in own for name in ("set_inputs", "step", "get_outputs")):
        return None
    # nor when a subclass overrides one of them below the class that defines step_io
    mro = type(comp).__mro__

    def depth(name: str) -> int:
        return next((i for i, k in enumerate(mro) if name in vars(k)), len(mro))

    if any(depth(name) < depth("step_io") for name in ("set_inputs", "step", "get_outputs")):
        return None
    return fn


class Execution:
    """Runs ``system`` from ``start_time`` [s] with ``algorithm``.

    ``parameters``: per-trial overrides ``{"comp.param": value}`` on top of the system's parameters.
    ``real_time_factor``: ``None`` (as fast as possible) or the simulated seconds per wall second;
    ``pacer``: a :class:`kneecosim.cosim.realtime.RealTimePacer` (or anything with ``reset()``/``wait_next()``)
    to use instead, e.g. one with an injected clock.

    ``native_loop``: run the FMU-to-FMU exchange between Python's turns in C
    (:mod:`kneecosim.cosim.native_loop`; bit-identical results, see :attr:`native_components`); ``False``
    keeps every base step in the Python loop; ``None``: on, unless the environment variable
    ``KNEECOSIM_NATIVE_LOOP`` is ``0`` (for whole programs, e.g. a batch, run the Python loop).

    The system's components, connections and constants are read once, here. One execution per trial:
    a new ``Execution(system)`` re-runs every component's ``setup``, which resets it (FMUs included).
    """

    def __init__(
        self,
        system: System,
        *,
        start_time: float = 0.0,
        algorithm: Algorithm = "gauss-seidel",
        parameters: Mapping[str, float] | None = None,
        real_time_factor: float | None = None,
        pacer: RealTimePacer | None = None,
        native_loop: bool | None = None,
    ) -> None:
        check_choice("algorithm", algorithm, ("gauss-seidel", "jacobi"))
        check_number("start_time", start_time, unit="s")
        if real_time_factor is not None:
            check_number("real_time_factor", real_time_factor, 0.0, low_open=True, hint="or None: as fast as it goes")
        if not system.members:
            raise SystemConfigError("the system has no components")
        self.system = system
        self.algorithm: Algorithm = algorithm
        self.start_time = float(start_time)
        self.base_step = system.base_step
        if real_time_factor is not None and pacer is not None:
            raise ValueError("give real_time_factor or pacer, not both")
        if real_time_factor is not None:
            pacer = RealTimePacer(system.base_step / real_time_factor)
        self.pacer = pacer
        """The real-time pacer (``None``: as fast as possible); its ``overruns`` count late base steps."""
        self.realtime_scheduled: bool | None = None
        """Whether the last paced run got real-time scheduling (None before one)."""
        self._params = self._split_parameters(parameters or {})
        self._layout()
        self._observers: list[tuple[Callable[[int, float, np.ndarray], None], int]] = []
        self._recorders: list[RecorderBuffers | None] = []  # per observer: the recorder the native loop fills
        if native_loop is None:
            native_loop = native_loop_default()
        if not isinstance(native_loop, bool):
            raise TypeError(f"native_loop {native_loop!r} must be True, False or None (the default: "
                            f"on unless ${NATIVE_LOOP_ENV} is 0)")
        self._native_wanted = native_loop
        self._native: NativeLoop | None | bool = None  # None: not planned yet; False: no native loop
        self._native_slots: tuple[tuple[int, object, int, float], ...] = ()  # (slot, component, multiple, step)
        self._native_clocks: tuple[tuple[int, Callable[[float], None], int, float], ...] = ()  # FMU clocks
        self._native_cuts: tuple[tuple[int, int], ...] = ()
        self._native_flush: tuple[bool, ...] = ()  # per residue: its Python part steps an FMU with a clock
        self._observer_plan: tuple[int, tuple[tuple[Callable[[int, float, np.ndarray], None], ...], ...] | None] = \
            (1, ((),))  # (period, observers due after base step j: [j % period]); see _plan_observers
        self._step = 0
        self._initialized = False
        self._failed: BaseException | None = None

    # -- layout: names to indices, once ------------------------------------------------------------

    def _split_parameters(self, overrides: Mapping[str, float]) -> dict[str, dict[str, float]]:
        per: dict[str, dict[str, float]] = {m.name: dict(m.parameters) for m in self.system.members}
        for signal, value in overrides.items():
            comp, par = split_signal(signal)
            if comp not in per:
                raise SystemConfigError(f"parameter {signal!r}: no component {comp!r} (components: {list(per)})")
            declared = getattr(self.system.component(comp), "parameters", None)
            if declared is not None and par not in declared:
                raise SystemConfigError(
                    f"component {comp!r} has no parameter {par!r}; its parameters are {list(declared)}"
                )
            per[comp][par] = float(value)
        return per

    def _layout(self) -> None:
        members = self.system.members
        names: list[str] = []
        out_lo: dict[str, int] = {}
        for m in members:
            out_lo[m.name] = len(names)
            names.extend(f"{m.name}.{o}" for o in m.component.outputs)
        index = {n: i for i, n in enumerate(names)}
        source = {c.dst: c.src for c in self.system.connections}
        held_values: list[float] = []
        pending = []
        for m in members:
            comp = m.component
            start = getattr(comp, "input_start", None)
            start = tuple(start) if start is not None else (0.0,) * len(comp.inputs)
            idx = []
            connected = False
            for k, inp in enumerate(comp.inputs):
                sig = f"{m.name}.{inp}"
                if sig in source:
                    idx.append(index[source[sig]])
                    connected = True
                else:  # held: a slot of its own after all outputs
                    index[sig] = len(names)
                    idx.append(len(names))
                    names.append(sig)
                    held_values.append(self.system.constants.get(sig, float(start[k])))
            for c_sig in (sig for sig in source if sig.startswith(m.name + ".")):
                index[c_sig] = index[source[c_sig]]  # a connected input reads as its source
            pending.append((m, comp, idx, connected))
        self._v = np.zeros(len(names))
        slots = []
        for m, comp, idx, connected in pending:
            lo = out_lo[m.name]
            # gather straight into a component's own input vector when it offers one (saves a copy)
            buf = getattr(comp, "input_buffer", None)
            if not (isinstance(buf, np.ndarray) and buf.dtype == np.float64 and buf.shape == (len(idx),)
                    and buf.flags.c_contiguous and buf.flags.writeable):
                buf = np.zeros(len(idx))
            slots.append(_Slot(
                component=comp,
                multiple=m.multiple,
                step=m.multiple * self.base_step,
                offset=lo,
                inputs=np.array(idx, dtype=np.intp) if idx else None,
                gather=connected,
                buffer=buf,
                out=self._v[lo:lo + len(comp.outputs)],
                set_inputs=comp.set_inputs,
                step_fn=comp.step,
                get_outputs=comp.get_outputs,
                step_io=_step_io_of(comp),
            ))
        self.signals: tuple[str, ...] = tuple(names)
        """Names of the value vector's entries: every output, then every held (unconnected) input."""
        self._index = index
        self._n_outputs = sum(len(m.component.outputs) for m in members)
        self._held = np.array(held_values, dtype=float)
        self._view = self._v.view()
        self._view.flags.writeable = False
        self._slots = tuple(slots)
        period = math.lcm(*(s.multiple for s in slots))
        self._period = period
        # who steps in base step j: _schedule[j % period], precomputed once (None: too long a cycle, the
        # loop filters the slots each step instead); as the hot loop's flat tuples (see _Slot.plan)
        self._schedule = (
            tuple(tuple(s.plan() for s in slots if r % s.multiple == 0) for r in range(period))
            if period <= _MAX_SCHEDULE else None
        )

    def index(self, signal: str) -> int:
        """Position of ``"comp.variable"`` (an output, or an input: its source's or its held slot)."""
        try:
            return self._index[signal]
        except KeyError:
            comp, _ = split_signal(signal)
            known = [s for s in self._index if s.startswith(comp + ".")]
            raise KeyError(f"no signal {signal!r}; signals of {comp!r}: {known or 'none (no such component)'}") \
                from None

    def value(self, signal: str) -> float:
        """Current value of ``"comp.variable"`` (look-up by name: not for the hot loop, use :meth:`index`)."""
        return float(self._v[self.index(signal)])

    @property
    def values(self) -> np.ndarray:
        """The live value vector (read-only view), laid out as :attr:`signals`."""
        return self._view

    @property
    def time(self) -> float:
        """Current simulated time [s]."""
        return self.start_time + self._step * self.base_step

    @property
    def step_count(self) -> int:
        """Base steps done since :meth:`initialize`."""
        return self._step

    # -- observers ---------------------------------------------------------------------------------

    def add_observer(self, observer: Observer | Callable[[int, float, np.ndarray], None],
                     every: int | None = None) -> None:
        """Call ``observer`` at ``t0`` and after every ``every``-th base step (default: its ``every``
        attribute, else 1). ``observer`` is an :class:`Observer` or a function ``(step, t, values)``."""
        n = every if every is not None else getattr(observer, "every", 1)
        check_int(f"observer {observer!r}: every", n, 1, hint="base steps")
        if hasattr(observer, "observe"):
            if hasattr(observer, "attach"):
                observer.attach(self)
            fn = observer.observe
        elif callable(observer):
            fn = observer
        else:
            raise TypeError(f"observer {observer!r} has no observe() method and is not callable")
        self._observers.append((fn, n))
        native = getattr(observer, "native_recorder", None)  # a Recorder whose rows the loop may append
        self._recorders.append(observer if callable(native) and native() else None)
        self._native = None  # re-planned with this observer at the next run
        self._plan_observers()
        if self._initialized:
            fn(self._step, self.time, self._view)

    def _plan_observers(self) -> None:
        """Precompute which observers are due after each base step, in the order they were added (one
        tuple per residue modulo the lcm of their ``every``; ``None`` if that cycle is too long)."""
        period = math.lcm(*(n for _, n in self._observers)) if self._observers else 1
        due = (
            tuple(tuple(fn for fn, n in self._observers if r % n == 0) for r in range(period))
            if period <= _MAX_SCHEDULE else None
        )
        self._observer_plan = (period, due)

    # -- the native loop ---------------------------------------------------------------------------

    @property
    def native_components(self) -> tuple[str, ...]:
        """Names of the components the native loop steps (empty: every base step runs in Python; planned
        at the first step after :meth:`initialize`). The others are stepped by the Python loop."""
        plan = self._native_plan()
        return tuple(comp.name for _, comp, _, _ in self._native_slots) if plan else ()

    def _native_plan(self) -> NativeLoop | None:
        """The native loop of the current set-up and observers (built on first use), or ``None``."""
        plan = self._native
        if plan is None:
            plan = self._native = self._build_native() or False
        elif plan and not all(getattr(comp, "ready", True) for _, comp, _, _ in self._native_slots):
            plan = self._native = False  # closed behind the master's back: Python reports it
        return plan or None

    def _build_native(self) -> NativeLoop | None:
        if not self._native_wanted or self._schedule is None or not self._initialized:
            return None
        fn = load_native_loop()
        if fn is None:
            return None
        specs, natives = [], []
        for k, s in enumerate(self._slots):
            comp = s.component
            # the component says whether (and how) the loop may step it as it steps itself
            bind = getattr(comp, "native_binding", None)
            binding = bind() if callable(bind) else None
            if binding is not None and binding.n_out != s.out.size:
                raise SystemConfigError(f"component {comp.name!r}: its native binding has {binding.n_out} "
                                        f"outputs, the component {s.out.size}")
            # the loop gathers into the component's own input buffer: the one the Python loop uses
            if isinstance(binding, NativeBinding) and s.inputs is not None and s.buffer.ctypes.data != binding.u:
                binding = None
            if binding is not None:
                natives.append((k, comp, s.multiple, s.step))
            specs.append(SlotSpec(multiple=s.multiple, step=s.step, inputs=s.inputs, gather=s.gather,
                                  offset=s.offset, n_out=s.out.size, binding=binding))
        if not natives:
            return None
        recorders = [(rec, n) for (_, n), rec in zip(self._observers, self._recorders, strict=True) if rec]
        due = [(n, 0) for (_, n), rec in zip(self._observers, self._recorders, strict=True) if rec is None]
        native = {k for k, *_ in natives}
        cuts = []
        for r in range(self._period):
            active = [k for k, s in enumerate(self._slots) if r % s.multiple == 0]
            python = [i for i, k in enumerate(active) if k not in native]
            # Gauss-Seidel: the Python loop steps the active slots up to its last non-native one, the
            # native loop the rest of the base step (from slot `first`) and what follows; (0, 0): no
            # Python part (under Jacobi a base step with one runs wholly in Python)
            cuts.append((python[-1] + 1, active[python[-1]] + 1) if python else (0, 0))
        if all(cut for cut, _ in cuts):
            # a Python part in every base step: the loop could only finish each step, which costs about
            # what the Python loop's own calls cost (benchmarks/walker_vs_opensim.py, a Python source)
            return None
        self._native_slots = tuple(natives)
        # FMUs keep a time: (slot, their native_stepped, multiple, step)
        self._native_clocks = tuple((k, c.native_stepped, m, st) for k, c, m, st in natives
                                    if hasattr(c, "native_stepped"))
        self._native_cuts = tuple(cuts)
        clocked = {k for k, *_ in self._native_clocks}
        self._native_flush = tuple(any(k in clocked for k, x in enumerate(self._slots) if r % x.multiple == 0
                                       and k < last) for r, (_, last) in zip(range(self._period), cuts, strict=True))
        # without Python observers, what makes Python due is a stop condition: the loop records the row
        # of that base step itself (the observers come before the stop condition in either loop)
        return NativeLoop(fn, self._v, self.start_time, self.base_step, self.algorithm == "jacobi", specs,
                          recorders, due, record_pending=not due)

    def _native_for(self, stop: StopCondition | None) -> NativeLoop | None:
        """The native loop set for a run with ``stop``, or ``None`` when that run must stay in Python
        (pacing, a stop condition without :class:`NativeStop`, nothing the loop can step)."""
        if self.pacer is not None:
            return None
        thresholds: list[tuple[int, float]] = []
        due: list[tuple[int, int]] = []
        if stop is not None:
            describe = getattr(stop, "native_stop", None)
            if not callable(describe):
                return None
            ns = describe(self)
            if ns is None:  # it must be called after every base step (this run)
                return None
            if not isinstance(ns, NativeStop):
                raise TypeError(f"stop condition {stop!r}: native_stop() returned {ns!r}, not a NativeStop or None")
            for signal, level in ns.above:
                thresholds.append((self.index(signal), float(level)))
            if ns.call_after is not None:
                m = self._multiple_of(ns.call_after)
                due.append((m, 1 % m))  # after base step j with j % m == 0, i.e. count j + 1 ≡ 1 (mod m)
        plan = self._native_plan()
        if plan is not None:
            plan.set_stop(thresholds, due)
        return plan

    def _multiple_of(self, name: str) -> int:
        for s in self._slots:
            if s.component.name == name:
                return s.multiple
        raise SystemConfigError(f"NativeStop.call_after {name!r} is not a component of the system "
                                f"(components: {[m.name for m in self.system.members]})")

    def _native_stepped(self, j: int, failed: int | None = None) -> None:
        """Tell each native component the time its FMU reached after ``j`` base steps (its last step's
        ``t + step``, computed as the Python loop computes it); ``failed``: the slot that failed in base
        step ``j``, after the slots before it had stepped."""
        t0, h = self.start_time, self.base_step
        for k, stepped, m, step in self._native_clocks:
            if failed is not None and k < failed and j % m == 0:
                stepped(t0 + j * h + step)
            elif j > 0:
                stepped(t0 + ((j - 1) // m * m) * h + step)

    # -- running -----------------------------------------------------------------------------------

    def initialize(self) -> None:
        """Set up every component at ``start_time``, make initial outputs consistent, notify observers."""
        t0 = self.start_time
        for s, m in zip(self._slots, self.system.members, strict=True):
            s.component.setup(t0, self._params[m.name])
        v = self._v
        v[self._n_outputs:] = self._held
        for s in self._slots:
            s.out[...] = s.get_outputs()
        # one pass in stepping order; inputs that are only held are set here once and never again
        for s in self._slots:
            if s.inputs is not None:
                s.buffer[...] = v[s.inputs]
                s.set_inputs(s.buffer)
            s.out[...] = s.get_outputs()
        self._step = 0
        self._failed = None
        self._initialized = True
        self._native = None  # the components were set up anew: bind them again
        for fn, _ in self._observers:
            fn(0, t0, self._view)
        if self.pacer is not None:
            self.pacer.reset()

    def step(self) -> float:
        """One base step; returns the new time [s]."""
        self._advance(1, None)
        return self.time

    def run_until(self, t_end: float, stop: StopCondition | None = None) -> RunResult:
        """Step until ``t_end`` [s] (rounded up to the base-step grid) or until ``stop(self)`` is true."""
        if not self._initialized:
            raise RuntimeError("Execution.run_until before initialize()")
        remaining = (t_end - self.time) / self.base_step
        if not math.isfinite(remaining) or remaining < -1e-9:
            raise ValueError(f"t_end {t_end!r} s is before the current time {self.time!r} s")
        n = max(0, math.ceil(remaining - 1e-9))
        done, stopped = self._advance(n, stop)
        return RunResult(time=self.time, steps=done, reason="stop" if stopped else "t_end")

    def _advance(self, n_steps: int, stop: StopCondition | None) -> tuple[int, bool]:
        """:meth:`_advance_loop`; a paced run under real-time scheduling where the OS grants it
        (:func:`~kneecosim.cosim.realtime.realtime_scheduling`, whether granted in :attr:`realtime_scheduled`)."""
        if self.pacer is None:
            return self._advance_loop(n_steps, stop)
        with realtime_scheduling() as granted:
            self.realtime_scheduled = granted
            return self._advance_loop(n_steps, stop)

    def _advance_loop(self, n_steps: int, stop: StopCondition | None) -> tuple[int, bool]:
        """The only stepping loop (pacing, observers and stop included). Returns (steps done, stopped).

        With a native loop (:meth:`_native_for`), each turn first hands the base steps to C, which runs
        them until Python is due (see ``KC_*`` in ``cosim/c/native_loop.c``); the rest of this loop then
        does exactly what it does without one, for the one base step (or its Python part) that needs it."""
        if not self._initialized:
            raise RuntimeError("Execution stepping before initialize()")
        if self._failed is not None:
            raise RuntimeError("the execution failed earlier; create a new Execution") from self._failed
        v, view = self._v, self._view
        take = v.take  # gathers with take(..., out=buffer, mode="clip"): no temporary, no buffering
        schedule, period, slots = self._schedule, self._period, self._slots
        t0, h = self.start_time, self.base_step
        observers = self._observers
        jacobi = self.algorithm == "jacobi"
        pace = self.pacer.wait_next if self.pacer is not None else None
        native = self._native_for(stop)
        cuts, flush = self._native_cuts, self._native_flush
        # the FMUs' clocks (_native_stepped) are told where the native loop left them only before Python code that
        # may look at them runs: observers, the stop condition, the caller, a Python step of a clocked FMU
        clocks = False
        j0 = self._step
        j = j0
        j_end = j0 + n_steps
        s = None
        first = 0  # the native loop's first slot in its first base step (after a Python part)
        if native is not None:
            native.push_rows()
        try:
            t = t0 + j * h
            while j < j_end:
                pending = False
                # a base step with a Python part starts with it (the native loop would return at once)
                if native is not None and (first or not cuts[j % period][0]):
                    reason, done = native.run(j, min(j_end, j + _MAX_SPAN), first)
                    if reason != FULL or done != j:  # FULL before anything of the first step: resume it there
                        first = 0
                    if done != j:
                        clocks = True
                    j = self._step = done
                    t = t0 + j * h
                    if reason == END:
                        continue
                    if reason != PYTHON_STEP:  # (Python components need no row counts; observers pull them)
                        native.pull_rows()  # Python code runs next (or the caller's, after a stop)
                    if reason == STOP:
                        return j - j0, True
                    if reason == FULL:
                        for rec in native.full_recorders():
                            rec._grow()
                        native.push_rows()
                        continue
                    if reason == ERROR:
                        k, call, status = native.failure()
                        clocks = False
                        self._native_stepped(j, failed=k)
                        s = slots[k].plan()
                        slots[k].component.native_failed(call, status, t, slots[k].step)
                    pending = reason == PENDING  # else PYTHON_STEP: base step j has a Python component
                if not pending:
                    active = schedule[j % period] if schedule is not None else \
                        tuple(x.plan() for x in slots if j % x.multiple == 0)
                    if clocks and (jacobi or flush[j % period]):  # Python steps an FMU the loop stepped so far
                        clocks = False
                        self._native_stepped(j)
                    if jacobi:
                        for s in active:
                            if s[0]:
                                take(s[1], out=s[2], mode="clip")
                        stepped = []  # a step_io's outputs (its own buffer, untouched until its next call)
                        for s in active:
                            gather, _, buf, set_inputs, step_fn, step, _, _, _, step_io = s
                            if step_io is not None:
                                stepped.append(step_io(buf if gather else None, t, step))
                                continue
                            if gather:
                                set_inputs(buf)
                            step_fn(t, step)
                            stepped.append(None)
                        for s, y in zip(active, stepped, strict=True):
                            s[7][...] = s[6]() if y is None else y
                    else:
                        cut = None
                        if native is not None:  # the Python part of a base step the native loop finishes
                            cut, first = cuts[j % period]
                            active = active[:cut]
                        for s in active:
                            gather, idx, buf, set_inputs, step_fn, step, get_outputs, out, _, step_io = s
                            if step_io is not None:
                                if gather:
                                    take(idx, out=buf, mode="clip")
                                    out[...] = step_io(buf, t, step)
                                else:
                                    out[...] = step_io(None, t, step)
                                continue
                            if gather:
                                take(idx, out=buf, mode="clip")
                                set_inputs(buf)
                            step_fn(t, step)
                            out[...] = get_outputs()
                        if cut is not None:
                            s = None
                            continue
                    s = None
                    j += 1
                    self._step = j
                    t = t0 + j * h
                if clocks:  # Python's turn: observers or the stop condition (the Python part of a step continued)
                    clocks = False
                    self._native_stepped(j)
                if not (pending and native.record_pending):  # (else no observer is Python's: rows recorded)
                    if native is not None:
                        native.pull_rows()  # (a Python step after a span that ended: the rows are the loop's)
                    # observers may be added during a run (from an observer): the plan is read every step
                    obs_period, due = self._observer_plan
                    for fn in (due[j % obs_period] if due is not None else
                               tuple(fn for fn, every in observers if j % every == 0)):
                        fn(j, t, view)
                    if native is not None:
                        if self._native is None:  # an observer was added: plan anew
                            native = self._native_for(stop)
                            cuts, flush = self._native_cuts, self._native_flush
                        if native is not None:
                            native.push_rows()
                if pace is not None:
                    pace()
                if stop is not None and stop(self):
                    return j - j0, True
        except BaseException as e:
            self._failed = e
            where = f"component {s[8].component.name!r}" if s is not None else "an observer or the stop condition"
            e.add_note(f"in {where} during base step {j} (t = {t0 + j * h:.9g} s)")
            raise
        finally:
            if clocks:
                self._native_stepped(j)
            if native is not None:
                native.pull_rows()
        return j - j0, False


class SignalAbove:
    """A stop condition true once ``signal`` exceeds ``threshold`` (made by :func:`signal_above`); the
    native loop tests it itself (:class:`NativeStop`)."""

    def __init__(self, execution: Execution, signal: str, threshold: float) -> None:
        self.signal = signal
        self.threshold = float(threshold)
        self._i = execution.index(signal)
        self._values = execution.values

    def __call__(self, _execution: Execution) -> bool:
        return bool(self._values[self._i] > self.threshold)

    def native_stop(self, _execution: Execution) -> NativeStop:
        return NativeStop(above=((self.signal, self.threshold),))


def signal_above(execution: Execution, signal: str, threshold: float) -> SignalAbove:
    """A stop condition true once ``signal`` exceeds ``threshold`` (e.g. ``"walker.fallen"``, 0.5)."""
    return SignalAbove(execution, signal, threshold)
