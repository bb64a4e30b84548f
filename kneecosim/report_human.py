"""The human-mode report: the paper's Fig. 4 and the numbers of its Section IV-B for one trial.

    write_human_report("results/human_AB1")    # human_report.md, fig_human.png and fig_symmetry.png there

Fig. 4 of the paper, for one subject: the peak error [deg] and the duration error [% of the gait
cycle] of each phase against the impedance update, with the tolerance band; and both knees' profiles
over the gait cycle [%], each "averaged every 10 impedance updates", from light (start of tuning) to
dark (end). Here one row per phase (STF, STE, SWF, SWE) holds that phase's two error panels, and the
profiles panel spans the rows on the right. The profiles are the prosthesis knee (its potentiometer)
and the intact knee as the goniometer measured it, each over its own gait cycle from its own heel
strike, so a mirrored gait draws the two on top of each other.

The summary gives what Section IV-B quotes: whether and after how many updates the trial converged,
and per phase the error at the first update and the mean and RMSE of the first and the last 10
updates (the paper's "from 10 to 0.3 degrees for STE" compares the start with the end of tuning).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from kneecosim.checks import check_int
from kneecosim.files import read_json, save_figure, write_text_atomic
from kneecosim.first_last import WINDOW, first_last, rms
from kneecosim.human_mode import PROTOCOL_FILE
from kneecosim.models.phases import PHASES
from kneecosim.plotting import empty_panel
from kneecosim.symmetry_report import FIGURE_FILE as SYMMETRY_FIGURE
from kneecosim.symmetry_report import symmetry_section
from kneecosim.trial import TrialResult
from kneecosim.trial_store import read_batch_config, read_summary, read_trial, trial_path
from kneecosim.tuner.tuning import TuningConfig

FIGURE_FILE = "fig_human.png"
REPORT_FILE = "human_report.md"
PROFILE_BLOCK = 10
"""Updates averaged into one drawn profile (the paper's Fig. 4: "averaged every 10 impedance updates")."""

PAPER_HUMAN: Mapping[str, Mapping[str, str]] = {
    "AB1": {"speed": "0.65 m/s",
            "peak": "STE 10° → 0.3°; SWE 4° → −1°; STF and SWE began within tolerance, drifted out, and were "
                    "back within it in 20 updates",
            "duration": "all four phases within tolerance throughout"},
    "AB2": {"speed": "0.7 m/s",
            "peak": "STE 10° → 0°; STF 3° → −0.2°; SWF and SWE within tolerance throughout",
            "duration": "STE 6 % → 1.8 %; SWF −6 % → −2.5 %; STF and SWE small throughout"},
}
"""The paper's Section IV-B, per subject (tolerance 2° and 3 % for 8 of 10 updates)."""


def profile_blocks(profiles: list[dict], block: int = PROFILE_BLOCK,
                   ) -> list[tuple[tuple[int, int], np.ndarray, np.ndarray]]:
    """Profiles averaged over consecutive blocks of ``block`` updates: ``((first k, last k) in the block,
    prosthesis [deg], intact [deg])``, in order of k. A block holds the profiles whose ``k // block`` is
    equal (the last one may hold fewer)."""
    check_int("profile block", block, 1, hint="updates")
    groups: dict[int, list[dict]] = {}
    for p in sorted(profiles, key=lambda p: p["k"]):
        groups.setdefault(int(p["k"]) // block, []).append(p)
    return [((int(g[0]["k"]), int(g[-1]["k"])), np.mean([np.asarray(p["knee_r_deg"]) for p in g], axis=0),
             np.mean([np.asarray(p["knee_l_deg"]) for p in g], axis=0)) for b, g in sorted(groups.items())]


def figure_human(result: TrialResult, tuning: TuningConfig, path: Path, title: str = "") -> Path:
    """The Fig. 4 panel grid of one trial (see the module docstring), saved as a PNG at ``path``."""
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13, 9), layout="constrained")
    grid = fig.add_gridspec(4, 3, width_ratios=(1, 1, 1.3))
    u = result.updates
    columns = (("error_peak_deg", "peak error [deg]", tuning.tol_peak_deg),
               ("error_duration_pct", "duration error [%]", tuning.tol_duration_pct))
    first = None
    for row, ph in enumerate(PHASES):
        d = u.loc[u["phase"] == ph].sort_values("k") if len(u) else u
        for col, (name, label, tol) in enumerate(columns):
            ax = fig.add_subplot(grid[row, col], sharex=first)
            first = first or ax
            ax.axhspan(-tol, tol, color="0.9", label=f"tolerance ±{tol:g}")
            ax.axhline(0, color="0.5", lw=0.8)
            if len(d):
                ax.plot(d["k"], d[name], marker=".", color=f"C{row}", label=ph)
            else:
                empty_panel(ax, "no updates")
            ax.set_ylabel(f"{ph} {label}")
            if row == 3:
                ax.set_xlabel("impedance update k")
            if row == 0:
                ax.set_title(label.split(" [")[0])
    ax = fig.add_subplot(grid[:, 2])
    blocks = profile_blocks(result.profiles)
    shades = np.linspace(0.35, 1.0, max(len(blocks), 2))
    for i, ((k0, k1), pros, intact) in enumerate(blocks):
        x = np.linspace(0.0, 100.0, pros.size)
        labelled = i in (0, len(blocks) - 1)  # the lightest and the darkest pair
        ax.plot(x, pros, color=colormaps["Blues"](shades[i]), lw=1.4,
                label=f"prosthesis, updates {k0}–{k1}" if labelled else None)
        ax.plot(x, intact, color=colormaps["Reds"](shades[i]), lw=1.4, ls="--",
                label=f"intact (goniometer), updates {k0}–{k1}" if labelled else None)
    if not blocks:
        empty_panel(ax, "no knee profiles stored")
    else:
        ax.legend(fontsize="small", loc="upper left")
    ax.set_xlabel("gait cycle [%]")
    ax.set_ylabel("knee flexion [deg]")
    ax.set_title(f"knee profiles, means of {PROFILE_BLOCK} updates, light → dark")
    s = result.summary
    fig.suptitle(title or f"trial {s['trial']} (seed {s['seed']}): {s['status']}")
    return save_figure(fig, path)


