"""The powered knee's actuator as CasADi expressions for its FMU: DC motor, belt, ball screw and slider-crank,
the motor current's PI loop and its limits (supply voltage, driver current, screw force).

The geometry, the drive train, the acceleration estimate, the current loop and its gains, and the measured
capability and cost are derived in ``docs/actuator.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from kneecosim.fmus.spec import ModelSpec, Variable

CURRENT_LOOP_PERIOD = 50e-6
"""Sample period of the digital current loop and the FMU's internal step [s] (20 kHz)."""

WORKING_RANGE = (0.0, math.radians(110.0))
"""Knee flexion range the mechanism is designed for [rad]; the moment arm must stay positive over it."""

KNEE_ANGLE_BOUNDS = (-0.35, 2.6)
"""Knee angles the FMU accepts [rad]: the working range plus margin for hyperextension and overshoot."""

_MOMENT_ARM_FLOOR = 1e-4
"""Smallest |r| [m] used when dividing by the moment arm (r only nears zero at the crank's dead points)."""


def _param(default: float, unit: str, lo: float, hi: float, doc: str) -> Any:
    return field(default=default, metadata={"unit": unit, "min": lo, "max": hi, "doc": doc})


@dataclass(frozen=True)
class ActuatorParams:
    """Physical parameters of the knee actuator (SI). Each field carries its unit, its bounds and a note.

    The bounds (``min``, ``max``, inclusive) are the FMU parameters' bounds too, so a value refused here is
    refused by the FMU as well.
    """

    # Motor: maxon EC-4pole 30, 200 W, 36 V winding, part 305014 (catalogue datasheet lines in brackets).
    torque_constant: float = _param(
        0.0206, "N.m/A", 1e-3, 1.0,
        "Motor torque constant Kt [12] 20.6 mN.m/A; in SI the back-EMF constant is the same number "
        "(speed constant [13] 465 rpm/V = 0.0205 V.s/rad).",
    )
    winding_resistance: float = _param(
        0.21, "Ohm", 1e-3, 100.0, "Terminal resistance, phase to phase [10] 0.21 Ohm."
    )
    winding_inductance: float = _param(
        0.037e-3, "H", 1e-6, 0.1,
        "Terminal inductance, phase to phase [11] 0.037 mH; L/R = 0.176 ms.",
    )
    rotor_inertia: float = _param(3.33e-6, "kg.m2", 0.0, 1e-3, "Rotor inertia [16] 33.3 g.cm2.")
    transmission_inertia: float = _param(
        1.5e-6, "kg.m2", 0.0, 1e-3,
        "Belt pulleys and screw referred to the motor shaft: an estimate from a 20 mm and a 30 mm "
        "aluminium pulley and a 10 mm x 120 mm steel screw, the screw side divided by N^2.",
    )
    coulomb_friction: float = _param(
        5.0e-3, "N.m", 0.0, 1.0,
        "Motor-side Coulomb friction: the no-load current [3] 482 mA times Kt is 9.9 mN.m at 16 700 rpm; "
        "half of it is taken as Coulomb (bearings, belt, nut preload), an assumption.",
    )
    viscous_friction: float = _param(
        2.8e-6, "N.m.s/rad", 0.0, 1e-3,
        "Motor-side viscous friction: the other half of the no-load friction over the no-load speed "
        "(4.95 mN.m / 1749 rad/s).",
    )
    friction_smoothing_speed: float = _param(
        5.0, "rad/s", 1e-3, 1e3,
        "Motor speed over which the Coulomb friction turns (tanh(omega_m / this)); 5 rad/s is 0.04 rad/s "
        "at the knee, small next to gait speeds, yet it keeps the friction a smooth function.",
    )
    # Transmission.
    belt_ratio: float = _param(
        1.5, "1", 0.1, 20.0,
        "Belt reduction from the motor to the screw. Chosen with the lead so that 30 A gives >= 60 N.m "
        "with 25 % margin at the smallest moment arm, and 7 rad/s at the largest keeps the back-EMF "
        "below the available voltage.",
    )
    screw_lead: float = _param(
        0.002, "m", 1e-4, 0.05,
        "Ball-screw lead, 2 mm (the 10 x 2 mm class of miniature ground screws used in powered knees).",
    )
    screw_efficiency: float = _param(
        0.9, "1", 0.1, 1.0, "Ball-screw (and belt) efficiency; ground ball screws are rated 0.9-0.95."
    )
    # Slider-crank.
    crank_length: float = _param(
        0.05, "m", 0.01, 0.1,
        "Distance from the knee axis to the crank tip where the nut acts; it is the largest moment arm.",
    )
    pivot_distance: float = _param(
        0.15, "m", 0.05, 0.5,
        "Distance from the knee axis to the screw's pivot (must exceed crank_length so that s > 0).",
    )
    crank_offset: float = _param(
        math.radians(24.0), "rad", 0.01, 1.2,
        "Angle between the pivot and the crank at full extension; 24 deg makes the moment arms at 0 "
        "and 110 deg equal (2.87 cm), the best ratio of smallest to largest over the range. The upper "
        "bound keeps crank_offset + 110 deg short of the dead point (pi), so r > 0 over the working range.",
    )
    # Electrical supply and limits.
    supply_voltage: float = _param(
        48.0, "V", 1.0, 100.0,
        "Battery bus, 48 V (13S Li-ion); within the 10-70 V of the ESCON 70/10 driver. The 36 V winding "
        "at 48 V leaves the headroom the swing speeds need (no-load 22 000 rpm < 25 000 rpm allowed).",
    )
    max_duty: float = _param(
        0.95, "1", 0.1, 1.0, "Largest output voltage as a fraction of the supply (ESCON 70/10: 0.95)."
    )
    driver_current_limit: float = _param(
        30.0, "A", 0.1, 200.0,
        "Driver peak current (ESCON 70/10: 30 A for < 20 s; 10 A continuous).",
    )
    screw_force_limit: float = _param(
        3000.0, "N", 1.0, 50000.0,
        "Largest commanded nut force: below the dynamic load rating of a 10 x 2 mm ball screw (of order "
        "3-5 kN in makers' catalogues; not checked against one here). It limits the command, not the "
        "force itself: impacts carried through the rotor's inertia can exceed it, as on hardware.",
    )
    accel_filter_time_constant: float = _param(
        0.002, "s", 1e-4, 1.0,
        "Time constant of each of the two low-pass stages of the filtered derivative that estimates the "
        "knee acceleration (see the module doc).",
    )

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            lo, hi = f.metadata["min"], f.metadata["max"]
            if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
                raise ValueError(f"ActuatorParams.{f.name} = {value!r}: must be a finite number")
            if not lo <= value <= hi:
                raise ValueError(
                    f"ActuatorParams.{f.name} = {value!r} {f.metadata['unit']}: allowed range is [{lo}, {hi}]"
                )
        if self.pivot_distance <= self.crank_length:
            raise ValueError(
                f"ActuatorParams.pivot_distance = {self.pivot_distance!r} m must exceed crank_length = "
                f"{self.crank_length!r} m, otherwise the screw length reaches zero"
            )

    def as_vector(self) -> np.ndarray:
        """The parameters in field order (the first entries of the FMU parameter vector)."""
        return np.array([getattr(self, f.name) for f in fields(self)], dtype=float)


