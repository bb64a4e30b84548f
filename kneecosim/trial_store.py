"""A batch folder's files: the trial file format (one Parquet file per trial, its summary and profiles in the
schema metadata), the summary table and ``config.json`` read back, and a summary's verdict.

    result = read_trial(trial_path("results/study", 0))
    summary = read_summary("results/study")

The folder's contract: ``docs/architecture.md``, "Batch folders"; the batch that writes it:
:mod:`kneecosim.batch`, its configuration: :mod:`kneecosim.batch_config`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from kneecosim.batch_config import TrialSpec
from kneecosim.cosim.executors import Job, Outcome
from kneecosim.cosim.hardware import LinkThresholds, link_warnings
from kneecosim.cosim.resumable import ResultFileError, read_record
from kneecosim.files import write_atomic
from kneecosim.models.phases import PHASES
from kneecosim.trial import TrialResult, summarize
from kneecosim.tuner.learning_trace import TRACE_COLUMNS
from kneecosim.tuner.symmetry import INDEX_COLUMNS, SYMMETRY_COLUMNS
from kneecosim.tuner.tuning import GAIN_COLUMNS

TRIAL_COLUMNS = ("k", "phase", "peak_prosthesis_deg", "peak_target_deg", "duration_prosthesis_s",
                 "duration_target_s", "error_peak_deg", "error_duration_pct", "dK", "dB", "dtheta_e",
                 "K", "B", "theta_e", "cost", "gain_K_dP", "gain_K_dD", "gain_B_dP", "gain_B_dD", "gain_theta_dP",
                 "gain_theta_dD", "improved", "bellman_fit", "pi_samples") + SYMMETRY_COLUMNS
LEARNING_DEFAULTS = {**dict.fromkeys(GAIN_COLUMNS + ("bellman_fit",), math.nan), "improved": False, "pi_samples": 0.0}
"""The learning columns (:class:`kneecosim.tuner.tuning.UpdateRecord`) and their values for a rule that does
not learn: a trial function may leave them out."""
SYMMETRY_DEFAULTS = dict.fromkeys(SYMMETRY_COLUMNS, math.nan)
"""Both legs' gait measures and symmetry indices per update (:mod:`kneecosim.tuner.symmetry`); a trial
function may leave them out (unknown)."""
RMSE_COLUMNS = tuple(
    f"rmse_{what}_{when}_{ph}" for ph in PHASES for what in ("peak", "duration") for when in ("initial", "final"))
HARDWARE_COLUMN = "hardware"
"""The summary's column of the hardware record (JSON text: counters, fault, fault time, pacer; null
without hardware). A trial function's summary row may leave it out: it is filled from the result's
``hardware``."""
SYMMETRY_SUMMARY_COLUMNS = tuple(f"{c}_{when}" for c in INDEX_COLUMNS for when in ("initial", "final"))
"""Each symmetry index's mean over a trial's first and last 10 updates (:func:`kneecosim.trial.summarize`);
a trial function's summary row may leave them out (NaN)."""
SUMMARY_COLUMNS = ("trial", "seed", "status", "reason", "updates_to_converge", "gait_cycles") + RMSE_COLUMNS + (
    SYMMETRY_SUMMARY_COLUMNS + (HARDWARE_COLUMN,))
STATUSES = ("converged", "failed", "faulted", "errored")
RETRIED = ("faulted", "errored")
"""Statuses a resumed batch runs again: the trial did not end on its own terms (a hardware fault, an
error), so a rerun (the bench back, the FMUs fixed) may finish it. ``converged`` and ``failed`` are results."""
CONFIG_FILE = "config.json"
SUMMARY_FILE = "summary.parquet"
TRIALS_DIR = "trials"
TRIAL_META_KEY = b"kneecosim.trial"
CONFIG_FORMAT, TRIAL_FORMAT, FORMAT_VERSION = "kneecosim-batch", "kneecosim-trial", 1


class TrialFileError(ResultFileError):
    """A trial file that cannot be read or is not a kneecosim trial."""



