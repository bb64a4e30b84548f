"""The command line starts without the models: building its parser (every command's ``--help``, and the start of
every command) must not import the actuator and walker models, whose CasADi expressions cost about 0.7 s per
command on this machine (CasADi itself, some 20 ms, the FMU pipeline may load)."""

from __future__ import annotations

import json
import subprocess
import sys


def test_the_parser_is_built_without_importing_the_models():
    code = ("import sys, kneecosim.cli as c; c.build_parser(); "
            "print(' '.join(sorted(m for m in sys.modules if m.startswith('kneecosim.models.'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    heavy = {"kneecosim.models.actuator", "kneecosim.models.walker", "kneecosim.models.human_controller",
             "kneecosim.models.multibody"}
    assert not heavy & set(out), f"building the parser imported {sorted(heavy & set(out))}"


def test_no_command_parser_imports_the_trial_stack():
    """Building any sub-command's parser (with its lazily added options: batch, report, compare) and so rejecting
    its bad arguments imports neither the trial nor pandas, SciPy and Gymnasium, which cost about 1.2 s per command
    start on this machine (a test that starts the command line many times pays that each time). The commands are
    taken from the parser, so a new one is checked too; each is built in turn in one process, and the first that
    imports one of them is named."""
    code = """
import json, sys
import kneecosim.cli as c
heavy = ("pandas", "scipy", "gymnasium", "kneecosim.trial")
sub = next(a for a in c.build_parser([])._actions if a.dest == "command")
found = {}
for name in sub.choices:
    c.build_parser([name])
    found[name] = [m for m in heavy if m in sys.modules]
    if found[name]:
        break
print(json.dumps(found))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    found = json.loads(out)
    assert {"batch", "report", "compare", "walk", "tune"} <= set(found), f"the sub-commands found: {sorted(found)}"
    culprits = {name: modules for name, modules in found.items() if modules}
    assert not culprits, f"building these commands' parsers imported the trial stack: {culprits}"
