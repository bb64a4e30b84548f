"""Where the project's FMUs are: the folder the build writes them to by default (relative to the working
directory, as every command's ``--fmus`` default) and the platform folder of the binary inside an archive."""

from __future__ import annotations

from pathlib import Path

DEFAULT_FMU_DIR = Path("build/fmus")
"""The FMU folder of ``kneecosim build`` and every command's default ``--fmus``."""
PLATFORM = "linux64"
"""FMI 2.0 platform name of the binaries the build compiles and the master loads."""


def binary_entry(model_identifier: str) -> str:
    """The archive entry of the shared library of the FMU whose model identifier is ``model_identifier``."""
    return f"binaries/{PLATFORM}/{model_identifier}.so"
