"""Virtual subjects: named, documented parameter sets of the walker FMU (``<name>.toml`` beside this file).

A subject file holds

- ``description``: who the subject is and what it is for;
- ``speed`` [m/s]: its self-selected overground walking speed (measured with the nominal prosthesis,
  ``tests/test_subjects.py`` checks it), the treadmill belt speed of the human-experiment mode;
- ``[anthropometry]`` (optional): body ``mass`` [kg] and ``height`` [m]. The body's segments then come
  from Winter's table exactly as ``walker.osim``'s do (:mod:`kneecosim.models.build_walker_osim`), set as the
  walker FMU's body parameters, and every human-controller parameter and the start state are scaled by
  dynamic similarity (below);
- ``[parameters]``: walker FMU parameters (SI units) that differ from the FMU's defaults, stated for
  the reference body of ``walker.osim`` (73 kg, 1.75 m), before the scaling.

**Dynamic similarity** (Alexander & Jayes, J. Zool. 1983): two walkers of different size move alike
when every quantity is scaled as its dimension says, with gravity fixed. A quantity of dimension
M^a·L^b·T^c scales as ``(m/m₀)^a · (h/h₀)^(b + c/2)``, because time scales as √(L/g): a stiffness
[N·m/rad] by (m/m₀)(h/h₀), a damping [N·m·s/rad] by (m/m₀)(h/h₀)^1.5, a speed by (h/h₀)^0.5, a force
threshold by m/m₀. So a taller, heavier subject's controller is the reference controller seen at its
size, and the differences that remain between subjects are the ones its file states. The dimensions
come from each parameter's unit (:func:`unit_dimension`), so a new parameter scales correctly by
declaring its unit.

The ``nominal`` subject is the FMU's defaults themselves (no noise, no adaptation): the deterministic
reference every test and the paper's simulation study walk with.

**Subjects of the 7-segment walker** (``walker_feet.fmu``, issue #18) say so with ``walker = "walker_feet"``
and are read with ``read_subject(name, walker="walker_feet")``; every other file is a subject of the
5-segment ``walker.fmu`` (``walker = "walker"``, the default), and asking for a subject of the other walker
is an error. A walker_feet subject may also hold

- ``[residual_limb]``: the right thigh is a transfemoral residual limb in its socket
  (:class:`~kneecosim.models.build_walker_osim.ResidualThigh`: ``length_fraction`` of the femur,
  ``tissue_scale``, ``socket_mass`` [kg], ``socket_com``); without it the right thigh is intact;
- ``[prosthesis]``: the powered knee with its pylon and the passive foot
  (:class:`~kneecosim.models.build_walker_osim.Prosthesis`: ``knee_pylon_mass`` [kg], ``knee_pylon_com``
  [m], ``knee_pylon_gyration`` [m], ``foot_mass`` [kg]); without it the committed walker's 3.6 kg one;
- ``[start]``: the FMU's start state (``<coordinate>_0``, ``<coordinate>_u_0``, ``human_phase_r_0``,
  ``human_phase_l_0``) for the subject's own body, not scaled: its limit cycle's prosthesis heel strike
  (``python -m kneecosim.tools.subject_gait --start NAME`` prints it; regenerate it when the human's
  defaults or the body change, as ``walker.py``'s own start).

Its ``anthropometry.mass`` is then what the scale reads with the prosthesis on: the Winter body whose
segments, with the residual thigh and the prosthesis in place of the right leg's, weigh that much
(:func:`~kneecosim.models.build_walker_osim.intact_mass`); the similarity scaling uses that intact body's
mass. Device masses are not scaled: they are the device's. The prosthesis side's weaker hip is the human
parameter ``hip_r_strength`` (a fraction of ``hip_torque_max``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import re
import tempfile
import tomllib
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

SUBJECT_DIR = Path(__file__).resolve().parent
TRAINING_SUBJECT = "transfer"
_KEYS = {"description", "speed", "walker", "anthropometry", "parameters", "residual_limb", "prosthesis", "start"}
WALKERS = ("walker", "walker_feet")
"""The walker FMUs a subject file can be for: the 5-segment walker and the 7-segment one (feet, ankles)."""
_FEET_TABLES = ("residual_limb", "prosthesis", "start")
# Physical ranges of the walker_feet tables' fields [unit]: a transfemoral residual femur of 20-90 % of the
# intact one, atrophied tissue down to half an intact thigh's, sockets of 0.3-3 kg; knee units with pylon of
# 0.5-5 kg (passive to powered), feet of 0.2-2 kg.
_FEET_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "residual_limb": {"length_fraction": (0.2, 0.9), "tissue_scale": (0.5, 1.0), "socket_mass": (0.3, 3.0),
                      "socket_com": (0.3, 1.0)},
    "prosthesis": {"knee_pylon_mass": (0.5, 5.0), "knee_pylon_com": (0.0, 0.3),
                   "knee_pylon_gyration": (0.02, 0.2), "foot_mass": (0.2, 2.0)},
}


@dataclass(frozen=True)
class VirtualSubject:
    """A subject as the walker FMU sees it: ``parameters`` are FMU parameters [SI], scaled and complete."""

    name: str
    description: str
    speed: float
    """Self-selected overground speed [m/s]; the treadmill belt speed of the human-experiment mode."""
    mass: float
    """[kg]"""
    height: float
    """[m]"""
    parameters: MappingProxyType
    walker: str = "walker"
    """The walker FMU the parameters are for (:data:`WALKERS`)."""

    @property
    def adapts(self) -> bool:
        """Whether the subject's intact knee co-adapts (a non-zero adaptation rate, sign and size)."""
        p = self.parameters
        return bool(p.get("adapt_rate", 0.0) and p.get("adapt_sign", 0.0) and p.get("adapt_max", 0.0))


