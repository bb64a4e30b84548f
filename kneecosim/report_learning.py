"""The reports' section on the learning against the tuned subject's own model (a batch with ``subject_model``):
how far the tuner's model and gain are from the subject's, and how many updates the exploration held each phase
out of tolerance (the columns of :mod:`kneecosim.tuner.learning_trace`; docs/learning.md §9)."""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from kneecosim.models.phases import PHASES
from kneecosim.report_figures import FigureWorker, draw_subject_model
from kneecosim.subject_model import SubjectModel, default_cache_dir, read_cached
from kneecosim.trial import TrialResult
from kneecosim.tuner.learning_trace import TRACE_COLUMNS

FIGURE = "fig_subject_model.png"


def trace_arrays(results: Iterable[TrialResult]) -> dict[str, np.ndarray]:
    """Over the trials with the trace, updates k = 0..K-1 and phases: ``model``, ``optimum`` (trials, K, 4), the
    relative distances, and ``held`` (trials, K, 4) 1 where the exploration held the phase, 0 where not; NaN where
    a trial has no update k. Empty arrays (0, 0, 4) when no trial has the trace."""
    series = [r.updates for r in results if len(r.updates) and set(TRACE_COLUMNS) <= set(r.updates.columns)]
    kmax = max((int(u["k"].max()) + 1 for u in series), default=0)
    out = {name: np.full((len(series), kmax, 4), np.nan) for name in ("model", "optimum", "held")}
    for j, u in enumerate(series):
        for p, ph in enumerate(PHASES):
            d = u.loc[u["phase"] == ph]
            k = d["k"].to_numpy(dtype=int)
            out["model"][j, k, p] = d["model_distance"].to_numpy(dtype=float)
            out["optimum"][j, k, p] = d["optimum_distance"].to_numpy(dtype=float)
            out["held"][j, k, p] = d["held_by_exploration"].to_numpy(dtype=float)
    return out


def _first_last(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per phase, the median over trials of each trial's first and last finite value (NaN where none)."""
    first, last = [], []
    for t in a:
        ok = np.isfinite(t)
        first.append([t[ok[:, p], p][0] if ok[:, p].any() else np.nan for p in range(4)])
        last.append([t[ok[:, p], p][-1] if ok[:, p].any() else np.nan for p in range(4)])
    with warnings.catch_warnings():  # a tuner without a model: all NaN, said as a dash
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(first, axis=0), np.nanmedian(last, axis=0)


def _cells(v: np.ndarray, fmt: str = ".3f") -> str:
    return " ".join("–" if not np.isfinite(x) else format(x, fmt) for x in v)


def batch_subject_model(config: Mapping | None) -> SubjectModel | None:
    """The subject model a batch's ``config.json`` names (its key), from the cache beside its FMUs; None when it names
    none or the cache no longer holds it."""
    key = (config or {}).get("subject_model")
    fmu_dir = (config or {}).get("fmu_dir")
    if not isinstance(key, str) or not isinstance(fmu_dir, str):
        return None
    return read_cached(default_cache_dir(Path(fmu_dir)), key)


def reference_uncertainty(model: SubjectModel) -> np.ndarray:
    """Per phase (4,): ``‖sd_p‖ / ‖J_p‖`` over the phase's two error rows: the reference's own relative SD (the
    training session's conservative one, :mod:`kneecosim.joint_prior`), below which a distance is not resolved."""
    sd, J = np.array(model.sd).reshape(4, 2, 12), model.J.reshape(4, 2, 12)
    return np.linalg.norm(sd, axis=(1, 2)) / np.linalg.norm(J, axis=(1, 2))


def learning_trace_section(results: Iterable[TrialResult], figure: Path | None = None,
                           figures: FigureWorker | None = None, model: SubjectModel | None = None) -> str:
    """The section (and, given ``figure``, its figure, drawn by ``figures`` if given), or ``""`` when no trial has
    the trace. ``model``: the subject model the trace was measured against, for its own uncertainty."""
    a = trace_arrays(results)
    if not len(a["model"]):
        return ""
    m_first, m_last = _first_last(a["model"])
    o_first, o_last = _first_last(a["optimum"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        held = np.nansum(a["held"], axis=1)  # (trials, 4)
    lines = [
        "## Learning against the subject's own model", "",
        "The subject's own local model of the errors, x' = x + J u with J 8 × 12, was measured by the training "
        "session's 24 walks about the trials' nominal table (`kneecosim.subject_model`, cached by subject and FMU "
        "hash). At every update: the tuner's model's distance to it, ‖Ĵ_p − J_p‖/‖J_p‖ over each phase's two error "
        "rows (– for a tuner without an explicit model: policy iteration's is implicit in its Q-function); the "
        "gain's distance to the subject's optimum for the tuner's weights, in the tuner's own class (per phase, or "
        "joint); and whether the exploration held the phase, out of tolerance only by the errors J puts on the "
        "exploration offset in the impedance (docs/learning.md §9). Medians over trials.", "",
        "| phases STF STE SWF SWE | |", "|---|---|",
        *((f"| the subject's model's own relative SD (distances below it are not resolved) | "
           f"{_cells(reference_uncertainty(model))} |",) if model is not None else ()),
        f"| model distance at the first update | {_cells(m_first)} |",
        f"| the same at the last update | {_cells(m_last)} |",
        f"| gain's distance to the subject's optimum at the first update | {_cells(o_first)} |",
        f"| the same at the last update | {_cells(o_last)} |",
        f"| updates held by exploration, mean per trial | {_cells(held.mean(axis=0), '.2f')} |",
        f"| trials held at least once | {_cells((held > 0).sum(axis=0), '.0f')} of {len(held)} |", "",
    ]
    if figure is not None:
        if figures is None:
            draw_subject_model(a["model"], a["optimum"], a["held"], figure)
        else:
            figures.draw(draw_subject_model, a["model"], a["optimum"], a["held"], figure)
        lines += ["F) The learning against the subject's own model: the model's distance (top), the gain's "
                  "distance to the subject's optimum (middle), median and IQR over trials, and the share of trials "
                  "the exploration held out of tolerance at each update (bottom).", "",
                  f"![learning against the subject's model]({figure.name})", ""]
    return "\n".join(lines)
