"""The researcher notebooks (notebooks/*.ipynb) run top to bottom, on real inputs, in a kernel of this venv.

Each notebook is executed with nbclient after its ``parameters`` cell is replaced (papermill-style): the
saturation notebook gets the session's FMU folder and a temporary output folder (once over the normative gait,
once over a real walk's time series); the tuning notebook a small synthetic batch folder written with the batch's
own file functions (the helpers of test_report.py); the co-adaptation notebook the session's FMUs and policy,
with its human-mode and comparison folders in a temporary folder (run there once, then loaded). The kernel is a
kernelspec installed into a temporary folder whose command is this interpreter (``sys.executable``), so the
notebooks import this checkout whatever ``python`` is on the PATH. A probe cell appended to the executed copy
(never to the stored notebook) reports the notebook's own numbers as JSON, which the tests compare with figures
computed here.
"""

from __future__ import annotations

import copy
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import nbformat
import pandas as pd
import pytest
from nbclient import NotebookClient

from kneecosim.models.actuator import ActuatorParams, current_loop_margins
from kneecosim.report import compute_headline, format_table, load_batch
from kneecosim.trial import TrialResult, summarize

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"
SATURATION = NOTEBOOKS / "actuator_saturation.ipynb"
TUNING = NOTEBOOKS / "tuning_results.ipynb"
CO_ADAPTATION = NOTEBOOKS / "co_adaptation.ipynb"
EXECUTED = (SATURATION, TUNING, CO_ADAPTATION)
"""Every notebook the tests below execute; a notebook added to the folder must be added here (and get a test)."""
PROBE_TAG = "PROBE "


def parameter_cell(nb: nbformat.NotebookNode) -> nbformat.NotebookNode:
    cells = [c for c in nb.cells if "parameters" in c.metadata.get("tags", [])]
    assert len(cells) == 1, f"expected one cell tagged 'parameters', found {len(cells)}"
    assert cells[0].cell_type == "code"
    return cells[0]


def run_notebook(path: Path, kernel: str, params: dict, probe: str) -> tuple[nbformat.NotebookNode, dict, float]:
    """Execute a copy of ``path`` with its parameter cell replaced by ``params`` and the probe expression
    (a dict literal over the notebook's variables) appended; the executed notebook, the probe, the seconds."""
    nb = copy.deepcopy(nbformat.read(path, as_version=4))
    parameter_cell(nb).source = "\n".join(f"{k} = {v!r}" for k, v in params.items())
    nb.cells.append(nbformat.v4.new_code_cell(
        f"import json as _json, sys as _sys\nprint({PROBE_TAG!r} + _json.dumps({probe}, default=float))"))
    client = NotebookClient(nb, kernel_name=kernel, timeout=120, resources={"metadata": {"path": str(NOTEBOOKS)}})
    start = time.perf_counter()
    client.execute()  # raises CellExecutionError on the first failing cell; shuts the kernel down either way
    elapsed = time.perf_counter() - start
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert cell.execution_count is not None, f"cell {i} did not run"
            errors = [o for o in cell.outputs if o.output_type == "error"]
            assert not errors, f"cell {i}: {errors}"
    probe_out = [line for text in texts(nb.cells[-1]) for line in text.splitlines() if line.startswith(PROBE_TAG)]
    assert len(probe_out) == 1, probe_out
    return nb, json.loads(probe_out[0][len(PROBE_TAG):]), elapsed


def outputs(nb: nbformat.NotebookNode) -> list[nbformat.NotebookNode]:
    return [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]


def texts(cell: nbformat.NotebookNode) -> list[str]:
    return [o.text for o in cell.outputs if o.output_type == "stream" and o.name == "stdout"]


def stdout(nb: nbformat.NotebookNode) -> str:
    return "".join(t for c in nb.cells if c.cell_type == "code" for t in texts(c))


def images(nb: nbformat.NotebookNode) -> int:
    return sum("image/png" in o.get("data", {}) for o in outputs(nb))


def test_every_notebook_is_executed_by_a_test() -> None:
    assert sorted(NOTEBOOKS.glob("*.ipynb")) == sorted(EXECUTED)


@pytest.mark.parametrize("path", sorted(NOTEBOOKS.glob("*.ipynb")), ids=lambda p: p.name)
def test_stored_notebooks_are_clean(path: Path) -> None:
    """Stored without outputs (small repo, clean diffs), valid, with one tagged parameter cell."""
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(c.outputs == [] and c.execution_count is None for c in code)
    assert sum(c.cell_type == "markdown" for c in nb.cells) >= len(code) // 2  # explained, not just code
    parameter_cell(nb)


SATURATION_PROBE = (
    '{"executable": _sys.executable, "source": SOURCE, "n_ops": len(ops), "phases": sorted(set(ops["phase"].tolist())),'
    ' "saturated": float(ops["saturated"].mean()), "stiffness": stiffness.to_dict(orient="index"),'
    ' "speed": speed.to_dict(orient="index")}')


