"""Write ``models/walker.osim`` (the 5-segment planar biped of kneecosim) and ``models/walker_feet.osim``
(the 7-segment one, with feet, ankles and a free trunk pitch), as plain XML.

The walker is generated (not hand-edited) so that its numbers trace back to the anthropometric
table and to the reasoning behind the contact and limit parameters. Plain string writing, not the
``opensim`` package, so the script runs in the same process as casadi. ``python -m
kneecosim.models.build_walker_osim`` rewrites the committed file; ``--check`` only verifies that the committed
file equals what this script produces (exit status 1 otherwise).

Anthropometry: Winter, *Biomechanics and Motor Control of Human Movement*, 4th ed. (2009), Table 4.1
(segment mass fractions, centre-of-mass locations and radii of gyration, from Dempster's cadaver data)
and Fig. 4.1 (segment lengths as fractions of body height, after Drillis & Contini). See
``models/README.md`` for the table of values.

Frames: x forward, y up, z to the subject's right (OpenSim's convention); the walker is planar
(all joint axes along z). Hip flexion is +z rotation of the femur in the pelvis. Both knee joint frames are
rotated π about x, which flips their z-axis, so the knee coordinate is flexion-positive (flexion
moves the foot backward) while a straight knee is 0.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

from kneecosim.files import write_text_atomic

OSIM_PATH = Path(__file__).resolve().with_name("walker.osim")
FEET_OSIM_PATH = Path(__file__).resolve().with_name("walker_feet.osim")
"""The 7-segment walker (feet, ankles, free trunk pitch, the right shank and foot a prosthesis)."""


@dataclass(frozen=True)
class Subject:
    """The modelled subject: total body mass [kg] and standing height [m]."""

    mass: float = 73.0
    height: float = 1.75


@dataclass(frozen=True)
class WinterSegment:
    """One row of Winter (2009) Table 4.1: fractions of body mass and of segment length."""

    mass_fraction: float
    com_from_proximal: float
    gyration_about_com: float


# Winter (2009) Table 4.1. HAT (head, arms, trunk) spans greater trochanter to glenohumeral joint,
# its centre of mass 0.626 of that length above the trochanter. "Foot and leg" spans femoral condyles
# to medial malleolus, with the foot's mass lumped in (the walker has no ankle).
HAT = WinterSegment(0.678, 0.626, 0.496)
THIGH = WinterSegment(0.100, 0.433, 0.323)
FOOT_AND_LEG = WinterSegment(0.061, 0.606, 0.416)
# The 7-segment walker's shank and foot (Winter's "leg": femoral condyles to medial malleolus; "foot":
# lateral malleolus to head of metatarsal II, its centre of mass at mid-length).
LEG = WinterSegment(0.0465, 0.433, 0.302)
FOOT = WinterSegment(0.0145, 0.50, 0.475)

# Winter (2009) Fig. 4.1: landmark heights as fractions of body height.
HIP_HEIGHT = 0.530  # greater trochanter
KNEE_HEIGHT = 0.285  # femoral condyles
ANKLE_HEIGHT = 0.039  # lateral malleolus
SHOULDER_HEIGHT = 0.818  # glenohumeral joint
FOOT_LENGTH = 0.152  # heel to toe tip

HIP_LATERAL = 0.09
"""Lateral (z) offset of each hip from the pelvis origin [m]. Planar dynamics ignores it; it only keeps
the legs apart in OpenSim's visualizer."""


@dataclass(frozen=True)
class FootSphere:
    """A contact sphere on a tibia: centre (x, y) in the tibia frame [m] and radius [m].

    The tibia frame has its origin at the knee, y along the shank towards the knee. ``name`` is
    suffixed with the side (``foot`` becomes ``foot_r`` / ``foot_l``).
    """

    name: str
    x: float
    y: float
    radius: float


@dataclass(frozen=True)
class Prosthesis:
    """The right shank and foot of the 7-segment walker: a powered knee with its pylon, and a passive
    energy-storing foot (the numbers and their sources: ``models/README.md``).

    The knee unit and pylon form one body (``tibia_r``): mass [kg], mass centre below the knee axis [m]
    and radius of gyration about that centre [m]. The foot (``calcn_r``, shell and shoe) has the intact
    foot's shape, so its mass centre and radius of gyration are the intact foot's; only its mass differs.
    """

    knee_pylon_mass: float = 2.8
    knee_pylon_com: float = 0.080
    knee_pylon_gyration: float = 0.087
    foot_mass: float = 0.8


