"""The batch report's two largest figures drawn from plain arrays, and a second process to draw them in.

A report's figures were most of ``make run``'s report stage, drawn one after the other on one core of a
2-core machine. :class:`FigureWorker` draws some of them in a second process while this one reads the
trials, computes the tables and draws the others. The second process imports only this module (numpy and
Matplotlib, no pandas), so it is ready by the time the data are; what it draws is passed as arrays, and
the PNG files are the same bytes as drawn in this process (``tests/test_report.py``).

    with FigureWorker() as figures:          # parallel=None: a second process with 2 cores
        figures.draw(draw_symmetry, pooled, path, window)
        ...                                  # the rest of the report meanwhile
                                             # leaving the block waits for the figures, raises their errors
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from kneecosim.files import save_figure
from kneecosim.models.phases import PHASES
from kneecosim.plotting import empty_panel, finite_segments, fixed_margins
from kneecosim.tuner.gait_events import MEASURES
from kneecosim.tuner.symmetry import INDEX_LABELS, INDICES, PERFECT, index_column

MEASURE_LABELS = {"stance_time": "stance time", "swing_time": "swing time", "step_time": "step time",
                  "step_length": "step length"}


def draw_rmse(rmse: Mapping[tuple[str, str], np.ndarray], paper: Mapping[tuple[str, str], np.ndarray],
              converged: int, trials: int, path: Path) -> Path:
    """Fig. A (see :func:`kneecosim.report.figure_rmse`): ``rmse[(what, when)]`` (4,) per phase, ``what`` peak
    [deg] or duration [% of cycle], ``when`` initial or final; the paper's likewise; ``converged`` of ``trials``."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 3.6))
    x = np.arange(4)
    axes = fig.subplots(1, 2)
    fixed_margins(fig, left=0.6, right=0.1, bottom=0.35, top=0.3, wspace=0.6)
    for ax, what, unit in zip(axes, ("peak", "duration"), ("deg", "% of cycle"), strict=True):
        ax.bar(x - 0.2, np.nan_to_num(rmse[(what, "initial")]), 0.4, color="#9ecae1", label="first 10 updates")
        ax.bar(x + 0.2, np.nan_to_num(rmse[(what, "final")]), 0.4, color="#08519c", label="last 10 updates")
        ax.plot(x - 0.2, paper[(what, "initial")], "kD", mfc="none", label="paper, first 10")
        ax.plot(x + 0.2, paper[(what, "final")], "kD", label="paper, last 10")
        ax.set_xticks(x, PHASES)
        ax.set_ylabel(f"RMSE of {what} error [{unit}]")
        ax.set_title(f"{what} error, {converged}/{trials} converged")
    ax.legend(fontsize="small")
    return save_figure(fig, path)