def json_safe(obj: Any) -> Any:
    """Plain JSON values: tuples → lists, numpy scalars → Python, NaN and ±inf → None (null)."""
    if isinstance(obj, Mapping):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple | np.ndarray):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.integer | bool | np.bool_):
        return obj.item() if isinstance(obj, np.generic) else obj
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if obj is None or isinstance(obj, int | str):
        return obj
    if obj is pd.NA:
        return None
    raise TypeError(f"value {obj!r} of type {type(obj).__name__} cannot be stored as JSON")



def empty_updates() -> pd.DataFrame:
    """The updates table of a trial without updates (contract columns and types)."""
    return _typed_updates(pd.DataFrame({c: [] for c in TRIAL_COLUMNS}))


def _typed_updates(df: pd.DataFrame) -> pd.DataFrame:
    # the learning trace's columns (TRACE_COLUMNS) are kept after the contract's when a trial has them
    trace = [c for c in TRACE_COLUMNS if c in df.columns]
    types = {c: "float64" for c in (*TRIAL_COLUMNS, *trace)}
    types.update(k="int64", phase="str", improved="bool")
    if trace:
        types["held_by_exploration"] = "bool"
    df = df.loc[:, [*TRIAL_COLUMNS, *trace]]
    # only the columns not of their type already (a trial's own rows and a file read back are, but for the phase):
    # the same table, without a conversion of each of some forty columns per trial
    have = df.dtypes
    todo = {c: t for c, t in types.items() if c == "phase" or have[c] != t}
    return df.astype(todo).reset_index(drop=True)


def normalize_result(result: Any, spec: TrialSpec) -> TrialResult:
    """``result`` checked against the contract (columns, phases, summary keys, status, trial and seed)
    and typed; a :class:`ValueError` says what is wrong."""
    if not isinstance(result, TrialResult):
        raise ValueError(f"the trial function returned {type(result).__name__}, not a TrialResult")
    df = result.updates
    if not isinstance(df, pd.DataFrame):
        raise ValueError(f"updates is a {type(df).__name__}, not a DataFrame")
    if df.empty and not set(TRIAL_COLUMNS) <= set(df.columns):
        df = empty_updates()
    df = df.assign(**{c: v for c, v in (LEARNING_DEFAULTS | SYMMETRY_DEFAULTS).items() if c not in df.columns})
    missing = [c for c in TRIAL_COLUMNS if c not in df.columns]
    extra = [c for c in df.columns if c not in TRIAL_COLUMNS and c not in TRACE_COLUMNS]
    trace = [c for c in TRACE_COLUMNS if c in df.columns]
    if missing or extra or trace and len(trace) != len(TRACE_COLUMNS):
        raise ValueError(f"updates columns: missing {missing}, unexpected {extra}; the contract is "
                         f"{list(TRIAL_COLUMNS)}, with the learning trace's {list(TRACE_COLUMNS)} all or none "
                         f"(got {trace})")
    try:
        df = _typed_updates(df)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"updates columns have the wrong types: {exc}") from exc
    bad = sorted(set(df["phase"]) - set(PHASES))
    if bad:
        raise ValueError(f"updates phases {bad} are not among {list(PHASES)}")
    row = dict(result.summary)
    row.pop(HARDWARE_COLUMN, None)
    row = {**dict.fromkeys(SYMMETRY_SUMMARY_COLUMNS, math.nan), **row}
    hardware = result.hardware
    if hardware is not None and not isinstance(hardware, Mapping):
        raise ValueError(f"hardware is a {type(hardware).__name__}, not a mapping (or None)")
    missing = [c for c in SUMMARY_COLUMNS if c not in row and c != HARDWARE_COLUMN]
    extra = [c for c in row if c not in SUMMARY_COLUMNS]
    if missing or extra:
        raise ValueError(f"summary keys: missing {missing}, unexpected {extra}")
    if row["status"] not in STATUSES:
        raise ValueError(f"summary status {row['status']!r} is not one of {list(STATUSES)}")
    if (row["trial"], row["seed"]) != (spec.trial, spec.seed):
        raise ValueError(f"summary is for trial {row['trial']} seed {row['seed']}, expected trial {spec.trial} "
                         f"seed {spec.seed}")
    profiles = []
    for p in result.profiles:
        r, left = np.asarray(p["knee_r_deg"], dtype=float), np.asarray(p["knee_l_deg"], dtype=float)
        if r.ndim != 1 or r.shape != left.shape:
            raise ValueError(f"profile at k = {p.get('k')}: knee_r_deg and knee_l_deg must be 1-D of one length")
        profiles.append({"k": int(p["k"]), "knee_r_deg": r, "knee_l_deg": left})
    hardware = json_safe(dict(hardware)) if hardware is not None else None
    row[HARDWARE_COLUMN] = hardware_text(hardware)
    return TrialResult(updates=df, summary=row, profiles=profiles, hardware=hardware)