PARAM_NAMES: tuple[str, ...] = tuple(f.name for f in fields(ActuatorParams))

Sym = NamedTuple("Sym", [(name, Any) for name in PARAM_NAMES])  # type: ignore[misc]
Sym.__doc__ = "ActuatorParams' fields as CasADi expressions (or floats): what the equations read."


def symbolic_params() -> tuple[ca.SX, Sym]:
    """A symbol vector for all parameters, in :data:`PARAM_NAMES` order, and the same as a record."""
    p = ca.SX.sym("p", len(PARAM_NAMES))
    return p, Sym(*[p[k] for k in range(len(PARAM_NAMES))])


def numeric_params(params: ActuatorParams) -> Sym:
    """The parameters as a :class:`Sym` record of floats, for evaluating the equations numerically."""
    return Sym(*[float(getattr(params, n)) for n in PARAM_NAMES])


@dataclass(frozen=True)
class CurrentGains:
    """Gains of the PI current controller: ``kp`` [V/A], ``ki`` [V/(A.s)]."""

    kp: float
    ki: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.kp) and self.kp > 0):
            raise ValueError(f"CurrentGains.kp = {self.kp!r} V/A: must be a positive finite number")
        if not (math.isfinite(self.ki) and self.ki >= 0):
            raise ValueError(f"CurrentGains.ki = {self.ki!r} V/(A.s): must be a finite number >= 0")


DEFAULT_CROSSOVER_HZ = 1200.0
"""Design crossover of the continuous loop [Hz]; the sampled loop then has a 1.44 kHz bandwidth."""