def draw_example(lines: Mapping[str, Sequence[tuple[str, np.ndarray, np.ndarray]]], tolerances: tuple[float, float],
                 title: str | None, path: Path) -> Path:
    """Fig. B (see :func:`kneecosim.report.figure_example`): ``lines[column]``, per phase ``(phase, k, error)``
    for the peak error [deg] and the duration error [% of cycle] (empty: the trial has no updates); their
    ``tolerances`` (peak [deg], duration [%]); the suptitle (None: none)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 5))
    axes = fig.subplots(2, 1, sharex=True)
    fixed_margins(fig, left=0.7, right=0.1, bottom=0.45, top=0.4 if title is not None else 0.1, hspace=0.1)
    bands = (("error_peak_deg", "peak error [deg]", tolerances[0]),
             ("error_duration_pct", "duration error [% of cycle]", tolerances[1]))
    for ax, (col, label, tol) in zip(axes, bands, strict=True):
        ax.axhspan(-tol, tol, color="0.9", label=f"tolerance ±{tol:g}")
        ax.axhline(0, color="0.5", lw=0.8)
        for ph, k, e in lines[col]:
            ax.plot(k, e, marker=".", label=ph)
        ax.set_ylabel(label)
        if not lines[col]:
            empty_panel(ax, "this trial has no updates")
    axes[0].legend(ncol=5, fontsize="small")
    axes[1].set_xlabel("impedance update k")
    if title is not None:
        fig.suptitle(title)
    return save_figure(fig, path)


def draw_profiles(curves: Sequence[tuple[int, np.ndarray, np.ndarray]], path: Path) -> Path:
    """Fig. C (see :func:`kneecosim.report.figure_profiles`): ``curves``, by update k, ``(k, prosthesis knee,
    intact knee)`` [deg] over one gait cycle each."""
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import ListedColormap, Normalize
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 3.6))
    axes = fig.subplots(1, 2, sharey=True)
    fixed_margins(fig, left=0.7, right=0.2, bottom=0.45, top=0.3, wspace=0.9)  # before the colorbars take room
    ks = [c[0] for c in curves]
    norm = Normalize(min(ks, default=0), max(max(ks, default=1), min(ks, default=0) + 1))
    # Light to dark, never white: the lightest 30 % of each map would vanish on the background.
    cmaps = tuple(ListedColormap(colormaps[m](np.linspace(0.3, 1.0, 256))) for m in ("Blues", "Greys"))
    for side, (ax, title, cmap) in enumerate(zip(axes, ("prosthesis knee (right)", "intact knee (left)"), cmaps,
                                                 strict=True)):
        for k, *knees in curves:
            y = knees[side]
            ax.plot(np.linspace(0, 100, y.size), y, color=cmap(norm(k)), lw=1.2)
        ax.set_title(title)
        ax.set_xlabel("gait cycle [%]")
        if not curves:
            empty_panel(ax, "no knee profiles stored")
        else:
            fig.colorbar(ScalarMappable(norm, cmap), ax=ax, label="update k", shrink=0.8)
    axes[0].set_ylabel("knee flexion [deg]")
    return save_figure(fig, path)


def draw_gains(distance: np.ndarray | None, dominant: np.ndarray, reference_dominant: np.ndarray | None,
               path: Path) -> Path:
    """Fig. D (see :func:`kneecosim.report.figure_gains`) from arrays over trials, updates k = 0..K-1 and
    phases: ``distance`` (trials, K, 4), the relative distance of each trial's gain to the reference
    (None without a reference); ``dominant`` (trials, K, 4), its Δθe per degree of peak error [deg/deg];
    ``reference_dominant`` (4,), the reference's (None without one). NaN where a trial has no gain."""
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 5))
    axes = fig.subplots(2, 4, sharex=True)
    fixed_margins(fig, left=0.8, right=0.2, bottom=0.45, top=0.3, wspace=0.7, hspace=0.15)
    trials, kmax = dominant.shape[:2]
    k = np.arange(kmax)
    for p, ph in enumerate(PHASES):
        top, bottom = axes[0, p], axes[1, p]
        top.set_title(ph)
        if distance is None or not trials:
            empty_panel(top, "no reference gains" if trials else "no updates")
        else:
            d = distance[:, :, p]
            # one collection for all trials, not a Line2D each: the same lines, a fraction of the drawing
            top.add_collection(LineCollection(finite_segments(k, d), colors="0.75", linewidths=0.6))
            top.autoscale_view()
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # an update no trial reached: a gap
                top.plot(k, np.nanmedian(d, axis=0), color="k", lw=1.6, label="median")
            top.axhline(0, color="C3", ls="--", lw=1, label="reference")
            top.set_ylim(bottom=0)
        if trials:
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                q = np.nanpercentile(dominant[:, :, p], [25, 50, 75], axis=0)
            bottom.fill_between(k, q[0], q[2], color="C0", alpha=0.25, lw=0)
            bottom.plot(k, q[1], color="C0", lw=1.6, label="learned (median, IQR)")
        if reference_dominant is not None:
            bottom.axhline(reference_dominant[p], color="C3", ls="--", lw=1, label="reference")
        bottom.set_xlabel("impedance update k")
    axes[0, 0].set_ylabel("‖G − G*‖ / ‖G*‖")
    axes[1, 0].set_ylabel("Δθe per ΔP [deg/deg]")
    for ax in (axes[0, 0], axes[1, 0]):
        if ax.get_legend_handles_labels()[0]:  # nothing drawn (no trial has updates): no legend to make
            ax.legend(fontsize="small")
    return save_figure(fig, path)