def _thigh_taper() -> float:
    """Distal over proximal radius of a uniform-density frustum whose mass centre is Winter's thigh's
    (0.433 of its length from the hip): the root of (1 + 2k + 3k²)/(1 + k + k²) = 4·0.433."""
    c = 4.0 * THIGH.com_from_proximal
    a, b, d = 3.0 - c, 2.0 - c, 1.0 - c
    return (-b + math.sqrt(b * b - 4.0 * a * d)) / (2.0 * a)


THIGH_TAPER = _thigh_taper()
"""0.661: the thigh as a frustum (a cone cut short), the shape that puts its mass centre where Winter's is."""


def _frustum_moments(fraction: float) -> tuple[float, float, float]:
    """The proximal ``fraction`` of the unit-length thigh frustum (radius 1 at the hip, ``THIGH_TAPER`` at
    the knee, uniform density): its volume (in units of the hip's π r²·L), mass centre from the hip and
    axial radius of gyration about it (both in thigh lengths). Closed forms of ∫ r(x)² xⁿ dx, r = 1 − a x."""
    a, x = 1.0 - THIGH_TAPER, fraction
    i0 = x - a * x**2 + a * a * x**3 / 3.0
    i1 = x**2 / 2.0 - 2.0 * a * x**3 / 3.0 + a * a * x**4 / 4.0
    i2 = x**3 / 3.0 - a * x**4 / 2.0 + a * a * x**5 / 5.0
    com = i1 / i0
    return i0, com, math.sqrt(i2 / i0 - com * com)


@dataclass(frozen=True)
class ResidualThigh:
    """The prosthesis-side (right) thigh of a transfemoral amputee: the residual limb in its socket, the
    knee axis at the intact knee's height (a fitted prosthesis matches the knee centres).

    The residual limb is the proximal ``length_fraction`` of the intact thigh, modelled as a frustum of
    uniform density (:data:`THIGH_TAPER`): its share of the thigh's mass, its mass centre and its axial
    radius of gyration follow from that length; the radius of gyration is scaled by Winter's over the
    whole frustum's (0.323 against 0.282 of the length: the frustum's own breadth), so a fraction of 1 is
    Winter's thigh. ``tissue_scale`` [1]: residual tissue mass over an intact thigh's of the same length
    (muscle atrophy: below 1). The socket (shell, liner, distal adapter) [kg] is a uniform rod over the
    residual limb whose mass centre is ``socket_com`` of the residual length below the hip."""

    length_fraction: float = 0.55
    tissue_scale: float = 1.0
    socket_mass: float = 1.0
    socket_com: float = 0.8


def residual_thigh_segment(subject: Subject, residual: ResidualThigh) -> Segment:
    """The right femur body of an amputee ``subject`` [kg, m, kg·m²]: residual limb plus socket (see
    :class:`ResidualThigh`); its length is still hip to knee axis. A :class:`ValueError` names a field out
    of its physical range."""
    r = residual
    for name, value, lo, hi in (("length_fraction", r.length_fraction, 0.1, 1.0),
                                ("tissue_scale", r.tissue_scale, 0.1, 1.5),
                                ("socket_mass", r.socket_mass, 0.0, 5.0), ("socket_com", r.socket_com, 0.0, 1.0)):
        if not (lo <= value <= hi):
            raise ValueError(f"residual thigh {name} = {value!r} must be in [{lo}, {hi}]")
    length = (HIP_HEIGHT - KNEE_HEIGHT) * subject.height
    full_volume, _, full_gyr = _frustum_moments(1.0)
    volume, com, gyr = _frustum_moments(r.length_fraction)
    tissue = r.tissue_scale * THIGH.mass_fraction * subject.mass * volume / full_volume
    k_tissue = gyr * THIGH.gyration_about_com / full_gyr * length
    x_tissue = com * length
    stump = r.length_fraction * length
    x_socket = r.socket_com * stump
    mass = tissue + r.socket_mass
    x = (tissue * x_tissue + r.socket_mass * x_socket) / mass
    izz = (tissue * (k_tissue**2 + (x_tissue - x) ** 2)
           + r.socket_mass * (stump**2 / 12.0 + (x_socket - x) ** 2))
    return Segment(round(mass, 4), round(-x, 5), round(izz, 6), round(length, 5))


