"""The human-experiment mode: the paper's protocol with able-bodied subjects (Sections II-C, III-D, IV-B) in
the co-simulation: one update per 4 gait cycles, 2° and 3 % for 8 of 10 updates, the intact knee seen only
through a goniometer, a treadmill at the subject's speed.

Each choice and the paper's fact it mirrors: ``docs/human-mode.md``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kneecosim import signals as S
from kneecosim.batch import print_update
from kneecosim.batch_config import TrialSpec
from kneecosim.checks import check_number
from kneecosim.cosim.goniometer import Goniometer, GoniometerSettings, samples
from kneecosim.prosthesis_system import Sensor
from kneecosim.trial import TrialResult, run_trial
from kneecosim.tuner.features import CycleFeatures, heel_strike_times, intact_features, toe_off_times
from kneecosim.tuner.fsm import FSMThresholds
from kneecosim.tuner.impedance import DEFAULT_BOUNDS, ImpedanceTable
from kneecosim.tuner.tuning import RuleFactory, TuningConfig

HUMAN_TUNING = TuningConfig(tol_peak_deg=2.0, tol_duration_pct=3.0, window=10, required=8, cycles_per_update=4)
"""The paper's human protocol: 2° and 3 % for 8 of 10 updates, one update per 4 gait cycles."""
DEFAULT_SPEED_M_S = 1.0
"""Treadmill speed [m/s] of a protocol made without a subject: the nominal subject's ``speed``."""
TREADMILL_PARAMETER = "treadmill_speed"
PROTOCOL_FILE = "human_protocol.json"
PROTOCOL_FORMAT = "kneecosim-human-protocol"
START_STE_THETA_E_DEG = 20.0
"""STE equilibrium angle [deg] of the human mode's initial table: a prosthesis whose knee stays flexed in
mid-stance, an STE peak error of about 10° on the nominal subject as at the start of the paper's human
experiments (nominal 12.4°; 15° gives 2°, 25° gives 13°)."""
GONIOMETER_SEED_OFFSET = 7_919
"""The goniometer's noise seed is the trial's seed plus this (independent of the impedance draw)."""


def subject_speed(name: str) -> float:
    """The self-selected walking speed [m/s] of subject ``name`` (its file's ``speed``): the treadmill
    belt speed of the human mode. An unknown subject is :func:`kneecosim.models.subjects.read_subject`'s error."""
    from kneecosim.models.subjects import read_subject

    return read_subject(name).speed


def walker_parameter_names(walker_fmu: Path) -> frozenset[str]:
    """The parameter names declared in a walker FMU's model description."""
    from fmpy import read_model_description

    walker_fmu = Path(walker_fmu)
    if not walker_fmu.is_file():
        raise FileNotFoundError(f"walker FMU {walker_fmu} does not exist (build it with `kneecosim build`)")
    md = read_model_description(str(walker_fmu))
    return frozenset(v.name for v in md.modelVariables if v.causality == "parameter")


def treadmill_parameters(speed: float, fmu_parameters: Collection[str]) -> dict[str, float]:
    """The walker parameters for a treadmill belt at ``speed`` [m/s] (0: overground).

    An FMU without :data:`TREADMILL_PARAMETER` can only walk overground: a belt speed above 0 asked of
    it is a :class:`ValueError` saying so."""
    check_number("treadmill speed", speed, 0.0, unit="m/s", hint="0: overground")
    if TREADMILL_PARAMETER in fmu_parameters:
        return {TREADMILL_PARAMETER: float(speed)}
    if speed > 0:
        raise ValueError(f"treadmill speed {speed:g} m/s asked of a walker FMU without a {TREADMILL_PARAMETER!r} "
                         "parameter (it has no moving ground); rebuild the FMUs from a walker model with a "
                         "treadmill, or walk overground with --treadmill-speed 0")
    return {}


