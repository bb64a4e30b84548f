"""The FMUs' logger messages routed to the instance they came from.

fmpy's native proxy (which formats the FMU's printf-style messages) forwards to a single process-wide Python
logger; ours routes each message to the instance it came from by the callback's ``componentEnvironment`` (a sink
opened by :func:`open_sink`) and forwards anything else to fmpy's default printer. If other code later registers
its own fmpy logger (``fmpy.simulate_fmu(logger=...)``), our messages go there until the next
:func:`install_logger_proxy`.
"""

from __future__ import annotations

import ctypes
import itertools
import threading
from collections import deque

from fmpy import calloc as _calloc
from fmpy import free as _free
from fmpy.fmi1 import printLogMessage
from fmpy.fmi2 import (
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

_log_lock = threading.Lock()
_log_sinks: dict[int, deque[tuple[int, str, str]]] = {}
_env_ids = itertools.count(1)


def _route_log(env: int | None, instance: bytes | None, status: int, category: bytes | None,
               message: bytes | None) -> None:
    sink = _log_sinks.get(env) if env else None
    if sink is None:
        # not one of ours (e.g. fmpy's default callbacks): behave as fmpy would
        printLogMessage(env, instance, status, category or b"", message or b"")
        return
    sink.append((int(status), (category or b"").decode("utf-8", "replace"),
                 (message or b"").decode("utf-8", "replace")))


_logger_fn = fmi2CallbackLoggerTYPE(_route_log)
# fmpy's calloc/free as callbacks, kept module-wide so they outlive every instance
_alloc_fn = fmi2CallbackAllocateMemoryTYPE(_calloc)
_free_fn = fmi2CallbackFreeMemoryTYPE(_free)


def install_logger_proxy() -> None:
    """Make fmpy's native formatting proxy forward to :func:`_route_log` (it keeps one global target)."""
    from fmpy.logging import addLoggerProxy

    probe = fmi2CallbackFunctions()
    probe.logger = _logger_fn
    addLoggerProxy(ctypes.byref(probe))


def _callbacks_for(env_id: int) -> fmi2CallbackFunctions:
    cb = fmi2CallbackFunctions()
    cb.logger = _logger_fn
    cb.allocateMemory = _alloc_fn
    cb.freeMemory = _free_fn
    cb.componentEnvironment = env_id
    from fmpy.logging import addLoggerProxy

    addLoggerProxy(ctypes.byref(cb))  # replaces cb.logger by the native proxy, target = _route_log
    return cb


def open_sink(messages: deque[tuple[int, str, str]]) -> tuple[int, fmi2CallbackFunctions]:
    """A new component environment whose FMU messages go to ``messages`` as ``(status, category, message)``: its
    id and the FMU callbacks to instantiate with (kept alive by the caller while the instance lives)."""
    env_id = next(_env_ids)
    callbacks = _callbacks_for(env_id)
    with _log_lock:
        _log_sinks[env_id] = messages
    return env_id, callbacks


def close_sink(env_id: int) -> None:
    """The sink of ``env_id`` closed: later messages of that environment go to fmpy's default printer."""
    with _log_lock:
        _log_sinks.pop(env_id, None)