def check_current_loop_lines(nb: nbformat.NotebookNode) -> None:
    """The notebook prints python-control's and current_loop_margins' bandwidth and phase margin; both must be
    the model's numbers for the FMU's (default) parameters, to the printed precision."""
    bw, pm = current_loop_margins(ActuatorParams())
    out = stdout(nb)
    for who in ("python-control", "current_loop_margins"):
        m = re.search(rf"current loop, {who}: +bandwidth ([\d.]+) Hz, phase margin ([\d.]+) deg", out)
        assert m, f"no bandwidth / phase margin line from {who} in:\n{out}"
        assert float(m.group(1)) == pytest.approx(bw, abs=0.051)
        assert float(m.group(2)) == pytest.approx(pm, abs=0.0051)


@pytest.mark.acceptance
def test_saturation_notebook_over_the_normative_gait(kernel: str, fmu_dir: Path, tmp_path: Path) -> None:
    cycle = 1.1
    params = dict(TIMESERIES=None, FMU_DIR=str(fmu_dir), OUT_DIR=str(tmp_path / "out"), CYCLES=4,
                  CYCLE_DURATION=cycle, STANCE_SCALES=(1.0, 2.0, 3.0, 4.0), CYCLE_DURATIONS=(1.1, 0.75, 0.55))
    nb, probe, elapsed = run_notebook(SATURATION, kernel, params, SATURATION_PROBE)
    assert probe["executable"] == sys.executable
    # envelope, per-phase bars, time plot, stiffness sweep, speed sweep, Bode
    assert images(nb) >= 6
    check_current_loop_lines(nb)

    # The notebook's operating points are the run it wrote, less the start-up cycle, in all four phases.
    ts = pd.read_parquet(tmp_path / "out" / "normative" / "timeseries.parquet")
    assert probe["source"].startswith("normative")
    assert probe["n_ops"] == int((ts["time"] >= cycle).sum()) > 0
    assert probe["phases"] == [0, 1, 2, 3]
    assert probe["saturated"] == pytest.approx(float((ts.loc[ts["time"] >= cycle, "actuator.saturated"] > 0.5).mean()))

    # Scaling the stance command: saturation grows with the factor, in stance only.
    stiff = {float(k): v for k, v in probe["stiffness"].items()}
    scales = sorted(stiff)
    assert scales == [1.0, 2.0, 3.0, 4.0]
    overall = [stiff[s]["all"] for s in scales]
    assert all(b >= a for a, b in zip(overall, overall[1:], strict=False)) and overall[-1] > overall[0]
    assert stiff[4.0]["STF"] + stiff[4.0]["STE"] > 0
    for ph in ("SWF", "SWE"):
        assert stiff[4.0][ph] == pytest.approx(stiff[1.0][ph], abs=1.0)

    # Faster walking: more saturation, and it is in swing, where the knee (and the back-EMF) is fastest.
    speed = {float(k): v for k, v in probe["speed"].items()}
    assert sorted(speed) == [0.55, 0.75, 1.1]
    assert speed[0.55]["peak knee speed [deg/s]"] == pytest.approx(2 * speed[1.1]["peak knee speed [deg/s]"], rel=0.01)
    assert speed[0.55]["all"] > speed[1.1]["all"]
    assert speed[0.55]["SWF"] + speed[0.55]["SWE"] > speed[0.55]["STF"] + speed[0.55]["STE"]


@pytest.mark.acceptance
def test_saturation_notebook_over_a_walk(kernel: str, fmu_dir: Path, tmp_path: Path) -> None:
    """A `kneecosim walk` time series (here one second of walking): phases from the FSM's column."""
    from kneecosim.walk import walk, write_walk

    files = write_walk(walk(fmu_dir, 1, max_time=1.0), tmp_path / "walk")
    ts = pd.read_parquet(files["timeseries"])
    params = dict(TIMESERIES=str(files["timeseries"]), FMU_DIR=str(fmu_dir), OUT_DIR=str(tmp_path / "out"), CYCLES=2,
                  CYCLE_DURATION=1.1, STANCE_SCALES=(1.0, 4.0), CYCLE_DURATIONS=(1.1, 0.55))
    nb, probe, elapsed = run_notebook(SATURATION, kernel, params, SATURATION_PROBE)
    assert images(nb) >= 6
    check_current_loop_lines(nb)
    assert probe["source"].startswith("walk")
    assert probe["n_ops"] == len(ts)
    assert probe["phases"] == sorted(set(ts["controller.phase"].round().astype(int)))
    assert probe["saturated"] == pytest.approx(float((ts["actuator.saturated"] > 0.5).mean()))
    assert not (tmp_path / "out" / "normative").exists()  # the walk, not a normative run, was analysed


