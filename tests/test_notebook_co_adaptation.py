"""The co-adaptation notebook (notebooks/co_adaptation.ipynb) runs top to bottom: once on empty folders (it runs
the human mode and a small comparison), then on the finished folders (it loads them). A file of its own so
that the test runner's workers run it beside the other notebooks; ``tests/test_notebooks.py`` has the
runner and the probe protocol, ``tests/conftest.py`` the kernel."""

from __future__ import annotations

from pathlib import Path

import nbformat
import numpy as np
import pandas as pd
import pytest
from test_notebooks import CO_ADAPTATION, images, outputs, run_notebook

CO_ADAPTATION_PROBE = (
    '{"subjects": subjects_table.to_dict(orient="index"),'
    ' "walks": {k: d.to_dict(orient="list") for k, d in walks.items()},'
    ' "walk_table": walk_table.to_dict(orient="index"),'
    ' "human": {s: {"source": h["source"], "folder": str(h["folder"])} for s, h in human.items()},'
    ' "paper": paper_table.to_dict(orient="index"), "compare_source": compare_source,'
    ' "compare_dir": str(compare_dir), "trials": len(comparison)}')


pytestmark = pytest.mark.acceptance


def co_adaptation_params(fmu_dir: Path, policy_file: Path, root: Path, **over) -> dict:
    """Small runs, every folder under ``root``: two subjects, one comparison subject, two tuners, two seeds."""
    return dict(FMU_DIR=str(fmu_dir), POLICY=str(policy_file), SUBJECTS=("AB1", "AB2"), NO_ADAPT_SUBJECT="AB1",
                WALK_CYCLES=30, SKIP_CYCLES=5, HUMAN_DIR=str(root / "human"), HUMAN_SEED=0,
                COMPARE_DIR=str(root / "full-compare"), SMALL_COMPARE_DIR=str(root / "compare"), COMPARE_SEEDS=2,
                COMPARE_SUBJECTS=("AB1",), COMPARE_TUNERS=("policy-iteration", "hand-tuning"), WORKERS=2) | over


def markdown_outputs(nb: nbformat.NotebookNode) -> str:
    return "\n".join(o.data["text/markdown"] for o in outputs(nb) if "text/markdown" in o.get("data", {}))


def table_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith("|")]


@pytest.fixture(scope="module")
def co_adaptation_run(kernel: str, fmu_dir: Path, policy_file: Path, tmp_path_factory) -> tuple:
    """The co-adaptation notebook run once on empty folders: it runs the human mode and the small comparison."""
    root = tmp_path_factory.mktemp("co_adaptation")
    nb, probe, elapsed = run_notebook(CO_ADAPTATION, kernel, co_adaptation_params(fmu_dir, policy_file, root),
                                      CO_ADAPTATION_PROBE)
    return root, nb, probe, elapsed