def draw_subject_model(model: np.ndarray, optimum: np.ndarray, held: np.ndarray, path: Path) -> Path:
    """Fig. F (see :func:`kneecosim.report_learning.learning_trace_section`) from arrays over trials, updates k and
    phases (trials, K, 4): the model's and the gain's relative distances to the subject's, median and IQR, and the
    share of trials the exploration held (1) at each k. NaN where a trial has no update k (or no model)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 6.5))
    axes = fig.subplots(3, 4, sharex=True)
    fixed_margins(fig, left=0.8, right=0.2, bottom=0.45, top=0.3, wspace=0.7, hspace=0.15)
    k = np.arange(model.shape[1])
    rows = ((model, "C0", "‖Ĵ − J‖ / ‖J‖"), (optimum, "C2", "‖G − G*_subject‖ / ‖G*‖"))
    for p, ph in enumerate(PHASES):
        axes[0, p].set_title(ph)
        for r, (a, colour, _) in enumerate(rows):
            ax = axes[r, p]
            if not np.isfinite(a[:, :, p]).any():
                empty_panel(ax, "no model" if r == 0 else "no gain")
                continue
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # an update no trial reached: a gap
                q = np.nanpercentile(a[:, :, p], [25, 50, 75], axis=0)
            ax.fill_between(k, q[0], q[2], color=colour, alpha=0.25, lw=0)
            ax.plot(k, q[1], color=colour, lw=1.6)
            ax.axhline(0, color="C3", ls="--", lw=1)
            ax.set_ylim(bottom=0)
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            share = np.nanmean(held[:, :, p], axis=0)
        axes[2, p].bar(k, np.nan_to_num(share), width=1.0, color="0.5")
        axes[2, p].set_ylim(0, 1)
        axes[2, p].set_xlabel("impedance update k")
    for r, (_, _, label) in enumerate(rows):
        axes[r, 0].set_ylabel(label)
    axes[2, 0].set_ylabel("held by exploration")
    return save_figure(fig, path)


def draw_symmetry(pooled: Mapping[str, tuple[np.ndarray, np.ndarray]], path: Path, window: int) -> Path:
    """Fig. E: one panel per index (rows) and measure (columns), box plots of the first and last ``window``
    updates' values (``pooled[index column]``). See :func:`kneecosim.symmetry_report.figure_symmetry`."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 7))
    axes = fig.subplots(len(INDICES), len(MEASURES), squeeze=False)
    fixed_margins(fig, left=0.8, right=0.2, bottom=0.3, top=0.3, wspace=0.6, hspace=0.4)
    for r, x in enumerate(INDICES):
        for c, m in enumerate(MEASURES):
            ax = axes[r, c]
            a, b = pooled[index_column(x, m)]
            if a.size or b.size:
                ax.boxplot([a, b], tick_labels=[f"first {window}", f"last {window}"], widths=0.5,
                           medianprops={"color": "k"}, flierprops={"markersize": 3})
                ax.axhline(PERFECT[x], color="C3", ls="--", lw=1)
            else:
                empty_panel(ax, "no values")
            if r == 0:
                ax.set_title(MEASURE_LABELS[m])
            if c == 0:
                ax.set_ylabel(INDEX_LABELS[x])
    return save_figure(fig, path)


def _warm_up() -> None:
    """The second process's first job: the imports its figures need, while the first reads the trials."""
    import matplotlib.backends.backend_agg  # noqa: F401
    import matplotlib.figure  # noqa: F401


FIGURE_PROCESS_ENV = "KNEECOSIM_FIGURE_PROCESS"
"""``0``: the figures are drawn in the command's own process whatever the cores, ``1``: in a second one; unset: by
the cores (:func:`_parallel_default`). For a caller that already runs a process per core, as ``make test`` does
(pytest-xdist): there the second process finds no idle core and only adds its start, about 0.45 s of a core per
report, of which the suite writes some twenty."""


def _parallel_default() -> bool:
    """A second process when this one may use 2 cores or more (unless :data:`FIGURE_PROCESS_ENV` says). Not judged
    by the load: against other jobs at a lower priority (nice 5, as this machine's gait searches) the second process
    still gets most of a core, and ``make run`` measured 0.6-0.8× the serial report's time there; against jobs of the
    same priority it costs its start, about half a second of a core."""
    choice = os.environ.get(FIGURE_PROCESS_ENV)
    if choice is not None:
        if choice not in ("0", "1"):
            raise ValueError(f"${FIGURE_PROCESS_ENV} = {choice!r} must be 0 (figures drawn in this process) or 1 "
                             "(in a second process)")
        return choice == "1"
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return cores > 1


class FigureWorker:
    """Draws figures in a second process (``parallel``; None: with 2 cores or more, see
    :func:`_parallel_default`), else at once in this one. A context manager: leaving it waits for every
    figure and raises the first error of one; a second process that cannot be started means drawing here,
    never a missing figure."""

    def __init__(self, parallel: bool | None = None) -> None:
        self._pool: ProcessPoolExecutor | None = None
        self._futures: list[Future] = []
        if parallel if parallel is not None else _parallel_default():
            import multiprocessing

            try:
                # spawn, as the batch's workers: a fork would copy this process's threads (pyarrow's pool)
                self._pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
                self._futures.append(self._pool.submit(_warm_up))
            except (OSError, RuntimeError):
                self._pool = None

    def draw(self, fn: Callable[..., Path], *args: Any) -> None:
        """``fn(*args)`` (a module-level function of plain, picklable arguments), in the second process if
        there is one."""
        if self._pool is None:
            fn(*args)
        else:
            self._futures.append(self._pool.submit(fn, *args))

    def wait(self) -> None:
        """Every figure drawn (the first error raised); the second process ended."""
        pool, futures = self._pool, self._futures
        self._pool, self._futures = None, []
        if pool is None:
            return
        try:
            for f in futures:
                f.result()
        finally:
            pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> FigureWorker:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *_: object) -> None:
        if exc_type is None:
            self.wait()
        elif self._pool is not None:  # the report failed: its figures are not waited for
            pool, self._pool, self._futures = self._pool, None, []
            pool.shutdown(wait=False, cancel_futures=True)
