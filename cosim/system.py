"""A co-simulation system: components, their step sizes and parameters, connections, constant inputs.

Built in code::

    system = System(base_step=0.001)
    system.add(FMUComponent("build/fmus/actuator.fmu", "actuator"), parameters={"v_supply": 36.0})
    system.add(controller, step=0.01)
    system.connect("controller.torque_command -> actuator.torque_command")
    system.set_input("actuator.knee_velocity", 0.0)

or loaded from TOML with :meth:`System.from_toml` (format in its docstring). Everything is checked
when it is added, so an execution never meets a dangling name. The order in which components are
added is the Gauss-Seidel stepping order (see :mod:`kneecosim.cosim.master`).

Where a component comes from is configuration: a registry maps a source kind (``fmu``, ``python``;
hardware adapters add ``udp``) to a constructor, see :func:`register_source`.
"""

from __future__ import annotations

import contextlib
import importlib
import math
import os
import tomllib
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from kneecosim.cosim.component import Component, SystemConfigError

# ------------------------------------------------------------------------------------------ connections


def split_signal(signal: str) -> tuple[str, str]:
    """``"walker.knee_r"`` -> ``("walker", "knee_r")``; anything else is a :class:`SystemConfigError`."""
    if not isinstance(signal, str):
        raise SystemConfigError(f"signal {signal!r} must be a string 'component.variable'")
    parts = signal.strip().split(".")
    if len(parts) != 2 or not all(p.isidentifier() for p in parts):
        raise SystemConfigError(f"signal {signal!r} is not of the form 'component.variable'")
    return parts[0], parts[1]


@dataclass(frozen=True)
class Connection:
    """Output ``source.output`` drives input ``target.input``."""

    source: str
    output: str
    target: str
    input: str

    @classmethod
    def parse(cls, spec: str | tuple[str, str] | Connection) -> Connection:
        """From ``"a.y -> b.u"`` or ``("a.y", "b.u")``."""
        if isinstance(spec, Connection):
            return spec
        if isinstance(spec, str):
            parts = spec.split("->")
            if len(parts) != 2:
                raise SystemConfigError(f"connection {spec!r} is not of the form 'a.output -> b.input'")
            src, dst = parts
        elif isinstance(spec, tuple) and len(spec) == 2:
            src, dst = spec
        else:
            raise SystemConfigError(
                f"connection {spec!r} is not of the form 'a.output -> b.input' or a tuple ('a.output', 'b.input')"
            )
        s, o = split_signal(src)
        t, i = split_signal(dst)
        return cls(s, o, t, i)

    @property
    def src(self) -> str:
        return f"{self.source}.{self.output}"

    @property
    def dst(self) -> str:
        return f"{self.target}.{self.input}"

    def __str__(self) -> str:
        return f"{self.src} -> {self.dst}"


# ------------------------------------------------------------------------------------------ registry

ComponentFactory = Callable[[str, str, Path, Mapping[str, Any]], Component]
"""``factory(name, value, base_dir, options) -> Component``: ``value`` is the string from the system
description (a path, ``module:factory``, ``udp://host:port``), ``base_dir`` the folder relative paths
are resolved against, ``options`` extra keyword arguments from the description."""

_SOURCES: dict[str, ComponentFactory] = {}


def register_source(kind: str, factory: ComponentFactory, *, replace: bool = False) -> None:
    """Make ``kind = "..."`` usable in system descriptions (and ``kind://...`` URLs)."""
    if not kind.isidentifier():
        raise ValueError(f"source kind {kind!r} must be an identifier")
    if kind in _SOURCES and not replace:
        raise ValueError(f"source kind {kind!r} is already registered (pass replace=True to override)")
    _SOURCES[kind] = factory


def source_kinds() -> tuple[str, ...]:
    """Kinds usable as a component's source key (registered now or on first use)."""
    return tuple(sorted(_SOURCES))


def make_component(kind: str, value: str, name: str, base_dir: Path, options: Mapping[str, Any]) -> Component:
    """Build component ``name`` from source ``kind = value``. A value ``scheme://...`` uses kind ``scheme``."""
    if isinstance(value, str) and "://" in value:
        kind = value.split("://", 1)[0]
    factory = _SOURCES.get(kind)
    if factory is None:
        raise SystemConfigError(
            f"component {name!r}: no component source {kind!r} is registered (known: {sorted(_SOURCES)}); "
            "register one with kneecosim.cosim.system.register_source"
        )
    comp = factory(name, value, base_dir, options)
    if not isinstance(comp, Component):
        raise SystemConfigError(
            f"component {name!r}: source {kind} = {value!r} made {comp!r}, which is not a Component "
            "(needs name, inputs, outputs, setup, set_inputs, step, get_outputs, close)"
        )
    if comp.name != name:
        raise SystemConfigError(f"component {name!r}: source {kind} = {value!r} made a component named "
                                f"{comp.name!r}")
    return comp


