"""No tracked file names a place on one particular machine: no absolute home or work folder, no Windows
drive, no folder outside the repository (the project stands alone)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Built from pieces so that this file does not match itself.
_ROOTS = "|".join(("wo" + "rk", "ro" + "ot", "ho" + "me", "Us" + "ers"))
MACHINE_PATH = re.compile(
    rf"(?<![\w./~-])/(?:{_ROOTS})/"      # an absolute path under one of those roots
    r"|(?<![\w])[A-Za-z]:\\[\w.]"        # a Windows drive
    r"|\.\./" + "sha" + "red"            # the folder beside the repository
)


def tracked_text_files() -> list[Path]:
    names = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    out = []
    for name in names.decode().split("\0"):
        path = ROOT / name
        if name and path.is_file():
            data = path.read_bytes()
            if b"\0" not in data:
                out.append(path)
    return out


def machine_paths(text: str) -> list[tuple[int, str]]:
    """``(line number, line)`` of each line that names a machine path."""
    return [(i, line.strip()) for i, line in enumerate(text.splitlines(), 1) if MACHINE_PATH.search(line)]


def test_no_tracked_file_names_a_machine_path() -> None:
    files = tracked_text_files()
    assert len(files) > 50
    found = [f"{p.relative_to(ROOT)}:{i}: {line}" for p in files
             for i, line in machine_paths(p.read_text(errors="replace"))]
    assert found == []


def test_the_pattern_catches_machine_paths_and_passes_relative_ones() -> None:
    bad = ["see /" + "work/main/x.py", "`/" + "root/.cache`", "(/" + "home/a/b)", "/" + "Users/me/x",
           "C:" + "\\Users\\me", "../" + "shared/paper/"]
    good = ["build/fmus/walker.fmu", "docs/architecture.md", "network/work/x", "results/home/x", "a:b", "../docs"]
    assert all(machine_paths(s) for s in bad)
    assert not any(machine_paths(s) for s in good)
