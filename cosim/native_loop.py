"""The master's FMU-to-FMU inner loop in C (``cosim/c/native_loop.c``): its build, its ctypes layout and
the object through which :class:`kneecosim.cosim.master.Execution` drives it.

Between two base steps in which Python must run (a Python component steps, a Python observer or a
stop condition's Python check is due), the execution hands the base steps to one foreign call: for
each base step, for each FMU in the master's order, gather its inputs from the value vector, set them,
``fmi2DoStep``, get its outputs, then append the due recorders' rows and test the threshold stop
conditions. What the loop may do and when it returns: ``docs/architecture.md``, "The master's stepping".

The library is compiled on first use (or by ``kneecosim build``) into :func:`native_loop_dir`, cached
by a hash of its source, the compiler and the flags (:func:`kneecosim.fmus.build.build_shared_library`).
When it cannot be built or loaded, executions run the Python loop (one warning says why).
"""

from __future__ import annotations

import ctypes
import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

SOURCE = Path(__file__).resolve().parent / "c" / "native_loop.c"
LIBRARY_NAME = "kneecosim_native_loop"
# t0 + j·h must round as Python rounds it (no fused multiply-add), so that times are bit-identical
EXTRA_FLAGS = ("-ffp-contract=off",)
NATIVE_LOOP_ENV = "KNEECOSIM_NATIVE_LOOP"
"""Environment variable: ``0`` makes executions run the Python loop unless told otherwise."""
NATIVE_DIR_ENV = "KNEECOSIM_NATIVE_DIR"
"""Environment variable naming the folder of the compiled loop (default: the user's cache folder)."""

# return codes of kneecosim_loop_run (KC_* in the C source)
END, PYTHON_STEP, PENDING, STOP, FULL, ERROR = range(6)
FMI_CALLS = {1: "fmi2SetReal", 2: "fmi2DoStep", 3: "fmi2GetReal"}

_log = logging.getLogger("kneecosim.cosim.native_loop")

_p = ctypes.c_void_p
_i64 = ctypes.c_int64
_f64 = ctypes.c_double


class _Slot(ctypes.Structure):
    _fields_ = [("native", _i64), ("kind", _i64), ("multiple", _i64), ("step", _f64), ("instance", _p),
                ("set_real", _p),
                ("do_step", _p), ("get_real", _p), ("fused", _p), ("vr_in", _p), ("n_in", _i64), ("u", _p),
                ("vr_out", _p), ("n_out", _i64), ("y", _p), ("in_index", _p), ("gather", _i64),
                ("out_offset", _i64), ("allow_warnings", _i64), ("failed_call", _p), ("samples", _p),
                ("n_samples", _i64), ("count", _p)]


class _Record(ctypes.Structure):
    _fields_ = [("index", _p), ("n_signals", _i64), ("every", _i64), ("time", _p), ("data", _p),
                ("capacity", _i64), ("rows", _i64)]


class _Threshold(ctypes.Structure):
    _fields_ = [("index", _i64), ("level", _f64)]


class _Due(ctypes.Structure):
    _fields_ = [("period", _i64), ("residue", _i64)]


class _Loop(ctypes.Structure):
    _fields_ = [("v", _p), ("t0", _f64), ("h", _f64), ("jacobi", _i64), ("n_slots", _i64), ("slots", _p),
                ("n_records", _i64), ("records", _p), ("n_thresholds", _i64), ("thresholds", _p),
                ("n_due", _i64), ("due", _p), ("record_pending", _i64), ("j_end", _i64), ("first", _i64),
                ("step", _i64), ("reason", _i64), ("failed_slot", _i64),
                ("failed_call", _i64), ("failed_status", _i64)]


@dataclass(frozen=True)
class NativeBinding:
    """What the loop needs to step one FMU instance as its component's ``step_io`` does: the addresses of
    the FMI functions in the library fmpy loaded (``fused``: ``kneecosim_step``, 0 when the FMU lacks
    it), of the instance and of the component's own value-reference and value buffers."""

    instance: int
    set_real: int
    do_step: int
    get_real: int
    fused: int
    vr_in: int
    n_in: int
    u: int
    vr_out: int
    n_out: int
    y: int
    failed_call: int
    allow_warnings: bool


@dataclass(frozen=True)
class SamplesBinding:
    """A table of outputs the loop steps as :class:`kneecosim.cosim.python_component.SampledSource` does:
    at its k-th step the outputs become row ``min(k, n_samples - 1)``; addresses of the table (row-major,
    ``n_samples`` x ``n_out``), of the component's output vector and of its step counter (int64)."""

    samples: int
    n_samples: int
    n_out: int
    y: int
    count: int


def native_loop_default() -> bool:
    """Whether an execution uses the native loop when not told: yes, unless ``$KNEECOSIM_NATIVE_LOOP`` is ``0``."""
    return os.environ.get(NATIVE_LOOP_ENV, "1").strip() != "0"