def _declared_walker(path: Path) -> str | None:
    """The ``walker`` a subject file states (``"walker"`` if none); None if it does not parse (its reader
    then names the error)."""
    try:
        value = tomllib.loads(path.read_text()).get("walker", "walker")
    except (tomllib.TOMLDecodeError, UnicodeDecodeError):
        return None
    return value if isinstance(value, str) else None


def subject_names(walker: str = "walker") -> tuple[str, ...]:
    """The subjects of ``models/subjects/`` for ``walker`` (:data:`WALKERS`; a file that does not say which
    is listed for every walker, so that reading it shows what is wrong)."""
    return tuple(sorted(p.stem for p in SUBJECT_DIR.glob("*.toml") if _declared_walker(p) in (walker, None)))


def subject_walker(name: str) -> str | None:
    """The walker subject ``name`` (a name of ``models/subjects/`` or a subject file's path) is for, as its file
    declares it (``"walker"`` when it does not say); None when the file does not parse or names no walker as a
    string (:func:`read_subject` then says what is wrong). A missing subject is :func:`subject_path`'s error."""
    return _declared_walker(subject_path(name))


def tuning_subjects(walker: str = "walker") -> tuple[str, ...]:
    """The subjects a tuner is evaluated on: every subject of ``walker`` but the training session's."""
    return tuple(n for n in subject_names(walker) if n != TRAINING_SUBJECT)


# --------------------------------------------------------------------------- dimensions from units

_BASE = {"N": (1, 1, -2), "kg": (1, 0, 0), "m": (0, 1, 0), "s": (0, 0, 1), "rad": (0, 0, 0), "1": (0, 0, 0),
         "stride": (0, 0, 0)}


def unit_dimension(unit: str) -> tuple[float, float, float]:
    """The (M, L, T) exponents of a unit string as the FMU's model description writes them: products with
    ``.``, one ``/`` whose right side may be parenthesised, integer powers as a suffix (``m2``). E.g.
    ``"N.m.s/rad"`` → (1, 2, −1), ``"N.m/(m/s)"`` → (1, 1, −1)."""

    def product(text: str) -> tuple[float, float, float]:
        text = text.strip()
        if text.startswith("(") and text.endswith(")"):
            return side(text[1:-1])
        dim = [0.0, 0.0, 0.0]
        for factor in text.split("."):
            m = re.fullmatch(r"([A-Za-z]+|1)(-?\d+)?", factor)
            if m is None or m.group(1) not in _BASE:
                raise ValueError(f"unit {unit!r}: unknown factor {factor!r}; known: {sorted(_BASE)}")
            power = int(m.group(2) or 1)
            for k in range(3):
                dim[k] += power * _BASE[m.group(1)][k]
        return dim[0], dim[1], dim[2]

    def side(text: str) -> tuple[float, float, float]:
        depth, cut = 0, -1
        for i, ch in enumerate(text):
            depth += (ch == "(") - (ch == ")")
            if ch == "/" and depth == 0:
                cut = i
                break
        if cut < 0:
            return product(text)
        num, den = product(text[:cut]), side(text[cut + 1:])
        return num[0] - den[0], num[1] - den[1], num[2] - den[2]

    return side(unit)


