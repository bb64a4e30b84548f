"""The batch report (kneecosim/report.py) on synthetic batch folders whose numbers are computed here by hand.

The folder is written with the batch's own file functions (kneecosim/trial_store.py; the format is tested in
test_batch.py);
the errors are chosen so that the pooling rules matter: a trial longer than 20 updates, one shorter
than 10 (its first and last 10 overlap), an errored trial without updates, rows stored out of order.
"""

from __future__ import annotations

import json
import math
import statistics
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from kneecosim.models.phases import PHASES
from kneecosim.report import FIGURES, compute_headline, headline_table, load_batch, write_report
from kneecosim.trial import TrialResult
from kneecosim.trial_store import CONFIG_FORMAT, SUMMARY_COLUMNS, TRIAL_COLUMNS, summary_frame, trial_path, write_trial

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def errors_of(trial: int, n: int) -> dict[str, tuple[list[float], list[float]]]:
    """Peak [deg] and duration [%] errors per phase and update, distinct numbers for each cell."""
    out = {}
    for p, ph in enumerate(PHASES):
        peak = [(-1) ** (k + p) * (4.0 + p - 0.3 * k + 0.1 * trial) for k in range(n)]
        dur = [(-1) ** k * (2.0 + 0.5 * p) * math.exp(-k / 6) + 0.05 * trial for k in range(n)]
        out[ph] = (peak, dur)
    return out


def make_trial(trial: int, n: int, status: str, reason: str = "", profiles: bool = True) -> TrialResult:
    errs = errors_of(trial, n)
    rows = [dict(k=k, phase=ph, peak_prosthesis_deg=10 + errs[ph][0][k], peak_target_deg=10.0,
                 duration_prosthesis_s=0.3, duration_target_s=0.3, error_peak_deg=errs[ph][0][k],
                 error_duration_pct=errs[ph][1][k], dK=0.0, dB=0.0, dtheta_e=0.0, K=100.0, B=1.0, theta_e=5.0,
                 cost=1.0) for k in range(n) for ph in PHASES]
    df = pd.DataFrame(rows, columns=list(TRIAL_COLUMNS)).iloc[::-1]  # stored out of order: k must decide
    summary = {c: math.nan for c in SUMMARY_COLUMNS}
    summary.update(trial=trial, seed=100 + trial, status=status, reason=reason or status,
                   updates_to_converge=n if status == "converged" else None, gait_cycles=n + 2)
    grid = np.linspace(0, 2 * np.pi, 101)
    prof = [{"k": k, "knee_r_deg": 40 * np.sin(grid) + k, "knee_l_deg": 40 * np.sin(grid)}
            for k in range(0, n, 5)] if profiles else []
    return TrialResult(df, summary, prof)


def write_batch(folder: Path, trials: list[TrialResult]) -> Path:
    for r in trials:
        write_trial(trial_path(folder, r.summary["trial"]), r)
    summary_frame([r.summary for r in trials]).to_parquet(folder / "summary.parquet", index=False)
    (folder / "config.json").write_text(json.dumps({
        "format": CONFIG_FORMAT, "trials": len(trials), "seed": 100, "spread": 0.2, "actuator": "actuator.fmu",
        "policy_file": None, "tuning": {"tol_peak_deg": 2.0, "tol_duration_pct": 3.0}}))
    return folder


LENGTHS = {0: (25, "failed"), 1: (22, "converged"), 2: (7, "converged"), 3: (0, "errored"), 4: (15, "converged")}


def batch_trials() -> list[TrialResult]:
    """The trials of :data:`LENGTHS`, the errored one with a traceback as its reason."""
    return [make_trial(i, n, s, reason="Traceback ...\nRuntimeError: boom" if s == "errored" else "")
            for i, (n, s) in LENGTHS.items()]


@pytest.fixture
def batch_dir(tmp_path: Path) -> Path:
    return write_batch(tmp_path / "batch", batch_trials())


def hand_pools(what: int) -> dict[str, tuple[list[float], list[float]]]:
    """By hand: per phase, the first 10 and last 10 errors (index ``what``: 0 peak, 1 duration) of each
    trial with updates, concatenated in trial order."""
    pools = {ph: ([], []) for ph in PHASES}
    for i, (n, _) in LENGTHS.items():
        if n == 0:
            continue
        errs = errors_of(i, n)
        for ph in PHASES:
            e = errs[ph][what]
            pools[ph][0].extend(e[:10])
            pools[ph][1].extend(e[max(0, n - 10):])
    return pools