def hardware_text(hardware: Mapping[str, Any] | None) -> str | None:
    """The summary's ``hardware`` cell: the record as JSON text (None without hardware)."""
    return None if hardware is None else json.dumps(json_safe(hardware), sort_keys=True)


def errored_result(spec: TrialSpec, reason: str) -> TrialResult:
    """The result of a trial that raised or was lost: no updates, status ``errored`` with ``reason``."""
    summary = summarize(empty_updates(), spec.trial, spec.seed, "errored", reason, None, 0)
    summary[HARDWARE_COLUMN] = None
    return TrialResult(empty_updates(), summary)


def trial_path(batch_dir: Path, trial: int) -> Path:
    return Path(batch_dir) / TRIALS_DIR / f"trial_{trial:04d}.parquet"


def write_trial(path: Path, result: TrialResult, *, identity: str | None = None) -> Path:
    """One trial's file: its updates as rows, its summary and profiles as JSON in the schema metadata,
    with ``identity``, the identity of the batch configuration that made it
    (:func:`kneecosim.cosim.resumable.record_identity` of ``config.json``)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(_typed_updates(result.updates), preserve_index=False)
    payload = {"format": TRIAL_FORMAT, "version": FORMAT_VERSION, "summary": result.summary,
               "profiles": [{"k": p["k"], "knee_r_deg": p["knee_r_deg"], "knee_l_deg": p["knee_l_deg"]}
                            for p in result.profiles],
               "hardware": result.hardware, "config_identity": identity}
    meta = dict(table.schema.metadata or {})
    meta[TRIAL_META_KEY] = json.dumps(json_safe(payload), allow_nan=False).encode()
    table = table.replace_schema_metadata(meta)
    return write_atomic(path, lambda fh: pq.write_table(table, fh))


def _summary_row(row: Mapping[str, Any]) -> dict:
    """A summary row read back from JSON: null RMSEs and symmetry means (NaN when written) as NaN."""
    out = dict(row)
    for c in RMSE_COLUMNS + SYMMETRY_SUMMARY_COLUMNS:
        out[c] = math.nan if out.get(c) is None else float(out[c])
    return out


def _trial_payload(path: Path, schema) -> dict:
    try:
        payload = json.loads((schema.metadata or {})[TRIAL_META_KEY])
    except (KeyError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise TrialFileError(f"trial file {path} is unreadable: {type(exc).__name__}: {exc}") from exc
    if not isinstance(payload, dict) or payload.get("format") != TRIAL_FORMAT:
        raise TrialFileError(f"trial file {path} is not a kneecosim trial (format must be {TRIAL_FORMAT!r})")
    return payload


def trial_identity(path: Path) -> str | None:
    """The identity of the configuration a trial file was made with (None in files written before
    trial files carried it); :class:`TrialFileError` if the file is unreadable."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        schema = pq.read_schema(path)
    except (OSError, pa.ArrowException) as exc:
        raise TrialFileError(f"trial file {path} is unreadable: {type(exc).__name__}: {exc}") from exc
    found = _trial_payload(Path(path), schema).get("config_identity")
    return found if isinstance(found, str) else None