@dataclass(frozen=True)
class Feet:
    """The 7-segment walker's feet: an ankle PinJoint and a foot with a heel and a ball sphere per leg.

    Foot geometry as fractions of the foot length L = 0.152 H (Winter Fig. 4.1): the posterior heel
    ``heel_back``·L behind the ankle, the metatarsal heads ``ball_ahead``·L ahead of it; the ankle
    0.039 H above the floor. The foot segment of Winter's table runs from the ankle to the metatarsal
    heads (at floor level), so its mass centre is half-way along that line and its radius of gyration
    0.475 of that length. Each sphere's bottom is at the floor with the foot flat. ``prosthesis``: the
    right shank and foot (None: both legs intact); ``residual``: the right thigh a transfemoral residual
    limb in its socket (None: an intact thigh, as in the committed walker).
    """

    heel_back: float = 0.25
    ball_ahead: float = 0.55
    heel_radius: float = 0.02
    ball_radius: float = 0.025
    prosthesis: Prosthesis | None = field(default_factory=Prosthesis)
    residual: ResidualThigh | None = None


@dataclass(frozen=True)
class ContactParameters:
    """SmoothSphereHalfSpaceForce parameters, one set shared by every foot sphere.

    Hertz contact, F = (√2/3)·E·√R·δ^1.5: a rigid body suddenly set on such a spring peaks at 2.5 body
    weights however soft it is, so the Hunt-Crossley dissipation does the work of keeping a walking
    heel strike below 2.5 BW. Stiffness 5e6 N/m² with dissipation 2 s/m (the dissipation used by
    Falisse et al. 2019): a 73 kg body landing vertically on one straight leg at 0.3 m/s
    (the downward speed of the centre of mass at heel strike in walking) peaks at 2.16 BW, at 0.4 m/s at
    2.46 BW (``tests/test_walker_model.py`` checks both); a stiffer 1e7 reaches 2.75 BW at 0.4 m/s. The
    sphere sinks 11 mm under one body weight. Friction μs 0.9 / μd 0.8: a rubber sole on a dry
    floor. The 0.1 m/s transition velocity lets a loaded foot creep about 2 cm/s at a tangential load of
    20 % of the normal load; a smaller value makes the friction law stiffer and the integration step
    smaller (see models/README.md). ``constant_contact_force``, ``hertz_smoothing`` and
    ``hunt_crossley_smoothing`` keep OpenSim's defaults.
    """

    stiffness: float = 5.0e6
    dissipation: float = 2.0
    static_friction: float = 0.9
    dynamic_friction: float = 0.8
    viscous_friction: float = 0.0
    transition_velocity: float = 0.1
    constant_contact_force: float = 1e-5
    hertz_smoothing: float = 300.0
    hunt_crossley_smoothing: float = 50.0


@dataclass(frozen=True)
class Limit:
    """A CoordinateLimitForce in OpenSim's XML units for a rotational coordinate (deg, N·m/deg, N·m·s/deg)."""

    lower: float
    upper: float
    lower_stiffness: float
    upper_stiffness: float
    damping: float
    transition: float


# The knee's hyperextension stop is twice as stiff as its flexion stop: in stance the extension moment
# of the ground reaction rests on it, and 20 N·m/deg holds 40 N·m at 2 deg of hyperextension.
KNEE_LIMIT = Limit(
    lower=0.0, upper=120.0, lower_stiffness=20.0, upper_stiffness=10.0, damping=0.2, transition=2.0
)
HIP_LIMIT = Limit(
    lower=-30.0, upper=120.0, lower_stiffness=10.0, upper_stiffness=10.0, damping=0.2, transition=2.0
)
# Ankle (dorsiflexion positive): walking uses about −20° (push-off) to +12° (late stance); the passive
# range is about −50° to +20° with the knee straight. The stops sit just outside walking's range so that
# they only catch what the controller lets go (a dropped foot, a hard landing), as the passive
# structures do.
ANKLE_LIMIT = Limit(
    lower=-30.0, upper=25.0, lower_stiffness=10.0, upper_stiffness=10.0, damping=0.2, transition=2.0
)


@dataclass(frozen=True)
class WalkerConfig:
    """Everything the generated file depends on."""

    subject: Subject = field(default_factory=Subject)
    foot_spheres: tuple[FootSphere, ...] | None = None
    """None: one sphere of radius 6 cm per foot, placed so the standing hip height is Winter's 0.530 H."""
    contact: ContactParameters = field(default_factory=ContactParameters)
    knee_limit: Limit = KNEE_LIMIT
    hip_limit: Limit = HIP_LIMIT
    pelvis_tilt_locked: bool = True
    feet: Feet | None = None
    """None: the 5-segment walker (tibia = shank + foot, ``foot_spheres`` on it); a :class:`Feet`: the
    7-segment walker (ankles, feet with heel and ball spheres; ``foot_spheres`` must be None)."""
    ankle_limit: Limit = ANKLE_LIMIT
    gravity: float = -9.81