def similarity_factor(unit: str, mass_ratio: float, height_ratio: float) -> float:
    """The dynamic-similarity factor of a quantity in ``unit`` between bodies of the given mass and
    height ratios (gravity fixed; see the module docstring)."""
    a, b, c = unit_dimension(unit)
    return mass_ratio**a * height_ratio ** (b + c / 2.0)


# --------------------------------------------------------------------------- loading


@functools.lru_cache(maxsize=2)
def _fmu_parameters(walker: str = "walker") -> dict[str, Any]:
    from kneecosim.models.multibody import load_walker
    from kneecosim.models.walker import feet_parameter_variables, parameter_variables

    variables = feet_parameter_variables() if walker == "walker_feet" else parameter_variables(
        load_walker(parametric=True))
    return {v.name: v for v in variables}


@functools.lru_cache(maxsize=16)
def _feet_body(mass: float, height: float, feet: Any) -> tuple[tuple[str, float], ...]:
    """walker_feet.fmu's body parameters for the Winter body of ``mass`` [kg], ``height`` [m] with ``feet``'s
    prosthesis and residual thigh (a :class:`~kneecosim.models.build_walker_osim.Feet`)."""
    from kneecosim.models.build_walker_osim import FEET_CONFIG, FEET_OSIM_PATH, Subject, render
    from kneecosim.models.multibody import body_parameters

    config = dataclasses.replace(FEET_CONFIG, subject=Subject(mass=mass, height=height), feet=feet)
    with tempfile.TemporaryDirectory(prefix="kneecosim-subject-") as d:
        path = Path(d) / "subject.osim"
        path.write_text(render(config))
        return tuple((k, v) for k, v in body_parameters(path, FEET_OSIM_PATH).items() if k != "treadmill_speed")


@functools.lru_cache(maxsize=16)
def _body(mass: float, height: float) -> tuple[tuple[str, float], ...]:
    from kneecosim.models.build_walker_osim import Subject, WalkerConfig, render
    from kneecosim.models.multibody import body_parameters

    with tempfile.TemporaryDirectory(prefix="kneecosim-subject-") as d:
        path = Path(d) / "subject.osim"
        path.write_text(render(WalkerConfig(subject=Subject(mass=mass, height=height))))
        # The belt is the experiment's, not the body's.
        return tuple((k, v) for k, v in body_parameters(path).items() if k != "treadmill_speed")


