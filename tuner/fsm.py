"""The prosthesis FSM impedance controller (FSM-IC), a co-simulation component stepped at 100 Hz.

Phases advance strictly in the order STF → STE → SWF → SWE → STF, one transition per controller
tick at most, so the phase sequence is always the paper's even when two conditions hold at once:

- STF → STE: the knee extends (``ω < −knee_vel_threshold``) after at least ``t_min_phase``, or the
  foot unloads (then STE lasts one tick);
- STE → SWF: the load cell falls below ``load_swing`` (the weight has moved to the other leg);
- SWF → SWE: the knee extends after the swing-flexion peak (same velocity test);
- SWE → STF: heel strike, the load cell rising above ``grf_on`` after at least ``t_min_phase``.

The load thresholds form a hysteresis: ``grf_on`` (loaded) is above ``load_swing`` (unloaded).
The torque command is the applied torque ``τ = −[K(θ−θe) + Bω]`` of the current phase's row
(``docs/architecture.md``, "Conventions"). The table can be replaced between ticks (the tuner does it at
heel strike); a table outside the bounds is clipped, never applied, and the clipping is logged. The
transition rule is one function, :func:`leaves`, shared with :func:`refine_phase`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from kneecosim.checks import check_number
from kneecosim.models.phases import STE, STF, SWE, SWF
from kneecosim.tuner.impedance import DEFAULT_BOUNDS, ImpedanceBounds, ImpedanceTable, nominal_impedance

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FSMThresholds:
    """Transition thresholds: forces [N], speed [rad/s], time [s]."""

    grf_on: float = 60.0
    load_swing: float = 25.0
    knee_vel_threshold: float = 0.1
    t_min_phase: float = 0.05

    def __post_init__(self) -> None:
        for name, unit in (("grf_on", "N"), ("load_swing", "N"), ("knee_vel_threshold", "rad/s"), ("t_min_phase", "s")):
            check_number(f"FSM threshold {name}", getattr(self, name), 0.0, unit=unit)
        if self.load_swing >= self.grf_on:
            raise ValueError(
                f"FSM thresholds: load_swing ({self.load_swing} N) must be below grf_on ({self.grf_on} N) "
                "for the heel-strike/toe-off hysteresis"
            )


NEXT_PHASE = (STE, SWF, SWE, STF)
"""The phase that follows each phase (by index)."""
_PREVIOUS_PHASE = {nxt: ph for ph, nxt in enumerate(NEXT_PHASE)}
Condition = TypeVar("Condition", bool, np.ndarray)


def leaves(phase: int, knee_velocity: Condition | float, load: Condition | float, thresholds: FSMThresholds,
           settled: Condition | bool = True) -> Condition:
    """The FSM's transition rule: whether ``phase`` ends now, at knee velocity [rad/s] and load [N].

    ``settled``: whether the phase has lasted ``t_min_phase`` (the velocity test of STF and SWF and the
    heel strike wait for it; the unloading tests do not). Works on scalars (the controller's tick) and on
    index-aligned arrays (:func:`refine_phase`)."""
    th = thresholds
    extending = (knee_velocity < -th.knee_vel_threshold) & settled
    if phase == STF:
        return extending | (load < th.load_swing)
    if phase == STE:
        return load < th.load_swing
    if phase == SWF:
        return extending
    return (load > th.grf_on) & settled


@dataclass(frozen=True)
class ActuatorModel:
    """What the controller knows of its actuator: ``losses(actuator_parameters)``, a CasADi function
    ``(theta [rad], omega [rad/s]) -> (reflected inertia [kg·m²], reflected friction [N·m])`` that the compensation
    feeds forward, and the actuator's ``command_limit`` [N·m], the torque command range its FMU accepts. An actuator
    FMU's registration names its own (:func:`kneecosim.fmu_models.register_actuator`)."""

    losses: Callable[[Mapping[str, float] | None], Any] | None
    command_limit: float


def bundled_actuator() -> ActuatorModel:
    """The project's ball-screw actuator (:mod:`kneecosim.models.actuator`): the model a controller has when it is
    given none. Imported on call, so that CasADi loads with a controller and not with every importer of this
    module."""
    from kneecosim.models.actuator import TORQUE_COMMAND_LIMIT, compensation_losses

    return ActuatorModel(compensation_losses, TORQUE_COMMAND_LIMIT)


class ActuatorCompensation:
    """Feed-forward of the actuator's own losses, added to the impedance torque: the reflected motor and
    transmission inertia times the knee acceleration, plus the reflected friction, from the actuator
    model's equations (``model``, :class:`ActuatorModel`; default :func:`bundled_actuator`: the controller knows its
    hardware). The acceleration is the controller's own estimate, a first-order-filtered difference of its 100 Hz
    velocity samples, so the compensation lags and is imperfect, as on a real prosthesis."""

    def __init__(self, actuator_parameters: Mapping[str, float] | None = None, filter_gain: float = 0.5,
                 model: ActuatorModel | None = None) -> None:
        check_number("compensation filter_gain", filter_gain, 0.0, 1.0, low_open=True)
        model = model or bundled_actuator()
        if model.losses is None:
            raise ValueError("compensation: the actuator's model names no losses to feed forward; run without it "
                             "(compensation=False, --no-compensation)")
        # The actuator's own parameters where a study changes them.
        self._f = model.losses(actuator_parameters)
        self._evaluate: Callable[[], object] | None = None  # see _losses; made on first use, not pickled
        self.filter_gain = filter_gain
        self.reset()

    def reset(self) -> None:
        self._omega: float | None = None
        self._alpha = 0.0

    def __getstate__(self) -> dict[str, object]:
        # the evaluation buffer holds raw memory views: leave it out, it is remade on first use
        state = {k: v for k, v in self.__dict__.items() if k not in ("_io", "_buffer")}
        state["_evaluate"] = None
        return state

    def _losses(self, theta: float, omega: float) -> tuple[float, float]:
        """``self._f(theta, omega)`` as two floats, through casadi's function buffer: the same numeric
        evaluation (bit-identical) without the ~25 µs of converting arguments and results to ``DM``."""
        if self._evaluate is None:
            buf, self._evaluate = self._f.buffer()
            # theta, omega -> inertia, friction: views of one double each, which take and give Python floats
            # without a numpy scalar on the way (a view keeps its array alive)
            self._io = tuple(memoryview(np.zeros(1)) for _ in range(4))
            for i in range(2):
                buf.set_arg(i, self._io[i])
                buf.set_res(i, self._io[2 + i])
            self._buffer = buf  # keeps the evaluation's memory alive
        a_theta, a_omega, r_inertia, r_friction = self._io
        a_theta[0] = theta
        a_omega[0] = omega
        self._evaluate()
        return r_inertia[0], r_friction[0]

    def torque(self, theta: float, omega: float, h: float) -> float:
        """The compensation torque [N·m] at this tick (angle [rad], velocity [rad/s], tick [s])."""
        if self._omega is not None:
            self._alpha += self.filter_gain * ((omega - self._omega) / h - self._alpha)
        self._omega = omega
        inertia, friction = self._losses(theta, omega)
        return inertia * self._alpha + friction


class ProsthesisController:
    """FSM-IC of the right knee. Inputs ``knee_angle`` [rad], ``knee_velocity`` [rad/s], ``grf_y`` [N];
    outputs ``torque_command`` [N·m], ``phase`` (0..3) and ``heel_strikes``, the SWE → STF transitions since
    set-up (a count, so that a stop condition can test it as a threshold in the master's native loop instead
    of watching the phase from Python at every tick). By default (``compensation=True``) the
    command also carries the actuator's inertia and friction feed-forward
    (:class:`ActuatorCompensation`), so that the knee receives the impedance law's torque rather than
    that torque less the motor's reflected inertia (up to 0.24 kg·m²) and friction; ``False`` turns it
    off (the paper's plain impedance law, or an ideal actuator)."""

    inputs = ("knee_angle", "knee_velocity", "grf_y")
    outputs = ("torque_command", "phase", "heel_strikes")

    def __init__(
        self,
        name: str = "controller",
        impedance: ImpedanceTable | None = None,
        thresholds: FSMThresholds | None = None,
        bounds: ImpedanceBounds = DEFAULT_BOUNDS,
        initial_phase: int = SWE,
        compensation: ActuatorCompensation | bool = True,
        actuator: ActuatorModel | None = None,
    ) -> None:
        if initial_phase not in (STF, STE, SWF, SWE):
            raise ValueError(f"initial_phase {initial_phase!r} must be one of 0 (STF), 1 (STE), 2 (SWF), 3 (SWE)")
        self.name = name
        actuator = actuator or bundled_actuator()
        self._command_limit = actuator.command_limit
        self.bounds = bounds
        self.thresholds = thresholds or FSMThresholds()
        self._initial_phase = initial_phase
        if compensation is True:
            compensation = ActuatorCompensation(model=actuator) if actuator.losses is not None else False
        self.compensation: ActuatorCompensation | None = compensation or None
        self._table = np.empty((4, 3))
        self.set_impedance(impedance or nominal_impedance())
        self._u = np.zeros(3)
        self._y = np.zeros(3)
        self.reset()

    @property
    def impedance(self) -> ImpedanceTable:
        return ImpedanceTable(self._table)

    def set_impedance(self, table: ImpedanceTable) -> ImpedanceTable:
        """Apply ``table`` from the next tick on, clipped to the bounds; returns what was applied."""
        bad = table.violations(self.bounds)
        if bad:
            log.warning("prosthesis impedance clipped to its bounds: %s", "; ".join(bad))
            table = table.clipped(self.bounds)
        self._table = table.values.copy()
        # the rows as Python floats for the tick: float arithmetic is numpy's float64 arithmetic bit for bit
        # (IEEE doubles, no fused operations), at a fraction of the cost of arithmetic on numpy scalars
        self._rows = tuple(map(tuple, self._table.tolist()))
        return table

    def reset(self) -> None:
        self.phase = self._initial_phase
        self.t_phase = 0.0
        self.heel_strikes = 0
        if self.compensation is not None:
            self.compensation.reset()
        self._y[:] = 0.0
        self._y[1] = self.phase

    # Component protocol -------------------------------------------------------------------------
    def setup(self, start_time: float, parameters: Mapping[str, float]) -> None:
        if parameters:
            raise ValueError(
                f"controller {self.name!r} takes no parameters, got {sorted(parameters)}; "
                "pass impedance and thresholds to its constructor"
            )
        self.reset()

    @property
    def input_buffer(self) -> np.ndarray:
        """The input vector [rad, rad/s, N] itself: the master gathers the inputs straight into it."""
        return self._u

    def set_inputs(self, values: np.ndarray) -> None:
        if values is not self._u:  # (the master hands back input_buffer: nothing to copy)
            self._u[:] = values

    def step_io(self, values: np.ndarray | None, t: float, h: float) -> np.ndarray:
        """:meth:`set_inputs` (skipped for ``None``), :meth:`step` and :meth:`get_outputs` in one call: at the
        controller's 100 Hz the master makes one call instead of three."""
        if values is not None and values is not self._u:
            self._u[:] = values
        self.step(t, h)
        return self._y

    def step(self, t: float, h: float) -> None:
        theta, omega, load = self._u.tolist()  # Python floats (see set_impedance)
        ph = self.phase
        if leaves(ph, omega, load, self.thresholds, self.t_phase >= self.thresholds.t_min_phase):
            self.phase, self.t_phase = NEXT_PHASE[ph], 0.0
            self._y[1] = self.phase  # (the outputs of the phase change only here)
            if ph == SWE:
                self.heel_strikes += 1
                self._y[2] = self.heel_strikes
        self.t_phase += h
        k, b, theta_e = self._rows[self.phase]
        torque = -(k * (theta - theta_e) + b * omega)
        if self.compensation is not None:
            torque += self.compensation.torque(theta, omega, h)
        # An impact's acceleration can drive the command past the actuator's input range, which refuses the
        # step (issue #18: a heel strike of 3 BW on the 7-segment walker gave -1032 N·m); the motor saturates
        # long before, so the command saturates at the range instead of ending the trial.
        self._y[0] = min(max(torque, -self._command_limit), self._command_limit)

    def get_outputs(self) -> np.ndarray:
        return self._y

    def close(self) -> None:
        pass


def refine_phase(
    phase: np.ndarray, knee_velocity: np.ndarray, load: np.ndarray, thresholds: FSMThresholds, ticks: int
) -> np.ndarray:
    """The FSM's phase signal with each transition moved back to when its condition first held.

    The controller decides at 100 Hz, so a phase recorded at the master's 1 kHz changes only on a
    tick, up to ``ticks`` samples (one controller period) after the event that caused it. For the
    phase *durations* the tuner compares, that 10 ms quantisation is most of the 2 % tolerance, so the
    transition is dated at the earliest of the preceding ``ticks`` samples from which the transition
    condition held without interruption (:func:`leaves`, the rule of :meth:`ProsthesisController.step`). Applied
    to both knees, it keeps their durations comparable. Arrays are index-aligned samples [rad/s, N].
    """
    phase = np.array(phase, dtype=int)  # a copy: the refined signal
    w = np.asarray(knee_velocity, dtype=float)
    f = np.asarray(load, dtype=float)
    changes = np.flatnonzero(phase[1:] != phase[:-1]) + 1
    for j in changes.tolist():
        # Only the ``ticks`` samples before a change can move it: the condition is evaluated there alone,
        # on Python floats (the scalar form of the same comparisons), walking back from the change.
        lo = max(j - ticks, 1)
        new = int(phase[j])
        before = _PREVIOUS_PHASE[new]  # the phase whose ending the change is
        was, vel, force = phase[lo:j].tolist(), w[lo:j].tolist(), f[lo:j].tolist()
        k = j
        for i in range(j - lo - 1, -1, -1):
            if was[i] != was[-1] or not leaves(before, vel[i], force[i], thresholds):
                break
            k -= 1
        if k < j:
            phase[k:j] = new
    return phase