FEET_CONFIG = WalkerConfig(feet=Feet(), pelvis_tilt_locked=False)
"""The committed 7-segment walker (``models/walker_feet.osim``)."""


@dataclass(frozen=True)
class Segment:
    """A rigid segment: mass [kg], mass-centre y in its body frame [m], Izz about it [kg·m²], length [m]."""

    mass: float
    com_y: float
    izz: float
    length: float


def segments(subject: Subject) -> dict[str, Segment]:
    """Pelvis (HAT), thigh and shank-plus-foot parameters of ``subject`` from Winter's table.

    Lengths [m] are landmark distances (hip-shoulder, hip-knee, knee-ankle); ``com_y`` is measured from
    the proximal joint (hip for pelvis and thigh, knee for the shank), positive up in the segment frame.
    """
    if not (subject.mass > 0 and subject.height > 0):
        raise ValueError(f"subject mass {subject.mass} kg and height {subject.height} m must be positive")
    m, h = subject.mass, subject.height
    hat_len = (SHOULDER_HEIGHT - HIP_HEIGHT) * h
    thigh_len = (HIP_HEIGHT - KNEE_HEIGHT) * h
    shank_len = (KNEE_HEIGHT - ANKLE_HEIGHT) * h

    def seg(w: WinterSegment, length: float, sign: float) -> Segment:
        # Rounded to 0.1 g, 0.01 mm and 1e-6 kg·m², far finer than the table's own precision, so the file
        # reads cleanly.
        mass = w.mass_fraction * m
        izz = mass * (w.gyration_about_com * length) ** 2
        return Segment(
            round(mass, 4), round(sign * w.com_from_proximal * length, 5), round(izz, 6), round(length, 5)
        )

    return {
        "pelvis": seg(HAT, hat_len, +1.0),
        "femur": seg(THIGH, thigh_len, -1.0),
        "tibia": seg(FOOT_AND_LEG, shank_len, -1.0),
    }


@dataclass(frozen=True)
class FootGeometry:
    """The 7-segment foot in its body frame (origin at the ankle, x forward, y up with the foot flat) [m]."""

    heel: tuple[float, float, float]
    """(x, y, radius) of the heel sphere."""
    ball: tuple[float, float, float]
    """(x, y, radius) of the ball (metatarsal heads) sphere."""
    com: tuple[float, float]
    length: float
    """ankle to metatarsal heads (Winter's foot segment)."""


def foot_geometry(subject: Subject, feet: Feet) -> FootGeometry:
    """Where the heel, the ball and the mass centre are for ``subject`` (see :class:`Feet`)."""
    h = subject.height
    foot_len, ankle_h = FOOT_LENGTH * h, ANKLE_HEIGHT * h
    ball_x = feet.ball_ahead * foot_len
    heel = (round(-feet.heel_back * foot_len + feet.heel_radius, 5), round(-ankle_h + feet.heel_radius, 5),
            feet.heel_radius)
    ball = (round(ball_x, 5), round(-ankle_h + feet.ball_radius, 5), feet.ball_radius)
    com = (round(0.5 * ball_x, 5), round(-0.5 * ankle_h, 5))
    return FootGeometry(heel, ball, com, math.hypot(ball_x, ankle_h))


def segments_with_feet(subject: Subject, feet: Feet) -> dict[str, Segment]:
    """The 7-segment walker's bodies: ``pelvis`` (HAT), ``femur``, ``tibia`` (Winter's leg row) and
    ``calcn`` (foot row), and with a prosthesis ``tibia_r`` and ``calcn_r``. A foot's ``com_y`` is its
    mass centre's y in the foot frame; its x is :func:`foot_geometry`'s."""
    segs = segments(subject)
    m, h = subject.mass, subject.height
    shank_len = (KNEE_HEIGHT - ANKLE_HEIGHT) * h
    geo = foot_geometry(subject, feet)

    def seg(mass: float, com_y: float, k: float, length: float) -> Segment:
        return Segment(round(mass, 4), round(com_y, 5), round(mass * k * k, 6), round(length, 5))

    out = {
        "pelvis": segs["pelvis"],
        "femur": segs["femur"],
        "tibia": seg(LEG.mass_fraction * m, -LEG.com_from_proximal * shank_len,
                     LEG.gyration_about_com * shank_len, shank_len),
        "calcn": seg(FOOT.mass_fraction * m, geo.com[1], FOOT.gyration_about_com * geo.length, geo.length),
    }
    pro = feet.prosthesis
    if pro is not None:
        out["tibia_r"] = seg(pro.knee_pylon_mass, -pro.knee_pylon_com, pro.knee_pylon_gyration, shank_len)
        out["calcn_r"] = seg(pro.foot_mass, geo.com[1], FOOT.gyration_about_com * geo.length, geo.length)
    if feet.residual is not None:
        out["femur_r"] = residual_thigh_segment(subject, feet.residual)
    return out