def hand_rms(xs: list[float]) -> float:
    return math.sqrt(sum(x * x for x in xs) / len(xs))


def test_headline_numbers_match_a_hand_computation(batch_dir: Path) -> None:
    batch = load_batch(batch_dir)
    h = compute_headline(batch.summary, batch.trials)
    assert (h.trials, h.converged) == (5, 3)
    assert h.mean_updates == pytest.approx(statistics.mean([22, 7, 15]))
    assert h.sd_updates == pytest.approx(statistics.stdev([22, 7, 15]))
    for what, name in ((0, "peak"), (1, "duration")):
        pools = hand_pools(what)
        assert len(pools["STF"][0]) == 10 + 10 + 7 + 10  # trial 2 has only 7 updates, trial 3 none
        for p, ph in enumerate(PHASES):
            first, last = pools[ph]
            assert h.rmse[(name, "initial")][p] == pytest.approx(hand_rms(first), rel=1e-12)
            assert h.rmse[(name, "final")][p] == pytest.approx(hand_rms(last), rel=1e-12)
            expected_p = stats.f_oneway(np.abs(first), np.abs(last)).pvalue
            assert h.p_value[name][p] == pytest.approx(expected_p, rel=1e-9)
    # The errors were built to shrink in size, so the test must find a difference somewhere.
    assert np.nanmin(h.p_value["peak"]) < 0.05


def test_headline_table_shows_both_columns(batch_dir: Path) -> None:
    table = headline_table(batch_dir)
    lines = table.splitlines()
    assert lines[0].startswith("| phases STF STE SWF SWE") and "paper" in lines[0] and "this batch" in lines[0]
    row = next(line for line in lines if "trials converged" in line)
    assert "30/30" in row and "3/5" in row
    row = next(line for line in lines if "updates to converge" in line)
    assert "18.9 (–)" in row and f"{statistics.mean([22, 7, 15]):.1f} ({statistics.stdev([22, 7, 15]):.1f})" in row
    row = next(line for line in lines if "RMSE peak error, first 10" in line)
    assert "[3.31 2.80 1.65 2.64]" in row
    assert "[" + " ".join(f"{hand_rms(hand_pools(0)[ph][0]):.2f}" for ph in PHASES) + "]" in row
    row = next(line for line in lines if "RMSE duration error, last 10" in line)
    assert "[1.30 0.66 0.80 1.10]" in row
    assert "[" + " ".join(f"{hand_rms(hand_pools(1)[ph][1]):.2f}" for ph in PHASES) + "]" in row
    assert all(line.count("|") == 4 for line in lines)  # a well-formed Markdown table, three columns


def test_report_and_figures_are_written(serial_report) -> None:
    batch_dir, _ = serial_report  # written by write_report
    text = (batch_dir / "report.md").read_text(encoding="utf-8")
    assert headline_table(batch_dir) in text
    assert "trial 1 (the first converged)" in text  # trial 0 failed
    assert "trial 3 (seed 103): errored: RuntimeError: boom" in text  # a traceback's last line
    assert "|ΔP| ≤ 2° and |ΔD| ≤ 3 %" in text  # the batch's own tolerances
    for name in FIGURES.values():
        png = batch_dir / name
        assert f"]({name})" in text
        data = png.read_bytes()
        assert data[:8] == PNG_SIGNATURE and len(data) > 10_000
    from matplotlib.image import imread

    assert imread(batch_dir / FIGURES["rmse"]).shape[0] > 200


def test_batch_where_nothing_converged(tmp_path: Path) -> None:
    folder = write_batch(tmp_path / "none", [make_trial(0, 0, "errored", profiles=False),
                                             make_trial(1, 0, "failed", reason="the walker fell at t = 0.7 s")])
    table = headline_table(folder)
    assert "0/2" in table and "– (–)" in table and "[– – – –]" in table
    text = write_report(folder).read_text(encoding="utf-8")
    assert "none converged: the first trial" in text and "the walker fell at t = 0.7 s" in text
    assert all((folder / f).read_bytes()[:8] == PNG_SIGNATURE for f in FIGURES.values())