def design_current_gains(params: ActuatorParams, crossover_hz: float = DEFAULT_CROSSOVER_HZ) -> CurrentGains:
    """PI gains whose zero cancels the electrical pole R/L, for a loop crossover of ``crossover_hz`` [Hz].

    The continuous open loop is then ``Kp / (L s)``: crossover ``Kp / L``, phase margin 90 deg; sampling
    adds the hold's delay (see :func:`current_loop_margins` for the sampled figures).
    """
    if not (math.isfinite(crossover_hz) and crossover_hz > 0):
        raise ValueError(f"crossover_hz = {crossover_hz!r}: must be a positive frequency in Hz")
    kp = 2.0 * math.pi * crossover_hz * params.winding_inductance
    return CurrentGains(kp=kp, ki=kp * params.winding_resistance / params.winding_inductance)


# --- Geometry and drive train: CasADi expressions of theta [rad] and a Sym record ---------------------


def slider_position(theta: Any, p: Sym) -> ca.SX:
    """Pivot-to-nut length s(theta) [m] of the slider-crank, by the law of cosines."""
    phi = p.crank_offset + theta
    s2 = p.pivot_distance**2 + p.crank_length**2 - 2.0 * p.pivot_distance * p.crank_length * ca.cos(phi)
    # The floor only guards a degenerate parameter set (d == c at phi == 0); valid sets never reach it.
    return ca.sqrt(ca.fmax(s2, 1e-12))


def _d_dtheta(expr_of: Any, theta: Any, p: Sym) -> ca.SX:
    """d/dtheta of ``expr_of(theta, p)`` by ``casadi.jacobian`` on a fresh symbol, evaluated at ``theta``."""
    th = ca.SX.sym("theta")
    d = ca.jacobian(expr_of(th, p), th)
    return ca.substitute(d, th, ca.SX(theta) if not isinstance(theta, ca.SX) else theta)


def moment_arm(theta: Any, p: Sym) -> ca.SX:
    """Moment arm r(theta) = ds/dtheta [m], by ``casadi.jacobian`` of :func:`slider_position`."""
    return _d_dtheta(slider_position, theta, p)


def moment_arm_closed_form(theta: Any, p: Sym) -> ca.SX:
    """Moment arm d c sin(phi) / s [m] (the same quantity as :func:`moment_arm`, by hand)."""
    phi = p.crank_offset + theta
    return p.pivot_distance * p.crank_length * ca.sin(phi) / slider_position(theta, p)


def moment_arm_slope(theta: Any, p: Sym) -> ca.SX:
    """dr/dtheta [m/rad], by ``casadi.jacobian`` of :func:`moment_arm`."""
    return _d_dtheta(moment_arm, theta, p)


def screw_gain(p: Sym) -> Any:
    """Motor rad per metre of nut travel, N 2 pi / lead [rad/m]."""
    return p.belt_ratio * 2.0 * math.pi / p.screw_lead


def transmission_ratio(theta: Any, p: Sym) -> ca.SX:
    """Knee-to-motor speed ratio n(theta) = N (2 pi / lead) r(theta) [motor rad per knee rad]."""
    return screw_gain(p) * moment_arm(theta, p)


def motor_speed(theta: Any, knee_velocity: Any, p: Sym) -> ca.SX:
    """Motor speed omega_m [rad/s] from the knee angle [rad] and velocity [rad/s]."""
    return transmission_ratio(theta, p) * knee_velocity


def motor_acceleration(theta: Any, knee_velocity: Any, knee_acceleration: Any, p: Sym) -> ca.SX:
    """Motor acceleration [rad/s^2] = N (2 pi / lead) (r alpha + r' omega^2)."""
    return screw_gain(p) * (
        moment_arm(theta, p) * knee_acceleration + moment_arm_slope(theta, p) * knee_velocity**2
    )


def motor_friction(omega_m: Any, p: Sym) -> ca.SX:
    """Motor-side friction torque [N.m]: smoothed Coulomb plus viscous, opposing ``omega_m`` [rad/s]."""
    return p.coulomb_friction * ca.tanh(omega_m / p.friction_smoothing_speed) + p.viscous_friction * omega_m


def screw_force(motor_torque_net: Any, p: Sym) -> Any:
    """Nut force [N] (positive pushing, lengthening s) from the net motor torque [N.m]."""
    return p.screw_efficiency * screw_gain(p) * motor_torque_net


