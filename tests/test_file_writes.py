"""Files are written through ``kneecosim/files.py`` (``docs/architecture.md``, "Conventions"): no other module
of the package, its tools or the benchmarks writes, renames or copies a file itself, but for the few
listed in :data:`ALLOWED` with the reason. Every call is read from the syntax tree; a write into the file
handle that :func:`kneecosim.files.write_atomic` passes to a ``lambda`` is that function's write.

    python tests/test_file_writes.py    # lists every write outside files.py
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCANNED = ("kneecosim/", "fmus/", "models/", "cosim/", "tuner/", "benchmarks/")
"""The folders held to the rule. Not ``tests/`` (fixtures write what they like), nor ``examples/`` and
``osl/``: they run in the Open Source Leg's own venv, without kneecosim (docs/osl.md)."""
WRITER = "kneecosim/files.py"

ALLOWED: dict[tuple[str, str], str] = {
    ("fmus/build.py", "open(w)"): "the build's lock file: its content is never read, flock() is the lock",
    ("fmus/build.py", ".write_bytes"): "the wrapper's C sources, compiler input in the build's temporary folder",
    ("fmus/build.py", ".write_text"): "the generated C sources, compiler input in the build's temporary folder",
    ("fmus/build.py", "zipfile.ZipFile(w)"): "the FMU zipped in the build's temporary folder, then copied out by "
                                             "write_bytes_atomic once it validates",
    ("models/subjects/__init__.py", ".write_text"): "a subject's .osim in a temporary folder, read back at once "
                                                    "for its body parameters",
    ("kneecosim/tools/integration_study.py", ".write_text"): "a C driver in the study's temporary work folder, "
                                                             "compiler input",
    ("kneecosim/tools/integration_study.py", "np.savez"): "the OpenSim side's job files in a temporary folder",
    ("benchmarks/make_run.py", "shutil.copy2"): "a copy of the checkout in a temporary folder to time `make run` on",
    ("benchmarks/make_run.py", "shutil.copytree"): "the built FMUs copied into that temporary checkout",
    ("benchmarks/make_run.py", ".symlink_to"): "that temporary checkout's links to the venv and the packages",
    ("benchmarks/walker_vs_opensim.py", "np.savez"): "the OpenSim side's job files in a temporary folder",
    ("benchmarks/opensim_side.py", "np.savez"): "its answer to a job, in the caller's temporary folder (a script "
                                                "of the OpenSim process, it imports nothing of kneecosim)",
}
"""``(file, kind of call)``: why it may write itself. Scratch files in a temporary folder of their own are
not results: nobody reads them half-written."""

WRITE_ATTRIBUTES = {"write_text", "write_bytes", "savefig", "to_parquet", "to_csv", "write_table", "rename",
                    "symlink_to", "hardlink_to", "touch"}
WRITE_FUNCTIONS = {"os.replace", "os.rename", "os.link", "shutil.move", "shutil.copy", "shutil.copy2",
                   "shutil.copyfile", "shutil.copytree", "np.save", "np.savez", "np.savetxt", "json.dump",
                   "pickle.dump"}


def _dotted(node: ast.AST) -> str:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return f"{_dotted(node.value)}.{node.attr}"
    return ""


def _mode(call: ast.Call, position: int) -> str:
    arg = call.args[position] if len(call.args) > position else next(
        (k.value for k in call.keywords if k.arg == "mode"), None)
    return arg.value if isinstance(arg, ast.Constant) and isinstance(arg.value, str) else "r"


def writes(source: str) -> list[tuple[int, str]]:
    """``(line, kind)`` of each call in ``source`` that writes, renames or copies a file itself."""
    tree = ast.parse(source)
    handed = set()  # the nodes inside a lambda given to write_atomic: they write to its file handle
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and _dotted(node.func).rsplit(".", 1)[-1] == "write_atomic":
            for arg in node.args:
                if isinstance(arg, ast.Lambda):
                    handed.update(id(n) for n in ast.walk(arg))
    found = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call) or id(node) in handed:
            continue
        name = _dotted(node.func)
        kind = ""
        if name in WRITE_FUNCTIONS:
            kind = name
        elif name == "open" and set(_mode(node, 1)) & set("wax+"):
            kind = "open(w)"
        elif isinstance(node.func, ast.Attribute) and node.func.attr == "open" and set(_mode(node, 0)) & set("wax+"):
            kind = ".open(w)"
        elif name in ("zipfile.ZipFile", "tarfile.open") and set(_mode(node, 1)) & set("wax"):
            kind = f"{name}(w)"
        elif isinstance(node.func, ast.Attribute) and node.func.attr in WRITE_ATTRIBUTES:
            if node.func.attr == "rename" and not node.args:  # pandas' rename(columns=...)
                continue
            kind = f".{node.func.attr}"
        if kind:
            found.append((node.lineno, kind))
    return sorted(found)


