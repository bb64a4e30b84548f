"""The co-simulation engine (``cosim/``) is generic (``docs/architecture.md``, "Layers"): its code names
no joint, leg, gait or prosthesis part, but in the modules listed in :data:`PROSTHESIS_AWARE` (none). Names,
string constants and definitions are read from the syntax tree; docstrings and comments (examples, references)
are prose and not read."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOMAIN = re.compile(r"(?<![A-Za-z])(knee|hip|ankle|foot|heel|shank|thigh|screw|motor|prosthes\w*|gait|walker|"
                    r"actuator|stance|swing|impedance|phase)(?![a-z])", re.IGNORECASE)

PROSTHESIS_AWARE: dict[str, str] = {}
"""Modules of ``cosim/`` allowed to name the prosthesis, with the reason (none now: the HIL protocol's fields are
generic, ``effort``/``position``/...; the actuator's names for them are the application's,
``kneecosim/hil_channels.py``; the emulator, which serves the actuator FMU, is ``kneecosim/hil_emulator.py``; the
goniometer's input is ``true_angle``)."""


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


def test_cosim_names_no_prosthesis_part() -> None:
    found = {p.name: domain_words(p.read_text(encoding="utf-8")) for p in sorted((ROOT / "cosim").glob("*.py"))}
    assert len(found) > 10
    stray = {name: sorted(words) for name, words in found.items() if words and name not in PROSTHESIS_AWARE}
    assert not stray, f"prosthesis names in the generic engine (docs/architecture.md, Layers): {stray}"
    stale = sorted(name for name in PROSTHESIS_AWARE if not found.get(name))
    assert not stale, f"PROSTHESIS_AWARE lists modules that no longer name the prosthesis: {stale}"


def test_the_scan_reads_code_not_prose() -> None:
    source = '"""The knee."""\nimport isinstance_\nx = "kneecosim-run"  # the knee\ny = "knee_angle"\n'
    assert domain_words(source) == {"knee"}
