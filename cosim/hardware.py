"""Hardware adapters: the one interface a component standing for a device implements, and their registry.

A hardware adapter is a :class:`kneecosim.cosim.component.Component` that reaches a device (a bench, an emulator,
a leg) instead of computing its outputs. Beyond the component protocol it says whether it has given up on the
device (:class:`HardwareAdapter`: ``faulted``, ``fault_reason``, ``fault_time``, the output ``faulted_output``
that reads 1 from then on) and how its link went (``link_counters()``). The application asks this module, and
nothing else, whether an actuator setting is hardware (:func:`is_hardware`) and which adapter builds it
(:func:`make_adapter`): the adapters are keyed by the setting's URL scheme (``udp://HOST:PORT``: the UDP adapter
of :mod:`kneecosim.cosim.hil`; any other registered with :func:`register_hardware`).

What a run on hardware keeps beside its signals (:func:`hardware_record`) and when its numbers are told degraded
(:class:`LinkThresholds`, :func:`link_warnings`) are here too, for every adapter alike.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from kneecosim.cosim.component import Component, DeviceUnavailable, SystemConfigError
from kneecosim.cosim.system import ComponentFactory, make_component, register_source

__all__ = ["DeviceUnavailable", "HardwareAdapter", "LinkThresholds", "add_link_arguments", "hardware_record",
           "hardware_scheme", "hardware_schemes", "is_hardware", "is_paced", "link_thresholds", "link_warnings",
           "make_adapter", "register_hardware", "unregister_hardware"]


@runtime_checkable
class HardwareAdapter(Component, Protocol):
    """What a hardware adapter provides beyond the component protocol (:class:`~kneecosim.cosim.component.Component`).

    ``faulted`` turns True once the adapter has given up on the device (latched until its next ``setup``), then
    ``fault_reason`` says why and ``fault_time`` [s] when (simulation time at the end of that step). Its output
    named ``faulted_output`` reads 1 from the faulting step on, so that a stop condition can end a run on it
    without calling Python. ``paced``: the device keeps its own clock, so the master paces the steps to the wall
    clock (False for a device that follows the commands' times, e.g. a simulated bench in a test).
    ``link_counters()``: the link's counts by name since ``setup`` (e.g. packets sent and answered); ``sent`` (steps
    commanded) and ``held_steps`` (steps whose outputs were held values), when present, are what
    :func:`link_warnings` judges."""

    faulted_output: str
    paced: bool

    @property
    def faulted(self) -> bool: ...

    @property
    def fault_reason(self) -> str | None: ...

    @property
    def fault_time(self) -> float | None: ...

    def link_counters(self) -> Mapping[str, int]: ...


@dataclass(frozen=True)
class _Kind:
    factory: ComponentFactory | None  # None: the component source registered under the scheme makes it
    paced: bool


_HARDWARE: dict[str, _Kind] = {"udp": _Kind(None, True)}
"""Hardware URL schemes; ``udp`` is :mod:`kneecosim.cosim.hil`'s, registered as a component source by
:mod:`kneecosim.cosim.system` (so a system file's ``udp = "..."`` works without this module)."""


def register_hardware(scheme: str, factory: ComponentFactory, *, paced: bool = True, replace: bool = False) -> None:
    """Make ``scheme://...`` a hardware setting: ``factory(name, value, base_dir, options)`` builds its adapter (a
    :class:`HardwareAdapter`); it is registered as the component source ``scheme`` too
    (:func:`kneecosim.cosim.system.register_source`), so a system file's ``fmu = "scheme://..."`` makes it as well.
    ``paced``: whether runs on it are paced to the wall clock (the adapter's own ``paced`` says it once built)."""
    if not scheme.isidentifier() or scheme != scheme.lower():
        raise ValueError(f"hardware scheme {scheme!r} must be a lower-case identifier")
    if scheme in _HARDWARE and not replace:
        raise ValueError(f"hardware scheme {scheme!r} is already registered (pass replace=True to override)")
    register_source(scheme, factory, replace=replace)
    _HARDWARE[scheme] = _Kind(factory, paced)


def unregister_hardware(scheme: str) -> None:
    """Forget a scheme of :func:`register_hardware` (tests); ``udp`` stays."""
    if scheme == "udp":
        raise ValueError("the udp hardware scheme cannot be unregistered")
    from kneecosim.cosim import system

    if _HARDWARE.pop(scheme, None) is not None:
        system._SOURCES.pop(scheme, None)


def hardware_schemes() -> tuple[str, ...]:
    """The registered hardware URL schemes (``udp`` and any of :func:`register_hardware`)."""
    return tuple(sorted(_HARDWARE))


def hardware_scheme(setting: object) -> str | None:
    """The scheme of ``setting`` (e.g. an actuator's) when it is a hardware setting (``scheme://...`` of a
    registered scheme), else None (an FMU file, a component, None)."""
    if not isinstance(setting, str):
        return None
    scheme, sep, _ = setting.partition("://")
    return scheme.lower() if sep and scheme.lower() in _HARDWARE else None


def is_hardware(setting: object) -> bool:
    """Whether a component setting (an actuator's: an FMU file, a URL, a component) is hardware:
    ``udp://HOST:PORT`` or another registered scheme's URL."""
    return hardware_scheme(setting) is not None


def is_paced(setting: object) -> bool:
    """Whether a run on the component setting is paced to the wall clock (hardware of a paced scheme)."""
    scheme = hardware_scheme(setting)
    return scheme is not None and _HARDWARE[scheme].paced


def make_adapter(url: str, name: str, options: Mapping[str, Any] | None = None,
                 base_dir: Path = Path(".")) -> HardwareAdapter:
    """The adapter of hardware setting ``url``, named ``name``, with its ``options`` (keyword arguments)."""
    scheme = hardware_scheme(url)
    if scheme is None:
        raise SystemConfigError(f"component {name!r}: {url!r} is not a hardware setting (schemes: "
                                f"{', '.join(f'{s}://' for s in hardware_schemes())})")
    adapter = make_component(scheme, url, name, Path(base_dir), dict(options or {}))
    if not isinstance(adapter, HardwareAdapter):
        adapter.close()
        raise SystemConfigError(f"component {name!r}: {url!r} made {adapter!r}, which is not a hardware adapter "
                                "(needs faulted, fault_reason, fault_time, faulted_output, paced, link_counters)")
    return adapter


# ---------------------------------------------------------------------------------------------- the record


@dataclass(frozen=True)
class LinkThresholds:
    """Below these a run on hardware is told degraded (:func:`link_warnings`): its numbers came from a bench
    that did not keep up, though it did not fault."""

    max_held_fraction: float = 0.02
    """Largest fraction of hardware steps whose outputs were held values (a reply late or lost)."""
    max_overrun_fraction: float = 0.10
    """Largest fraction of steps on which the real-time pacer overran its deadline."""

    def __post_init__(self) -> None:
        for name in ("max_held_fraction", "max_overrun_fraction"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} = {value!r} must be a fraction in [0, 1]")


def add_link_arguments(parser: argparse.ArgumentParser) -> None:
    """``--max-held-fraction`` and ``--max-overrun-fraction``: the :class:`LinkThresholds` of a command that may
    run on hardware (its defaults); :func:`link_thresholds` reads them back."""
    parser.add_argument("--max-held-fraction", type=float, default=LinkThresholds.max_held_fraction,
                        help="with hardware (udp://): warn when more than this fraction of hardware steps were held "
                             "replies (late or lost) (default: %(default)s)")
    parser.add_argument("--max-overrun-fraction", type=float, default=LinkThresholds.max_overrun_fraction,
                        help="with hardware (udp://): warn when the real-time pacer overran on more than this fraction "
                             "of steps (default: %(default)s)")


def link_thresholds(args: argparse.Namespace) -> LinkThresholds:
    """The thresholds of :func:`add_link_arguments`' options, checked: an error names the option."""
    try:
        return LinkThresholds(max_held_fraction=args.max_held_fraction, max_overrun_fraction=args.max_overrun_fraction)
    except ValueError as exc:  # "max_held_fraction = 2 must be ...": named as the option
        raise ValueError(f"--{str(exc).replace('_', '-', 2).replace(' = ', ' ', 1)}") from exc


def link_warnings(record: Mapping[str, Any], thresholds: LinkThresholds = LinkThresholds()) -> list[str]:
    """What of a hardware record (:func:`hardware_record`) is beyond ``thresholds``, one sentence each (none: the
    bench kept up)."""
    out = []
    counters = record.get("counters") or {}
    sent = counters.get("sent") or 0
    if sent:
        held = (counters.get("held_steps") or 0) / sent
        if held > thresholds.max_held_fraction:
            out.append(f"{held:.1%} of {sent} hardware steps were held replies (late or lost; threshold "
                       f"{thresholds.max_held_fraction:.1%})")
    pacer = record.get("pacer") or {}
    if pacer.get("steps"):
        rate = pacer.get("overruns", 0) / pacer["steps"]
        if rate > thresholds.max_overrun_fraction:
            out.append(f"the real-time pacer overran on {rate:.1%} of {pacer['steps']} steps (threshold "
                       f"{thresholds.max_overrun_fraction:.1%})")
    return out


def hardware_record(adapter: HardwareAdapter, pacer: Any,
                    thresholds: LinkThresholds = LinkThresholds()) -> dict[str, Any]:
    """What a run with hardware keeps beside its signals: the adapter's link counters and fault, the
    real-time pacer's statistics (``pacer`` with ``steps``, ``overruns``, ``overrun_rate``,
    ``max_lateness_s``; None when the run was not paced), and whether the link was degraded (``degraded``:
    :func:`link_warnings` against ``thresholds``, which are kept too). Taken after the adapter's close, its
    counters include what the close sent."""
    paced = None if pacer is None else {"steps": pacer.steps, "overruns": pacer.overruns,
                                        "overrun_rate": pacer.overrun_rate, "max_lateness_s": pacer.max_lateness_s}
    record = {"counters": dict(adapter.link_counters()), "faulted": bool(adapter.faulted),
              "fault_reason": adapter.fault_reason, "fault_time": adapter.fault_time, "pacer": paced}
    record["thresholds"] = asdict(thresholds)
    record["degraded"] = link_warnings(record, thresholds)
    return record