def knee_torque_from_force(force: Any, theta: Any, p: Sym) -> ca.SX:
    """Knee torque [N.m], positive in flexion: tau = F r(theta) (virtual work)."""
    return force * moment_arm(theta, p)


def reflected_inertia(theta: Any, p: Sym) -> ca.SX:
    """Motor and transmission inertia seen at the knee, eta J n(theta)^2 [kg.m^2]."""
    return p.screw_efficiency * (p.rotor_inertia + p.transmission_inertia) * transmission_ratio(theta, p) ** 2


def reflected_friction(theta: Any, knee_velocity: Any, p: Sym) -> ca.SX:
    """Friction torque seen at the knee [N.m] (opposes the knee velocity), eta n T_f(n omega)."""
    n = transmission_ratio(theta, p)
    return p.screw_efficiency * n * motor_friction(n * knee_velocity, p)


def current_limit(p: Sym) -> Any:
    """Largest current reference [A]: the driver limit or the screw force limit, whichever is lower."""
    force_limited = p.screw_force_limit / (p.screw_efficiency * screw_gain(p) * p.torque_constant)
    return ca.fmin(p.driver_current_limit, force_limited)


def current_reference(torque_command: Any, theta: Any, p: Sym) -> tuple[ca.SX, ca.SX]:
    """Current reference [A] for a knee torque command [N.m], clamped, and 1 where the clamp binds."""
    r = moment_arm(theta, p)
    r_safe = ca.if_else(ca.fabs(r) < _MOMENT_ARM_FLOOR, ca.if_else(r >= 0, 1.0, -1.0) * _MOMENT_ARM_FLOOR, r)
    raw = torque_command / (p.torque_constant * p.screw_efficiency * screw_gain(p) * r_safe)
    lim = current_limit(p)
    return ca.fmax(-lim, ca.fmin(lim, raw)), ca.fabs(raw) > lim


def pi_voltage(i_ref: Any, current: Any, integrator: Any, kp: Any, p: Sym) -> tuple[ca.SX, ca.SX, ca.SX]:
    """PI output: (commanded voltage, applied voltage clamped at the rail, 1 where the rail binds) [V]."""
    v_max = p.max_duty * p.supply_voltage
    v_cmd = kp * (i_ref - current) + integrator
    return v_cmd, ca.fmax(-v_max, ca.fmin(v_max, v_cmd)), ca.fabs(v_cmd) > v_max


def electrical_step(current: Any, voltage: Any, omega_m: Any, p: Sym, h: Any) -> ca.SX:
    """Motor current after ``h`` s of ``L di/dt = v - R i - Ke omega_m`` at constant v, omega_m (exact)."""
    i_inf = (voltage - p.torque_constant * omega_m) / p.winding_resistance
    return i_inf + (current - i_inf) * ca.exp(-p.winding_resistance * h / p.winding_inductance)


# --- The FMU ---------------------------------------------------------------------------------------------

STATE_NAMES = ("motor_current", "pi_integrator", "velocity_filter_1", "velocity_filter_2", "started")
INPUT_NAMES = ("torque_command", "knee_angle", "knee_velocity")
TORQUE_COMMAND_LIMIT = 1000.0
"""The FMU's ``torque_command`` input range is ±this [N·m]: far beyond what the motor can give (it saturates near
130 N·m), so a command is refused only when a controller is broken; the FSM-IC clips its command to it."""
OUTPUT_NAMES = (
    "knee_torque", "motor_current", "motor_voltage", "motor_speed", "screw_force", "moment_arm", "saturated",
)


COMPOSED_SAMPLES = 20
"""Samples of the current loop that one composed step covers: a 1 ms communication step at 20 kHz [1]."""

RAIL_MARGIN = 1e-6
"""Relative distance below the voltage rail [1] within which a composed step is not trusted (the samples then
run one by one): far above the rounding of the check, far below any voltage that matters."""


def filter_after(z1: Any, z2: Any, started: Any, omega: Any, tf: Any, t: Any) -> tuple[ca.SX, ca.SX]:
    """The two velocity filter stages [rad/s] after ``t`` s at a constant knee velocity ``omega`` [rad/s] (exact).

    ``tf`` [s] is each stage's time constant. The filter starts at the first velocity it sees
    (``started`` < 0.5: the stages jump to ``omega``), so a non-zero initial speed is no acceleration spike.
    """
    e1 = ca.if_else(started > 0.5, z1 - omega, 0.0)
    e2 = ca.if_else(started > 0.5, z2 - omega, 0.0)
    decay = ca.exp(-t / tf)
    # Exact solution of the two equal stages over t at constant omega.
    return omega + e1 * decay, omega + (e2 + e1 * t / tf) * decay


