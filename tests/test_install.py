"""Installed, the project is one import name: ``pip install`` puts ``kneecosim`` (and its dist-info) into
site-packages and nothing else, with the data files the code reads; the console script answers."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The repository's tracked files, copied and installed (no dependencies) into a target folder."""
    tmp = tmp_path_factory.mktemp("install")
    source, target = tmp / "source", tmp / "target"
    names = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    for name in filter(None, names.decode().split("\0")):
        (source / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, source / name)
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(target),
                           str(source)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return target


def test_the_only_top_level_name_is_kneecosim(installed: Path) -> None:
    names = {p.name for p in installed.iterdir() if not p.name.endswith(".dist-info") and p.name != "bin"}
    assert names == {"kneecosim"}
    package = installed / "kneecosim"
    for part in ("cosim/master.py", "cosim/c/native_loop.c", "fmus/build.py", "fmus/c/fmi2_wrapper.c",
                 "models/walker.osim", "models/subjects/AB1.toml", "tuner/fsm.py", "cli.py", "files.py",
                 "tools/gait_search.py"):
        assert (package / part).is_file(), part


def test_the_installed_package_imports_from_its_folder(installed: Path, tmp_path: Path) -> None:
    code = ("import kneecosim.cosim.master, kneecosim.models.subjects, kneecosim.cli; "
            "print(kneecosim.cosim.master.__file__); print(kneecosim.models.subjects.subject_names())")
    env = dict(os.environ, PYTHONPATH=str(installed))
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    path, subjects = proc.stdout.splitlines()
    assert Path(path).is_relative_to(installed) and "nominal" in subjects


def test_the_console_script_answers_help(tmp_path: Path) -> None:
    script = Path(sys.executable).parent / "kneecosim"
    proc = subprocess.run([str(script), "--help"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("usage: kneecosim") and "tune" in proc.stdout
