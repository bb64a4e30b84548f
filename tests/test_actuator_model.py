"""The actuator's equations (no FMU): geometry against point positions, the loop against python-control."""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import control as ct
import numpy as np
import pytest

from kneecosim.fmus.spec import ModelSpec
from kneecosim.models import actuator as A

P = A.ActuatorParams()
PN = A.numeric_params(P)
THETAS = np.linspace(A.KNEE_ANGLE_BOUNDS[0], A.KNEE_ANGLE_BOUNDS[1], 97)
WORKING = np.linspace(*A.WORKING_RANGE, 45)


def _points(theta: float, params: A.ActuatorParams, frame: float = 1.1) -> tuple[np.ndarray, np.ndarray]:
    """Screw pivot P (on the thigh) and crank tip C (on the shank) in a plane with the knee axis at 0.

    ``frame`` rotates the whole mechanism: a geometry check that passes only for one orientation is wrong.
    The shank, and so C, turns counter-clockwise with flexion.
    """
    pivot = params.pivot_distance * np.array([math.cos(frame), math.sin(frame)])
    a = frame + params.crank_offset + theta
    tip = params.crank_length * np.array([math.cos(a), math.sin(a)])
    return pivot, tip


def _cross(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _f(expr) -> float:
    return float(ca.DM(expr))


def test_slider_position_matches_point_distance() -> None:
    for th in THETAS:
        pivot, tip = _points(th, P)
        assert _f(A.slider_position(th, PN)) == pytest.approx(np.linalg.norm(tip - pivot), rel=1e-12)


def test_moment_arm_is_the_perpendicular_distance_and_the_derivative_of_s() -> None:
    for th in THETAS:
        pivot, tip = _points(th, P)
        # Distance from the knee axis to the screw's line through P and C.
        perpendicular = abs(_cross(pivot, tip)) / np.linalg.norm(tip - pivot)
        r_jac = _f(A.moment_arm(th, PN))
        assert r_jac == pytest.approx(perpendicular, rel=1e-10)
        assert r_jac == pytest.approx(_f(A.moment_arm_closed_form(th, PN)), rel=1e-12)
        dh = 1e-6
        s_plus = np.linalg.norm(np.subtract(*_points(th + dh, P)[::-1]))
        s_minus = np.linalg.norm(np.subtract(*_points(th - dh, P)[::-1]))
        assert r_jac == pytest.approx((s_plus - s_minus) / (2 * dh), rel=1e-7)


def test_moment_arm_slope_matches_finite_difference() -> None:
    dh = 1e-5
    for th in WORKING:
        fd = (_f(A.moment_arm_closed_form(th + dh, PN)) - _f(A.moment_arm_closed_form(th - dh, PN))) / (2 * dh)
        assert _f(A.moment_arm_slope(th, PN)) == pytest.approx(fd, rel=1e-6, abs=1e-9)


def test_knee_torque_is_the_moment_of_the_screw_force_about_the_knee() -> None:
    for th in THETAS:
        pivot, tip = _points(th, P)
        for force in (-2500.0, 800.0):
            direction = (tip - pivot) / np.linalg.norm(tip - pivot)
            # Counter-clockwise moment = flexion (the shank turns counter-clockwise as theta grows).
            moment = _cross(tip, force * direction)
            assert _f(A.knee_torque_from_force(force, th, PN)) == pytest.approx(moment, rel=1e-10)


def test_pushing_screw_flexes_the_knee_over_the_working_range() -> None:
    for th in WORKING:
        assert _f(A.knee_torque_from_force(1000.0, th, PN)) > 0


def test_motor_speed_matches_the_nut_travel_rate() -> None:
    """Motor angle = N * 2 pi * s / lead; differentiate it along theta(t) = theta0 + omega t."""
    dt = 1e-7
    for th in WORKING[::4]:
        for omega in (-7.0, 3.0):
            s_plus = np.linalg.norm(np.subtract(*_points(th + omega * dt, P)[::-1]))
            s_minus = np.linalg.norm(np.subtract(*_points(th - omega * dt, P)[::-1]))
            motor_angle_rate = P.belt_ratio * 2 * math.pi * (s_plus - s_minus) / (2 * dt) / P.screw_lead
            assert _f(A.motor_speed(th, omega, PN)) == pytest.approx(motor_angle_rate, rel=1e-6)


def test_moment_arm_range_and_transmission() -> None:
    r = np.array([_f(A.moment_arm(th, PN)) for th in np.linspace(*A.WORKING_RANGE, 1101)])
    # The geometry bound (module doc): min/max over a 110 deg sweep cannot exceed sin(35 deg).
    assert r.max() == pytest.approx(P.crank_length, rel=1e-4)
    assert r.min() / r.max() == pytest.approx(math.sin(math.radians(35.0)), rel=1e-3)
    assert 0.028 < r.min() and r.max() <= 0.05 + 1e-9


def _discrete_loop(params: A.ActuatorParams, gains: A.CurrentGains, h: float) -> ct.TransferFunction:
    plant = ct.c2d(ct.tf([1.0], [params.winding_inductance, params.winding_resistance]), h, "zoh")
    pi = gains.kp + ct.tf([gains.ki * h], [1.0, -1.0], h)
    return pi * plant


def test_continuous_loop_margins_match_python_control() -> None:
    g = A.design_current_gains(P)
    loop = ct.tf([g.kp, g.ki], [1.0, 0.0]) * ct.tf([1.0], [P.winding_inductance, P.winding_resistance])
    _, pm, _, _ = ct.margin(loop)
    bw = ct.bandwidth(ct.feedback(loop)) / (2 * math.pi)
    got_bw, got_pm = A.current_loop_margins(P, sample_period=None)
    assert got_pm == pytest.approx(pm, abs=1e-6)
    assert got_bw == pytest.approx(bw, rel=1e-4)


def test_sampled_loop_margins_match_python_control_and_meet_the_design() -> None:
    g = A.design_current_gains(P)
    h = A.CURRENT_LOOP_PERIOD
    loop = _discrete_loop(P, g, h)
    _, pm, _, _ = ct.margin(loop)
    closed = ct.feedback(loop)
    # ct.bandwidth evaluates discrete systems at z = j w, so bracket the -3 dB point on the frequency
    # response python-control computes (at z = exp(j w h)) and refine it by bisection there.
    level = 10 ** (-3 / 20) * abs(complex(closed.dcgain()))
    w = np.linspace(10.0, math.pi / h * 0.999, 20001)
    mag = np.abs(ct.frequency_response(closed, w).complex).ravel()
    k = int(np.nonzero(mag < level)[0][0])
    lo, hi = w[k - 1], w[k]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        m = abs(ct.frequency_response(closed, [mid]).complex.ravel()[0])
        lo, hi = (mid, hi) if m >= level else (lo, mid)
    bw = lo / (2 * math.pi)
    got_bw, got_pm = A.current_loop_margins(P)
    assert got_pm == pytest.approx(pm, abs=1e-6)
    assert got_bw == pytest.approx(bw, rel=1e-6)
    assert 1000.0 <= got_bw <= 2000.0
    assert got_pm >= 60.0
    assert np.all(np.abs(ct.poles(closed)) < 1.0)


def test_margins_follow_the_gains() -> None:
    """Doubling the gains must raise the bandwidth and lower the sampled loop's phase margin."""
    g = A.design_current_gains(P)
    bw1, pm1 = A.current_loop_margins(P, g)
    bw2, pm2 = A.current_loop_margins(P, A.CurrentGains(2 * g.kp, 2 * g.ki))
    _, pm_ref, _, _ = ct.margin(_discrete_loop(P, A.CurrentGains(2 * g.kp, 2 * g.ki), A.CURRENT_LOOP_PERIOD))
    assert bw2 > 1.5 * bw1 and pm2 < pm1
    assert pm2 == pytest.approx(pm_ref, abs=1e-6)


def test_low_speed_torque_capability_is_at_least_60_Nm_both_ways() -> None:
    for th in WORKING:
        for omega in (0.0, 0.5, -0.5):
            assert A.torque_speed_limit(P, th, omega) >= 60.0
            assert A.torque_speed_limit(P, th, omega, direction=-1) <= -60.0


def test_torque_left_at_swing_speed() -> None:
    """At 7 rad/s (swing) either way the drive still delivers well over the 10-30 N.m swing needs."""
    for th in WORKING:
        for omega in (7.0, -7.0):
            assert A.torque_speed_limit(P, th, omega) > 50.0
            assert A.torque_speed_limit(P, th, omega, direction=-1) < -50.0


def test_torque_speed_limit_closed_form_at_rest() -> None:
    """At rest no friction or inertia acts: the limit is eta * n * Kt * I_driver (the driver binds)."""
    for th in WORKING[::5]:
        r = _f(A.moment_arm_closed_form(th, PN))
        n = P.belt_ratio * 2 * math.pi / P.screw_lead * r
        expect = P.screw_efficiency * n * P.torque_constant * P.driver_current_limit
        assert A.torque_speed_limit(P, th, 0.0) == pytest.approx(expect, rel=1e-12)
    weak_screw = dataclasses.replace(P, screw_force_limit=1500.0)
    th = 0.8
    assert A.torque_speed_limit(weak_screw, th, 0.0) == pytest.approx(1500.0 * _f(A.moment_arm(th, PN)))


def _steady_output(u: np.ndarray, params: A.ActuatorParams, t_end: float = 0.03) -> np.ndarray:
    spec = A.fmu_spec(params)
    p = A.fmu_parameter_vector(params)
    x = np.array(spec.init(p)).ravel()
    for _ in range(round(t_end / A.CURRENT_LOOP_PERIOD)):
        x = np.array(spec.step(x, u, p, A.CURRENT_LOOP_PERIOD)).ravel()
    return np.array(spec.output(x, u, p)).ravel()


def test_voltage_saturation_in_the_dynamics_matches_the_torque_speed_limit() -> None:
    """The spec's own step function, run to steady state at a speed where back-EMF eats the headroom."""
    th, omega = math.radians(47.0), 9.0
    y = _steady_output(np.array([120.0, th, omega]), P)
    limit = A.torque_speed_limit(P, th, omega)
    assert limit < 60.0  # the case must be one the voltage limits
    assert y[0] == pytest.approx(limit, rel=1e-6)
    assert y[2] == pytest.approx(P.max_duty * P.supply_voltage, rel=1e-12)
    assert y[6] == 1.0


def test_unsaturated_command_is_delivered_less_friction() -> None:
    th, omega = 0.5, 2.0
    y = _steady_output(np.array([30.0, th, omega]), P)
    r = _f(A.moment_arm_closed_form(th, PN))
    n = P.belt_ratio * 2 * math.pi / P.screw_lead * r
    wm = n * omega
    friction = P.coulomb_friction * math.tanh(wm / P.friction_smoothing_speed) + P.viscous_friction * wm
    dr = _f(A.moment_arm_slope(th, PN))
    inertial = (P.rotor_inertia + P.transmission_inertia) * n / r * dr * omega**2
    expect = 30.0 - P.screw_efficiency * n * (friction + inertial)
    assert y[6] == 0.0
    assert y[0] == pytest.approx(expect, rel=1e-6)


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("winding_resistance", -0.2),
        ("winding_inductance", 0.0),
        ("screw_efficiency", 1.5),
        ("supply_voltage", float("nan")),
        ("crank_offset", 1.3),
    ],
)
def test_bad_parameter_is_refused_naming_field_and_value(name: str, value: float) -> None:
    with pytest.raises(ValueError, match=name) as err:
        dataclasses.replace(P, **{name: value})
    assert repr(value) in str(err.value)


