"""The subject's own local model: the reference a trial's learning is measured against (docs/learning.md §9).

A tuner learns (or assumes) how the 8 feature errors answer the 12 impedance actions. Whether it learned right is
a question about the subject being tuned, not about the training subject its prior came from: so the subject's own
``J`` (8 × 12, the errors prosthesis minus intact, as :mod:`kneecosim.joint_prior`) is measured once by the training
session's central differences (:func:`kneecosim.training.cached_subject_model`, 24 walks about the trial's nominal
table) and cached by everything its numbers depend on: the walker and actuator FMUs' SHA-256, the walker parameters (the
subject), the nominal table and the walks' length (:func:`subject_model_key`). A cache file is written atomically;
one that does not match its key is measured again.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kneecosim.cosim.executors import FmuBundle
from kneecosim.cosim.resumable import record_identity
from kneecosim.files import read_json, write_json_atomic
from kneecosim.joint_prior import SensitivityMeasurement
from kneecosim.prosthesis_system import walker_model
from kneecosim.tuner.impedance import ImpedanceTable

FORMAT = "kneecosim-subject-model"
VERSION = 1
CACHE_FOLDER = "subject-models"
"""Where :func:`kneecosim.training.cached_subject_model` keeps its files by default: beside the FMU folder they were
measured with (``build/subject-models`` for ``build/fmus``)."""
ACTUATOR_FMU = "actuator.fmu"
"""The actuator the training session's walks drive (:class:`kneecosim.training.WalkFeatures`)."""


@dataclass(frozen=True)
class SubjectModel:
    """A subject's measured local model of the errors, ``x' = x + J u``: ``sensitivity`` J and its ``sd`` (8 × 12
    nested tuples, plain data for a trial's specification; rows phase-major ΔP [deg], ΔD [%] of STF, STE, SWF, SWE;
    columns phase-major ΔK [N·m/rad], ΔB [N·m·s/rad], Δθe [deg]), and ``key`` (:func:`subject_model_key`)."""

    sensitivity: tuple
    sd: tuple
    key: str = ""

    def __post_init__(self) -> None:
        for name in ("sensitivity", "sd"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != (8, 12) or not np.isfinite(a).all():
                raise ValueError(f"subject model {name} must be 8 rows of 12 finite numbers, got shape {a.shape}")
            object.__setattr__(self, name, tuple(tuple(float(v) for v in row) for row in a))

    @property
    def J(self) -> np.ndarray:
        """The sensitivity (8, 12)."""
        return np.array(self.sensitivity)

    @classmethod
    def from_measurement(cls, errors: SensitivityMeasurement, key: str = "") -> SubjectModel:
        """From the central differences of the errors (prosthesis minus intact)."""
        return cls(errors.sensitivity().reshape(8, 12), errors.sensitivity_sd(), key)


def subject_model_key(fmu_dir: Path, walker: str, walker_parameters: dict[str, float] | None,
                      nominal: ImpedanceTable, cycles: int) -> str:
    """The SHA-256 of what a subject model's numbers depend on: the walker's and the actuator's FMU files, the walker
    parameters (SI, sorted), the nominal table (SI) and the cycles per walk."""
    fmus = FmuBundle.from_paths({name: Path(fmu_dir) / name for name in (walker_model(walker).fmu, ACTUATOR_FMU)})
    settings = {
        "format": FORMAT, "version": VERSION, "walker": walker, "cycles": int(cycles),
        "fmus": fmus.hashes(),  # the SHA-256 a batch's config.json records of the same files
        "walker_parameters": sorted((str(k), float(v)) for k, v in (walker_parameters or {}).items()),
        "nominal": np.asarray(nominal.values, dtype=float).tolist(),
    }
    return record_identity(settings)


def default_cache_dir(fmu_dir: Path) -> Path:
    """``<fmu_dir>/../subject-models``: the cache beside the FMUs its models were measured with."""
    return Path(fmu_dir).resolve().parent / CACHE_FOLDER


def _cache_file(cache_dir: Path, key: str) -> Path:
    return Path(cache_dir) / f"{key[:24]}.json"


def read_cached(cache_dir: Path, key: str) -> SubjectModel | None:
    """The model cached under ``key``, None when there is none (or the file is another key's, or unreadable)."""
    path = _cache_file(cache_dir, key)
    if not path.is_file():
        return None
    try:
        data = read_json(path, "subject model cache file")
        if data.get("format") != FORMAT or data.get("key") != key:
            return None
        return SubjectModel(data["sensitivity"], data["sd"], key)
    except (ValueError, KeyError, TypeError, AttributeError):
        return None


def write_cached(cache_dir: Path, model: SubjectModel) -> Path:
    """Write ``model`` under its key, atomically."""
    if not model.key:
        raise ValueError("a subject model without a key cannot be cached (subject_model_key)")
    return write_json_atomic(_cache_file(cache_dir, model.key), {
        "format": FORMAT, "version": VERSION, "key": model.key,
        "sensitivity": [list(r) for r in model.sensitivity], "sd": [list(r) for r in model.sd]}, indent=1)
