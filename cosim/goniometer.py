"""An electrogoniometer as a co-simulation component: it samples an angle on its own clock, adds an offset,
white noise and optional quantization, and holds each sample (zero-order hold).

The measurement model and where its default settings come from: ``docs/human-mode.md``, "The goniometer".
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from kneecosim.checks import check_int, check_number
from kneecosim.cosim.python_component import PythonComponent


@dataclass(frozen=True)
class GoniometerSettings:
    """A goniometer's sampling and errors: ``sample_rate_hz`` [Hz], ``noise_sd_deg`` [deg] (SD of white
    Gaussian noise per sample), ``offset_deg`` [deg] (constant, added), ``quantization_deg`` [deg] (the
    resolution; 0 = none), ``seed`` of the noise."""

    sample_rate_hz: float = 100.0
    noise_sd_deg: float = 0.5
    offset_deg: float = 1.0
    quantization_deg: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        check_number("goniometer sample_rate_hz", self.sample_rate_hz, 0.0, 10_000.0, low_open=True, unit="Hz")
        check_number("goniometer noise_sd_deg", self.noise_sd_deg, 0.0, unit="deg")
        check_number("goniometer offset_deg", self.offset_deg, -30.0, 30.0, unit="deg")
        check_number("goniometer quantization_deg", self.quantization_deg, 0.0, 10.0, unit="deg")
        check_int("goniometer seed", self.seed, 0)

    @property
    def period_s(self) -> float:
        """Time between samples [s]."""
        return 1.0 / self.sample_rate_hz


class Goniometer(PythonComponent):
    """The goniometer component: input ``true_angle`` [rad] (the angle it is strapped across); outputs ``angle``
    [rad] (measured, held between samples) and ``sample_time`` [s]. Add it to a system with
    ``step = settings.period_s``. Deterministic: :meth:`setup` restarts the noise from ``settings.seed``."""

    inputs = ("true_angle",)
    outputs = ("angle", "sample_time")

    def __init__(self, name: str = "goniometer", settings: GoniometerSettings | None = None) -> None:
        super().__init__(name, output_start=(0.0, -1.0))
        self.settings = settings or GoniometerSettings()
        if not isinstance(self.settings, GoniometerSettings):
            raise ValueError(f"goniometer settings = {self.settings!r} must be a GoniometerSettings")
        self._rng = np.random.default_rng(self.settings.seed)

    def setup(self, start_time: float, parameters: Mapping[str, float]) -> None:
        super().setup(start_time, parameters)
        self._rng = np.random.default_rng(self.settings.seed)

    def measure(self, angle_rad: float) -> float:
        """One sample of the measured angle [rad] for the true ``angle_rad`` [rad] (draws one noise value)."""
        s = self.settings
        deg = math.degrees(angle_rad) + s.offset_deg + s.noise_sd_deg * float(self._rng.standard_normal())
        if s.quantization_deg > 0:
            deg = s.quantization_deg * round(deg / s.quantization_deg)
        return math.radians(deg)

    def step(self, t: float, h: float) -> None:
        self.y[0] = self.measure(float(self.u[0]))
        self.y[1] = t


def samples(sample_time: ArrayLike, measured: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """The goniometer's own samples ``(t_i [s], y_i [rad])`` from a record of its two outputs at any
    faster rate (rows before its first sample, ``sample_time < 0``, are dropped)."""
    st, y = np.asarray(sample_time, dtype=float), np.asarray(measured, dtype=float)
    if st.shape != y.shape or st.ndim != 1:
        raise ValueError(f"sample_time {st.shape} and measured {y.shape} must be 1-D arrays of one length")
    keep = np.flatnonzero((st >= 0) & np.concatenate(([True], st[1:] != st[:-1])))
    return st[keep], y[keep]