_FMU_OPTIONS = ("instance_name", "allow_warnings")


def _fmu_source(name: str, value: str, base_dir: Path, options: Mapping[str, Any]) -> Component:
    from kneecosim.cosim.fmu_component import FMUComponent

    path = Path(value).expanduser()
    if not path.is_absolute():
        path = base_dir / path
    if not path.is_file():
        raise SystemConfigError(f"component {name!r}: FMU file {str(path)!r} does not exist (fmu = {value!r})")
    unknown = sorted(set(options) - set(_FMU_OPTIONS))
    if unknown:
        raise SystemConfigError(f"component {name!r}: fmu options {unknown} are unknown; allowed: {list(_FMU_OPTIONS)}")
    try:
        return FMUComponent(path, name, **dict(options))
    except (ValueError, OSError) as e:
        raise SystemConfigError(f"component {name!r}: {e}") from e


def _python_source(name: str, value: str, base_dir: Path, options: Mapping[str, Any]) -> Component:
    module_name, sep, attr = value.partition(":")
    if not sep or not module_name or not attr:
        raise SystemConfigError(f"component {name!r}: python = {value!r} is not of the form 'module:factory'")
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise SystemConfigError(f"component {name!r}: cannot import module {module_name!r}: {e}") from e
    factory = module
    for part in attr.split("."):
        if not hasattr(factory, part):
            raise SystemConfigError(f"component {name!r}: module {module_name!r} has no attribute {attr!r}")
        factory = getattr(factory, part)
    if not callable(factory):
        raise SystemConfigError(f"component {name!r}: {value!r} is not callable")
    try:
        return factory(name=name, **dict(options))
    except TypeError as e:
        raise SystemConfigError(
            f"component {name!r}: {value}(name={name!r}, **{dict(options)!r}) failed: {e}"
        ) from e


def _udp_source(name: str, value: str, base_dir: Path, options: Mapping[str, Any]) -> Component:
    from kneecosim.cosim.hil import udp_source  # the UDP adapter is loaded only by a system that uses it

    return udp_source(name, value, base_dir, options)


register_source("fmu", _fmu_source)
register_source("python", _python_source)
register_source("udp", _udp_source)


# ------------------------------------------------------------------------------------------ system


@dataclass(frozen=True)
class Member:
    """A component placed in a system: it steps every ``multiple`` base steps, i.e. with ``step`` [s]."""

    component: Component
    step: float
    multiple: int
    parameters: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))

    @property
    def name(self) -> str:
        return self.component.name