def current_loop_sample(
    current: Any, integ: Any, i_ref: Any, omega_m: Any, kp: Any, ki: Any, p: Sym, h: Any
) -> tuple[ca.SX, ca.SX]:
    """One sample of the PI current loop: (motor current [A], integrator [V]) after ``h`` s, rail and all.

    ``i_ref`` [A] is the (clamped) current reference, ``omega_m`` [rad/s] the motor speed; both are held over
    the sample, as the voltage is.
    """
    v_cmd, v, _ = pi_voltage(i_ref, current, integ, kp, p)
    e = i_ref - current
    # Conditional integration: hold the integrator while the rail binds and the error pushes further in.
    v_max = p.max_duty * p.supply_voltage
    winding_up = ca.logic_or(ca.logic_and(v_cmd > v_max, e > 0), ca.logic_and(v_cmd < -v_max, e < 0))
    integ_next = ca.if_else(winding_up, integ, integ + ki * h * e)
    return electrical_step(current, v, omega_m, p, h), integ_next


def _affine_power(m: ca.SX, b: ca.SX, n: int) -> tuple[ca.SX, ca.SX]:
    """``(P, c)`` with ``F^n(x) = P x + c`` for the affine map ``F(x) = m x + b`` (``n >= 1``), by binary powers:
    ``F^(2j) = F^j o F^j`` costs one product of two affine maps, so ``n`` = 20 costs five of them."""
    power_m, power_b = m, b  # F^(2^j)
    acc: tuple[ca.SX, ca.SX] | None = None
    while True:
        if n & 1:
            acc = (power_m, power_b) if acc is None else (power_m @ acc[0], power_m @ acc[1] + power_b)
        n >>= 1
        if not n:
            return acc  # type: ignore[return-value]
        power_m, power_b = power_m @ power_m, power_m @ power_b + power_b


def composed_current_loop(
    current: Any, integ: Any, i_ref: Any, omega_m: Any, kp: Any, ki: Any, p: Sym, h: Any, n: int
) -> tuple[ca.SX, ca.SX, ca.SX]:
    """``n`` samples of :func:`current_loop_sample` in one map, valid while the rail does not bind.

    Returns (current [A], integrator [V], explicit [1]): ``explicit`` is 1 when the commanded voltage of
    one of the ``n`` samples comes within :data:`RAIL_MARGIN` of the rail; the composed result is then not
    the model's and the samples must run one by one. Otherwise the clamp and the anti-windup condition are
    inactive at every sample, each sample is the affine map ``x -> M x + b`` of ``x = (current,
    integrator)`` with ``M``, ``b`` fixed by the held inputs, and ``n`` samples are ``M^n x + S b`` (see
    ``docs/actuator.md``, "One communication step in one map").
    """
    R, Kt = p.winding_resistance, p.torque_constant
    a = ca.exp(-R * h / p.winding_inductance)  # the electrical decay over one sample
    g = (1.0 - a) / R  # current gained per volt over one sample [A/V]
    ki_h = ki * h
    m11 = a - g * kp
    m = ca.vertcat(ca.horzcat(m11, g), ca.horzcat(-ki_h, 1.0))
    b = ca.vertcat(g * (kp * i_ref - Kt * omega_m), ki_h * i_ref)
    x0 = ca.vertcat(current, integ)
    power_m, power_b = _affine_power(m, b, n)
    x_n = power_m @ x0 + power_b
    # The commanded voltage y_k = c x_k + d of sample k follows, by Cayley-Hamilton (M^2 = tr M M - det M I),
    # y_(k+2) = tr M y_(k+1) - det M y_k + kappa: three flops a sample instead of the state's eight.
    c = ca.horzcat(-kp, 1.0)
    d = kp * i_ref
    tr, det = m11 + 1.0, m11 + g * ki_h
    kappa = c @ (m @ b + (1.0 - tr) * b) + d * (1.0 - tr + det)
    near = (1.0 - RAIL_MARGIN) * p.max_duty * p.supply_voltage
    y_prev, y = c @ x0 + d, c @ (m @ x0 + b) + d
    # An "or" of comparisons, not a running fmax: C's fmax is a library call (NaN rules), a comparison is not.
    # A NaN compares false here, but then the composed state is NaN too and the wrapper runs the samples.
    explicit = ca.fabs(y_prev) > near
    if n > 1:
        explicit = ca.logic_or(explicit, ca.fabs(y) > near)
    for _ in range(2, n):
        y_prev, y = y, tr * y - det * y_prev + kappa
        explicit = ca.logic_or(explicit, ca.fabs(y) > near)
    return x_n[0], x_n[1], ca.if_else(explicit, 1.0, 0.0)