def test_geometry_cross_checks() -> None:
    with pytest.raises(ValueError, match="pivot_distance"):
        dataclasses.replace(P, pivot_distance=0.06, crank_length=0.08)
    # The bounds of crank_offset keep the crank off its dead point over the whole working range.
    hi = dataclasses.fields(A.ActuatorParams)[A.PARAM_NAMES.index("crank_offset")].metadata["max"]
    assert hi + A.WORKING_RANGE[1] < math.pi
    with pytest.raises(ValueError, match="kp"):
        A.CurrentGains(kp=0.0, ki=1.0)


def test_spec_follows_the_contract() -> None:
    spec = A.fmu_spec()
    assert spec.name == "actuator"
    assert [v.name for v in spec.inputs] == ["torque_command", "knee_angle", "knee_velocity"]
    assert [(v.name, v.unit) for v in spec.outputs] == [
        ("knee_torque", "N.m"), ("motor_current", "A"), ("motor_voltage", "V"), ("motor_speed", "rad/s"),
        ("screw_force", "N"), ("moment_arm", "m"), ("saturated", "1"),
    ]
    names = [v.name for v in spec.parameters]
    assert names == [f.name for f in dataclasses.fields(A.ActuatorParams)] + ["current_kp", "current_ki"]
    assert all(v.min is not None and v.max is not None and v.description for v in spec.parameters)
    # Every start value in bounds and equal to the defaults the equations were checked with.
    assert np.allclose([v.start for v in spec.parameters], A.fmu_parameter_vector())