def native_loop_dir() -> Path:
    """Folder of the compiled loop: ``$KNEECOSIM_NATIVE_DIR``, else ``$XDG_CACHE_HOME/kneecosim/native``
    (default ``~/.cache/kneecosim/native``)."""
    given = os.environ.get(NATIVE_DIR_ENV)
    if given:
        return Path(given).expanduser()
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(cache) / "kneecosim" / "native"


def build_native_loop(out_dir: Path | None = None) -> Path:
    """The compiled loop (``<name>-<hash>.so`` in ``out_dir``, default :func:`native_loop_dir`), built now
    unless it is already there. Raises :class:`kneecosim.fmus.build.FMUBuildError` with the compiler's output."""
    from kneecosim.fmus.build import build_shared_library

    return build_shared_library(LIBRARY_NAME, [SOURCE], out_dir or native_loop_dir(), extra_flags=EXTRA_FLAGS)


_loaded: list[ctypes._CFuncPtr | None] = []  # [] not tried yet; [None] unavailable; [fn] loaded


def load_native_loop() -> ctypes._CFuncPtr | None:
    """``kneecosim_loop_run`` of the compiled loop (built if needed), or ``None`` (with one warning
    saying why) when it cannot be built or loaded or its structures do not match this module's."""
    if _loaded:
        return _loaded[0]
    fn = None
    try:
        lib = ctypes.CDLL(str(build_native_loop()))
        sizes = lib.kneecosim_loop_sizes
        sizes.restype, sizes.argtypes = _i64, [_i64]
        for k, struct in enumerate((_Slot, _Record, _Threshold, _Due, _Loop)):
            if sizes(k) != ctypes.sizeof(struct):
                raise RuntimeError(f"structure {struct.__name__} is {ctypes.sizeof(struct)} bytes here and "
                                   f"{sizes(k)} in {SOURCE.name}")
        fn = lib.kneecosim_loop_run
        fn.restype = ctypes.c_int  # no argtypes: the one argument is always a ready byref (no conversion)
    except Exception as exc:  # the Python loop gives the same results, only slower
        _log.warning("the master's native loop is unavailable (%s); executions use the Python loop", exc)
        fn = None
    _loaded.append(fn)
    return fn


class RecorderBuffers(Protocol):
    """What the loop reads and writes of a :class:`kneecosim.cosim.recorder.Recorder`: its signals' indices,
    its preallocated sample times [s] and rows, their capacity and the rows filled."""

    _idx: np.ndarray
    _time: np.ndarray
    _data: np.ndarray
    _capacity: int
    _n: int

    def _grow(self) -> None: ...


def _address(a: np.ndarray) -> int:
    return a.ctypes.data


@dataclass(frozen=True)
class SlotSpec:
    """One component of the execution as the loop sees it (``binding`` ``None``: the loop returns
    before every base step in which it steps). ``inputs``: value-vector indices of its inputs."""

    multiple: int
    step: float
    inputs: np.ndarray | None
    gather: bool
    offset: int
    n_out: int
    binding: NativeBinding | SamplesBinding | None


