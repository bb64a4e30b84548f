"""The import-order check: every module of the repository's packages imports only its own layer or those
below it, and no two files import each other, directly or around a longer cycle.

    python tests/import_layers.py          # prints the violations, exit code 1 if there are any

Modules are found through ``[tool.setuptools.package-dir]`` of ``pyproject.toml`` (``kneecosim.cosim`` is
the folder ``cosim/``), and every ``import``/``from ... import`` is read from the syntax tree: at module
level, inside functions and under ``if TYPE_CHECKING:`` alike. Layers (``docs/architecture.md``, "Layers"):
"""

from __future__ import annotations

import ast
import sys
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("foundation", ("kneecosim", "kneecosim.files", "kneecosim.stopping", "kneecosim.checks", "kneecosim.bounds",
                    "kneecosim.gym_registration")),
    ("fmus", ("kneecosim.fmus.*",)),
    ("models", ("kneecosim.models.*",)),
    ("cosim", ("kneecosim.cosim.*",)),
    ("tuner", ("kneecosim.tuner.*",)),
    ("application", ("kneecosim.*",)),
)
"""Lowest first. A pattern ``a.b`` names one module, ``a.b.*`` the package and everything in it; a module
belongs to the layer of its most specific pattern (an exact name, then the longest package)."""

__doc__ += "".join(f"\n- {name}: {', '.join(patterns)}" for name, patterns in LAYERS) + "\n"


@dataclass(frozen=True)
class Module:
    name: str
    path: Path
    is_package: bool


@dataclass(frozen=True)
class Import:
    importer: str
    imported: str
    line: int


def package_dirs(root: Path) -> dict[str, Path]:
    """Package name -> folder, from ``pyproject.toml``'s ``[tool.setuptools.package-dir]``."""
    config = tomllib.loads((root / "pyproject.toml").read_text())
    mapping = config.get("tool", {}).get("setuptools", {}).get("package-dir", {})
    return {name: root / folder for name, folder in mapping.items() if name}


def find_modules(package_dir: Mapping[str, Path]) -> dict[str, Module]:
    """Every module under the mapped folders, by dotted name (a folder mapped to a package is not also
    a subpackage of its parent's folder, so each file has exactly one name)."""
    modules: dict[str, Module] = {}
    mapped = {p.resolve() for p in package_dir.values()}
    for pkg, folder in sorted(package_dir.items()):
        for path in sorted(folder.rglob("*.py")):
            rel = path.relative_to(folder)
            parents = [folder.joinpath(*rel.parts[:i]).resolve() for i in range(1, len(rel.parts))]
            if any(p in mapped for p in parents) or any(not (p / "__init__.py").is_file() for p in parents):
                continue  # another mapping's folder, or not inside a package
            parts = list(rel.with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            if is_package:
                parts.pop()
            name = ".".join([pkg, *parts])
            modules[name] = Module(name, path, is_package)
    return modules


def imports_of(module: Module) -> list[tuple[str, int]]:
    """``(dotted target, line)`` of every import statement in the module, anywhere in its tree. For
    ``from a import b`` the target is ``a.b`` when that is a module, else ``a`` (resolved later)."""
    tree = ast.parse(module.path.read_text(), filename=str(module.path))
    package = module.name if module.is_package else module.name.rpartition(".")[0]
    found: list[tuple[str, int]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[:len(anchor) - (node.level - 1)]
                base = ".".join([*anchor, base] if base else anchor)
            found += [(f"{base}.{alias.name}", node.lineno) for alias in node.names]
            found.append((base, node.lineno))
    return found


def resolve(target: str, modules: Mapping[str, Module]) -> str | None:
    """The repository module ``target`` names (itself, or its longest existing prefix), None if outside."""
    parts = target.split(".")
    for n in range(len(parts), 0, -1):
        name = ".".join(parts[:n])
        if name in modules:
            return name
    return None


def layer_of(module: str, layers: Sequence[tuple[str, Sequence[str]]] = LAYERS) -> int:
    """Index in ``layers`` of the module's most specific pattern; a :class:`ValueError` if none matches."""
    best: tuple[int, int] | None = None  # (specificity, layer)
    for i, (_, patterns) in enumerate(layers):
        for pattern in patterns:
            if pattern.endswith(".*"):
                pkg = pattern[:-2]
                hit = module == pkg or module.startswith(pkg + ".")
                score = 2 * pkg.count(".") + 1
            else:
                hit = module == pattern
                score = 1_000
            if hit and (best is None or score > best[0]):
                best = (score, i)
    if best is None:
        raise ValueError(f"module {module} is in no layer")
    return best[1]


def import_graph(modules: Mapping[str, Module]) -> list[Import]:
    """Every import from one repository module of another (a module importing itself is left out)."""
    edges: dict[tuple[str, str], Import] = {}
    for name, module in modules.items():
        for target, line in imports_of(module):
            imported = resolve(target, modules)
            if imported is not None and imported != name and (name, imported) not in edges:
                # `from pkg import mod` resolves twice (pkg.mod and pkg): keep the module, drop the package
                edges[(name, imported)] = Import(name, imported, line)
    for (a, b) in list(edges):
        if modules[b].is_package and any(
                (a, c) in edges and c.startswith(b + ".") and edges[(a, c)].line == edges[(a, b)].line
                for c in modules):
            del edges[(a, b)]
    return list(edges.values())


def upward_imports(edges: Iterable[Import], layers: Sequence[tuple[str, Sequence[str]]] = LAYERS) -> list[str]:
    """One message per import of a higher layer."""
    out = []
    for e in edges:
        lo, hi = layer_of(e.importer, layers), layer_of(e.imported, layers)
        if hi > lo:
            out.append(f"{e.importer} (layer {layers[lo][0]}) imports {e.imported} (layer {layers[hi][0]}) "
                       f"at line {e.line}")
    return out


def cycles(edges: Iterable[Import]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    graph: dict[str, set[str]] = {}
    for e in edges:
        graph.setdefault(e.importer, set()).add(e.imported)
        graph.setdefault(e.imported, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0

    def visit(v: str) -> None:  # recursion depth is bounded by the number of modules (~100)
        nonlocal counter
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def violations(root: Path = ROOT, layers: Sequence[tuple[str, Sequence[str]]] = LAYERS) -> list[str]:
    """Every upward import and every import cycle of the repository at ``root``."""
    modules = find_modules(package_dirs(root))
    edges = import_graph(modules)
    for name in modules:
        layer_of(name, layers)  # every module has a layer
    return upward_imports(edges, layers) + [f"import cycle: {' -> '.join(c)}" for c in cycles(edges)]


def main() -> int:
    found = violations()
    for line in found:
        print(line)
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
