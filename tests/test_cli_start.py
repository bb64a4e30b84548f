"""The command line starts without the models: building its parser (every command's ``--help``, and the start of
every command) must not import the actuator and walker models, whose CasADi expressions cost about 0.7 s per
command on this machine (CasADi itself, some 20 ms, the FMU pipeline may load)."""

from __future__ import annotations

import subprocess
import sys


def test_the_parser_is_built_without_importing_the_models():
    code = ("import sys, kneecosim.cli as c; c.build_parser(); "
            "print(' '.join(sorted(m for m in sys.modules if m.startswith('kneecosim.models.'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    heavy = {"kneecosim.models.actuator", "kneecosim.models.walker", "kneecosim.models.human_controller",
             "kneecosim.models.multibody"}
    assert not heavy & set(out), f"building the parser imported {sorted(heavy & set(out))}"