def test_co_adaptation_notebook_runs_the_human_mode_and_the_comparison(co_adaptation_run, fmu_dir: Path) -> None:
    from kneecosim.models.subjects import read_subject, subject_names
    from kneecosim.report_human import FIGURE_FILE, REPORT_FILE, error_table
    from kneecosim.trial_store import read_summary, read_trial, trial_path
    from kneecosim.walk import walk

    root, nb, probe, elapsed = co_adaptation_run
    # the walks, Fig. 4 of each subject, the prosthesis following the target, the comparison plot
    assert images(nb) >= 5

    # 1. Every subject, as read_subject gives it.
    assert sorted(probe["subjects"]) == sorted(subject_names())
    for name, row in probe["subjects"].items():
        s = read_subject(name)
        assert (row["mass [kg]"], row["height [m]"], row["speed [m/s]"]) == (s.mass, s.height, s.speed)
        assert bool(row["adapts"]) == s.adapts
    ab1 = read_subject("AB1").parameters
    assert probe["subjects"]["AB1"]["knee θe noise SD [deg]"] == pytest.approx(np.degrees(ab1["noise_knee_theta_e"]))
    assert probe["subjects"]["AB1"]["adaptation max [deg]"] == pytest.approx(np.degrees(ab1["adapt_max"]))
    assert probe["subjects"]["nominal"]["knee θe noise SD [deg]"] == 0.0

    # 2. The notebook's AB1 walk is kneecosim.walk.walk's (seeded noise: the same numbers), and the law
    # moved AB1's offset up, AB2's down, and the walk without it not at all.
    w = walk(fmu_dir, cycles=30, walker_parameters=dict(ab1))
    mine = pd.DataFrame(probe["walks"]["AB1"])
    np.testing.assert_allclose(mine["intact_STF_deg"], w.gait["intact_peak_STF_deg"], equal_nan=True)
    ts = w.timeseries
    end = w.gait["start_s"].iloc[-1] + w.gait["duration_s"].iloc[-1]
    last = ts.loc[ts["time"] <= end, "walker.adapt_theta_e"].iloc[-1]
    assert mine["offset_deg"].iloc[-1] == pytest.approx(np.degrees(last), abs=1e-12)
    offsets = {k: pd.DataFrame(v)["offset_deg"] for k, v in probe["walks"].items()}
    assert offsets["AB1"].iloc[-1] > 1.0 and offsets["AB2"].iloc[-1] < -1.0
    assert (offsets["AB1, adapt_rate = 0"] == 0).all()

    # 3. The human mode ran into HUMAN_DIR/<subject>; the notebook's numbers are the trial files' and it shows
    # the command's report.
    shown = markdown_outputs(nb)
    for subject, sign in (("AB1", 1), ("AB2", -1)):
        folder = root / "human" / subject
        h = probe["human"][subject]
        assert h["source"].startswith("ran") and h["folder"] == str(folder)
        assert (folder / REPORT_FILE).is_file() and (folder / FIGURE_FILE).is_file()
        summary = read_summary(folder).iloc[0]
        updates = read_trial(trial_path(folder, int(summary["trial"]))).updates
        ste = error_table(updates).set_index(["phase", "error"]).loc[("STE", "peak [deg]")]
        row = probe["paper"][subject]
        assert row["status"] == summary["status"] == "converged"
        assert row["updates to converge"] == summary["updates_to_converge"]
        assert row["STE peak error, k=0 [deg]"] == pytest.approx(ste["k=0"])
        assert row["STE peak error, mean last 10 [deg]"] == pytest.approx(ste["mean last 10"])
        assert row["here"] == row["paper: intact STF"] == ("rose" if sign > 0 else "fell")
        assert sign * row["intact STF change [deg]"] > 0
        report = (folder / REPORT_FILE).read_text()
        assert all(line in shown for line in table_lines(report))

    # 4. No full comparison in COMPARE_DIR: the small one ran in SMALL_COMPARE_DIR, and its table is shown.
    assert probe["compare_source"].startswith("ran")
    assert probe["compare_dir"] == str(root / "compare") and not (root / "full-compare").exists()
    assert probe["trials"] == 2 * 1 * 2
    table = (root / "compare" / "comparison.md").read_text()
    assert table_lines(table) and all(line in shown for line in table_lines(table))


def test_co_adaptation_notebook_loads_finished_folders(co_adaptation_run, kernel: str, fmu_dir: Path,
                                                      policy_file: Path) -> None:
    """Run again on the same folders, with the comparison as COMPARE_DIR: everything is loaded, nothing rewritten."""
    root, _, first, _ = co_adaptation_run
    stamps = {p: p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()}
    params = co_adaptation_params(fmu_dir, policy_file, root, WALK_CYCLES=10, COMPARE_DIR=str(root / "compare"),
                                  SMALL_COMPARE_DIR=str(root / "unused"))
    nb, probe, elapsed = run_notebook(CO_ADAPTATION, kernel, params, CO_ADAPTATION_PROBE)
    assert {p: p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()} == stamps
    assert all(h["source"] == "loaded" for h in probe["human"].values())
    assert probe["compare_source"] == "loaded" and probe["compare_dir"] == str(root / "compare")
    assert not (root / "unused").exists()
    assert probe["paper"] == first["paper"]