def _as_float(what: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SystemConfigError(f"{what} = {value!r} is not a number")
    x = float(value)
    if not math.isfinite(x):
        raise SystemConfigError(f"{what} = {value!r} is not finite")
    return x


def step_multiple(name: str, step: float, base_step: float) -> int:
    """``step / base_step`` as a positive integer, else a :class:`SystemConfigError` naming ``name``."""
    n = round(step / base_step)
    if n < 1 or abs(n * base_step - step) > 1e-9 * step:
        raise SystemConfigError(
            f"component {name!r}: step {step!r} s is not a positive integer multiple of the base step "
            f"{base_step!r} s"
        )
    return int(n)



@contextlib.contextmanager
def closed_on_failure(built: list[Component]) -> Iterator[list[Component]]:
    """Close every component of ``built`` (filled inside the block) if the block fails, then re-raise: a system that
    cannot be completed leaves no FMU instance or extraction folder behind. A close error is swallowed, since the
    build's own error is the one to report. On success they stay open (the system owns them)."""
    try:
        yield built
    except BaseException:
        for comp in built:
            with contextlib.suppress(Exception):
                comp.close()
        raise

class System:
    """Components (in stepping order), connections and constant inputs. Times in seconds."""

    def __init__(self, base_step: float) -> None:
        base = _as_float("base_step", base_step)
        if base <= 0:
            raise SystemConfigError(f"base_step = {base_step!r} must be positive")
        self.base_step = base
        self._members: dict[str, Member] = {}
        self._connections: list[Connection] = []
        self._constants: dict[str, float] = {}
        self._driven: dict[str, str] = {}  # "comp.input" -> what drives it, for error messages

    # -- building --------------------------------------------------------------------------------

    def add(self, component: Component, *, step: float | None = None,
            parameters: Mapping[str, float] | None = None, inputs: Mapping[str, float] | None = None) -> Component:
        """Add ``component`` stepping every ``step`` s (default: the base step), with ``parameters``
        (checked against ``component.parameters`` when it declares them) and constant ``inputs``."""
        if not isinstance(component, Component):
            raise SystemConfigError(
                f"{component!r} is not a Component (needs name, inputs, outputs, setup, set_inputs, step, "
                "get_outputs, close)"
            )
        name = component.name
        if not isinstance(name, str) or not name.isidentifier():
            raise SystemConfigError(f"component name {name!r} must be an identifier")
        if name in self._members:
            raise SystemConfigError(f"component {name!r} is already in the system")
        for kind, names in (("input", component.inputs), ("output", component.outputs)):
            dup = sorted({n for n in names if list(names).count(n) > 1})
            if dup:
                raise SystemConfigError(f"component {name!r}: duplicate {kind} names {dup}")
        st = self.base_step if step is None else _as_float(f"component {name!r}: step", step)
        multiple = step_multiple(name, st, self.base_step)
        params = {k: _as_float(f"component {name!r}: parameter {k!r}", v) for k, v in (parameters or {}).items()}
        declared = getattr(component, "parameters", None)
        if declared is not None:
            unknown = sorted(set(params) - set(declared))
            if unknown:
                raise SystemConfigError(
                    f"component {name!r} has no parameter {unknown}; its parameters are {list(declared)}"
                )
        self._members[name] = Member(component, multiple * self.base_step, multiple, MappingProxyType(params))
        for k, v in (inputs or {}).items():
            self.set_input(f"{name}.{k}", v)
        return component

    def connect(self, *connections: str | tuple[str, str] | Connection) -> None:
        """Add connections ``"a.output -> b.input"`` (or ``("a.output", "b.input")``)."""
        for spec in connections:
            c = Connection.parse(spec)
            self._check_variable(c.source, c.output, "output")
            self._check_variable(c.target, c.input, "input")
            self._claim(c.dst, f"connection {c}")
            self._connections.append(c)

    def set_input(self, signal: str, value: float) -> None:
        """Hold input ``signal`` (``"comp.input"``) at a constant ``value`` (it must not be connected)."""
        comp, var = split_signal(signal)
        self._check_variable(comp, var, "input")
        x = _as_float(f"constant input {signal!r}", value)
        self._claim(signal, f"constant {x!r}")
        self._constants[signal] = x

    def _claim(self, dst: str, by: str) -> None:
        if dst in self._driven:
            raise SystemConfigError(f"input {dst!r} is driven twice: by {self._driven[dst]} and by {by}")
        self._driven[dst] = by

    def _check_variable(self, comp: str, var: str, kind: str) -> None:
        m = self._members.get(comp)
        if m is None:
            raise SystemConfigError(f"no component {comp!r} in the system (components: {list(self._members)})")
        names = m.component.inputs if kind == "input" else m.component.outputs
        if var not in names:
            raise SystemConfigError(f"component {comp!r} has no {kind} {var!r}; its {kind}s are {list(names)}")

    # -- reading ---------------------------------------------------------------------------------

    @property
    def members(self) -> tuple[Member, ...]:
        """Components with their step and parameters, in stepping order."""
        return tuple(self._members.values())

    @property
    def components(self) -> tuple[Component, ...]:
        return tuple(m.component for m in self._members.values())

    @property
    def connections(self) -> tuple[Connection, ...]:
        return tuple(self._connections)

    @property
    def constants(self) -> Mapping[str, float]:
        """Constant inputs ``{"comp.input": value}``."""
        return MappingProxyType(self._constants)

    def member(self, name: str) -> Member:
        try:
            return self._members[name]
        except KeyError:
            raise SystemConfigError(f"no component {name!r} in the system (components: {list(self._members)})") \
                from None

    def component(self, name: str) -> Component:
        return self.member(name).component

    # -- life cycle ------------------------------------------------------------------------------

    def close(self) -> None:
        """Close every component (the system cannot run afterwards)."""
        errors = []
        for m in self._members.values():
            try:
                m.component.close()
            except Exception as e:  # close the others before reporting
                errors.append(f"{m.name}: {e}")
        if errors:
            raise RuntimeError("closing the system failed for " + "; ".join(errors))

    def __enter__(self) -> System:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- from a file -----------------------------------------------------------------------------

    TOP_KEYS = ("base_step", "components", "connections")
    COMPONENT_KEYS = ("step", "parameters", "inputs", "options")

    @classmethod
    def from_toml(cls, path: str | os.PathLike[str]) -> System:
        """Load a system description::

            base_step = 0.001                       # [s]
            [components.actuator]                   # table order = stepping order
            fmu = "actuator.fmu"                    # relative to this file; or "udp://host:port" (then
                                                    # options = { channels = "module:HILChannels" } names its values)
            step = 0.001                            # [s], integer multiple of base_step (default: base_step)
            parameters = { v_supply = 36.0 }
            inputs = { knee_velocity = 0.0 }        # constant inputs
            [components.controller]
            python = "kneecosim.tuner.fsm:ProsthesisController"  # module:factory, called as factory(name=..., **kw)
            step = 0.01
            options = { }                           # extra keyword arguments of the constructor
            [[connections]]
            from = "controller.torque_command"
            to = "actuator.torque_command"

        ``connections`` may also be a list of strings ``"a.y -> b.u"``.
        """
        p = Path(path)
        if not p.is_file():
            raise SystemConfigError(f"system file {str(p)!r} does not exist")
        try:
            with p.open("rb") as f:
                data = tomllib.load(f)
        except tomllib.TOMLDecodeError as e:
            raise SystemConfigError(f"system file {str(p)!r} is not valid TOML: {e}") from e
        try:
            return cls.from_dict(data, base_dir=p.resolve().parent)
        except SystemConfigError as e:
            raise SystemConfigError(f"{p.name}: {e}") from e

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], base_dir: str | os.PathLike[str] = ".") -> System:
        """Build from the parsed form of :meth:`from_toml` (relative paths against ``base_dir``)."""
        base = Path(base_dir)
        _check_keys("top level", data, cls.TOP_KEYS)
        if "base_step" not in data:
            raise SystemConfigError("base_step is missing (the master's step [s], e.g. base_step = 0.001)")
        system = cls(data["base_step"])
        comps = data.get("components", {})
        if not isinstance(comps, Mapping) or not comps:
            raise SystemConfigError("[components] must hold at least one [components.NAME] table")
        kinds = source_kinds()
        built: list[Component] = []
        with closed_on_failure(built):
            for name, spec in comps.items():
                if not isinstance(spec, Mapping):
                    raise SystemConfigError(f"[components.{name}] must be a table")
                _check_keys(f"[components.{name}]", spec, cls.COMPONENT_KEYS + kinds)
                sources = [k for k in kinds if k in spec]
                if len(sources) != 1:
                    raise SystemConfigError(
                        f"[components.{name}] needs exactly one source key of {list(kinds)}; it has {sources}"
                    )
                kind = sources[0]
                value = spec[kind]
                if not isinstance(value, str):
                    raise SystemConfigError(f"[components.{name}] {kind} = {value!r} must be a string")
                options = _table(f"[components.{name}] options", spec.get("options", {}))
                comp = make_component(kind, value, name, base, options)
                built.append(comp)
                system.add(
                    comp,
                    step=spec.get("step"),
                    parameters=_table(f"[components.{name}] parameters", spec.get("parameters", {})),
                    inputs=_table(f"[components.{name}] inputs", spec.get("inputs", {})),
                )
            conns = data.get("connections", [])
            if not isinstance(conns, list):
                raise SystemConfigError("connections must be an array ([[connections]] tables or strings)")
            for i, c in enumerate(conns):
                if isinstance(c, Mapping):
                    _check_keys(f"connections[{i}]", c, ("from", "to"))
                    if "from" not in c or "to" not in c:
                        raise SystemConfigError(f"connections[{i}] needs both 'from' and 'to'")
                    system.connect((c["from"], c["to"]))
                else:
                    system.connect(c)
        return system


def _check_keys(where: str, table: Mapping[str, Any], allowed: Iterable[str]) -> None:
    allowed = tuple(allowed)
    unknown = [k for k in table if k not in allowed]
    if unknown:
        raise SystemConfigError(f"{where}: unknown key {unknown[0]!r}; allowed keys are {list(allowed)}")


def _table(where: str, value: Any) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise SystemConfigError(f"{where} must be a table, got {value!r}")
    return value
