"""The layers import only downward and no files import each other (``tests/import_layers.py``); the
check itself is shown to catch an upward import and a cycle on a small tree of its own."""

from __future__ import annotations

from pathlib import Path

import import_layers as il

LAYERS = (("low", ("pkg", "pkg.low.*")), ("high", ("pkg.*",)))


def _tree(root: Path, files: dict[str, str]) -> Path:
    (root / "pyproject.toml").write_text('[tool.setuptools.package-dir]\npkg = "pkg"\n"pkg.low" = "low"\n')
    for rel, text in {"pkg/__init__.py": "", "low/__init__.py": "", **files}.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


def test_the_repository_imports_only_downward_and_without_cycles() -> None:
    assert il.violations() == []


def test_every_layer_has_modules_and_the_mapped_folders_are_found() -> None:
    modules = il.find_modules(il.package_dirs(il.ROOT))
    layers = {il.layer_of(m) for m in modules}
    assert layers == set(range(len(il.LAYERS)))
    assert "kneecosim.cosim.master" in modules and "kneecosim.tuner.fsm" in modules
    assert il.layer_of("kneecosim.files") == 0 and il.layer_of("kneecosim.cli") == len(il.LAYERS) - 1


def test_the_check_catches_an_upward_import_in_a_function_and_under_type_checking(tmp_path: Path) -> None:
    root = _tree(tmp_path, {
        "pkg/app.py": "from pkg.low import base\n",
        "low/base.py": "def f():\n    from pkg import app\n",
        "low/typed.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg.app import X\n",
    })
    found = il.violations(root, LAYERS)
    assert any("pkg.low.base (layer low) imports pkg.app (layer high) at line 2" in v for v in found)
    assert any("pkg.low.typed (layer low) imports pkg.app (layer high) at line 3" in v for v in found)


def test_the_check_catches_a_cycle_within_a_layer_also_through_relative_imports(tmp_path: Path) -> None:
    root = _tree(tmp_path, {
        "pkg/a.py": "from pkg import b\n",
        "pkg/b.py": "from . import c\n",
        "pkg/c.py": "import pkg.a\n",
        "pkg/d.py": "from pkg.a import x\n",
    })
    assert il.violations(root, LAYERS) == ["import cycle: pkg.a -> pkg.b -> pkg.c"]


def test_a_clean_tree_passes(tmp_path: Path) -> None:
    root = _tree(tmp_path, {"pkg/app.py": "from pkg.low import base\nimport os\n", "low/base.py": "import json\n"})
    assert il.violations(root, LAYERS) == []
