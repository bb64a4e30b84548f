"""One tuning trial in the full co-simulation: walker, actuator and the prosthesis FSM-IC.

:class:`GaitCycles` runs the co-simulation from heel strike to heel strike of the prosthesis and
hands back each finished cycle's features with its intact partner (half a cycle earlier); it is
shared by :func:`run_trial` (the paper's tuner) and the Gymnasium environment (:mod:`kneecosim.env`),
so every tuner sees the same task.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Protocol

import numpy as np
import pandas as pd

from kneecosim import signals as S
from kneecosim.checks import check_int, check_number
from kneecosim.cosim.component import ComponentError
from kneecosim.cosim.hardware import DeviceUnavailable, HardwareAdapter, hardware_record, is_hardware
from kneecosim.cosim.master import Execution, NativeStop
from kneecosim.cosim.recorder import Recorder
from kneecosim.first_last import per_update_means
from kneecosim.fmu_models import actuator_model
from kneecosim.models.phases import PHASES
from kneecosim.prosthesis_system import (
    BASE_STEP,
    CONTROLLER_STEP,
    DEFAULT_WALKER,
    Sensor,
    build_prosthesis_system,
    walker_model,
)
from kneecosim.tuner.features import CycleFeatures, pair_cycles, prosthesis_features
from kneecosim.tuner.fsm import ActuatorCompensation, FSMThresholds, ProsthesisController, refine_phase
from kneecosim.tuner.gait_events import DEFAULT_THRESHOLD_N, BilateralStride, bilateral_strides, stride_near
from kneecosim.tuner.impedance import DEFAULT_BOUNDS, ImpedanceBounds, ImpedanceTable
from kneecosim.tuner.learning_trace import LearningTrace
from kneecosim.tuner.rules import PolicyIterationRule
from kneecosim.tuner.symmetry import INDEX_COLUMNS, mean_symmetry, symmetry_row
from kneecosim.tuner.tuning import OnlineTuner, Policy, RuleFactory, TuningConfig

SIGNALS = (S.KNEE_R, S.KNEE_L, S.KNEE_R_U, S.KNEE_L_U, S.GRF_R_Y, S.GRF_L_Y, S.CONTROLLER_PHASE, S.INTACT_PHASE_PHASE,
           S.PELVIS_TX, S.FOOT_R_X, S.FOOT_L_X)
FEATURE_DECIMATION = 1  # every base step, so the sample at a heel strike already shows the new phase
WARMUP_STRIKES = 2  # prosthesis heel strikes before the first update (the start-up transient)
PROFILE_POINTS = 101
PAIR_START_S = 0.02
"""A finished prosthesis cycle is the one whose (refined) start lies within this of the heel strike the
co-simulation stopped at [s]."""
PAIR_TOLERANCE = 0.25
"""How far from half a cycle before it an intact partner may start, as a fraction of the prosthesis cycle
(:func:`tuner.features.pair_cycles`)."""
_FSM_MARGIN_S = PAIR_START_S + 3 * CONTROLLER_STEP
"""Samples an FSM segmentation looks at before the earliest cycle start that can matter [s]. Segmenting a
window that starts later than the whole record changes only the cycle whose heel strike lies within one
controller tick of the window's start (:func:`tuner.fsm.refine_phase` cannot move it back past the window's
first sample): with this margin (50 ms, more than ``PAIR_START_S`` and a tick) that cycle starts too early
to be kept or paired, so the features are bit-identical to those of the whole record."""


def scaled_by(config: TuningConfig, nominal: ImpedanceTable) -> TuningConfig:
    """``config`` with its exploration and trust region as fractions of ``nominal`` (the walker's table, SI), unless
    it states a :attr:`~kneecosim.tuner.tuning.TuningConfig.scale_table` of its own."""
    if config.scale_table is not None:
        return config
    return dataclasses.replace(config, scale_table=tuple(map(tuple, nominal.values)))


def perturbed_impedance(seed: int, spread: float = 0.2, base: ImpedanceTable | None = None) -> ImpedanceTable:
    """Each of the 12 values drawn uniformly within ±``spread`` of ``base`` (default: the default walker's
    nominal, :attr:`~kneecosim.prosthesis_system.WalkerModel.nominal`)."""
    check_number("impedance spread", spread, 0.0, 1.0, high_open=True)
    base = base or walker_model(DEFAULT_WALKER).nominal
    rng = np.random.default_rng(seed)
    return ImpedanceTable(base.values * rng.uniform(1.0 - spread, 1.0 + spread, base.values.shape))


def knee_cycles(signals: dict[str, np.ndarray], thresholds: FSMThresholds,
                ticks: int = round(CONTROLLER_STEP / BASE_STEP)) -> tuple[list[CycleFeatures], list[CycleFeatures]]:
    """The prosthesis's and the intact knee's complete cycles from recorded signals (1 kHz, keyed by
    ``component.variable`` as in :data:`SIGNALS`, plus ``time``).

    Both knees are segmented alike: by the FSM's phase (the prosthesis controller's, and the same FSM
    run on the intact leg, ``intact_phase``), each transition dated when its condition first held
    (:func:`tuner.fsm.refine_phase`), so that their phase durations are comparable."""
    return (fsm_cycles(signals, S.CONTROLLER, S.PROSTHESIS_SIDE, thresholds, ticks),
            fsm_cycles(signals, S.INTACT_PHASE, S.INTACT_SIDE, thresholds, ticks))


def fsm_cycles(signals: dict[str, np.ndarray], fsm: str, side: str, thresholds: FSMThresholds,
               ticks: int = round(CONTROLLER_STEP / BASE_STEP)) -> list[CycleFeatures]:
    """One knee's complete cycles (see :func:`knee_cycles`): segmented by the phase of the FSM component
    ``fsm`` running on leg ``side`` (``"r"`` or ``"l"``)."""
    phase = refine_phase(signals[S.phase(fsm)], signals[S.leg(S.KNEE_VELOCITY, side)], signals[S.leg(S.GRF_Y, side)],
                         thresholds, ticks)
    return prosthesis_features(signals["time"], signals[S.leg(S.KNEE, side)], phase)


def record_strides(signals: dict[str, np.ndarray], grf_threshold: float = DEFAULT_THRESHOLD_N,
                   near_s: float | None = None) -> list[BilateralStride]:
    """Every complete bilateral stride of a record (keys as :data:`SIGNALS`, plus ``time``), the right leg
    being the prosthesis: :func:`tuner.gait_events.bilateral_strides` on the feet's forces and positions
    (``near_s`` [s]: only those :func:`tuner.gait_events.stride_near` may take for it)."""
    return bilateral_strides(signals["time"], signals[S.GRF_R_Y], signals[S.GRF_L_Y],
                             signals[S.FOOT_R_X], signals[S.FOOT_L_X], threshold_n=grf_threshold,
                             near_s=near_s)


class IntactMeasurement(Protocol):
    """How the intact knee is measured and segmented when not by the simulation's own FSM observer
    (the human-experiment mode's goniometer, :class:`kneecosim.human_mode.GoniometerIntact`)."""

    signals: tuple[str, ...]
    """Recorded signals it needs besides :data:`SIGNALS` (``component.variable``)."""

    def sensors(self) -> Sequence[Sensor]:
        """The components it adds to the system (fresh ones for each trial)."""
        ...

    def cycles(self, signals: dict[str, np.ndarray]) -> list[CycleFeatures]:
        """The intact knee's complete cycles in a record (1 kHz, keys as :data:`SIGNALS`, ``time``)."""
        ...

    def profile_deg(self, signals: dict[str, np.ndarray], cycle: CycleFeatures, points: int) -> np.ndarray:
        """The measured intact knee [deg] over ``cycle`` at ``points`` equally spaced instants (0–100 %)."""
        ...


class ServedLeg(Protocol):
    """A trial whose knee torque comes from a remote controller its co-simulation is served to
    (:class:`kneecosim.virtual_leg.HostedLeg`): it makes the trial's controller, is given the initialised execution,
    steps it as far as the remote's commands reach, and ends the remote's session."""

    def controller(self, **kwargs: object) -> ProsthesisController:
        """The trial's prosthesis controller (``kwargs`` as :class:`~kneecosim.tuner.fsm.ProsthesisController`'s)."""
        ...

    def attach(self, execution: Execution) -> None:
        """Serve ``execution`` (initialised, not yet stepped)."""
        ...

    def run_until(self, t_limit: float, stop: Callable[[Execution], bool]) -> None:
        """Step ``execution`` until ``stop`` holds after a base step or its time reaches ``t_limit`` [s]."""
        ...

    def close(self) -> None:
        """End the remote's session (the values are still readable)."""
        ...


class HeelStrikeStop:
    """The stop condition of :func:`kneecosim.walk.walk` and of :class:`GaitCycles`: true after ``cycles``
    complete prosthesis gait cycles (the first heel strike, SWE → STF of ``controller.phase``, ends the
    start-up swing; cycles count between strikes; ``cycles=0``: at the first heel strike), once the walker
    has fallen, or (``hardware``) once the actuator adapter has faulted.

    The strikes are the controller's own count (its ``heel_strikes`` output), so every part of the test is
    a threshold on the value vector: the master's native loop tests them itself after every base step
    (:meth:`native_stop`) and Python is not called at the controller's ticks. Signal names are resolved
    once, here; a call reads three or four entries of the live value vector and changes nothing."""

    def __init__(self, execution: Execution, controller: ProsthesisController, cycles: int, *,
                 hardware: HardwareAdapter | None = None) -> None:
        self.controller = controller
        self.cycles = cycles
        self._values = execution.values
        self._count = execution.index(f"{controller.name}.heel_strikes")
        self._start = int(self._values[self._count])
        self._level = self._start + cycles + 0.5  # strikes > cycles, as a threshold on the count
        self._fallen = execution.index(S.FALLEN)
        self._faulted_signal = S.signal(hardware.name, hardware.faulted_output) if hardware is not None else None
        self._faulted = execution.index(self._faulted_signal) if self._faulted_signal is not None else None

    @property
    def strikes(self) -> int:
        """Prosthesis heel strikes since this stop condition was made."""
        return int(self._values[self._count]) - self._start

    def __call__(self, _execution: Execution) -> bool:
        v = self._values
        faulted = self._faulted is not None and v[self._faulted] > 0.5
        return bool(v[self._count] > self._level or v[self._fallen] > 0.5 or faulted)

    def native_stop(self, _execution: Execution) -> NativeStop:
        """Each part of :meth:`__call__` is a threshold: the native loop tests them after every base step."""
        above = ((S.signal(self.controller.name, "heel_strikes"), self._level), (S.FALLEN, 0.5)) + \
            (((self._faulted_signal, 0.5),) if self._faulted_signal is not None else ())
        return NativeStop(above=above)


class WalkerFell(RuntimeError):
    """The walker's ``fallen`` output turned 1."""


class HardwareFault(RuntimeError):
    """The hardware actuator's adapter faulted (lost device, refused session, device error): the trial
    cannot go on, since from then on the knee gets zero torque."""


class Unpaired(RuntimeError):
    """The intact knee gave no cycle to pair with the prosthesis's, several times running."""


@dataclass(frozen=True)
class CyclePair:
    """A finished prosthesis cycle, its intact partner, both knees over it (deg, 0–100 %), and both legs'
    gait measures and symmetry indices over it (:func:`tuner.symmetry.symmetry_row`; NaN without a
    complete bilateral stride)."""

    prosthesis: CycleFeatures
    intact: CycleFeatures
    knee_r_deg: np.ndarray
    knee_l_deg: np.ndarray
    symmetry: dict[str, float] = field(default_factory=lambda: symmetry_row(None))


class GaitCycles:
    """The co-simulation of one trial, advanced one prosthesis gait cycle at a time.

    ``thresholds``: the FSM's transition thresholds (default :class:`~kneecosim.tuner.fsm.FSMThresholds`), for the
    prosthesis controller and so for its intact-leg observer, which takes the controller's
    (:func:`~kneecosim.prosthesis_system.build_prosthesis_system`), and for the segmentation of both knees.
    ``extra_signals``: signals (``component.variable``) recorded besides :data:`SIGNALS` and the intact
    measurement's; they change no number of the trial, only what :meth:`record` holds. ``bounds``: the
    controller's safe envelope, every applied table clipped to it (a what-if of another envelope; the tuner's is its
    own, :class:`~kneecosim.tuner.tuning.OnlineTuner`'s)."""

    def __init__(
        self, fmu_dir: Path, impedance: ImpedanceTable, *, actuator: str = "actuator.fmu",
        walker_parameters: dict[str, float] | None = None, max_cycle_s: float = 3.0,
        actuator_parameters: dict[str, float] | None = None, compensation: bool = True,
        intact: IntactMeasurement | None = None, walker: str = DEFAULT_WALKER,
        thresholds: FSMThresholds | None = None, extra_signals: tuple[str, ...] = (),
        bounds: ImpedanceBounds = DEFAULT_BOUNDS, leg: ServedLeg | None = None,
    ) -> None:
        model = walker_model(walker)
        self.walker = walker
        self.intact = intact
        self.leg = leg
        self.signals = SIGNALS + (intact.signals if intact is not None else ()) + tuple(extra_signals)
        knows = actuator_model(actuator)
        make = leg.controller if leg is not None else ProsthesisController
        self.controller = make(
            name=S.CONTROLLER, impedance=impedance, actuator=knows,
            compensation=ActuatorCompensation(actuator_parameters, model=knows) if compensation and knows.losses
            else False,
            initial_phase=model.initial_phase, thresholds=thresholds, bounds=bounds)
        # A remote controller's torque may change at every base step (an OSL controller's 200 Hz): the controller
        # and its intact-leg observer tick at the base step, and the cycles are segmented at that sampling.
        step = BASE_STEP if leg is not None else CONTROLLER_STEP
        self._ticks = round(step / BASE_STEP)
        self.system = build_prosthesis_system(
            fmu_dir, self.controller, actuator=actuator, walker=model.fmu, walker_parameters=walker_parameters,
            actuator_parameters=actuator_parameters, sensors=intact.sensors() if intact is not None else (),
            controller_step=step)
        self.recorder = Recorder(self.signals, decimation=FEATURE_DECIMATION, capacity=20_000)
        self.adapter: HardwareAdapter | None = self.system.component(S.ACTUATOR) if is_hardware(actuator) else None
        self.hardware = self.adapter is not None
        # Hardware keeps its own clock: the master paces its steps to the wall clock.
        try:
            paced = self.adapter is not None and self.adapter.paced
            self.execution = Execution(self.system, real_time_factor=1.0 if paced else None)
            self.execution.add_observer(self.recorder)
            self.max_cycle_s = max_cycle_s
            self._strikes: list[float] = []
            self.execution.initialize()
            self._check_hardware()
            if leg is not None:
                leg.attach(self.execution)
        except BaseException:
            with contextlib.suppress(Exception):  # the set-up error is the one to report
                self.system.close()  # nobody else can: the caller never gets this object
            raise

    @property
    def cycles(self) -> int:
        """Complete prosthesis gait cycles so far (heel strike to heel strike)."""
        return max(0, len(self._strikes) - 1)

    def _check_hardware(self) -> None:
        """Raise :class:`HardwareFault` with the adapter's reason once the hardware actuator has faulted."""
        adapter = self.adapter
        if adapter is not None:
            if adapter.faulted:
                raise HardwareFault(f"hardware fault at t = {adapter.fault_time:.3f} s: {adapter.fault_reason}")

    def _run_to_strike(self) -> float:
        t_limit = self.execution.time + self.max_cycle_s
        stop = HeelStrikeStop(self.execution, self.controller, 0, hardware=self.adapter)
        if self.leg is not None:
            self.leg.run_until(t_limit, stop)  # as far as the remote controller's commands reach
        else:
            self.execution.run_until(t_limit, stop=stop)
        self._check_hardware()
        if self.execution.value(S.FALLEN) > 0.5:
            raise WalkerFell(f"the walker fell at t = {self.execution.time:.3f} s")
        if self.execution.time >= t_limit - 1e-9:
            raise WalkerFell(f"no prosthesis heel strike within {self.max_cycle_s} s (t = {self.execution.time:.3f} s)")
        self._strikes.append(self.execution.time)
        return self.execution.time

    def warm_up(self, strikes: int = WARMUP_STRIKES) -> None:
        for _ in range(strikes):
            self._run_to_strike()

    def apply(self, table: ImpedanceTable) -> ImpedanceTable:
        return self.controller.set_impedance(table)

    def next_cycle(self) -> CyclePair | None:
        """Run to the next prosthesis heel strike; the finished cycle with its partner, or None when
        the intact knee gave no usable cycle half a cycle earlier. Raises :class:`WalkerFell`.

        The intact cycles and profile come from :attr:`intact` when given (measured), else from the
        simulation's FSM observer and the true knee angle over the prosthesis cycle."""
        if not self._strikes:
            self._run_to_strike()
        t0 = self._strikes[-1]
        t1 = self._run_to_strike()
        th = self.controller.thresholds
        # The record's last 3.5 cycles, viewed in place (a cycle costs O(cycle), not O(everything recorded
        # so far)): the window that the gait events of the symmetry and a measured intact knee are taken in.
        col = self.recorder.since(t0 - 2.5 * (t1 - t0) - 0.05)
        # The FSM segmentations see only the samples that can change the result (see _FSM_MARGIN_S): the
        # prosthesis the new cycle, the intact knee the span where its partner can start and what follows.
        near = _samples_since(col, t0 - _FSM_MARGIN_S)
        t, knee_r, knee_l = near["time"], near[S.KNEE_R], near[S.KNEE_L]
        pros = [c for c in fsm_cycles(near, S.CONTROLLER, S.PROSTHESIS_SIDE, th, self._ticks)
                if abs(c.start_s - t0) < PAIR_START_S]
        if not pros:
            return None
        if self.intact is None:
            # a partner starts within PAIR_TOLERANCE of the cycle's duration of half a cycle earlier
            earliest = min(c.start_s - (0.5 + PAIR_TOLERANCE) * c.duration_s for c in pros)
            intact = fsm_cycles(_samples_since(col, earliest - _FSM_MARGIN_S), S.INTACT_PHASE, S.INTACT_SIDE, th,
                                self._ticks)
        else:  # measured: the simulation's own segmentation of the intact knee is not used
            intact = self.intact.cycles(col)
        pairs = pair_cycles(pros, intact, PAIR_TOLERANCE)
        if not pairs:
            return None
        p, i = pairs[0]
        grid = p.start_s + np.linspace(0.0, 1.0, PROFILE_POINTS) * p.duration_s
        intact_deg = (np.degrees(np.interp(grid, t, knee_l)) if self.intact is None
                      else self.intact.profile_deg(col, i, PROFILE_POINTS))
        symmetry = symmetry_row(stride_near(record_strides(col, near_s=p.start_s), p.start_s))
        return CyclePair(p, i, np.degrees(np.interp(grid, t, knee_r)), intact_deg, symmetry)

    def next_pair(self, cycles: int = 1, max_missing: int = 5, settle: int = 0) -> CyclePair:
        """The next update's pair: ``settle`` prosthesis cycles walked unmeasured (the gait settling on a new
        table), then ``cycles`` run and the paired ones averaged (:func:`_average`; the human-experiment mode's
        update every 4 cycles). A group without any pair is run again, at most ``max_missing`` times; then
        :class:`Unpaired`. Raises :class:`WalkerFell`."""
        for _ in range(settle):
            self._run_to_strike()
        for _ in range(max_missing + 1):
            pairs = [self.next_cycle() for _ in range(cycles)]
            pairs = [p for p in pairs if p is not None]
            if pairs:
                return pairs[-1] if len(pairs) == 1 else _average(pairs)
        raise Unpaired(f"no intact gait cycle could be paired with the prosthesis for {max_missing} cycles")

    def hardware_record(self) -> dict | None:
        """The hardware adapter's counters and fault and the pacer's statistics (None without hardware)."""
        if self.adapter is None:
            return None
        return hardware_record(self.adapter, self.execution.pacer)

    def record(self) -> dict[str, np.ndarray]:
        """Everything recorded so far: ``time`` [s] and each of :attr:`signals` (SI), one row per base step, copied
        (still readable after :meth:`close`)."""
        return {k: np.array(v) for k, v in self.recorder.since(0.0).items()}

    def close(self) -> None:
        if self.leg is not None:
            self.leg.close()  # the remote controller's last answer, from the values before the system closes
        self.system.close()


@dataclass
class TrialResult:
    """A trial's rows (one per update and phase), its summary row, and knee profiles every 5 updates."""

    updates: pd.DataFrame
    summary: dict
    profiles: list[dict] = field(default_factory=list)
    hardware: dict | None = None
    """With a hardware actuator: its packet counters, fault, and the real-time pacer's overruns."""
    record: dict[str, np.ndarray] | None = None
    """With ``extra_signals`` (:func:`run_trial`): the trial's whole record, :meth:`GaitCycles.record` (``{}`` when
    the co-simulation could not be set up)."""


def summarize(updates: pd.DataFrame, trial: int, seed: int, status: str, reason: str,
              updates_to_converge: int | None, gait_cycles: int) -> dict:
    """The ``summary.parquet`` row of a trial (``docs/architecture.md``, "Batch folders"): RMSE over the
    first and last 10 updates, and each symmetry index's mean over them (NaN-aware; NaN without values).

    ``updates``: rows of :data:`kneecosim.trial_store.TRIAL_COLUMNS` (errors in deg and %) in any order; "first"
    and "last" are by ``k`` (a stable sort, so rows of one ``k`` keep their order)."""
    row: dict = {"trial": trial, "seed": seed, "status": status, "reason": reason,
                 "updates_to_converge": updates_to_converge, "gait_cycles": gait_cycles}
    if len(updates):
        updates = updates.sort_values("k", kind="stable")
    for ph in PHASES:
        d = updates[updates["phase"] == ph] if len(updates) else updates
        for what, col in (("peak", "error_peak_deg"), ("duration", "error_duration_pct")):
            e = d[col].to_numpy() if len(d) else np.array([])
            row[f"rmse_{what}_initial_{ph}"] = float(np.sqrt(np.mean(e[:10] ** 2))) if e.size else math.nan
            row[f"rmse_{what}_final_{ph}"] = float(np.sqrt(np.mean(e[-10:] ** 2))) if e.size else math.nan
    for c in INDEX_COLUMNS:
        row[f"{c}_initial"], row[f"{c}_final"] = per_update_means(updates, c)
    return row


def run_trial(
    fmu_dir: Path, seed: int, *, trial: int = 0, policy: Policy | None = None, config: TuningConfig | None = None,
    initial: ImpedanceTable | None = None, walker_parameters: dict[str, float] | None = None,
    actuator_parameters: dict[str, float] | None = None, compensation: bool = True,
    actuator: str = "actuator.fmu", progress=None, rule: RuleFactory | None = None,
    intact: IntactMeasurement | None = None, profile_every: int = 5, walker: str = DEFAULT_WALKER,
    thresholds: FSMThresholds | None = None, extra_signals: tuple[str, ...] = (),
    nominal: ImpedanceTable | None = None, leg: ServedLeg | None = None, reference: np.ndarray | None = None,
    bounds: ImpedanceBounds = DEFAULT_BOUNDS,
) -> TrialResult:
    """One tuning trial on ``walker`` (:func:`~kneecosim.prosthesis_system.walkers`) from ``initial`` (default:
    ``nominal`` ±20 % drawn from ``seed``). ``nominal``: the table the draw, the exploration and the trust region
    are about (default: the walker's nominal; a batch's ``nominal_impedance``). Never raises for
    a failing trial: a fall ends it ``failed``, a hardware fault ``faulted`` (with the adapter's reason)
    and a co-simulation error ``errored``, each with its reason.

    ``rule``: the decision rule's factory (:data:`tuner.tuning.RuleFactory`, e.g. a tuner of
    :mod:`tuner.tuners`); None is the paper's policy iteration from ``policy``. Every rule runs in this
    same loop, with the same targets, trust region, bounds and convergence test.
    ``intact``: how the intact knee is measured (default: the simulation's FSM observer, see
    :class:`GaitCycles`); ``profile_every``: keep both knees' profiles every that many updates.
    ``thresholds``: the FSM's thresholds for the prosthesis controller and its intact-leg observer (default
    :class:`~kneecosim.tuner.fsm.FSMThresholds`); ``extra_signals``: signals recorded besides :data:`SIGNALS`,
    handed back with the whole record as :attr:`TrialResult.record` (none: no record kept, ``record`` None).
    ``leg``: the knee torque comes from an Open Source Leg controller the trial's co-simulation is served to
    (:class:`kneecosim.virtual_leg.HostedLeg`; it gets the tuner's tables), instead of kneecosim's FSM-IC.
    ``reference``: the tuned subject's own local model ``J`` (8, 12; :mod:`kneecosim.subject_model`), which adds
    the learning's distances to it and the exploration's share of the errors to every update's rows
    (:mod:`kneecosim.tuner.learning_trace`; the other columns and every number are the same without it).
    ``bounds``: the safe envelope the controller and the tuner keep every table inside (a what-if of another
    envelope; default the FSM's).
    The defaults give the paper's trial, bit for bit."""
    check_int("profile_every", profile_every, 1, hint="updates")
    cfg = config or TuningConfig()
    nominal = nominal if nominal is not None else walker_model(walker).nominal
    cfg = scaled_by(cfg, nominal)
    table = initial or perturbed_impedance(seed, base=nominal)
    rng = np.random.default_rng(seed + 1_000_003)
    if rule is None:
        if policy is None:
            raise ValueError("run_trial needs a policy (policy iteration starts from it) or a rule factory")
        rule = partial(PolicyIterationRule, policy)
    tuner = OnlineTuner(table, rule(cfg, rng), cfg, bounds=bounds, rng=rng)
    trace = LearningTrace(reference, cfg) if reference is not None else None
    profiles: list[dict] = []
    symmetry: dict[int, dict[str, float]] = {}
    status, reason = "running", ""
    cycles: GaitCycles | None = None
    try:
        cycles = GaitCycles(fmu_dir, tuner.impedance, actuator=actuator, walker_parameters=walker_parameters,
                            actuator_parameters=actuator_parameters, compensation=compensation, intact=intact,
                            walker=walker, thresholds=thresholds, extra_signals=extra_signals, bounds=bounds,
                            leg=leg)
        cycles.warm_up()
        while tuner.status.state == "running":
            try:
                pair = cycles.next_pair(cfg.cycles_per_update, settle=cfg.settle_cycles)
            except Unpaired as exc:
                tuner.fail(str(exc))
                break
            if tuner.k % profile_every == 0:
                profiles.append({"k": tuner.k, "knee_r_deg": pair.knee_r_deg, "knee_l_deg": pair.knee_l_deg})
            symmetry[tuner.k] = pair.symmetry
            if trace is not None:
                trace.before(tuner.rule)
            cycles.apply(tuner.update(pair.prosthesis, pair.intact))
            if trace is not None:
                trace.after(tuner.k - 1, tuner.previous.x, tuner.rule)
            if progress is not None:
                progress(tuner)
        status, reason = tuner.status.state, tuner.status.reason
    except WalkerFell as exc:
        tuner.fail(str(exc))
        status, reason = "failed", str(exc)
    except HardwareFault as exc:
        status, reason = "faulted", str(exc)
    except DeviceUnavailable as exc:  # no device at all: faulted as a device lost later is (a rerun retries it)
        status, reason = "faulted", f"hardware fault at set-up: {exc}"
    except (ComponentError, RuntimeError, ValueError, FloatingPointError) as exc:
        status, reason = "errored", "".join(traceback.format_exception_only(exc)).strip()
    finally:
        if cycles is not None:
            cycles.close()
        # after the close: the adapter's counters include its closing SAFE_STOP
        hardware = cycles.hardware_record() if cycles is not None else None
    record = (cycles.record() if cycles is not None else {}) if extra_signals else None
    updates = with_symmetry(pd.DataFrame([r.__dict__ for r in tuner.records]), symmetry)
    if trace is not None:
        updates = trace.joined(updates)
    gait_cycles = cycles.cycles if cycles is not None else 0
    summary = summarize(updates, trial, seed, status, reason,
                        tuner.status.updates_to_converge if status == "converged" else None, gait_cycles)
    return TrialResult(updates=updates, summary=summary, profiles=profiles, hardware=hardware, record=record)


def with_symmetry(updates: pd.DataFrame, symmetry: dict[int, dict[str, float]]) -> pd.DataFrame:
    """The trial's rows with the symmetry columns of each update's gait cycles (the same values in the
    four phase rows of an update; NaN for an update without them)."""
    if not len(updates):
        return updates
    blank = symmetry_row(None)
    extra = pd.DataFrame([symmetry.get(int(k), blank) for k in updates["k"]], index=updates.index)
    return pd.concat([updates, extra], axis=1)


def _samples_since(signals: dict[str, np.ndarray], t_start: float) -> dict[str, np.ndarray]:
    """The samples of a window (as :meth:`kneecosim.cosim.recorder.Recorder.since` gives it) at or after
    ``t_start`` [s]: views, as ``Recorder.since(t_start)`` would give them within the window."""
    i = int(np.searchsorted(signals["time"], t_start, side="left"))
    return {k: v[i:] for k, v in signals.items()}


def _average(pairs: list[CyclePair]) -> CyclePair:
    """Features averaged over several cycles (the human-experiment mode's update every 4 cycles)."""
    def mean(cs: list[CycleFeatures]) -> CycleFeatures:
        return CycleFeatures(cs[-1].start_s, float(np.mean([c.duration_s for c in cs])),
                             tuple(np.mean([c.peak_deg for c in cs], axis=0)),
                             tuple(np.mean([c.phase_duration_s for c in cs], axis=0)))
    return CyclePair(mean([p.prosthesis for p in pairs]), mean([p.intact for p in pairs]),
                     np.mean([p.knee_r_deg for p in pairs], axis=0), np.mean([p.knee_l_deg for p in pairs], axis=0),
                     mean_symmetry([p.symmetry for p in pairs]))
