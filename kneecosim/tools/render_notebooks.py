"""The notebooks a reader can see: each ``notebooks/*.ipynb`` executed top to bottom into ``<out>/<name>.html``.

The notebooks are stored without outputs (``tests/test_notebooks.py`` holds them to it), so a reader browsing the
repository sees no figure. This tool runs a notebook in a kernel of this interpreter (a kernelspec in a temporary
folder whose command is ``sys.executable``, so the notebook imports this checkout whatever ``python`` is on the
PATH), from the notebook's folder as Jupyter would, and writes the executed notebook as a standalone HTML page with
its figures embedded (nbconvert's HTML exporter; the PNGs inline as base64), atomically. ``-p NAME=VALUE``
overrides a value of the notebook's ``parameters`` cell (appended to that cell, so the page shows both); VALUE is a
Python literal, or else a string. A notebook whose cell fails writes no page; the others still run, and the exit
status is 1.

    python -m kneecosim.tools.render_notebooks --out results/notebooks notebooks/actuator_saturation.ipynb
    python -m kneecosim.tools.render_notebooks --out DIR -p BATCH_DIR=results/study notebooks/tuning_results.ipynb

``make notebooks`` runs it on every notebook (README, "Further reading").
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import copy
import os
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from kneecosim.files import ensure_folder, write_text_atomic

KERNEL = "kneecosim-render"
DEFAULT_TIMEOUT = 600
"""Seconds one cell may run (nbclient's per-cell timeout)."""


@contextlib.contextmanager
def venv_kernel() -> Iterator[str]:
    """The name of a kernelspec whose command runs ``sys.executable``, found through ``JUPYTER_PATH`` while in
    the context (a temporary folder)."""
    from ipykernel.kernelspec import install

    old = os.environ.get("JUPYTER_PATH")
    with tempfile.TemporaryDirectory(prefix="kneecosim-kernel-") as prefix:
        install(kernel_name=KERNEL, display_name="kneecosim", prefix=prefix)
        os.environ["JUPYTER_PATH"] = os.pathsep.join(p for p in (str(Path(prefix) / "share" / "jupyter"), old) if p)
        try:
            yield KERNEL
        finally:
            if old is None:
                os.environ.pop("JUPYTER_PATH", None)
            else:
                os.environ["JUPYTER_PATH"] = old


def parse_parameter(text: str) -> tuple[str, Any]:
    """``NAME=VALUE`` as ``(NAME, value)``: VALUE a Python literal (``None``, ``3``, ``("AB1",)``), else a string."""
    name, sep, value = text.partition("=")
    if not sep or not name.strip().isidentifier():
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    try:
        return name.strip(), ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return name.strip(), value


def execute(notebook: Path, kernel: str, parameters: Mapping[str, Any] | None = None,
            timeout: int = DEFAULT_TIMEOUT):
    """The notebook at ``notebook`` executed (a copy: the stored file is left as it is), with ``parameters``
    appended to its ``parameters`` cell; raises nbclient's ``CellExecutionError`` on the first failing cell."""
    import nbformat
    from nbclient import NotebookClient

    nb = copy.deepcopy(nbformat.read(notebook, as_version=4))
    if parameters:
        cells = [c for c in nb.cells if "parameters" in c.metadata.get("tags", [])]
        if len(cells) != 1:
            raise ValueError(f"{notebook}: expected one cell tagged 'parameters', found {len(cells)}")
        lines = "\n".join(f"{k} = {v!r}" for k, v in parameters.items())
        cells[0].source = f"{cells[0].source.rstrip()}\n\n# set by render_notebooks\n{lines}"
    NotebookClient(nb, kernel_name=kernel, timeout=timeout,
                   resources={"metadata": {"path": str(notebook.resolve().parent)}}).execute()
    return nb


def to_html(nb) -> str:
    """An executed notebook as a standalone HTML page, its images embedded."""
    from nbconvert import HTMLExporter

    body, _ = HTMLExporter().from_notebook_node(nb)
    return body


def render(notebook: Path | str, out_dir: Path | str, kernel: str, parameters: Mapping[str, Any] | None = None,
           timeout: int = DEFAULT_TIMEOUT) -> Path:
    """Execute ``notebook`` and write it to ``out_dir/<name>.html`` (atomically); returns that path."""
    notebook = Path(notebook)
    page = Path(out_dir) / f"{notebook.stem}.html"
    return write_text_atomic(page, to_html(execute(notebook, kernel, parameters, timeout)))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m kneecosim.tools.render_notebooks", description=__doc__.split(
        "\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("notebooks", nargs="+", type=Path, metavar="NOTEBOOK")
    parser.add_argument("--out", type=Path, required=True, help="folder of the HTML pages")
    parser.add_argument("-p", "--parameter", dest="parameters", action="append", type=parse_parameter, default=[],
                        metavar="NAME=VALUE", help="override a value of the parameters cell (every notebook given)")
    parser.add_argument("--timeout", type=int, default=DEFAULT_TIMEOUT, help="seconds a cell may run")
    args = parser.parse_args(argv)
    from nbclient.exceptions import CellExecutionError

    ensure_folder(args.out)
    failed = []
    with venv_kernel() as kernel:
        for notebook in args.notebooks:
            start = time.perf_counter()
            try:
                page = render(notebook, args.out, kernel, dict(args.parameters), args.timeout)
            except (CellExecutionError, TimeoutError, ValueError) as e:
                failed.append(notebook)
                print(f"{notebook}: failed, no page written:\n{e}", file=sys.stderr)
                continue
            print(f"{notebook} -> {page} ({page.stat().st_size / 1e6:.1f} MB, {time.perf_counter() - start:.0f} s)")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
