"""Modules of kneecosim's ``cosim/`` layer loaded into the OSL environment from their files in this repository.

Some of kneecosim's lowest layer is standard library only (the HIL wire protocol, the real-time scheduling helper),
so it imports under numpy 1 (the SDK's pin) and without the rest of kneecosim (FMUs, CasADi, numpy 2). Loading those
files rather than copying them keeps one implementation, and one contract, on both sides of the process boundary.
``.venv-osl`` puts this repository's ``osl/`` folder on its path (``make osl``), which is what makes the relative
path below hold.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

COSIM = Path(__file__).resolve().parents[2] / "cosim"
"""The repository's ``cosim/`` folder."""
STANDARD_LIBRARY_ONLY = ("hil_protocol", "realtime")
"""The modules of ``cosim/`` that may be loaded here: those that import nothing but the standard library."""


def load_cosim_module(name: str) -> ModuleType:
    """``cosim/<name>.py`` as the module ``kneecosim_osl._<name>`` (loaded once; ``name`` one of
    :data:`STANDARD_LIBRARY_ONLY`)."""
    if name not in STANDARD_LIBRARY_ONLY:
        raise ValueError(f"kneecosim_osl: cosim module {name!r} is not one of {STANDARD_LIBRARY_ONLY} (the "
                         "standard-library-only modules the OSL environment can load)")
    qualified = f"kneecosim_osl._{name}"
    if qualified in sys.modules:
        return sys.modules[qualified]
    source = COSIM / f"{name}.py"
    if not source.is_file():
        raise ImportError(f"kneecosim_osl needs the repository's module at {source}; run it from a checkout of "
                          "kneecosim (make osl)")
    spec = importlib.util.spec_from_file_location(qualified, source)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[qualified] = module  # before exec: its dataclasses look their module up by name
    spec.loader.exec_module(module)
    return module