def test_missing_summary_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"summary.parquet does not exist: run .*kneecosim batch"):
        headline_table(tmp_path)


def test_anova_is_scipys_one_way_f_test() -> None:
    from kneecosim.first_last import anova_p

    rng = np.random.default_rng(5)
    for n_a, n_b, shift in ((10, 10, 0.0), (10, 10, 0.8), (3, 40, 2.0), (2, 2, 0.1), (300, 250, 0.05)):
        a, b = rng.normal(0, 1, n_a), rng.normal(shift, 1.3, n_b)
        assert anova_p(a, b) == pytest.approx(stats.f_oneway(a, b).pvalue, rel=1e-10, abs=1e-300)
    assert anova_p(np.ones(5), np.full(4, 2.0)) == 0.0  # only the means differ: scipy's (inf, 0)
    assert math.isnan(anova_p(np.ones(5), np.ones(4)))  # no variance at all: scipy's (nan, nan)
    assert math.isnan(anova_p(np.ones(1), np.ones(4)))  # a group of one sample


# ---------------------------------------------------------------------------------------- speed-ups (issue #19)
# The report draws its figures with fixed margins, one LineCollection for the trials' lines and, on 2 cores, in a
# second process; none of that may change a table, a panel or a label.

GOLDEN_REPORT = Path(__file__).parent / "golden" / "report_synthetic.md"
"""report.md of the ``batch_dir`` fixture as written before the speed-ups (main at d17bc23): the tables must
stay byte-identical."""


def drawn_figures(monkeypatch) -> dict[str, object]:
    """The Matplotlib figures that the report saves, by file name (drawn in this process)."""
    import kneecosim.report_figures as rf

    figures: dict[str, object] = {}

    def keep(fig, path):
        figures[Path(path).name] = fig
        return save(fig, path)

    save = rf.save_figure
    monkeypatch.setattr(rf, "save_figure", keep)
    return figures


@pytest.fixture(scope="module")
def serial_report(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, object]]:
    """The folder of the ``batch_dir`` trials with its report written in this process (``parallel=False``; the
    working folder without build/policy.json, so no reference gains), and the figures that report saved, by file
    name. Written once for the tests that only read it: a report's five figures take about 2 s to draw."""
    folder = write_batch(tmp_path_factory.mktemp("serial") / "batch", batch_trials())
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(folder)  # no build/policy.json of the checkout: the report must not depend on it
        figures = drawn_figures(mp)
        write_report(folder, parallel=False)
    return folder, figures


def test_report_tables_are_byte_identical_to_before_the_speed_ups(serial_report) -> None:
    folder, _ = serial_report
    assert (folder / "report.md").read_bytes() == GOLDEN_REPORT.read_bytes()


def test_figures_drawn_in_a_second_process_are_the_same_files(serial_report, tmp_path: Path, monkeypatch) -> None:
    serial, _ = serial_report
    monkeypatch.chdir(tmp_path)  # no build/policy.json here either
    parallel = write_batch(tmp_path / "parallel" / "batch", batch_trials())
    write_report(parallel, parallel=True)
    for name in ("report.md", *FIGURES.values()):
        assert (parallel / name).read_bytes() == (serial / name).read_bytes(), name


def test_the_figure_process_follows_the_cores_unless_the_environment_says(monkeypatch) -> None:
    from kneecosim.report_figures import FIGURE_PROCESS_ENV, _parallel_default

    monkeypatch.delenv(FIGURE_PROCESS_ENV, raising=False)
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: {0})
    assert _parallel_default() is False  # one core: drawn here
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: {0, 1})
    assert _parallel_default() is True
    monkeypatch.setenv(FIGURE_PROCESS_ENV, "0")  # make test: a process per core already
    assert _parallel_default() is False
    monkeypatch.setenv(FIGURE_PROCESS_ENV, "1")
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: {0})
    assert _parallel_default() is True
    monkeypatch.setenv(FIGURE_PROCESS_ENV, "yes")
    with pytest.raises(ValueError, match=r"\$KNEECOSIM_FIGURE_PROCESS = 'yes' must be 0 .* or 1"):
        _parallel_default()