def total_mass(subject: Subject, feet: Feet) -> float:
    """The 7-segment walker's mass [kg]: every body of :func:`segments_with_feet`, each leg once."""
    segs = segments_with_feet(subject, feet)
    return sum(segs.get(f"{name}_{side}", segs[name]).mass for name in ("femur", "tibia", "calcn")
               for side in ("r", "l")) + segs["pelvis"].mass


def intact_mass(total: float, height: float, feet: Feet) -> float:
    """The body mass [kg] whose Winter segments, with ``feet``'s prosthesis and residual thigh in place of
    the right leg's, weigh ``total`` [kg] (what the scale reads, the prosthesis on): the walker's mass is
    linear in the body mass, so two evaluations give it exactly (to the 0.1 g rounding of the segments)."""
    m0, m1 = (total_mass(Subject(mass=m, height=height), feet) for m in (50.0, 100.0))
    return 50.0 + (total - m0) * 50.0 / (m1 - m0)


def default_foot_spheres(subject: Subject, radius: float = 0.06) -> tuple[FootSphere, ...]:
    """One sphere per foot whose bottom is at the floor when the leg is straight and the hip is at 0.530 H."""
    centre = round(KNEE_HEIGHT * subject.height - radius, 5)
    return (FootSphere("foot", 0.0, -centre, radius),)


def _num(x: float) -> str:
    # repr is the shortest string that round-trips to the same double, so OpenSim and our parser read
    # exactly the numbers computed here.
    if not math.isfinite(x):
        raise ValueError(f"non-finite number {x} in the walker model")
    r = repr(float(x))
    return "0" if r in ("0.0", "-0.0") else r.removesuffix(".0")


def _vec(*xs: float) -> str:
    return " ".join(_num(x) for x in xs)


def _inertia(izz: float) -> str:
    # Only Izz matters for planar motion. Ixx = Izz and Iyy = Izz/5 (a slender segment along y) keep
    # the tensor physically valid (triangle inequalities) for OpenSim.
    return _vec(izz, round(izz / 5.0, 7), izz, 0.0, 0.0, 0.0)


def _body(name: str, seg: Segment, com_x: float = 0.0) -> str:
    return (
        f'\t\t\t\t<Body name="{name}">\n'
        f"\t\t\t\t\t<mass>{_num(seg.mass)}</mass>\n"
        f"\t\t\t\t\t<mass_center>{_vec(com_x, seg.com_y, 0.0)}</mass_center>\n"
        f"\t\t\t\t\t<inertia>{_inertia(seg.izz)}</inertia>\n"
        f"\t\t\t\t</Body>\n"
    )


def _coordinate(name: str, default: float, lo: float, hi: float, locked: bool = False) -> str:
    return (
        f'\t\t\t\t\t\t<Coordinate name="{name}">\n'
        f"\t\t\t\t\t\t\t<default_value>{_num(default)}</default_value>\n"
        f"\t\t\t\t\t\t\t<default_speed_value>0</default_speed_value>\n"
        f"\t\t\t\t\t\t\t<range>{_vec(lo, hi)}</range>\n"
        f"\t\t\t\t\t\t\t<clamped>false</clamped>\n"
        f"\t\t\t\t\t\t\t<locked>{'true' if locked else 'false'}</locked>\n"
        f"\t\t\t\t\t\t</Coordinate>\n"
    )