def _number(path: Path, key: str, value: Any, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not (lo <= value <= hi):
        raise ValueError(f"subject file {path}: {key} = {value!r} must be a number in [{lo}, {hi}]")
    return float(value)


def is_subject_file(name: str) -> bool:
    """Whether ``name`` names a subject file (a path: it ends with ``.toml`` or holds a folder) rather
    than a subject of ``models/subjects/``."""
    return name.endswith(".toml") or "/" in name or (os.sep in name)


def subject_path(name: str) -> Path:
    """The file of subject ``name``: a subject of ``models/subjects/`` by its name, or a path to a
    subject file (``.toml``); a :class:`ValueError` if there is none."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"subject {name!r} must be a subject name (models/subjects) or a subject file path")
    if is_subject_file(name):
        path = Path(name).expanduser()
        if not path.is_file():
            raise ValueError(f"subject file {path} does not exist")
        return path
    path = SUBJECT_DIR / f"{name}.toml"
    if not path.is_file():
        raise ValueError(f"no virtual subject {name!r}; subjects are {list(subject_names())}, or give a "
                         "subject file's path (.toml)")
    return path


def read_subject(name: str, walker: str = "walker", overrides: dict[str, float] | None = None) -> VirtualSubject:
    """Subject ``name`` (a name of ``models/subjects/`` or a subject file's path) with its FMU parameters for
    ``walker`` (:data:`WALKERS`; see the module docstring). Every key is checked by type and range, with
    the file, the key, its value and what is allowed in the error; a subject of the other walker is an
    error. ``overrides``: parameters over the file's ``[parameters]``, stated as they are (for the
    reference body, then scaled): a search of a subject's own parameters."""
    if walker not in WALKERS:
        raise ValueError(f"walker {walker!r} has no subjects; walkers are {list(WALKERS)}")
    path = subject_path(name)
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"subject file {path} does not parse as TOML: {exc}") from exc
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise ValueError(f"subject file {path}: unknown keys {unknown}; allowed: {sorted(_KEYS)}")
    for key in ("parameters", "anthropometry", *_FEET_TABLES):
        if not isinstance(data.get(key, {}), dict):
            raise ValueError(f"subject file {path}: {key} = {data[key]!r} must be a table ([{key}])")
    if not isinstance(data.get("description", ""), str):
        raise ValueError(f"subject file {path}: description = {data['description']!r} must be a string")
    declared = data.get("walker", "walker")
    if declared not in WALKERS:
        raise ValueError(f"subject file {path}: walker = {declared!r} must be one of {list(WALKERS)}")
    if declared != walker:
        what = ("a subject of the 7-segment walker (feet, ankles, the prosthesis side's residual thigh and foot), "
                "which the 5-segment walker cannot represent" if declared == "walker_feet"
                else "a subject of the 5-segment walker")
        raise ValueError(f"subject file {path}: walker = {declared!r}: {what}; read it with walker={declared!r}, "
                         f"not walker={walker!r}")
    if overrides:
        data = data | {"parameters": dict(data.get("parameters", {})) | dict(overrides)}
    if walker == "walker_feet":
        return _read_feet_subject(name, path, data)
    for key in _FEET_TABLES:
        if key in data:
            raise ValueError(f"subject file {path}: [{key}] is for walker = 'walker_feet' subjects only (the "
                             "amputees of the 7-segment walker; the 5-segment walker has no prosthetic foot)")
    from kneecosim.models.build_walker_osim import Subject as Reference

    ref = Reference()
    fmu = _fmu_parameters()
    values = _parameters(path, data, fmu, "walker")
    anthro = _anthropometry(path, data)
    mass = _number(path, "anthropometry.mass", anthro.get("mass", ref.mass), 30.0, 150.0)
    height = _number(path, "anthropometry.height", anthro.get("height", ref.height), 1.3, 2.1)
    speed = _number(path, "speed", data.get("speed", math.nan), 0.1, 3.0)
    if anthro:
        body = dict(_body(mass, height))
        scaled = _scaled(fmu, values, body, mass / ref.mass, height / ref.height)
        values = {**{k: values[k] for k in values if k not in scaled}, **scaled, **body}
    return VirtualSubject(name=path.stem if is_subject_file(name) else name,
                          description=str(data.get("description", "")).strip(), speed=speed,
                          mass=mass, height=height, parameters=MappingProxyType(values))


def _parameters(path: Path, data: dict, fmu: dict[str, Any], walker: str) -> dict[str, float]:
    """A subject file's ``[parameters]``, each an FMU parameter of ``walker`` within its range."""
    params = data.get("parameters", {})
    bad = sorted(set(params) - set(fmu))
    if bad:
        raise ValueError(f"subject file {path}: {bad} are not {walker} FMU parameters")
    return {k: _number(path, f"parameters.{k}", v, fmu[k].min, fmu[k].max) for k, v in params.items()}


def _anthropometry(path: Path, data: dict) -> dict[str, Any]:
    """A subject file's ``[anthropometry]``, its keys checked (the values are checked where they are used)."""
    anthro = data.get("anthropometry", {})
    bad = sorted(set(anthro) - {"mass", "height"})
    if bad:
        raise ValueError(f"subject file {path}: anthropometry keys {bad} unknown; allowed: mass, height")
    return anthro


def _scaled(fmu: dict[str, Any], values: dict[str, float], body: dict[str, float], fm: float, fh: float,
            clip: bool = False) -> dict[str, float]:
    """Every FMU parameter but the body's, the start phases, the switch and the seed: the file's value or the
    default, times its dynamic-similarity factor (mass ratio ``fm``, height ratio ``fh``); ``clip``: kept
    inside the FMU's range (a default at its range's end stays there: ``ankle_pushoff_t_on`` = 5 s, never)."""
    out = {}
    for k, v in fmu.items():
        if k in body or k.startswith("human_phase") or k in ("human_control", "noise_seed"):
            continue
        x = values.get(k, v.start) * similarity_factor(v.unit, fm, fh)
        if clip:
            x = min(max(x, -math.inf if v.min is None else v.min), math.inf if v.max is None else v.max)
        out[k] = x
    return out