def read_trial(path: Path) -> TrialResult:
    """A trial file back as a :class:`TrialResult`; :class:`TrialFileError` if it is unreadable,
    truncated or not a kneecosim trial."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    try:
        table = pq.read_table(path)
        payload = json.loads((table.schema.metadata or {})[TRIAL_META_KEY])
    except (OSError, pa.ArrowException, KeyError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise TrialFileError(f"trial file {path} is unreadable: {type(exc).__name__}: {exc}") from exc
    if not isinstance(payload, dict) or payload.get("format") != TRIAL_FORMAT:
        raise TrialFileError(f"trial file {path} is not a kneecosim trial (format must be {TRIAL_FORMAT!r})")
    df = table.to_pandas()
    summary = payload.get("summary")
    hardware = payload.get("hardware")
    if isinstance(summary, dict) and HARDWARE_COLUMN not in summary:  # written before the column existed
        summary = {**summary, HARDWARE_COLUMN: hardware_text(hardware) if isinstance(hardware, dict) else None}
    if isinstance(summary, dict) and not any(c in summary for c in SYMMETRY_SUMMARY_COLUMNS):
        summary = {**summary, **dict.fromkeys(SYMMETRY_SUMMARY_COLUMNS, math.nan)}  # written before symmetry
    if not any(c in df.columns for c in SYMMETRY_COLUMNS):
        df = df.assign(**SYMMETRY_DEFAULTS)
    columns = list(TRIAL_COLUMNS) + ([*TRACE_COLUMNS] if TRACE_COLUMNS[0] in df.columns else [])
    if list(df.columns) != columns or not isinstance(summary, dict) \
            or sorted(summary) != sorted(SUMMARY_COLUMNS) or summary.get("status") not in STATUSES:
        raise TrialFileError(f"trial file {path} does not hold the contract's columns and summary row")
    profiles = [{"k": int(p["k"]), "knee_r_deg": np.asarray(p["knee_r_deg"], dtype=float),
                 "knee_l_deg": np.asarray(p["knee_l_deg"], dtype=float)} for p in payload.get("profiles", [])]
    return TrialResult(updates=_typed_updates(df), summary=_summary_row(summary), profiles=profiles,
                       hardware=hardware)


def summary_frame(rows: list[Mapping[str, Any]]) -> pd.DataFrame:
    """``summary.parquet``'s table from summary rows (``updates_to_converge`` nullable)."""
    df = pd.DataFrame([{c: r[c] if c != HARDWARE_COLUMN else r.get(c) for c in SUMMARY_COLUMNS} for r in rows],
                      columns=list(SUMMARY_COLUMNS))
    df["updates_to_converge"] = pd.array(
        [None if v is None or (isinstance(v, float) and math.isnan(v)) else int(v) for v in df["updates_to_converge"]],
        dtype="Int64")
    types = {c: "float64" for c in RMSE_COLUMNS + SYMMETRY_SUMMARY_COLUMNS}
    types.update(trial="int64", seed="int64", gait_cycles="int64", status="str", reason="str")
    df = df.astype(types)
    df[HARDWARE_COLUMN] = pd.array([None if v is None or (isinstance(v, float) and math.isnan(v)) else str(v)
                                    for v in df[HARDWARE_COLUMN]], dtype=object)
    return df



def read_batch_config(batch_dir: Path) -> dict | None:
    """The ``config.json`` of a batch folder (None if there is none); an error if it is not one."""
    path = Path(batch_dir) / CONFIG_FILE
    data = read_record(path)
    if data is not None and (not isinstance(data, dict) or data.get("format") != CONFIG_FORMAT):
        raise ValueError(f"{path} is not a kneecosim batch configuration (format must be {CONFIG_FORMAT!r})")
    return data