def _equations(compose: bool = True) -> dict[str, ca.Function]:
    """init, step, output (and, with ``compose``, multistep) as CasADi functions; see :func:`fmu_spec`."""
    x = ca.SX.sym("x", len(STATE_NAMES))
    u = ca.SX.sym("u", len(INPUT_NAMES))
    p_phys, p = symbolic_params()
    kp, ki = ca.SX.sym("kp"), ca.SX.sym("ki")
    p_fmu = ca.vertcat(p_phys, kp, ki)
    h = ca.SX.sym("h")
    current, integ, z1, z2, started = x[0], x[1], x[2], x[3], x[4]
    tau_cmd, theta, omega = u[0], u[1], u[2]

    # Functions of the inputs and parameters only: held over a communication step.
    omega_m = motor_speed(theta, omega, p)
    i_ref, i_limited = current_reference(tau_cmd, theta, p)
    tf = p.accel_filter_time_constant

    current_next, integ_next = current_loop_sample(current, integ, i_ref, omega_m, kp, ki, p, h)
    z1_next, z2_next = filter_after(z1, z2, started, omega, tf, h)
    step = ca.Function(
        "actuator_step", [x, u, p_fmu, h], [ca.vertcat(current_next, integ_next, z1_next, z2_next, 1.0)],
        ["x", "u", "p", "h"], ["x_next"],
    )
    functions = {"step": step}
    if compose:
        n = COMPOSED_SAMPLES
        current_n, integ_n, explicit = composed_current_loop(current, integ, i_ref, omega_m, kp, ki, p, h, n)
        z1_n, z2_n = filter_after(z1, z2, started, omega, tf, n * h)
        functions["multistep"] = ca.Function(
            "actuator_multistep", [x, u, p_fmu, h],
            [ca.vertcat(current_n, integ_n, z1_n, z2_n, 1.0), explicit],
            ["x", "u", "p", "h"], ["x_next", "explicit"],
        )

    _, v, v_limited = pi_voltage(i_ref, current, integ, kp, p)
    alpha_hat = (z1 - z2) / tf
    net_motor_torque = (
        p.torque_constant * current
        - motor_friction(omega_m, p)
        - (p.rotor_inertia + p.transmission_inertia) * motor_acceleration(theta, omega, alpha_hat, p)
    )
    force = screw_force(net_motor_torque, p)
    saturated = ca.if_else(ca.logic_or(i_limited, v_limited), 1.0, 0.0)
    y = ca.vertcat(
        knee_torque_from_force(force, theta, p), current, v, omega_m, force, moment_arm(theta, p), saturated
    )
    functions["output"] = ca.Function("actuator_output", [x, u, p_fmu], [y], ["x", "u", "p"], ["y"])
    functions["init"] = ca.Function("actuator_init", [p_fmu], [ca.DM.zeros(len(STATE_NAMES))], ["p"], ["x0"])
    return functions