def _offset(
    name: str, parent: str, translation: tuple[float, float, float], orientation: tuple[float, float, float]
) -> str:
    return (
        f'\t\t\t\t\t\t<PhysicalOffsetFrame name="{name}">\n'
        f"\t\t\t\t\t\t\t<socket_parent>{parent}</socket_parent>\n"
        f"\t\t\t\t\t\t\t<translation>{_vec(*translation)}</translation>\n"
        f"\t\t\t\t\t\t\t<orientation>{_vec(*orientation)}</orientation>\n"
        f"\t\t\t\t\t\t</PhysicalOffsetFrame>\n"
    )


def _joint(
    kind: str,
    name: str,
    parent: str,
    child: str,
    parent_t: tuple[float, float, float],
    orientation: tuple[float, float, float],
    coordinates: str,
) -> str:
    pname, cname = f"{parent.rsplit('/', 1)[-1]}_offset", f"{child}_offset"
    return (
        f'\t\t\t\t<{kind} name="{name}">\n'
        f"\t\t\t\t\t<socket_parent_frame>{pname}</socket_parent_frame>\n"
        f"\t\t\t\t\t<socket_child_frame>{cname}</socket_child_frame>\n"
        f"\t\t\t\t\t<coordinates>\n{coordinates}\t\t\t\t\t</coordinates>\n"
        f"\t\t\t\t\t<frames>\n"
        + _offset(pname, parent, parent_t, orientation)
        + _offset(cname, f"/bodyset/{child}", (0.0, 0.0, 0.0), orientation)
        + "\t\t\t\t\t</frames>\n"
        f"\t\t\t\t</{kind}>\n"
    )


def _limit_force(coord: str, lim: Limit) -> str:
    return (
        f'\t\t\t\t<CoordinateLimitForce name="{coord}_limit">\n'
        f"\t\t\t\t\t<coordinate>{coord}</coordinate>\n"
        f"\t\t\t\t\t<upper_stiffness>{_num(lim.upper_stiffness)}</upper_stiffness>\n"
        f"\t\t\t\t\t<upper_limit>{_num(lim.upper)}</upper_limit>\n"
        f"\t\t\t\t\t<lower_stiffness>{_num(lim.lower_stiffness)}</lower_stiffness>\n"
        f"\t\t\t\t\t<lower_limit>{_num(lim.lower)}</lower_limit>\n"
        f"\t\t\t\t\t<damping>{_num(lim.damping)}</damping>\n"
        f"\t\t\t\t\t<transition>{_num(lim.transition)}</transition>\n"
        f"\t\t\t\t\t<compute_dissipation_energy>false</compute_dissipation_energy>\n"
        f"\t\t\t\t</CoordinateLimitForce>\n"
    )


def _contact_force(sphere: str, c: ContactParameters) -> str:
    props = [
        ("stiffness", c.stiffness),
        ("dissipation", c.dissipation),
        ("static_friction", c.static_friction),
        ("dynamic_friction", c.dynamic_friction),
        ("viscous_friction", c.viscous_friction),
        ("transition_velocity", c.transition_velocity),
        ("constant_contact_force", c.constant_contact_force),
        ("hertz_smoothing", c.hertz_smoothing),
        ("hunt_crossley_smoothing", c.hunt_crossley_smoothing),
    ]
    body = "".join(f"\t\t\t\t\t<{k}>{_num(v)}</{k}>\n" for k, v in props)
    return (
        f'\t\t\t\t<SmoothSphereHalfSpaceForce name="contact_{sphere}">\n'
        f"\t\t\t\t\t<socket_sphere>/contactgeometryset/{sphere}</socket_sphere>\n"
        f"\t\t\t\t\t<socket_half_space>/contactgeometryset/floor</socket_half_space>\n"
        f"{body}\t\t\t\t</SmoothSphereHalfSpaceForce>\n"
    )


def _actuator(coord: str) -> str:
    return (
        f'\t\t\t\t<CoordinateActuator name="{coord}">\n'
        f"\t\t\t\t\t<coordinate>{coord}</coordinate>\n"
        f"\t\t\t\t\t<optimal_force>1</optimal_force>\n"
        f"\t\t\t\t</CoordinateActuator>\n"
    )