def test_figures_keep_their_panels_lines_and_labels(serial_report) -> None:
    from matplotlib.collections import LineCollection

    from kneecosim.tuner.gait_events import MEASURES
    from kneecosim.tuner.symmetry import INDEX_LABELS, INDICES

    _, figures = serial_report  # no reference gains
    assert sorted(figures) == sorted(FIGURES.values())
    rmse = figures[FIGURES["rmse"]].axes
    assert [ax.get_ylabel() for ax in rmse] == ["RMSE of peak error [deg]", "RMSE of duration error [% of cycle]"]
    assert all(len(ax.patches) == 8 and len(ax.lines) == 2 for ax in rmse)  # bars and the paper's diamonds
    example = figures[FIGURES["example"]]
    assert [ax.get_ylabel() for ax in example.axes] == ["peak error [deg]", "duration error [% of cycle]"]
    assert all(len(ax.lines) == 1 + len(PHASES) for ax in example.axes)  # the zero line and a line per phase
    assert example.axes[1].get_xlabel() == "impedance update k" and example.get_suptitle().startswith("trial 1 ")
    profiles = figures[FIGURES["profiles"]].axes
    assert len(profiles) == 4 and [ax.get_ylabel() for ax in profiles[2:]] == ["update k"] * 2  # two colorbars
    assert len(profiles[0].lines) == len(profiles[1].lines) == len(range(0, 22, 5))  # trial 1: 22 updates
    gains = figures[FIGURES["gains"]].axes
    assert [ax.get_title() for ax in gains[:4]] == list(PHASES)
    assert gains[0].get_ylabel() == "‖G − G*‖ / ‖G*‖" and gains[4].get_ylabel() == "Δθe per ΔP [deg/deg]"
    assert all(ax.get_xlabel() == "impedance update k" for ax in gains[4:])
    assert not any(isinstance(c, LineCollection) for ax in gains for c in ax.collections)  # no reference here
    symmetry = figures[FIGURES["symmetry"]].axes
    assert len(symmetry) == len(INDICES) * len(MEASURES)
    assert [ax.get_ylabel() for ax in symmetry[::len(MEASURES)]] == [INDEX_LABELS[x] for x in INDICES]


def batch_with_gains(folder: Path) -> Path:
    """The ``batch_dir`` trials with gains that change with k and trial, and a gap (NaN) in trial 1's STF."""
    from kneecosim.tuner.tuning import GAIN_COLUMNS

    trials = [make_trial(i, n, s) for i, (n, s) in LENGTHS.items()]
    for r in trials:
        u = r.updates
        for j, c in enumerate(GAIN_COLUMNS):
            u[c] = 0.1 * (j + 1) + 0.01 * u["k"] + 0.001 * r.summary["trial"]
        if r.summary["trial"] == 1:
            u.loc[(u["k"] == 3) & (u["phase"] == "STF"), list(GAIN_COLUMNS)] = np.nan
    return write_batch(folder, trials)


def test_gain_figure_draws_every_trial_as_plot_would(tmp_path: Path, monkeypatch) -> None:
    """With a reference, the top row's grey lines are one LineCollection holding each trial's finite runs."""
    from matplotlib.collections import LineCollection

    from kneecosim.plotting import finite_segments
    from kneecosim.report import figure_gains, gains_arrays

    folder = batch_with_gains(tmp_path / "gains")
    figures = drawn_figures(monkeypatch)
    batch = load_batch(folder)
    reference = np.full((4, 3, 2), 0.5)
    figure_gains(batch, reference, folder / FIGURES["gains"])
    distance, dominant = gains_arrays(batch, reference)
    assert distance.shape == dominant.shape == (4, 25, 4)  # the 4 trials with updates, k = 0..24
    top = figures[FIGURES["gains"]].axes[:4]
    for p, ax in enumerate(top):
        (lines,) = [c for c in ax.collections if isinstance(c, LineCollection)]
        k = np.arange(distance.shape[1])
        expected = finite_segments(k, distance[:, :, p])
        assert len(expected) == 4 + (p == 0)  # trial 1's STF line broken at k = 3
        assert [s.tolist() for s in lines.get_segments()] == [e.tolist() for e in expected]
        assert ax.get_ylim()[0] == 0 and ax.get_ylim()[1] >= np.nanmax(distance[:, :, p])