def test_reflected_inertia_and_friction_at_the_knee() -> None:
    """eta J n^2 and eta n T_f(n omega), with n from the point geometry's nut travel per knee radian."""
    dh = 1e-6
    for th in WORKING[::6]:
        s_plus = np.linalg.norm(np.subtract(*_points(th + dh, P)[::-1]))
        s_minus = np.linalg.norm(np.subtract(*_points(th - dh, P)[::-1]))
        n = P.belt_ratio * 2 * math.pi / P.screw_lead * (s_plus - s_minus) / (2 * dh)
        j = P.screw_efficiency * (P.rotor_inertia + P.transmission_inertia) * n**2
        assert _f(A.reflected_inertia(th, PN)) == pytest.approx(j, rel=1e-7)
        for omega in (-6.0, 0.01, 4.0):
            wm = n * omega
            tf = P.coulomb_friction * math.tanh(wm / P.friction_smoothing_speed) + P.viscous_friction * wm
            assert _f(A.reflected_friction(th, omega, PN)) == pytest.approx(P.screw_efficiency * n * tf, rel=1e-6)


# --- The composed step: 20 samples in one map where the rail does not bind --------------------------------

V_MAX = P.max_duty * P.supply_voltage
N = A.COMPOSED_SAMPLES
H = A.CURRENT_LOOP_PERIOD


