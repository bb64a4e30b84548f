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
"""

from __future__ import annotations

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
_KEYS = {"description", "speed", "anthropometry", "parameters"}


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

    @property
    def adapts(self) -> bool:
        """Whether the subject's intact knee co-adapts (a non-zero adaptation rate, sign and size)."""
        p = self.parameters
        return bool(p.get("adapt_rate", 0.0) and p.get("adapt_sign", 0.0) and p.get("adapt_max", 0.0))


def subject_names() -> tuple[str, ...]:
    return tuple(sorted(p.stem for p in SUBJECT_DIR.glob("*.toml")))


def tuning_subjects() -> tuple[str, ...]:
    """The subjects a tuner is evaluated on: every subject but the training session's."""
    return tuple(n for n in subject_names() if n != TRAINING_SUBJECT)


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


@functools.lru_cache(maxsize=1)
def _fmu_parameters() -> dict[str, Any]:
    from kneecosim.models.multibody import load_walker
    from kneecosim.models.walker import parameter_variables

    return {v.name: v for v in parameter_variables(load_walker(parametric=True))}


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


def read_subject(name: str) -> VirtualSubject:
    """Subject ``name`` (a name of ``models/subjects/`` or a subject file's path) with its walker FMU
    parameters (see the module docstring). Every key is checked by type and range, with the file and
    the key in the error."""
    path = subject_path(name)
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"subject file {path} does not parse as TOML: {exc}") from exc
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise ValueError(f"subject file {path}: unknown keys {unknown}; allowed: {sorted(_KEYS)}")
    for key in ("parameters", "anthropometry"):
        if not isinstance(data.get(key, {}), dict):
            raise ValueError(f"subject file {path}: {key} = {data[key]!r} must be a table ([{key}])")
    if not isinstance(data.get("description", ""), str):
        raise ValueError(f"subject file {path}: description = {data['description']!r} must be a string")
    from kneecosim.models.build_walker_osim import Subject as Reference

    ref = Reference()
    fmu = _fmu_parameters()
    params = data.get("parameters", {})
    bad = sorted(set(params) - set(fmu))
    if bad:
        raise ValueError(f"subject file {path}: {bad} are not walker FMU parameters")
    values = {k: _number(path, f"parameters.{k}", v, fmu[k].min, fmu[k].max) for k, v in params.items()}
    anthro = data.get("anthropometry", {})
    bad = sorted(set(anthro) - {"mass", "height"})
    if bad:
        raise ValueError(f"subject file {path}: anthropometry keys {bad} unknown; allowed: mass, height")
    mass = _number(path, "anthropometry.mass", anthro.get("mass", ref.mass), 30.0, 150.0)
    height = _number(path, "anthropometry.height", anthro.get("height", ref.height), 1.3, 2.1)
    speed = _number(path, "speed", data.get("speed", math.nan), 0.1, 3.0)
    if anthro:
        body = dict(_body(mass, height))
        fm, fh = mass / ref.mass, height / ref.height
        scaled = {}
        for k, v in fmu.items():
            if k in body or k.startswith("human_phase") or k in ("human_control", "noise_seed"):
                continue
            scaled[k] = values.get(k, v.start) * similarity_factor(v.unit, fm, fh)
        values = {**{k: values[k] for k in values if k not in scaled}, **scaled, **body}
    return VirtualSubject(name=path.stem if is_subject_file(name) else name,
                          description=str(data.get("description", "")).strip(), speed=speed,
                          mass=mass, height=height, parameters=MappingProxyType(values))


def load_subject(name: str) -> dict[str, float]:
    """The walker FMU parameters of subject ``name`` (an empty dict for the nominal subject)."""
    return dict(read_subject(name).parameters)


def training_subject() -> dict[str, float]:
    """The subject of the training session that gives other subjects their initial policy."""
    return load_subject(TRAINING_SUBJECT)