def test_finite_segments_break_where_plot_breaks() -> None:
    from kneecosim.plotting import finite_segments

    x = np.arange(8.0)
    rows = [np.array([1, 2, np.nan, 4, np.nan, 6, 7, 8.0]), np.full(8, np.nan), np.array([0, 1, 2, 3, 4, 5, 6, 7.0])]
    segs = finite_segments(x, rows)
    assert [s.tolist() for s in segs] == [[[0, 1], [1, 2]], [[5, 6], [6, 7], [7, 8]],
                                          [[float(i), float(i)] for i in range(8)]]  # the lone 4 draws nothing


def test_fixed_margins_keep_every_label_inside_the_figure_and_off_the_other_panels(serial_report, tmp_path: Path,
                                                                                   monkeypatch) -> None:
    """What the constrained layout guaranteed: nothing of a panel (tick labels, labels, title, offset text)
    outside the figure or on another panel."""
    from kneecosim.report import figure_gains

    figures = dict(serial_report[1])
    with_reference = drawn_figures(monkeypatch)
    folder = batch_with_gains(tmp_path / "gains")
    figure_gains(load_batch(folder), np.full((4, 3, 2), 1e-9), folder / "gains_ref.png")  # offset texts
    assert list(with_reference) == ["gains_ref.png"]
    figures.update(with_reference)
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    for name, fig in figures.items():
        renderer = FigureCanvasAgg(fig).get_renderer()
        W, H = fig.bbox.width, fig.bbox.height
        boxes = [ax.get_tightbbox(renderer) for ax in fig.axes]
        for ax, b in zip(fig.axes, boxes, strict=True):
            assert b.x0 >= -1 and b.y0 >= -1 and b.x1 <= W + 1 and b.y1 <= H + 1, (name, ax.get_title(), b)
        for i, a in enumerate(boxes):
            for b in boxes[i + 1:]:
                overlap_w = min(a.x1, b.x1) - max(a.x0, b.x0)
                overlap_h = min(a.y1, b.y1) - max(a.y0, b.y0)
                assert overlap_w <= 2 or overlap_h <= 2, (name, a, b)


def test_the_report_names_the_batchs_tuner_and_walker(batch_dir: Path, monkeypatch) -> None:
    """A batch folder's tuner and walker are in its report's first line (an old folder's config has neither: the
    paper's policy iteration on the 5-segment walker, as the batch reads it)."""
    import kneecosim.report_figures as rf

    monkeypatch.chdir(batch_dir)
    # only the text is read here: the figures are made as always but not rendered to PNG (about 1.5 s a report)
    monkeypatch.setattr(rf, "save_figure", lambda fig, path: Path(path))
    first = write_report(batch_dir, parallel=False).read_text().splitlines()[2]
    assert "tuner: policy-iteration; walker: walker;" in first
    config = json.loads((batch_dir / "config.json").read_text())
    (batch_dir / "config.json").write_text(json.dumps(config | {"tuner": "joint-learner", "walker": "walker_feet"}))
    first = write_report(batch_dir, parallel=False).read_text().splitlines()[2]
    assert "tuner: joint-learner; walker: walker_feet;" in first


def test_the_learning_section_says_when_the_reference_is_another_walkers(batch_dir: Path, tmp_path: Path,
                                                                          monkeypatch) -> None:
    """The 5-segment walker's transferred policy tuning the walker with feet: the report's reference G* is the
    5-segment walker's optimum, and its Learning section says so; on the walker it was trained on it says nothing."""
    import kneecosim.report_figures as rf
    from kneecosim.tuner.tuning import Policy

    monkeypatch.chdir(batch_dir)
    monkeypatch.setattr(rf, "save_figure", lambda fig, path: Path(path))
    policy = tmp_path / "policy.json"
    gains = {ph: (np.ones((3, 2)) * (i + 1)).tolist() for i, ph in enumerate(PHASES)}
    Policy.zero().save(policy, training={"walker": "walker"}, reference={"gains": gains})
    config = json.loads((batch_dir / "config.json").read_text())
    note = "That model was identified on the walker 'walker' (the policy file's training session), not this batch's"
    for walker, said in (("walker", False), ("walker_feet", True)):
        (batch_dir / "config.json").write_text(json.dumps(config | {"policy_file": str(policy), "walker": walker}))
        text = write_report(batch_dir, parallel=False).read_text()
        assert (note in text) is said, walker
        assert "this batch's policy file holds none" not in text  # the reference was read
    assert "'walker_feet': the distances below are to another walker's optimum" in text