def fmu_spec(
    params: ActuatorParams | None = None, gains: CurrentGains | None = None, *, compose_samples: bool = True
) -> ModelSpec:
    """The actuator as an FMU model (``kneecosim.fmus.spec.ModelSpec``), with ``params``/``gains`` as start values.

    Inputs ``torque_command`` [N.m], ``knee_angle`` [rad], ``knee_velocity`` [rad/s]; outputs
    ``knee_torque`` [N.m], ``motor_current`` [A], ``motor_voltage`` [V], ``motor_speed`` [rad/s],
    ``screw_force`` [N], ``moment_arm`` [m], ``saturated`` [1]; parameters every :class:`ActuatorParams`
    field and ``current_kp`` [V/A], ``current_ki`` [V/(A.s)]. States: motor current [A], PI integrator
    [V], the two velocity filter stages [rad/s], a started flag. Internal step :data:`CURRENT_LOOP_PERIOD`.

    ``compose_samples`` (default): the spec also has a ``multistep`` function, :data:`COMPOSED_SAMPLES`
    samples in one composed map wherever the voltage rail does not bind (:func:`composed_current_loop`);
    the same discrete model to rounding. ``False`` gives the FMU that runs every sample one by one (the
    baseline of ``benchmarks/actuator_cost.py`` and of the agreement tests).
    """
    params = ActuatorParams() if params is None else params
    gains = design_current_gains(params) if gains is None else gains
    inputs = (
        Variable("torque_command", "input", "N.m", "Knee torque command, positive in flexion", 0.0,
                 -TORQUE_COMMAND_LIMIT, TORQUE_COMMAND_LIMIT),
        Variable("knee_angle", "input", "rad", "Knee flexion angle (0 = straight)", 0.0, *KNEE_ANGLE_BOUNDS),
        Variable("knee_velocity", "input", "rad/s", "Knee flexion velocity", 0.0, -50.0, 50.0),
    )
    out_doc = {
        "knee_torque": ("N.m", "Torque the actuator applies to the knee, positive in flexion"),
        "motor_current": ("A", "Motor current"),
        "motor_voltage": ("V", "Voltage applied to the motor (after the supply clamp)"),
        "motor_speed": ("rad/s", "Motor shaft speed"),
        "screw_force": ("N", "Nut force on the crank, positive pushing (lengthening the screw)"),
        "moment_arm": ("m", "Moment arm ds/dtheta of the slider-crank"),
        "saturated": ("1", "1 while the current, screw force or voltage limit binds, else 0"),
    }
    outputs = tuple(Variable(n, "output", *out_doc[n]) for n in OUTPUT_NAMES)
    parameters = tuple(
        Variable(f.name, "parameter", f.metadata["unit"], f.metadata["doc"], float(getattr(params, f.name)),
                 f.metadata["min"], f.metadata["max"])
        for f in fields(ActuatorParams)
    ) + (
        Variable("current_kp", "parameter", "V/A", "Proportional gain of the PI current loop", gains.kp,
                 0.0, 100.0),
        Variable("current_ki", "parameter", "V/(A.s)", "Integral gain of the PI current loop", gains.ki,
                 0.0, 1e7),
    )
    eq = _equations(compose=compose_samples)
    return ModelSpec(
        name="actuator",
        description="Powered knee actuator: DC motor, belt, ball screw, slider-crank, PI current loop",
        inputs=inputs,
        outputs=outputs,
        parameters=parameters,
        state_names=STATE_NAMES,
        init=eq["init"],
        step=eq["step"],
        output=eq["output"],
        internal_step=CURRENT_LOOP_PERIOD,
        version="1",
        multistep=eq.get("multistep"),
        multistep_substeps=COMPOSED_SAMPLES if compose_samples else 0,
    )


def fmu_parameter_vector(params: ActuatorParams | None = None, gains: CurrentGains | None = None) -> np.ndarray:
    """The FMU parameter vector (ActuatorParams fields, then kp, ki) for calling the spec's functions."""
    params = ActuatorParams() if params is None else params
    gains = design_current_gains(params) if gains is None else gains
    return np.concatenate([params.as_vector(), [gains.kp, gains.ki]])


# --- Hand-derived figures (numpy) used by tests and notebooks -------------------------------------------


def _np_geometry(params: ActuatorParams, theta: float) -> tuple[float, float]:
    """(r, dr/dtheta) [m, m/rad] in closed form."""
    d, c = params.pivot_distance, params.crank_length
    phi = params.crank_offset + theta
    s = math.sqrt(d * d + c * c - 2.0 * d * c * math.cos(phi))
    r = d * c * math.sin(phi) / s
    # d/dtheta of d c sin(phi) / s, with ds/dtheta = r.
    dr = d * c * math.cos(phi) / s - r * r / s
    return r, dr