def render(config: WalkerConfig | None = None) -> str:
    """The walker's ``.osim`` text for ``config`` (defaults: the committed walker)."""
    cfg = config or WalkerConfig()
    feet = cfg.feet
    if feet is not None and cfg.foot_spheres is not None:
        raise ValueError("foot_spheres is for the 5-segment walker; the 7-segment feet have heel and ball spheres")
    deg = math.pi / 180.0
    flip = (math.pi, 0.0, 0.0)
    none = (0.0, 0.0, 0.0)
    # (sphere name, body, x, y, radius) of every contact sphere, right leg first.
    sphere_specs: list[tuple[str, str, float, float, float]] = []
    if feet is None:
        segs = segments(cfg.subject)
        spheres = cfg.foot_spheres if cfg.foot_spheres is not None else default_foot_spheres(cfg.subject)
        if not spheres:
            raise ValueError("foot_spheres is empty; the walker needs at least one contact sphere per foot")
        for s in spheres:
            if not (s.radius > 0):
                raise ValueError(f"foot sphere {s.name!r}: radius {s.radius} m must be positive")
        thigh = segs["femur"].length
        # The legs are straight and the lowest sphere just touches the floor: a drop of 0 from rest.
        standing = thigh + max(-s.y + s.radius for s in spheres)
        for side in ("r", "l"):
            sphere_specs += [(f"{s.name}_{side}", f"tibia_{side}", s.x, s.y, s.radius) for s in spheres]
    else:
        segs = segments_with_feet(cfg.subject, feet)
        geo = foot_geometry(cfg.subject, feet)
        thigh, shank = segs["femur"].length, segs["tibia"].length
        # Legs straight, feet flat: the ankle is 0.039 H above the floor and the hip at 0.530 H.
        standing = round(thigh + shank + ANKLE_HEIGHT * cfg.subject.height, 5)
        for side in ("r", "l"):
            sphere_specs += [(f"heel_{side}", f"calcn_{side}", *geo.heel),
                             (f"toe_{side}", f"calcn_{side}", *geo.ball)]

    pelvis_coords = (
        _coordinate("pelvis_tilt", 0.0, -math.pi / 2, math.pi / 2, locked=cfg.pelvis_tilt_locked)
        + _coordinate("pelvis_tx", 0.0, -10.0, 100.0)
        + _coordinate("pelvis_ty", standing, 0.0, 3.0)
    )
    joints = _joint("PlanarJoint", "ground_pelvis", "/ground", "pelvis", none, none, pelvis_coords)
    for side, z in (("r", HIP_LATERAL), ("l", -HIP_LATERAL)):
        hip = _coordinate(
            f"hip_{side}", 0.0, (cfg.hip_limit.lower - 10) * deg, (cfg.hip_limit.upper + 10) * deg
        )
        joints += _joint(
            "PinJoint", f"hip_{side}", "/bodyset/pelvis", f"femur_{side}", (0.0, 0.0, z), none, hip
        )
    for side in ("r", "l"):
        knee = _coordinate(
            f"knee_{side}", 0.0, (cfg.knee_limit.lower - 10) * deg, (cfg.knee_limit.upper + 10) * deg
        )
        joints += _joint(
            "PinJoint",
            f"knee_{side}",
            f"/bodyset/femur_{side}",
            f"tibia_{side}",
            (0.0, -thigh, 0.0),
            flip,
            knee,
        )
    if feet is not None:
        # Not flipped: a +z rotation of the foot lifts its toe, so the ankle coordinate is dorsiflexion.
        for side in ("r", "l"):
            ankle = _coordinate(
                f"ankle_{side}", 0.0, (cfg.ankle_limit.lower - 10) * deg, (cfg.ankle_limit.upper + 10) * deg
            )
            joints += _joint(
                "PinJoint", f"ankle_{side}", f"/bodyset/tibia_{side}", f"calcn_{side}", (0.0, -shank, 0.0),
                none, ankle,
            )

    bodies = _body("pelvis", segs["pelvis"])
    for side in ("r", "l"):
        bodies += _body(f"femur_{side}", segs.get(f"femur_{side}", segs["femur"]))
    for side in ("r", "l"):
        bodies += _body(f"tibia_{side}", segs.get(f"tibia_{side}", segs["tibia"]))
    if feet is not None:
        for side in ("r", "l"):
            bodies += _body(f"calcn_{side}", segs.get(f"calcn_{side}", segs["calcn"]), geo.com[0])

    geometry = (
        '\t\t\t\t<ContactHalfSpace name="floor">\n'
        "\t\t\t\t\t<socket_frame>/ground</socket_frame>\n"
        "\t\t\t\t\t<location>0 0 0</location>\n"
        f"\t\t\t\t\t<orientation>{_vec(0.0, 0.0, -math.pi / 2)}</orientation>\n"
        "\t\t\t\t</ContactHalfSpace>\n"
    )
    for name, body, x, y, radius in sphere_specs:
        geometry += (
            f'\t\t\t\t<ContactSphere name="{name}">\n'
            f"\t\t\t\t\t<socket_frame>/bodyset/{body}</socket_frame>\n"
            f"\t\t\t\t\t<location>{_vec(x, y, 0.0)}</location>\n"
            f"\t\t\t\t\t<radius>{_num(radius)}</radius>\n"
            "\t\t\t\t</ContactSphere>\n"
        )

    forces = "".join(_contact_force(spec[0], cfg.contact) for spec in sphere_specs)
    limited = [("hip", cfg.hip_limit), ("knee", cfg.knee_limit)]
    if feet is not None:
        limited.append(("ankle", cfg.ankle_limit))
    for joint, lim in limited:
        for side in ("r", "l"):
            forces += _limit_force(f"{joint}_{side}", lim)
    forces += "".join(_actuator(f"{joint}_{side}") for joint, _ in limited for side in ("r", "l"))

    sub = cfg.subject
    if feet is None:
        header = ("<!-- Subject {m} kg, {h} m. Segment parameters: Winter,\n"
                  "     Biomechanics and Motor Control of Human Movement, 4th ed. (2009), Table 4.1 and\n"
                  "     Fig. 4.1 (see models/README.md). pelvis = head-arms-trunk; tibia = shank + foot\n"
                  "     (lumped); x forward, y up, hip and knee flexion positive. -->\n")
        name = "kneecosim_walker"
    else:
        header = ("<!-- Subject {m} kg, {h} m. Segment parameters: Winter,\n"
                  "     Biomechanics and Motor Control of Human Movement, 4th ed. (2009), Table 4.1 and\n"
                  "     Fig. 4.1 (see models/README.md). pelvis = head-arms-trunk; tibia = shank,\n"
                  "     calcn = foot" + ("; right tibia and calcn = powered knee with pylon and passive foot"
                                          if feet.prosthesis is not None else "")
                  + ("; right femur = residual thigh in its socket" if feet.residual is not None else "") + ";\n"
                  "     x forward, y up, hip and knee flexion and ankle dorsiflexion positive. -->\n")
        name = "kneecosim_walker_feet"
    return (
        '<?xml version="1.0" encoding="UTF-8" ?>\n'
        "<!-- Generated by models/build_walker_osim.py; edit that script, not this file. -->\n"
        + header.format(m=_num(sub.mass), h=_num(sub.height))
        + '<OpenSimDocument Version="40600">\n'
        f'\t<Model name="{name}">\n'
        f"\t\t<gravity>{_vec(0.0, cfg.gravity, 0.0)}</gravity>\n"
        "\t\t<length_units>meters</length_units>\n"
        "\t\t<force_units>N</force_units>\n"
        '\t\t<Ground name="ground" />\n'
        '\t\t<BodySet name="bodyset">\n\t\t\t<objects>\n'
        f"{bodies}"
        "\t\t\t</objects>\n\t\t</BodySet>\n"
        '\t\t<JointSet name="jointset">\n\t\t\t<objects>\n'
        f"{joints}"
        "\t\t\t</objects>\n\t\t</JointSet>\n"
        '\t\t<ForceSet name="forceset">\n\t\t\t<objects>\n'
        f"{forces}"
        "\t\t\t</objects>\n\t\t</ForceSet>\n"
        '\t\t<ContactGeometrySet name="contactgeometryset">\n\t\t\t<objects>\n'
        f"{geometry}"
        "\t\t\t</objects>\n\t\t</ContactGeometrySet>\n"
        "\t</Model>\n"
        "</OpenSimDocument>\n"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--out", type=Path, default=OSIM_PATH, help="where to write the 5-segment walker (default: models/walker.osim)"
    )
    ap.add_argument("--feet-out", type=Path, default=FEET_OSIM_PATH,
                    help="where to write the 7-segment walker (default: models/walker_feet.osim)")
    ap.add_argument("--check", action="store_true", help="only check that the files equal the generated text")
    args = ap.parse_args(argv)
    status = 0
    for path, cfg in ((args.out, WalkerConfig()), (args.feet_out, FEET_CONFIG)):
        text = render(cfg)
        if args.check:
            same = path.exists() and path.read_text(encoding="utf-8") == text
            print(f"{path}: {'up to date' if same else 'differs from the generator output'}")
            status |= 0 if same else 1
        else:
            write_text_atomic(path, text)
            print(f"wrote {path}")
    return status


if __name__ == "__main__":
    sys.exit(main())
