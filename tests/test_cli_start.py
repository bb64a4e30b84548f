"""The command line starts without the models: building its parser (every command's ``--help``, and the start of
every command) must not import CasADi, which costs about 0.7 s per command on this machine."""

from __future__ import annotations

import subprocess
import sys


def test_the_parser_is_built_without_importing_casadi_or_the_models():
    code = ("import sys, kneecosim.cli as c; c.build_parser(); "
            "print(sorted(m for m in sys.modules if m == 'casadi' or m.startswith('kneecosim.models.')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    heavy = eval(out)  # noqa: S307 (our own printed list)
    assert "casadi" not in heavy and "kneecosim.models.actuator" not in heavy and "kneecosim.models.walker" not in heavy