class NativeLoop:
    """One execution's plan for the C loop: its slots, recorders and Python-due schedule, held in
    ctypes structures that live as long as this object; :meth:`run` runs a span of base steps.

    ``v``: the execution's value vector (float64, contiguous); ``t0``, ``h`` [s]; ``recorders``:
    ``(recorder, every)`` whose rows the loop appends; ``due``: ``(period, residue)`` pairs: Python
    is due after base step ``j`` when ``(j + 1) % period == residue``; ``record_pending``: the loop also
    appends the rows of such a base step (there is no Python observer to see the step before them).

    During a run the loop's row counts are the recorders' own: :meth:`pull_rows` hands them to the
    recorders before Python code looks at them, :meth:`push_rows` back after Python changed them."""

    def __init__(self, fn: ctypes._CFuncPtr, v: np.ndarray, t0: float, h: float, jacobi: bool,
                 slots: Sequence[SlotSpec], recorders: Sequence[tuple[RecorderBuffers, int]],
                 due: Sequence[tuple[int, int]], record_pending: bool) -> None:
        if not (v.dtype == np.float64 and v.flags.c_contiguous):
            raise ValueError("NativeLoop: the value vector must be a contiguous float64 array")
        self._fn = fn
        self._keep: list[object] = [v]  # everything a pointer in the structures refers to
        self._slots = (_Slot * max(len(slots), 1))()
        for cs, s in zip(self._slots, slots, strict=False):
            cs.multiple, cs.step = s.multiple, s.step
            cs.gather, cs.out_offset, cs.n_out = int(s.gather), s.offset, s.n_out
            b = s.binding
            if b is None:
                continue
            if isinstance(b, SamplesBinding):
                cs.native, cs.kind = 1, 1
                cs.samples, cs.n_samples, cs.y, cs.count = b.samples, b.n_samples, b.y, b.count
                continue
            idx = np.ascontiguousarray(s.inputs if s.inputs is not None else np.zeros(0), dtype=np.int64)
            self._keep.append(idx)
            cs.native = 1
            cs.instance, cs.set_real, cs.do_step, cs.get_real = b.instance, b.set_real, b.do_step, b.get_real
            cs.fused = b.fused or None
            cs.vr_in, cs.n_in, cs.u, cs.vr_out, cs.y = b.vr_in, b.n_in, b.u, b.vr_out, b.y
            cs.in_index = _address(idx) if idx.size else None
            cs.allow_warnings, cs.failed_call = int(b.allow_warnings), b.failed_call
        self._recorders = [(r, every) for r, every in recorders]
        self._records = (_Record * max(len(recorders), 1))()
        self._record_arrays: list[tuple[object, object]] = [(None, None)] * len(recorders)
        # (recorder, its structure): element views made once (each indexing of the array makes a new one)
        self._pairs = [(rec, self._records[k]) for k, (rec, _) in enumerate(self._recorders)]
        for rec, cr in self._pairs:
            idx = np.ascontiguousarray(rec._idx, dtype=np.int64)
            self._keep.append(idx)
            cr.index, cr.n_signals = _address(idx) if idx.size else None, idx.size
        for (_, every), (_, cr) in zip(self._recorders, self._pairs, strict=True):
            cr.every = every
        self._due = (_Due * max(len(due), 1))(*[_Due(p, r) for p, r in due])
        self._thresholds = (_Threshold * 1)()
        self._stop_key: tuple[tuple, tuple] = ((), ())
        loop = _Loop(v=_address(v), t0=t0, h=h, jacobi=int(jacobi), n_slots=len(slots),
                     slots=ctypes.addressof(self._slots), n_records=len(recorders),
                     records=ctypes.addressof(self._records), n_thresholds=0,
                     thresholds=ctypes.addressof(self._thresholds), n_due=len(due),
                     due=ctypes.addressof(self._due), record_pending=int(record_pending))
        self.record_pending = record_pending
        self._loop = loop
        self._loop_ref = ctypes.byref(loop)
        self._base_due = len(due)

    def set_stop(self, thresholds: Sequence[tuple[int, float]], due: Sequence[tuple[int, int]] = ()) -> None:
        """The run's threshold stops (stop once ``v[index] > level``) and its extra Python-due pairs
        (a stop condition's Python check), replacing the previous run's."""
        key = (tuple(thresholds), tuple(due))
        if key == self._stop_key:  # the same as the last run's (e.g. Execution.step() after step())
            return
        last, self._stop_key = self._stop_key, key
        if key[1] == last[1] and len(key[0]) == len(last[0]) and key[0]:  # new levels (a trial's next cycle): in place
            for c, (i, lv) in zip(self._thresholds, key[0], strict=True):
                c.index, c.level = i, lv
            return
        self._thresholds = (_Threshold * max(len(thresholds), 1))(*[_Threshold(i, lv) for i, lv in thresholds])
        base = list(self._due)[: self._base_due]
        self._due = (_Due * max(len(base) + len(due), 1))(*base, *[_Due(p, r) for p, r in due])
        L = self._loop
        L.thresholds, L.n_thresholds = ctypes.addressof(self._thresholds), len(thresholds)
        L.due, L.n_due = ctypes.addressof(self._due), len(base) + len(due)

    def run(self, j: int, j_end: int, first: int) -> tuple[int, int]:
        """Run base steps from ``j`` (its slots from ``first`` on) up to ``j_end`` or an earlier return:
        ``(reason, base steps done)``."""
        L = self._loop
        L.step, L.j_end, L.first = j, j_end, first
        reason = self._fn(self._loop_ref)
        return reason, L.step

    def push_rows(self) -> None:
        """The recorders' buffers and row counts to the loop (after Python recorded, grew or cleared)."""
        for k, (rec, cr) in enumerate(self._pairs):
            held = self._record_arrays[k]
            if held[0] is not rec._time or held[1] is not rec._data:  # a new recording or a grown buffer
                self._record_arrays[k] = (rec._time, rec._data)
                cr.time, cr.data, cr.capacity = _address(rec._time), _address(rec._data), rec._capacity
            cr.rows = rec._n

    def pull_rows(self) -> None:
        """The loop's row counts to the recorders (before Python looks at them)."""
        for rec, cr in self._pairs:
            rec._n = cr.rows

    def full_recorders(self) -> list[RecorderBuffers]:
        """The recorders due after the next base step that have no room left (after a ``FULL`` return)."""
        j = self._loop.step
        return [rec for rec, every in self._recorders if (j + 1) % every == 0 and rec._n >= rec._capacity]

    def failure(self) -> tuple[int, int, int]:
        """After an ``ERROR`` return: ``(slot, call, status)``; ``call`` 1, 2, 3 is SetReal, DoStep, GetReal."""
        L = self._loop
        return int(L.failed_slot), int(L.failed_call), int(L.failed_status)