@dataclass(frozen=True)
class HumanProtocol:
    """The human-experiment protocol: the tuning settings, the goniometer (its ``seed`` is replaced per
    trial, see :data:`GONIOMETER_SEED_OFFSET`), the treadmill's belt speed [m/s] (0: overground), the
    spread of the initial impedance draw, and an optional centred moving average [s] of the goniometer
    signal before feature extraction (0: none, the paper's)."""

    tuning: TuningConfig = HUMAN_TUNING
    goniometer: GoniometerSettings = field(default_factory=GoniometerSettings)
    treadmill_speed: float = DEFAULT_SPEED_M_S
    spread: float = 0.2
    smoothing_s: float = 0.0
    start_ste_theta_e_deg: float | None = START_STE_THETA_E_DEG

    def __post_init__(self) -> None:
        if not isinstance(self.tuning, TuningConfig):
            raise ValueError(f"human protocol tuning = {self.tuning!r} must be a TuningConfig")
        if not isinstance(self.goniometer, GoniometerSettings):
            raise ValueError(f"human protocol goniometer = {self.goniometer!r} must be GoniometerSettings")
        treadmill_parameters(self.treadmill_speed, {TREADMILL_PARAMETER})  # the speed's own check
        check_number("human protocol spread", self.spread, 0.0, 1.0, high_open=True)
        check_number("human protocol smoothing_s", self.smoothing_s, 0.0, 0.2, unit="s")
        th = self.start_ste_theta_e_deg
        lo, hi = (math.degrees(b[1, 2]) for b in (DEFAULT_BOUNDS.lower, DEFAULT_BOUNDS.upper))
        if th is not None and (isinstance(th, bool) or not isinstance(th, int | float) or not lo <= th <= hi):
            raise ValueError(f"human protocol start_ste_theta_e_deg = {th!r} must be None or a number in "
                             f"[{lo:g}, {hi:g}] deg (STE's safe range)")

    def initial_impedance(self, spec: TrialSpec) -> ImpedanceTable:
        """The trial's initial table: the spec's (its fixed table or its seed's draw), with STE's θe set to
        ``start_ste_theta_e_deg`` unless the batch fixed the table itself."""
        table = spec.initial_impedance
        if spec.initial is not None or self.start_ste_theta_e_deg is None:
            return table
        v = table.values.copy()
        v[1, 2] = math.radians(self.start_ste_theta_e_deg)
        return ImpedanceTable(v)

    def record(self) -> dict:
        """The protocol as plain JSON values (written beside the trial as :data:`PROTOCOL_FILE`)."""
        return {"format": PROTOCOL_FORMAT, "version": 1, **dataclasses.asdict(self)}


class GoniometerIntact:
    """The intact knee as the human experiment measures it (:class:`kneecosim.trial.IntactMeasurement`):
    a goniometer's 100 Hz samples, segmented at the intact foot's heel strikes and toe-offs (its vertical
    ground reaction force at the same 100 Hz, the FSM's thresholds ``grf_on`` and ``load_swing``)."""

    signals = ("goniometer.angle", "goniometer.sample_time")

    def __init__(self, settings: GoniometerSettings, thresholds: FSMThresholds | None = None, *,
                 smoothing_s: float = 0.0) -> None:
        self.settings = settings
        self.thresholds = thresholds or FSMThresholds()
        self.smoothing_s = smoothing_s

    def sensors(self) -> Sequence[Sensor]:
        return (Sensor(Goniometer("goniometer", self.settings), self.settings.period_s,
                       (S.connection(S.KNEE_L, "goniometer.true_angle"),)),)

    def measured(self, signals: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(t [s], measured knee angle [rad], intact vertical force [N])`` at the goniometer's samples."""
        t, angle = samples(signals["goniometer.sample_time"], signals["goniometer.angle"])
        return t, angle, np.interp(t, signals["time"], signals[S.GRF_L_Y])

    def cycles(self, signals: dict[str, np.ndarray]) -> list[CycleFeatures]:
        t, angle, force = self.measured(signals)
        if t.size < 2:
            return []
        return intact_features(t, angle, heel_strike_times(t, force, self.thresholds.grf_on),
                               toe_off_times=toe_off_times(t, force, self.thresholds.load_swing),
                               smoothing_s=self.smoothing_s)

    def profile_deg(self, signals: dict[str, np.ndarray], cycle: CycleFeatures, points: int) -> np.ndarray:
        t, angle = samples(signals["goniometer.sample_time"], signals["goniometer.angle"])
        grid = cycle.start_s + np.linspace(0.0, 1.0, points) * cycle.duration_s
        return np.degrees(np.interp(grid, t, angle))


def human_trial(fmu_dir: Path, spec: TrialSpec, *, protocol: HumanProtocol, verbose: bool = False,
                rule: RuleFactory | None = None) -> TrialResult:
    """One human-mode trial for a :class:`kneecosim.batch_config.TrialSpec` (a batch's ``trial_fn`` when bound to
    ``protocol`` with :func:`functools.partial`): the goniometer's seed from the trial's, profiles every
    update. ``rule``: another tuner's decision rule (:mod:`kneecosim.tuner.tuners`); None: the spec's tuner's
    (:meth:`~kneecosim.batch_config.TrialSpec.rule`; policy iteration by default)."""
    gonio = dataclasses.replace(protocol.goniometer, seed=spec.seed + GONIOMETER_SEED_OFFSET)
    return run_trial(fmu_dir, spec.seed, trial=spec.trial, policy=spec.policy, config=spec.tuning,
                     initial=protocol.initial_impedance(spec),
                     walker_parameters=dict(spec.walker_parameters) or None,
                     actuator=spec.actuator, actuator_parameters=dict(spec.actuator_parameters) or None,
                     compensation=spec.compensation, progress=print_update if verbose else None,
                     intact=GoniometerIntact(gonio, smoothing_s=protocol.smoothing_s), profile_every=1,
                     rule=rule if rule is not None else spec.rule(), walker=spec.walker, nominal=spec.nominal_table)