def _table(path: Path, data: dict, key: str) -> dict[str, float]:
    """The walker_feet table ``key`` of a subject file, each field checked against :data:`_FEET_RANGES`."""
    table, ranges = data.get(key, {}), _FEET_RANGES.get(key) or _start_ranges()
    bad = sorted(set(table) - set(ranges))
    if bad:
        raise ValueError(f"subject file {path}: {key} keys {bad} unknown; allowed: {sorted(ranges)}")
    return {k: _number(path, f"{key}.{k}", v, *ranges[k]) for k, v in table.items()}


def _start_ranges() -> dict[str, tuple[float, float]]:
    """walker_feet.fmu's start parameters and their ranges (a coordinate's: ±10 m or rad, its speed ±20)."""
    out = {}
    for k, v in _fmu_parameters("walker_feet").items():
        if k.startswith("human_phase_"):
            out[k] = (v.min, v.max)
        elif k.endswith("_u_0"):
            out[k] = (-20.0, 20.0)
        elif k.endswith("_0"):
            out[k] = (-10.0, 10.0)
    return out


def _read_feet_subject(name: str, path: Path, data: dict) -> VirtualSubject:
    """A ``walker = "walker_feet"`` subject (see the module docstring): its body from Winter's table with the
    residual thigh and the prosthesis, checked against walker_feet.fmu's parameter ranges, and the 7-segment
    human's parameters scaled by similarity from the intact body."""
    from kneecosim.models.build_walker_osim import FEET_CONFIG, Prosthesis, ResidualThigh, intact_mass, total_mass
    from kneecosim.models.build_walker_osim import Subject as Reference

    ref, fmu = Reference(), _fmu_parameters("walker_feet")
    values = _parameters(path, data, fmu, "walker_feet")
    residual = _table(path, data, "residual_limb")
    feet = dataclasses.replace(FEET_CONFIG.feet, prosthesis=Prosthesis(**_table(path, data, "prosthesis")),
                               residual=ResidualThigh(**residual) if "residual_limb" in data else None)
    anthro = _anthropometry(path, data)
    height = _number(path, "anthropometry.height", anthro.get("height", ref.height), 1.3, 2.1)
    if "mass" in anthro:
        mass = _number(path, "anthropometry.mass", anthro["mass"], 30.0, 150.0)
        body_mass = intact_mass(mass, height, feet)
    else:
        body_mass = ref.mass
        mass = total_mass(Reference(mass=body_mass, height=height), feet)
    speed = _number(path, "speed", data.get("speed", math.nan), 0.1, 3.0)
    body = dict(_feet_body(round(body_mass, 6), height, feet))
    for k, v in body.items():
        if not (fmu[k].min <= v <= fmu[k].max):
            raise ValueError(f"subject file {path}: its body gives {k} = {v:g} {fmu[k].unit}, outside walker_feet"
                             f".fmu's [{fmu[k].min:g}, {fmu[k].max:g}] (from [anthropometry], [residual_limb], "
                             "[prosthesis])")
    scaled = _scaled(fmu, values, body, body_mass / ref.mass, height / ref.height, clip=True)
    # The start is the subject's own state (its limit cycle), so it is not scaled.
    values = {**{k: values[k] for k in values if k not in scaled}, **scaled, **body, **_table(path, data, "start")}
    return VirtualSubject(name=path.stem if is_subject_file(name) else name,
                          description=str(data.get("description", "")).strip(), speed=speed,
                          mass=round(mass, 4), height=height, parameters=MappingProxyType(values),
                          walker="walker_feet")


def load_subject(name: str, walker: str = "walker") -> dict[str, float]:
    """The FMU parameters of subject ``name`` for ``walker`` (:data:`WALKERS`; an empty dict for the nominal
    subject of the 5-segment walker)."""
    return dict(read_subject(name, walker).parameters)


def training_subject() -> dict[str, float]:
    """The subject of the training session that gives other subjects their initial policy."""
    return load_subject(TRAINING_SUBJECT)