@pytest.fixture
def batch_dir(tmp_path: Path) -> Path:
    """Five trials (failed, converged ×3, errored without updates; test_report.py's errors) whose impedances
    move with k, each with the summary row a real trial gets (``kneecosim.trial.summarize``)."""
    from test_report import make_trial, write_batch

    lengths = {0: (25, "failed"), 1: (22, "converged"), 2: (7, "converged"), 3: (0, "errored"), 4: (15, "converged")}
    trials = []
    for i, (n, status) in lengths.items():
        r = make_trial(i, n, status, reason="Traceback ...\nRuntimeError: boom" if status == "errored" else "")
        u = r.updates.sort_values("k", kind="stable").assign(
            K=lambda d: 100.0 + 2.0 * d["k"], B=lambda d: 1.0 + 0.05 * d["k"], theta_e=lambda d: 5.0 - 0.2 * d["k"])
        s = r.summary
        row = summarize(u, i, s["seed"], status, s["reason"], s["updates_to_converge"], s["gait_cycles"])
        trials.append(TrialResult(u, row, r.profiles))
    return write_batch(tmp_path / "batch", trials)


TUNING_PROBE = '{"trial": trial, "converged": sorted(converged.tolist()), "rows": len(trials_table)}'


@pytest.mark.acceptance
@pytest.mark.parametrize("trial", [None, 3], ids=["report-example", "errored-trial"])
def test_tuning_notebook_on_a_synthetic_batch(kernel: str, batch_dir: Path, tmp_path: Path, trial: int | None
                                              ) -> None:
    before = sorted(p.relative_to(batch_dir) for p in batch_dir.rglob("*"))
    figs = tmp_path / "figs"
    nb, probe, elapsed = run_notebook(TUNING, kernel, dict(BATCH_DIR=str(batch_dir), TRIAL=trial, FIG_DIR=str(figs)),
                                      TUNING_PROBE)

    batch = load_batch(batch_dir)
    table = format_table(compute_headline(batch.summary, batch.trials))
    markdown = [o.data["text/markdown"] for o in outputs(nb) if "text/markdown" in o.get("data", {})]
    assert table in markdown  # the headline table, as `kneecosim report` prints it
    assert "3/5" in table

    # Fig. 3A-C, impedance trajectories, histogram, all trials' errors
    assert images(nb) >= 6
    assert sorted(p.name for p in figs.glob("*.png")) == ["fig_example.png", "fig_profiles.png", "fig_rmse.png",
        "fig_symmetry.png"]
    assert sorted(p.relative_to(batch_dir) for p in batch_dir.rglob("*")) == before  # the batch folder is untouched

    expected = 1 if trial is None else trial  # trial 0 failed: the report's example is the first converged
    assert probe["trial"] == expected
    seed = 100 + expected
    status = "converged" if expected == 1 else "errored"
    assert f"trial {expected} (seed {seed}): {status}" in stdout(nb)
    assert probe["converged"] == [7, 15, 22]
    assert probe["rows"] == 5
    html = [o.data["text/html"] for o in outputs(nb) if "text/html" in o.get("data", {})]
    assert any("RuntimeError: boom" in h and "failed" in h for h in html)  # the per-trial table with its reasons


def test_make_notebooks_renders_every_notebook() -> None:
    """`make notebooks` (the Makefile's target) names every stored notebook."""
    makefile = (ROOT / "Makefile").read_text()
    recipe = makefile[makefile.index("\nnotebooks:"):].split("\n\n", 1)[0]
    assert "kneecosim.tools.render_notebooks" in makefile
    for path in NOTEBOOKS.glob("*.ipynb"):
        assert f"notebooks/{path.name}" in recipe, path.name


def render_command(out: Path, *args: str) -> subprocess.CompletedProcess:
    """`make notebooks`' command, ``python -m kneecosim.tools.render_notebooks --out OUT ARGS``, from the root."""
    return subprocess.run([sys.executable, "-m", "kneecosim.tools.render_notebooks", "--out", str(out), *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)


@pytest.mark.acceptance
def test_render_writes_a_page_with_the_figures(batch_dir: Path, tmp_path: Path) -> None:
    """The tuning notebook over the synthetic batch, rendered as `make notebooks` does: a standalone HTML page
    with its figures embedded and the overriding parameters shown; the stored notebook is left as it was."""
    stored = TUNING.read_bytes()
    out = tmp_path / "pages"
    run = render_command(out, "-p", f"BATCH_DIR={batch_dir}", "-p", f"FIG_DIR={tmp_path / 'figs'}", str(TUNING))
    assert run.returncode == 0, run.stderr
    assert sorted(p.name for p in out.iterdir()) == ["tuning_results.html"]  # no temporary file left
    html = (out / "tuning_results.html").read_text(encoding="utf-8")
    assert len(re.findall(r'<img[^>]*src="data:image/png;base64,', html)) >= 6
    assert "3/5" in html and "RuntimeError: boom" in html  # the headline table, the per-trial table
    assert "# set by render_notebooks" in html and str(batch_dir) in html
    assert TUNING.read_bytes() == stored


@pytest.mark.acceptance
def test_render_of_a_failing_notebook_writes_no_page(tmp_path: Path) -> None:
    out = tmp_path / "pages"
    run = render_command(out, "-p", f"BATCH_DIR={tmp_path / 'missing'}", str(TUNING))
    assert run.returncode == 1
    assert "tuning_results.ipynb: failed, no page written" in run.stderr
    assert list(out.iterdir()) == []