def error_table(updates: pd.DataFrame, window: int = WINDOW) -> pd.DataFrame:
    """Per phase and error (peak [deg], duration [%]): the first update's error and the mean and RMSE
    of the first and of the last ``window`` updates."""
    rows = []
    for what, column in (("peak [deg]", "error_peak_deg"), ("duration [%]", "error_duration_pct")):
        fl = first_last(updates, column, window) if len(updates) else {ph: (np.array([]),) * 2 for ph in PHASES}
        for ph in PHASES:
            a, b = fl[ph]
            rows.append({"phase": ph, "error": what, "k=0": a[0] if a.size else np.nan,
                         f"mean first {window}": a.mean() if a.size else np.nan,
                         f"mean last {window}": b.mean() if b.size else np.nan,
                         f"RMSE first {window}": rms(a), f"RMSE last {window}": rms(b)})
    return pd.DataFrame(rows)


def _markdown(df: pd.DataFrame) -> str:
    head = "| " + " | ".join(df.columns) + " |"
    rule = "|" + "|".join("---" for _ in df.columns) + "|"
    def cell(name: str, v: object) -> str:
        if isinstance(v, str):
            return v
        return "–" if np.isnan(v) else f"{v:.2f}" if name.startswith("RMSE") else f"{v:+.2f}"

    body = ["| " + " | ".join(cell(c, v) for c, v in zip(df.columns, r, strict=True)) + " |"
            for r in df.itertuples(index=False)]
    return "\n".join([head, rule, *body])


def human_summary(result: TrialResult, tuning: TuningConfig, subject: str | None = None) -> str:
    """The markdown summary of one human-mode trial (and the paper's numbers for that subject)."""
    s = result.summary
    conv = s["updates_to_converge"]
    conv = None if conv is None or (isinstance(conv, float) and np.isnan(conv)) else int(conv)
    status = (f"converged after {conv} updates ({conv * tuning.cycles_per_update} gait cycles)"
              if conv is not None and s["status"] == "converged" else f"{s['status']}: {s['reason']}")
    lines = [f"Status: {status}; {s['gait_cycles']} prosthesis gait cycles in all, "
             f"{result.updates['k'].nunique() if len(result.updates) else 0} updates. Tolerance "
             f"{tuning.tol_peak_deg:g}° and {tuning.tol_duration_pct:g} % for {tuning.required} of {tuning.window} "
             f"updates, one update per {tuning.cycles_per_update} gait cycles.", "",
             _markdown(error_table(result.updates))]
    if subject in PAPER_HUMAN:
        p = PAPER_HUMAN[subject]
        lines += ["", f"The paper (Section IV-B), {subject} at {p['speed']}: peak errors {p['peak']}; duration "
                      f"errors {p['duration']}."]
    return "\n".join(lines)


def write_human_report(out_dir: Path | str) -> Path:
    """``human_report.md`` and ``fig_human.png`` for the one-trial human-mode folder ``out_dir``."""
    out_dir = Path(out_dir)
    summary = read_summary(out_dir)
    trial = int(summary["trial"].iloc[0])
    result = read_trial(trial_path(out_dir, trial))
    cfg = read_batch_config(out_dir) or {}
    t = cfg.get("tuning") or {}
    tuning = TuningConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in t.items()})
    protocol = read_json(out_dir / PROTOCOL_FILE, "human protocol file") if (out_dir / PROTOCOL_FILE).exists() else {}
    subject = protocol.get("subject")
    speed = protocol.get("treadmill_speed")
    g = protocol.get("goniometer") or {}
    where = f"subject {subject}, " if subject else ""
    belt = (f"treadmill at {speed:g} m/s" if speed else "overground") if speed is not None else "walking"
    title = f"human mode, {where}{belt}: {result.summary['status']}"
    figure_human(result, tuning, out_dir / FIGURE_FILE, title)
    gonio = (f"goniometer {g['sample_rate_hz']:g} Hz, noise SD {g['noise_sd_deg']:g}°, offset {g['offset_deg']:g}°"
             + (f", resolution {g['quantization_deg']:g}°" if g.get("quantization_deg") else "")) if g else ""
    text = "\n".join([
        f"# Human-mode trial: {out_dir.name}", "", f"{where}{belt}; {gonio}.".lstrip("; "), "",
        "## Summary", "", human_summary(result, tuning, subject), "",
        "## Figure (as the paper's Fig. 4)", "",
        f"Left and middle: each phase's peak and duration error against the update k; grey: the tolerance. Right: "
        f"the prosthesis (blue, solid) and the intact knee as measured by the goniometer (red, dashed), each over its "
        f"own gait cycle, averaged every {PROFILE_BLOCK} updates, light (early) to dark (late).", "",
        f"![Fig. 4]({FIGURE_FILE})", "",
        symmetry_section([result], out_dir / SYMMETRY_FIGURE),
    ])
    return write_text_atomic(out_dir / REPORT_FILE, text)
