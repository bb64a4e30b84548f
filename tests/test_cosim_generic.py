"""The co-simulation engine (``cosim/``) is generic (``docs/architecture.md``, "Layers"): its code names
no joint, leg, gait or prosthesis part, but in the modules listed in :data:`PROSTHESIS_AWARE`, which carry
the prosthesis's hardware link and its sensor. Names, string constants and definitions are read from the
syntax tree; docstrings and comments (examples, references) are prose and not read."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOMAIN = re.compile(r"(?<![A-Za-z])(knee|hip|ankle|foot|heel|shank|thigh|screw|motor|prosthes\w*|gait|walker|"
                    r"actuator|stance|swing|impedance|phase)(?![a-z])", re.IGNORECASE)

PROSTHESIS_AWARE = {
    "hil_protocol.py": "the wire protocol carries the actuator's signals: torque_command, knee_angle, knee_torque, "
                       "motor_*, screw_force, ... (docs/hil-protocol.md)",
    "hil.py": "the hardware adapter speaks that protocol, and adds device_knee_angle and device_knee_velocity",
    "hil_emulator.py": "the reference device: serves the actuator FMU (default build/fmus/actuator.fmu) behind it",
    "goniometer.py": "the human mode's sensor: its input is knee_angle (docs/human-mode.md)",
}


def domain_words(source: str) -> set[str]:
    """The prosthesis words in ``source``'s code: names, attributes, arguments, definitions and string
    constants, docstrings and bare string statements left out."""
    tree = ast.parse(source)
    prose = {id(n.value) for n in ast.walk(tree) if isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant)}
    words = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in prose:
            text = node.value
        elif isinstance(node, ast.Name):
            text = node.id
        elif isinstance(node, ast.Attribute):
            text = node.attr
        elif isinstance(node, ast.arg):
            text = node.arg
        elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            text = node.name
        else:
            continue
        words.update(m.group(0).lower() for m in DOMAIN.finditer(text))
    return words


def test_cosim_names_the_prosthesis_only_in_its_hardware_link_and_sensor() -> None:
    found = {p.name: domain_words(p.read_text(encoding="utf-8")) for p in sorted((ROOT / "cosim").glob("*.py"))}
    assert len(found) > 10
    stray = {name: sorted(words) for name, words in found.items() if words and name not in PROSTHESIS_AWARE}
    assert not stray, f"prosthesis names in the generic engine (docs/architecture.md, Layers): {stray}"
    stale = sorted(name for name in PROSTHESIS_AWARE if not found.get(name))
    assert not stale, f"PROSTHESIS_AWARE lists modules that no longer name the prosthesis: {stale}"


def test_the_scan_reads_code_not_prose() -> None:
    source = '"""The knee."""\nimport isinstance_\nx = "kneecosim-run"  # the knee\ny = "knee_angle"\n'
    assert domain_words(source) == {"knee"}