def scanned_files() -> list[str]:
    names = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard", *SCANNED],
                           cwd=ROOT, capture_output=True, check=True).stdout.decode().split("\0")
    return sorted(n for n in names if n.endswith(".py") and n != WRITER and (ROOT / n).is_file())


def all_writes() -> dict[tuple[str, str], list[int]]:
    out: dict[tuple[str, str], list[int]] = {}
    for name in scanned_files():
        for line, kind in writes((ROOT / name).read_text(encoding="utf-8")):
            out.setdefault((name, kind), []).append(line)
    return out


def test_files_are_written_through_files_py_only() -> None:
    assert len(scanned_files()) > 50
    found = all_writes()
    stray = {f"{name}:{lines[0]} {kind}" for (name, kind), lines in found.items() if (name, kind) not in ALLOWED}
    assert not stray, f"writes outside {WRITER} (use its atomic writers, or list the case in ALLOWED): {sorted(stray)}"
    stale = set(ALLOWED) - set(found)
    assert not stale, f"ALLOWED names writes that are gone: {sorted(stale)}"


def test_the_scan_sees_each_kind_of_write() -> None:
    source = (
        "import os, shutil, zipfile\n"
        "p.write_text('x')\n"
        "os.replace(a, b)\n"
        "open(p, 'w')\n"
        "open(p)\n"  # a read: not listed
        "p.open(mode='ab')\n"
        "fig.savefig(p)\n"
        "zipfile.ZipFile(p, 'w')\n"
        "df.rename(columns={})\n"  # pandas: not listed
        "write_atomic(p, lambda fh: df.to_parquet(fh))\n"  # files.py's handle: not listed
        "shutil.copy2(a, b)\n"
    )
    assert writes(source) == [(2, ".write_text"), (3, "os.replace"), (4, "open(w)"), (6, ".open(w)"),
                              (7, ".savefig"), (8, "zipfile.ZipFile(w)"), (11, "shutil.copy2")]


def test_a_folder_is_published_whole_and_a_whole_one_is_kept(tmp_path: Path) -> None:
    from kneecosim.cosim.executors import FmuBundle
    from kneecosim.files import set_aside, write_folder_atomic

    files = (("a.fmu", b"aaa"), ("b.fmu", b"bb"))
    folder = write_folder_atomic(tmp_path / "f", files)
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == dict(files)
    assert oct((folder / "a.fmu").stat().st_mode & 0o777) == "0o644"
    (folder / "a.fmu").write_bytes(b"xyz")  # same size: taken as whole, kept
    assert write_folder_atomic(folder, files) == folder and (folder / "a.fmu").read_bytes() == b"xyz"
    (folder / "b.fmu").unlink()  # incomplete (a crash): replaced
    write_folder_atomic(folder, files)
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == dict(files)
    assert [p.name for p in tmp_path.iterdir()] == ["f"]  # no staging folder left
    bundle = FmuBundle(files)
    unpacked = bundle.materialize(tmp_path / "w")
    assert unpacked.name == f"kneecosim-fmus-{bundle.digest[:24]}" and (unpacked / "b.fmu").read_bytes() == b"bb"
    aside = set_aside(unpacked / "b.fmu", ".corrupt")
    assert aside.name == "b.fmu.corrupt" and aside.read_bytes() == b"bb" and not (unpacked / "b.fmu").exists()


if __name__ == "__main__":
    for (name, kind), lines in sorted(all_writes().items()):
        print(f"{name}:{','.join(map(str, lines))} {kind}{'' if (name, kind) in ALLOWED else '  NOT ALLOWED'}")
    sys.exit(0)