class TrialFiles:
    """The batch's :class:`~kneecosim.cosim.resumable.ResultStore`: one Parquet file per trial."""

    def path(self, out_dir: Path, key: int) -> Path:
        return trial_path(out_dir, key)

    def files(self, out_dir: Path) -> list[Path]:
        return sorted((Path(out_dir) / TRIALS_DIR).glob("trial_*.parquet"))

    def identity(self, path: Path) -> str | None:
        return trial_identity(path)

    def read(self, path: Path, job: Job) -> TrialResult:
        spec: TrialSpec = job.arg
        result = read_trial(path)
        s = result.summary
        if (s["trial"], s["seed"]) != (spec.trial, spec.seed):
            raise TrialFileError(f"trial file {path} is for trial {s['trial']} seed {s['seed']}, "
                                 f"expected trial {spec.trial} seed {spec.seed}")
        return result

    def write(self, path: Path, result: TrialResult, identity: str | None = None) -> Path:
        return write_trial(path, result, identity=identity)

    def result(self, job: Job, outcome: Outcome) -> TrialResult:
        spec: TrialSpec = job.arg
        if not outcome.ok:
            return errored_result(spec, outcome.error)
        try:
            return normalize_result(outcome.value, spec)
        except (ValueError, TypeError, KeyError) as exc:
            return errored_result(spec, f"the trial function returned an invalid result: {exc}")

    def final(self, result: TrialResult) -> bool:
        return result.summary["status"] not in RETRIED



def read_summary(batch_dir: Path) -> pd.DataFrame:
    """``summary.parquet`` of a batch folder: a row per finished trial (all of them once the batch has
    ended); a clear error if no trial has finished yet."""
    path = Path(batch_dir) / SUMMARY_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist: run (or resume) the batch with `kneecosim batch` first")
    return pd.read_parquet(path)



def cause_line(reason: str) -> str:
    """The one line of a trial's reason that names the cause (a traceback's last line)."""
    lines = [line.strip() for line in str(reason).strip().splitlines() if line.strip()]
    return lines[-1] if lines else "(no reason recorded)"


def batch_verdict(summary: pd.DataFrame) -> tuple[int, str | None]:
    """The exit code of a batch's command and the line that says why it is not 0 (or a note, for 0).

    1 when a trial faulted (its hardware was lost: the batch could not do what was asked) or when
    every trial errored (nothing was measured); a batch with some errored trials exits 0 with a note.
    Faulted and errored trials are run again when the batch is resumed (:data:`RETRIED`)."""
    status = summary["status"]
    faulted = summary[status == "faulted"]
    errored = summary[status == "errored"]
    if len(faulted):
        first = faulted.iloc[0]
        return 1, (f"{len(faulted)} of {len(summary)} trials faulted (trial {int(first['trial'])}: "
                   f"{cause_line(first['reason'])}); run the batch again on this folder to retry them")
    if len(summary) and len(errored) == len(summary):
        return 1, (f"every trial errored (trial {int(errored.iloc[0]['trial'])}: "
                   f"{cause_line(errored.iloc[0]['reason'])})")
    if len(errored):
        return 0, (f"note: {len(errored)} of {len(summary)} trials errored (trial {int(errored.iloc[0]['trial'])}: "
                   f"{cause_line(errored.iloc[0]['reason'])}); a rerun on this folder retries them")
    return 0, None


def degraded_note(summary: pd.DataFrame, thresholds: LinkThresholds | None = None) -> str | None:
    """One sentence naming the trials that ran on a degraded bench, with the first one's reasons; None when
    none did. Degraded: by ``thresholds`` (:func:`kneecosim.cosim.hardware.link_warnings` of the trial's counters),
    or, None, as the trial's hardware record says (``degraded``, by the default thresholds)."""
    found = []
    for _, row in summary.iterrows():
        text = row.get(HARDWARE_COLUMN)
        record = json.loads(text) if isinstance(text, str) else None
        if not isinstance(record, dict):
            continue
        why = link_warnings(record, thresholds) if thresholds is not None else record.get("degraded")
        if why:
            found.append((int(row["trial"]), why))
    if not found:
        return None
    trial, why = found[0]
    return (f"degraded bench in {len(found)} of {len(summary)} trials (trial {trial}: {'; '.join(why)}); their "
            "numbers come from a link below its thresholds")