def torque_speed_limit(
    params: ActuatorParams, knee_angle: float, knee_velocity: float, direction: int = 1
) -> float:
    """Largest steady knee torque [N.m] the actuator delivers at ``knee_angle`` [rad], ``knee_velocity`` [rad/s].

    ``direction = +1`` gives the largest flexion torque, ``-1`` the most negative (extension) torque.
    Steady state means a settled current loop and zero knee acceleration. The current is the smallest of
    the driver limit, the screw force limit and what the voltage rail allows against the back-EMF,
    ``(V_max - Ke omega_m) / R`` (for ``direction = -1``: ``(V_max + Ke omega_m) / R``); the torque is
    ``eta n (Kt i - T_f(omega_m) - J N (2 pi / lead) r' omega^2)``.
    """
    if direction not in (1, -1):
        raise ValueError(f"direction = {direction!r}: must be +1 (flexion) or -1 (extension)")
    p = params
    r, dr = _np_geometry(p, knee_angle)
    k_screw = p.belt_ratio * 2.0 * math.pi / p.screw_lead
    n = k_screw * r
    omega_m = n * knee_velocity
    v_max = p.max_duty * p.supply_voltage
    i_force = p.screw_force_limit / (p.screw_efficiency * k_screw * p.torque_constant)
    i_volt = (v_max - direction * p.torque_constant * omega_m) / p.winding_resistance
    i_max = min(p.driver_current_limit, i_force, i_volt)
    friction = p.coulomb_friction * math.tanh(omega_m / p.friction_smoothing_speed) + p.viscous_friction * omega_m
    inertial = (p.rotor_inertia + p.transmission_inertia) * k_screw * dr * knee_velocity**2
    return p.screw_efficiency * n * (direction * p.torque_constant * i_max - friction - inertial)


def _loop_response(params: ActuatorParams, gains: CurrentGains, w: np.ndarray, ts: float | None) -> np.ndarray:
    """Open-loop frequency response C G at angular frequencies ``w`` [rad/s] (sampled if ``ts``)."""
    R, L = params.winding_resistance, params.winding_inductance
    if ts is None:
        s = 1j * w
        return (gains.kp + gains.ki / s) / (L * s + R)
    z = np.exp(1j * w * ts)
    a = math.exp(-R * ts / L)
    return (gains.kp + gains.ki * ts / (z - 1.0)) * ((1.0 - a) / R) / (z - a)


def current_loop_margins(
    params: ActuatorParams,
    gains: CurrentGains | None = None,
    sample_period: float | None = CURRENT_LOOP_PERIOD,
) -> tuple[float, float]:
    """Closed-loop -3 dB bandwidth [Hz] and phase margin [deg] of the current loop.

    The loop is the PI (``gains``, default :func:`design_current_gains`) on ``1 / (L s + R)``; with
    ``sample_period`` [s] it is the sampled loop the FMU runs (forward-Euler integrator, zero-order hold,
    exact discretisation of the RL part), with ``None`` the continuous idealisation. Computed from the
    frequency response by root finding (no python-control, which the tests use as the oracle).
    """
    from scipy.optimize import brentq  # here: scipy.optimize's import (a few tenths of a second) is not every trial's

    gains = design_current_gains(params) if gains is None else gains
    w_top = (math.pi / sample_period) * (1 - 1e-9) if sample_period else 1e3 / params.winding_inductance
    w = np.geomspace(1.0, w_top, 4000)

    def mag_l(x: float) -> float:
        return float(abs(_loop_response(params, gains, np.array([x]), sample_period)[0]))

    def mag_t(x: float) -> float:
        lw = _loop_response(params, gains, np.array([x]), sample_period)[0]
        return float(abs(lw / (1.0 + lw)))

    lg = np.abs(_loop_response(params, gains, w, sample_period))
    k = int(np.nonzero(lg < 1.0)[0][0])
    wc = brentq(lambda x: mag_l(x) - 1.0, w[k - 1], w[k], xtol=1e-10)
    lwc = _loop_response(params, gains, np.array([wc]), sample_period)[0]
    pm = 180.0 + math.degrees(float(np.angle(lwc)))

    level = 10 ** (-3.0 / 20.0)  # the -3 dB drop from the unit DC gain (integral action)
    tw = np.array([mag_t(x) for x in w])
    j = int(np.nonzero(tw < level)[0][0])
    wb = brentq(lambda x: mag_t(x) - level, w[j - 1], w[j], xtol=1e-10)
    return wb / (2.0 * math.pi), pm


def compensation_losses(actuator_parameters: dict[str, float] | None = None) -> ca.Function:
    """What a controller feeds forward of this actuator: ``losses(theta [rad], omega [rad/s]) -> (reflected inertia
    [kg·m²], reflected friction [N·m])`` for the actuator with ``actuator_parameters`` (its FMU parameters that are
    :class:`ActuatorParams` fields; the others, such as the current loop's gains, do not enter the losses)."""
    names = {f.name for f in fields(ActuatorParams)}
    p = numeric_params(ActuatorParams(**{k: v for k, v in (actuator_parameters or {}).items() if k in names}))
    th, w = ca.SX.sym("theta"), ca.SX.sym("omega")
    return ca.Function("losses", [th, w], [reflected_inertia(th, p), reflected_friction(th, w, p)])