def _samples(spec: ModelSpec, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The oracle: the spec's own ``step`` run sample by sample. Returns the states after each of the
    ``N`` samples (5, N) and the applied voltage [V] at each sample's start (N,), from ``output``."""
    xs = np.array(spec.step.mapaccum(N)(x, np.tile(u, (N, 1)).T, np.tile(p, (N, 1)).T, np.full((1, N), H)))
    starts = np.column_stack([x, xs[:, :-1]])
    v = np.array(spec.output.map(N)(starts, np.tile(u, (N, 1)).T, np.tile(p, (N, 1)).T))[2]
    return xs, v


def _agreement(spec: ModelSpec, p: np.ndarray, tape: np.ndarray) -> tuple[float, int, int]:
    """Along the sample-by-sample trajectory of ``tape`` (one row of inputs per 1 ms step), the largest
    relative difference of a composed step's state from the samples' where it vouches for itself, and how
    many steps it did and did not. Asserts that it vouches exactly where no sample's voltage is at the rail."""
    x = np.array(spec.init(p)).ravel()
    worst, composed, explicit = 0.0, 0, 0
    for u in tape:
        xs, v = _samples(spec, x, u, p)
        x_n, flag = (np.array(r).ravel() for r in spec.multistep(x, u, p, H))
        if flag[0] == 0.0:
            # Sound: no sample of the step touched the rail, so the clamp and the anti-windup never acted.
            assert np.all(np.abs(v) < V_MAX), (u, v)
            worst = max(worst, float(np.max(np.abs(x_n - xs[:, -1]) / (1.0 + np.abs(xs[:, -1])))))
            composed += 1
        else:
            # Not needlessly explicit: a sample came within the margin of the rail.
            assert np.max(np.abs(v)) >= V_MAX * (1 - 2 * A.RAIL_MARGIN), (u, v)
            explicit += 1
        x = xs[:, -1]
    return worst, composed, explicit


def test_composed_step_equals_the_samples_to_rounding_and_vouches_only_off_the_rail() -> None:
    from kneecosim.actuator_run import input_tapes

    spec, p = A.fmu_spec(P), A.fmu_parameter_vector(P)
    tapes = input_tapes(cycles=2)
    for name, tape in tapes.items():
        worst, composed, explicit = _agreement(spec, p, tape[::2])  # every other ms: 1100 steps a tape
        assert worst < 1e-12, name
        assert composed > 0, name
        if name != "normative gait":  # the normative gait never reaches the rail; the others do, often
            assert explicit > 50, name


def test_composed_step_takes_the_current_and_force_limits_in_its_stride() -> None:
    """The current reference is clamped on the held inputs alone: a step on the current limit (or on the
    screw force limit, with a weaker screw) is still one affine map, composed, not explicit."""
    for params in (P, dataclasses.replace(P, screw_force_limit=1500.0)):
        spec, p = A.fmu_spec(params), A.fmu_parameter_vector(params)
        u = np.array([200.0, 0.8, 0.5])  # far beyond either limit, at a knee speed that leaves headroom
        assert np.array(spec.output(np.zeros(5), u, p)).ravel()[6] == 1.0  # the limit binds
        worst, composed, explicit = _agreement(spec, p, np.tile(u, (40, 1)))
        assert worst < 1e-12 and explicit == 0 and composed == 40


def test_composed_step_holds_for_other_gains_and_without_integral_action() -> None:
    """The map is composed from the affine sample in general (no fixed point assumed): ki = 0, where the
    loop has no equilibrium, and gains near the sampled loop's stability limit compose as well."""
    from kneecosim.actuator_run import input_tapes

    tape = input_tapes(cycles=1)["random"][:300]
    nominal = A.design_current_gains(P)
    for gains in (A.CurrentGains(kp=nominal.kp, ki=0.0), A.CurrentGains(kp=4 * nominal.kp, ki=4 * nominal.ki)):
        spec, p = A.fmu_spec(P, gains), A.fmu_parameter_vector(P, gains)
        worst, composed, _ = _agreement(spec, p, tape)
        assert worst < 1e-11 and composed > 0, gains


def test_spec_without_composition_is_the_sample_by_sample_model() -> None:
    plain, composed = A.fmu_spec(compose_samples=False), A.fmu_spec()
    assert plain.multistep is None and plain.multistep_substeps == 0
    assert composed.multistep_substeps == N == round(1e-3 / H)
    x, u, p = ca.SX.sym("x", 5), ca.SX.sym("u", 3), ca.SX.sym("p", len(A.fmu_parameter_vector()))
    h = ca.SX.sym("h")
    # The same step expression either way: the composition adds a function, it changes none.
    assert str(plain.step(x, u, p, h)) == str(composed.step(x, u, p, h))
    assert str(plain.output(x, u, p)) == str(composed.output(x, u, p))
