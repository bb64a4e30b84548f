"""Read an OpenSim 4.x ``.osim`` file (the XML, without OpenSim) into plain frozen dataclasses.

Supported is exactly what a planar walker needs: ``Body``, ``PlanarJoint`` and ``PinJoint`` with
``PhysicalOffsetFrame``s, ``Coordinate``s (``locked`` honoured), ``CoordinateLimitForce``,
``SmoothSphereHalfSpaceForce``, ``CoordinateActuator``, ``ContactSphere``, ``ContactHalfSpace`` (on ground)
and ``gravity``. Anything else in the file (another element type, an unknown or unsupported property,
a frame that would take the motion out of the x-y plane, a socket naming a missing component, a
malformed number) raises :class:`OsimError` naming the file, the line, the element and the value.
Visual-only content (``FrameGeometry``, ``attached_geometry``, ``Appearance``, force visualization
properties, ``credits``, ``publications``, set ``groups``) is read past on purpose: it has no effect on
the dynamics.

Conventions are OpenSim's (``docs/opensim-formulas.md``): rotations are body-fixed
X-Y-Z Euler angles, a frame pose is (R, p) mapping r to R r + p. Values are SI, except that for
:class:`CoordinateLimitForce` the XML's degree-based units of a rotational coordinate are converted to
rad, N·m/rad and N·m·s/rad here, so no caller ever sees degrees.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from xml.parsers import expat

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]

DEFAULT_GRAVITY: Vec3 = (0.0, -9.80665, 0.0)
"""OpenSim's default when a model has no ``<gravity>`` [m/s²]."""

_PLANAR_TOL = 1e-12


class OsimError(ValueError):
    """An .osim file uses something this reader does not support, or is malformed."""


@dataclass(frozen=True)
class Body:
    """A rigid body: mass [kg], mass centre in the body frame [m], inertia about the mass centre
    [kg·m²] as (Ixx, Iyy, Izz, Ixy, Ixz, Iyz) in the body frame."""

    name: str
    mass: float
    mass_center: Vec3
    inertia: tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class Frame:
    """A frame fixed to a body (or to ``ground``): its pose in that body, (R, p), p in m."""

    path: str
    body: str
    rotation: Mat3
    translation: Vec3


@dataclass(frozen=True)
class Coordinate:
    """A generalized coordinate. Values in rad (rotational) or m (translational); speeds per second.

    A ``locked`` coordinate is held at ``default_value`` and is not a degree of freedom.
    """

    name: str
    joint: str
    index: int
    """Index within its joint (PlanarJoint: 0 = rz, 1 = tx, 2 = ty)."""
    motion: str
    """``"rotational"`` or ``"translational"``."""
    default_value: float
    default_speed_value: float
    range: tuple[float, float]
    locked: bool


@dataclass(frozen=True)
class Joint:
    """A ``PlanarJoint`` or ``PinJoint`` from ``parent_frame`` (F) to ``child_frame`` (M)."""

    name: str
    kind: str
    parent_frame: Frame
    child_frame: Frame
    coordinates: tuple[Coordinate, ...]

    @property
    def parent_body(self) -> str:
        return self.parent_frame.body

    @property
    def child_body(self) -> str:
        return self.child_frame.body


@dataclass(frozen=True)
class ContactSphere:
    """A sphere of ``radius`` [m] whose centre is ``center`` [m] in the frame of ``body``."""

    name: str
    body: str
    center: Vec3
    radius: float


@dataclass(frozen=True)
class ContactHalfSpace:
    """A half-space on ground: ``origin`` [m] and unit ``normal`` (the half-space frame's +x axis, pointing
    into the solid), both in ground."""

    name: str
    body: str
    origin: Vec3
    normal: Vec3


@dataclass(frozen=True)
class SmoothSphereHalfSpaceForce:
    """Smooth Hunt-Crossley contact between ``sphere`` and ``half_space`` (names of contact geometry).

    stiffness [N/m²], dissipation [s/m], friction coefficients [-], viscous_friction [s/m],
    transition_velocity [m/s], constant_contact_force (used as m² and m²/s²), hertz_smoothing [1/m],
    hunt_crossley_smoothing [s/m]; OpenSim's defaults where the file omits one.
    """

    name: str
    sphere: str
    half_space: str
    stiffness: float
    dissipation: float
    static_friction: float
    dynamic_friction: float
    viscous_friction: float
    transition_velocity: float
    constant_contact_force: float
    hertz_smoothing: float
    hunt_crossley_smoothing: float


@dataclass(frozen=True)
class CoordinateLimitForce:
    """A soft limit on ``coordinate``, in SI: limits and transition in rad (or m), stiffnesses in
    N·m/rad (or N/m), damping in N·m·s/rad (or N·s/m). Converted from the XML's degree units."""

    name: str
    coordinate: str
    upper_stiffness: float
    upper_limit: float
    lower_stiffness: float
    lower_limit: float
    damping: float
    transition: float


@dataclass(frozen=True)
class CoordinateActuator:
    """Generalized force ``optimal_force · control`` on ``coordinate`` [N·m or N]."""

    name: str
    coordinate: str
    optimal_force: float


@dataclass(frozen=True)
class OsimModel:
    """Everything the dynamics needs from an .osim file, in file order within each kind."""

    path: str
    name: str
    gravity: Vec3
    bodies: tuple[Body, ...]
    joints: tuple[Joint, ...]
    contact_spheres: tuple[ContactSphere, ...]
    half_spaces: tuple[ContactHalfSpace, ...]
    contact_forces: tuple[SmoothSphereHalfSpaceForce, ...]
    limit_forces: tuple[CoordinateLimitForce, ...]
    actuators: tuple[CoordinateActuator, ...]

    @property
    def coordinates(self) -> tuple[Coordinate, ...]:
        """All coordinates in OpenSim's order (joint order, then order within the joint)."""
        return tuple(c for j in self.joints for c in j.coordinates)

    def body(self, name: str) -> Body:
        for b in self.bodies:
            if b.name == name:
                return b
        raise KeyError(f"{self.path}: no body {name!r}; bodies are {[b.name for b in self.bodies]}")

    def coordinate(self, name: str) -> Coordinate:
        for c in self.coordinates:
            if c.name == name:
                return c
        raise KeyError(
            f"{self.path}: no coordinate {name!r}; coordinates are {[c.name for c in self.coordinates]}"
        )

    def sphere(self, name: str) -> ContactSphere:
        for s in self.contact_spheres:
            if s.name == name:
                return s
        raise KeyError(f"{self.path}: no contact sphere {name!r}")

    def half_space(self, name: str) -> ContactHalfSpace:
        for h in self.half_spaces:
            if h.name == name:
                return h
        raise KeyError(f"{self.path}: no contact half-space {name!r}")


# --------------------------------------------------------------------------- rotations


def rotation_xyz(a: float, b: float, c: float) -> Mat3:
    """R = Rx(a)·Ry(b)·Rz(c), OpenSim's body-fixed X-Y-Z orientation [rad]."""
    ca_, sa = math.cos(a), math.sin(a)
    cb, sb = math.cos(b), math.sin(b)
    cc, sc = math.cos(c), math.sin(c)
    return (
        (cb * cc, -cb * sc, sb),
        (ca_ * sc + sa * sb * cc, ca_ * cc - sa * sb * sc, -sa * cb),
        (sa * sc - ca_ * sb * cc, sa * cc + ca_ * sb * sc, ca_ * cb),
    )


def _matmul(a: Mat3, b: Mat3) -> Mat3:
    return tuple(tuple(sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)) for i in range(3))  # type: ignore[return-value]


def _apply(r: Mat3, v: Vec3) -> Vec3:
    return tuple(sum(r[i][k] * v[k] for k in range(3)) for i in range(3))  # type: ignore[return-value]


def _is_planar(r: Mat3) -> bool:
    """True when R maps the z-axis to ±z (so it keeps the x-y plane)."""
    off = (r[0][2], r[1][2], r[2][0], r[2][1])
    return all(abs(x) < _PLANAR_TOL for x in off) and abs(abs(r[2][2]) - 1.0) < _PLANAR_TOL


_IDENTITY: Mat3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


# --------------------------------------------------------------------------- XML reading helpers

# Read past without effect on the dynamics (display only, or metadata).
_VISUAL = {
    "FrameGeometry",
    "attached_geometry",
    "Appearance",
    "force_visualization_radius",
    "force_visualization_scale_factor",
    "credits",
    "publications",
    "groups",
}


class _Doc:
    """The parsed XML plus what error messages need: the file name and each element's line."""

    def __init__(self, path: Path, text: str) -> None:
        self.path = path
        try:
            self.root = ET.fromstring(text)
        except ET.ParseError as e:
            raise OsimError(f"{path}: not well-formed XML: {e}") from None
        # ElementTree keeps no line numbers; expat visits start tags in the same document order.
        lines: list[int] = []
        p = expat.ParserCreate()
        p.StartElementHandler = lambda _name, _attrs: lines.append(p.CurrentLineNumber)
        p.Parse(text.encode("utf-8"), True)
        self._line = {id(el): ln for el, ln in zip(self.root.iter(), lines, strict=True)}

    def where(self, el: ET.Element) -> str:
        name = el.get("name")
        label = f"<{el.tag} name={name!r}>" if name is not None else f"<{el.tag}>"
        return f"{self.path}:{self._line.get(id(el), '?')}: {label}"

    def error(self, el: ET.Element, msg: str) -> OsimError:
        return OsimError(f"{self.where(el)}: {msg}")

    def props(self, el: ET.Element, allowed: set[str]) -> dict[str, ET.Element]:
        """The children of ``el`` by tag. Unknown or repeated tags are errors; visual ones are skipped."""
        out: dict[str, ET.Element] = {}
        for ch in el:
            if ch.tag in _VISUAL:
                continue
            if ch.tag not in allowed:
                raise self.error(ch, f"is not supported inside <{el.tag}> (supported: {sorted(allowed)})")
            if ch.tag in out:
                raise self.error(ch, f"appears twice in {self.where(el)}")
            out[ch.tag] = ch
        return out

    def name(self, el: ET.Element) -> str:
        n = el.get("name")
        if not n:
            raise self.error(el, "has no name attribute")
        return n

    def text(self, el: ET.Element) -> str:
        return (el.text or "").strip()

    def numbers(self, el: ET.Element, n: int, *, finite: bool = True) -> tuple[float, ...]:
        raw = self.text(el)
        parts = raw.split()
        if len(parts) != n:
            raise self.error(el, f"value {raw!r} has {len(parts)} numbers; expected {n}")
        try:
            vals = tuple(float(x) for x in parts)
        except ValueError:
            raise self.error(
                el, f"value {raw!r} is not a number" + ("" if n == 1 else f" list of {n}")
            ) from None
        if finite and not all(math.isfinite(v) for v in vals):
            raise self.error(el, f"value {raw!r} is not finite")
        return vals

    def number(
        self,
        props: dict[str, ET.Element],
        tag: str,
        default: float | None = None,
        owner: ET.Element | None = None,
        *,
        finite: bool = True,
    ) -> float:
        if tag not in props:
            if default is None:
                assert owner is not None
                raise self.error(owner, f"has no <{tag}>, which is required")
            return default
        return self.numbers(props[tag], 1, finite=finite)[0]

    def vec3(self, props: dict[str, ET.Element], tag: str, default: Vec3 = (0.0, 0.0, 0.0)) -> Vec3:
        if tag not in props:
            return default
        return self.numbers(props[tag], 3)  # type: ignore[return-value]

    def boolean(self, props: dict[str, ET.Element], tag: str, default: bool) -> bool:
        if tag not in props:
            return default
        raw = self.text(props[tag]).lower()
        if raw not in ("true", "false"):
            raise self.error(props[tag], f"value {raw!r} is not true or false")
        return raw == "true"

    def objects(self, set_el: ET.Element) -> list[ET.Element]:
        """The members of an OpenSim ``*Set`` (``<objects>`` children)."""
        p = self.props(set_el, {"objects"})
        return list(p["objects"]) if "objects" in p else []


# --------------------------------------------------------------------------- model parsing

_MODEL_CHILDREN = {
    "gravity",
    "length_units",
    "force_units",
    "Ground",
    "BodySet",
    "JointSet",
    "ForceSet",
    "ContactGeometrySet",
    "ConstraintSet",
    "MarkerSet",
    "ControllerSet",
    "ProbeSet",
    "ComponentSet",
}
_MUST_BE_EMPTY = {"ConstraintSet", "MarkerSet", "ControllerSet", "ProbeSet", "ComponentSet"}


@dataclass
class _RawFrame:
    el: ET.Element  # its <socket_parent>, for error messages
    parent: str  # the socket_parent value, absolute or relative to ``joint``'s frames
    joint: str
    translation: Vec3
    rotation: Mat3


class _Reader:
    def __init__(self, doc: _Doc) -> None:
        self.doc = doc
        self.frames: dict[str, _RawFrame | None] = {"/ground": None}  # None: a body or ground frame
        self.body_paths: dict[str, str] = {"/ground": "ground"}

    # ---- frames
    def frame_path(self, ref: str, el: ET.Element, joint: str | None = None) -> str:
        """Resolve a socket value to a known frame path (absolute, or relative to ``joint``'s frames)."""
        cands = [ref] if ref.startswith("/") else []
        if joint is not None and not ref.startswith("/"):
            cands.append(f"/jointset/{joint}/{ref}")
        for c in cands:
            if c in self.frames:
                return c
        known = sorted(k for k in self.frames)
        raise self.doc.error(
            el, f"refers to frame {ref!r}, which is not in the model (known frames: {known})"
        )

    def resolve(self, path: str, el: ET.Element, seen: tuple[str, ...] = ()) -> Frame:
        """The pose of frame ``path`` in its body, composing offset frames."""
        if path in seen:
            raise self.doc.error(el, f"frame {path!r} is its own ancestor ({' -> '.join(seen)})")
        raw = self.frames[path]
        if raw is None:
            return Frame(path, self.body_paths[path], _IDENTITY, (0.0, 0.0, 0.0))
        parent = self.resolve(self.frame_path(raw.parent, raw.el, raw.joint), raw.el, seen + (path,))
        rot = _matmul(parent.rotation, raw.rotation)
        t = _apply(parent.rotation, raw.translation)
        trans = (t[0] + parent.translation[0], t[1] + parent.translation[1], t[2] + parent.translation[2])
        return Frame(path, parent.body, rot, trans)  # type: ignore[arg-type]

    def offset_frame(self, el: ET.Element, joint: str) -> None:
        d = self.doc
        if el.tag != "PhysicalOffsetFrame":
            raise d.error(el, "is not supported in a joint's <frames> (only PhysicalOffsetFrame)")
        name = d.name(el)
        p = d.props(el, {"socket_parent", "translation", "orientation"})
        if "socket_parent" not in p:
            raise d.error(el, "has no <socket_parent>")
        orient = d.vec3(p, "orientation")
        rot = rotation_xyz(*orient)
        if not _is_planar(rot):
            raise d.error(
                p.get("orientation", el),
                f"orientation {orient} rad is not planar: it must keep the "
                "z-axis along ±z (rotations about x or y by 0 or π only)",
            )
        path = f"/jointset/{joint}/{name}"
        if path in self.frames:
            raise d.error(el, f"duplicate frame {path!r}")
        self.frames[path] = _RawFrame(
            p["socket_parent"], d.text(p["socket_parent"]), joint, d.vec3(p, "translation"), rot
        )

    # ---- bodies
    def body(self, el: ET.Element) -> Body:
        d = self.doc
        if el.tag != "Body":
            raise d.error(el, "is not supported in <BodySet> (only Body)")
        name = d.name(el)
        p = d.props(el, {"mass", "mass_center", "inertia", "WrapObjectSet"})
        if "WrapObjectSet" in p and d.objects(p["WrapObjectSet"]):
            raise d.error(p["WrapObjectSet"], "wrap objects are not supported")
        mass = d.number(p, "mass", owner=el)
        if not mass > 0:
            raise d.error(p["mass"], f"mass {mass} kg must be positive")
        inertia = d.numbers(p["inertia"], 6) if "inertia" in p else None
        if inertia is None:
            raise d.error(el, "has no <inertia>, which is required")
        if inertia[2] <= 0:
            raise d.error(p["inertia"], f"Izz {inertia[2]} kg·m² must be positive")
        return Body(name, mass, d.vec3(p, "mass_center"), inertia)  # type: ignore[arg-type]

    # ---- joints
    def coordinate(self, el: ET.Element, joint: str, index: int, motion: str) -> Coordinate:
        d = self.doc
        if el.tag != "Coordinate":
            raise d.error(el, "is not supported in <coordinates> (only Coordinate)")
        name = d.name(el)
        p = d.props(
            el,
            {
                "default_value",
                "default_speed_value",
                "range",
                "clamped",
                "locked",
                "prescribed_function",
                "prescribed",
                "is_free_to_satisfy_constraints",
            },
        )
        if d.boolean(p, "clamped", False):
            raise d.error(p["clamped"], "clamped coordinates are not supported (the equations do not clamp)")
        if d.boolean(p, "prescribed", False):
            raise d.error(p["prescribed"], "prescribed coordinates are not supported")
        if "prescribed_function" in p and len(p["prescribed_function"]):
            raise d.error(p["prescribed_function"], "a prescribed function is not supported")
        d.boolean(p, "is_free_to_satisfy_constraints", False)  # validated; the walker has no constraints
        rng = d.numbers(p["range"], 2) if "range" in p else (-math.pi / 2, math.pi / 2)
        locked = d.boolean(p, "locked", False)
        speed = d.number(p, "default_speed_value", 0.0)
        if locked and speed != 0.0:
            raise d.error(
                p["default_speed_value"],
                f"locked coordinate {name!r} has default speed {speed}; it must be 0",
            )
        return Coordinate(
            name, joint, index, motion, d.number(p, "default_value", 0.0), speed, (rng[0], rng[1]), locked
        )

    def joint(self, el: ET.Element) -> tuple[str, str, tuple[Coordinate, ...], ET.Element, ET.Element]:
        """Read a joint and register its offset frames. Returns name, kind, coordinates and the two socket
        elements; the sockets are resolved later, once every joint's frames are known."""
        d = self.doc
        kinds = {"PlanarJoint": ("rotational", "translational", "translational"), "PinJoint": ("rotational",)}
        if el.tag not in kinds:
            raise d.error(el, f"is not supported in <JointSet> (only {sorted(kinds)})")
        name = d.name(el)
        p = d.props(el, {"socket_parent_frame", "socket_child_frame", "coordinates", "frames"})
        for s in ("socket_parent_frame", "socket_child_frame"):
            if s not in p:
                raise d.error(el, f"has no <{s}>")
        motions = kinds[el.tag]
        coords_el = list(p["coordinates"]) if "coordinates" in p else []
        if len(coords_el) != len(motions):
            raise d.error(
                p.get("coordinates", el), f"{el.tag} needs {len(motions)} coordinates, got {len(coords_el)}"
            )
        coords = tuple(
            self.coordinate(c, name, i, m) for i, (c, m) in enumerate(zip(coords_el, motions, strict=True))
        )
        for fr in p.get("frames", []):
            self.offset_frame(fr, name)
        return name, el.tag, coords, p["socket_parent_frame"], p["socket_child_frame"]

    # ---- contact geometry
    def geometry(self, el: ET.Element) -> ContactSphere | ContactHalfSpace:
        d = self.doc
        name = d.name(el)
        if el.tag == "ContactSphere":
            p = d.props(el, {"socket_frame", "location", "orientation", "radius"})
            d.vec3(p, "orientation")  # validated; a sphere's orientation has no effect
            radius = d.number(p, "radius", owner=el)
            if not radius > 0:
                raise d.error(p["radius"], f"radius {radius} m must be positive")
            fr = self._socket_frame(el, p)
            c = _apply(fr.rotation, d.vec3(p, "location"))
            center = (c[0] + fr.translation[0], c[1] + fr.translation[1], c[2] + fr.translation[2])
            return ContactSphere(name, fr.body, center, radius)  # type: ignore[arg-type]
        if el.tag == "ContactHalfSpace":
            p = d.props(el, {"socket_frame", "location", "orientation"})
            fr = self._socket_frame(el, p)
            if fr.body != "ground":
                raise d.error(el, f"is on {fr.body!r}; only a ContactHalfSpace on ground is supported")
            rot = _matmul(fr.rotation, rotation_xyz(*d.vec3(p, "orientation")))
            normal = (rot[0][0], rot[1][0], rot[2][0])
            if abs(normal[2]) > _PLANAR_TOL:
                raise d.error(
                    p.get("orientation", el), f"normal {normal} leaves the x-y plane; it must be planar"
                )
            o = _apply(fr.rotation, d.vec3(p, "location"))
            origin = (o[0] + fr.translation[0], o[1] + fr.translation[1], o[2] + fr.translation[2])
            return ContactHalfSpace(name, "ground", origin, normal)  # type: ignore[arg-type]
        raise d.error(el, "is not supported in <ContactGeometrySet> (only ContactSphere, ContactHalfSpace)")

    def _socket_frame(self, el: ET.Element, p: dict[str, ET.Element]) -> Frame:
        if "socket_frame" not in p:
            raise self.doc.error(el, "has no <socket_frame>")
        ref = self.doc.text(p["socket_frame"])
        return self.resolve(self.frame_path(ref, p["socket_frame"]), p["socket_frame"])

    # ---- forces
    def force(self, el: ET.Element, coords: dict[str, Coordinate], geometry: dict[str, str]):
        d = self.doc
        name = d.name(el)
        common = {"appliesForce"}
        if el.tag == "CoordinateLimitForce":
            p = d.props(
                el,
                common
                | {
                    "coordinate",
                    "upper_stiffness",
                    "upper_limit",
                    "lower_stiffness",
                    "lower_limit",
                    "damping",
                    "transition",
                    "compute_dissipation_energy",
                },
            )
            self._applies(el, p)
            if d.boolean(p, "compute_dissipation_energy", False):
                raise d.error(
                    p["compute_dissipation_energy"], "compute_dissipation_energy true is not supported"
                )
            c = self._coordinate_ref(el, p, coords)
            w = math.pi / 180.0 if c.motion == "rotational" else 1.0
            ku, kl = d.number(p, "upper_stiffness", 1.0), d.number(p, "lower_stiffness", 1.0)
            for tag, k in (("upper_stiffness", ku), ("lower_stiffness", kl)):
                if not k > 0:
                    # OpenSim divides by both stiffnesses (K/K in the damping term): 0 gives NaN everywhere.
                    raise d.error(p.get(tag, el), f"{tag} {k} must be positive (OpenSim yields NaN for 0)")
            trans = d.number(p, "transition", 0.1)
            if not trans > 0:
                raise d.error(p["transition"], f"transition {trans} must be positive")
            lo, up = d.number(p, "lower_limit", 0.0), d.number(p, "upper_limit", 0.0)
            if lo > up:
                raise d.error(el, f"lower_limit {lo} is above upper_limit {up}")
            return CoordinateLimitForce(
                name, c.name, ku / w, up * w, kl / w, lo * w, d.number(p, "damping", 0.001) / w, trans * w
            )
        if el.tag == "SmoothSphereHalfSpaceForce":
            keys = {
                "stiffness": 1.0,
                "dissipation": 0.0,
                "static_friction": 0.0,
                "dynamic_friction": 0.0,
                "viscous_friction": 0.0,
                "transition_velocity": 0.01,
                "constant_contact_force": 1e-5,
                "hertz_smoothing": 300.0,
                "hunt_crossley_smoothing": 50.0,
            }
            p = d.props(el, common | {"socket_sphere", "socket_half_space"} | set(keys))
            self._applies(el, p)
            vals = {k: d.number(p, k, v) for k, v in keys.items()}
            for k in ("stiffness", "transition_velocity", "constant_contact_force"):
                if not vals[k] > 0:
                    raise d.error(p.get(k, el), f"{k} {vals[k]} must be positive")
            for k in (
                "dissipation",
                "static_friction",
                "dynamic_friction",
                "viscous_friction",
                "hertz_smoothing",
                "hunt_crossley_smoothing",
            ):
                if vals[k] < 0:
                    raise d.error(p[k], f"{k} {vals[k]} must not be negative")
            sph = self._geometry_ref(el, p, "socket_sphere", geometry, "ContactSphere")
            hs = self._geometry_ref(el, p, "socket_half_space", geometry, "ContactHalfSpace")
            return SmoothSphereHalfSpaceForce(name, sph, hs, **vals)
        if el.tag == "CoordinateActuator":
            p = d.props(el, common | {"coordinate", "optimal_force", "min_control", "max_control"})
            self._applies(el, p)
            for tag, inf in (("min_control", -math.inf), ("max_control", math.inf)):
                if tag in p and d.number(p, tag, finite=False) != inf:
                    raise d.error(p[tag], f"a finite {tag} is not supported (controls are not clamped here)")
            c = self._coordinate_ref(el, p, coords)
            return CoordinateActuator(name, c.name, d.number(p, "optimal_force", 1.0))
        raise d.error(
            el,
            "is not supported in <ForceSet> (only CoordinateLimitForce, SmoothSphereHalfSpaceForce, "
            "CoordinateActuator)",
        )

    def _applies(self, el: ET.Element, p: dict[str, ET.Element]) -> None:
        if not self.doc.boolean(p, "appliesForce", True):
            raise self.doc.error(p["appliesForce"], "appliesForce false (a disabled force) is not supported")

    def _coordinate_ref(
        self, el: ET.Element, p: dict[str, ET.Element], coords: dict[str, Coordinate]
    ) -> Coordinate:
        if "coordinate" not in p:
            raise self.doc.error(el, "has no <coordinate>")
        ref = self.doc.text(p["coordinate"])
        if ref not in coords:
            raise self.doc.error(
                p["coordinate"],
                f"refers to coordinate {ref!r}, which is not in the model (coordinates: {sorted(coords)})",
            )
        return coords[ref]

    def _geometry_ref(
        self, el: ET.Element, p: dict[str, ET.Element], tag: str, geometry: dict[str, str], kind: str
    ) -> str:
        if tag not in p:
            raise self.doc.error(el, f"has no <{tag}>")
        ref = self.doc.text(p[tag])
        name = ref.removeprefix("/contactgeometryset/")
        if name not in geometry or "/" in name:
            raise self.doc.error(
                p[tag],
                f"refers to {ref!r}, which is not in the ContactGeometrySet (known: {sorted(geometry)})",
            )
        if geometry[name] != kind:
            raise self.doc.error(p[tag], f"refers to {ref!r}, a {geometry[name]}; expected a {kind}")
        return name


def _check_tree(
    doc: _Doc, bodies: list[Body], joints: list[tuple[Joint, ET.Element]], model_el: ET.Element
) -> None:
    """Each body is the child of exactly one joint and every body hangs from ground (no loops)."""
    child_of: dict[str, str] = {}
    for j, el in joints:
        if j.child_body == "ground":
            raise doc.error(el, "has ground as its child frame; ground can only be a parent")
        if j.child_body in child_of:
            raise doc.error(
                el,
                f"body {j.child_body!r} is already the child of joint {child_of[j.child_body]!r} "
                "(closed loops are not supported)",
            )
        child_of[j.child_body] = j.name
    parent = {j.child_body: j.parent_body for j, _ in joints}
    for b in bodies:
        if b.name not in child_of:
            raise doc.error(model_el, f"body {b.name!r} is not the child of any joint")
        seen, cur = {b.name}, b.name
        while cur != "ground":
            cur = parent[cur]
            if cur in seen:
                raise doc.error(model_el, f"the joints form a loop through body {cur!r}")
            seen.add(cur)


def read_osim(path: str | Path) -> OsimModel:
    """Parse the .osim file at ``path``. Raises :class:`OsimError` for anything unsupported or malformed."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise OsimError(f"{path}: cannot read the model file: {e}") from None
    doc = _Doc(path, text)
    root = doc.root
    if root.tag != "OpenSimDocument":
        raise doc.error(root, "is not an OpenSimDocument")
    version = root.get("Version", "")
    if not (version.isdigit() and int(version) >= 40000):
        raise doc.error(root, f"Version {version!r} is not OpenSim 4.x (>= 40000)")
    models = list(root)
    if len(models) != 1 or models[0].tag != "Model":
        raise doc.error(root, "must contain exactly one <Model>")
    m_el = models[0]
    mp = doc.props(m_el, _MODEL_CHILDREN)
    for tag in _MUST_BE_EMPTY & set(mp):
        if doc.objects(mp[tag]):
            raise doc.error(mp[tag], "members here are not supported (this set must be empty)")
    for tag, want in (("length_units", "meters"), ("force_units", "N")):
        if tag in mp and doc.text(mp[tag]) != want:
            raise doc.error(mp[tag], f"{doc.text(mp[tag])!r} is not supported (only {want!r})")
    gravity = doc.vec3(mp, "gravity", DEFAULT_GRAVITY)
    if gravity[2] != 0.0:
        raise doc.error(mp["gravity"], f"gravity {gravity} has a z component; it must lie in the x-y plane")
    if "Ground" in mp:
        doc.props(mp["Ground"], set())
    r = _Reader(doc)

    bodies = [r.body(el) for el in (doc.objects(mp["BodySet"]) if "BodySet" in mp else [])]
    for b, el in zip(bodies, doc.objects(mp["BodySet"]) if "BodySet" in mp else [], strict=True):
        bp = f"/bodyset/{b.name}"
        if bp in r.frames:
            raise doc.error(el, f"duplicate body {b.name!r}")
        r.frames[bp] = None
        r.body_paths[bp] = b.name

    joint_els = doc.objects(mp["JointSet"]) if "JointSet" in mp else []
    parsed = [(r.joint(el), el) for el in joint_els]
    joints: list[tuple[Joint, ET.Element]] = []
    for (name, kind, jcoords, pf, cf), el in parsed:
        parent = r.resolve(r.frame_path(doc.text(pf), pf, name), pf)
        child = r.resolve(r.frame_path(doc.text(cf), cf, name), cf)
        joints.append((Joint(name, kind, parent, child, jcoords), el))
    if not joints:
        raise doc.error(m_el, "has no joints")
    _check_tree(doc, bodies, joints, m_el)

    coords: dict[str, Coordinate] = {}
    for j, el in joints:
        for c in j.coordinates:
            if c.name in coords:
                raise doc.error(el, f"duplicate coordinate name {c.name!r}")
            coords[c.name] = c

    spheres: list[ContactSphere] = []
    halves: list[ContactHalfSpace] = []
    kinds: dict[str, str] = {}
    for el in doc.objects(mp["ContactGeometrySet"]) if "ContactGeometrySet" in mp else []:
        g = r.geometry(el)
        if g.name in kinds:
            raise doc.error(el, f"duplicate contact geometry {g.name!r}")
        kinds[g.name] = el.tag
        (spheres if isinstance(g, ContactSphere) else halves).append(g)  # type: ignore[arg-type]

    contact: list[SmoothSphereHalfSpaceForce] = []
    limits: list[CoordinateLimitForce] = []
    actuators: list[CoordinateActuator] = []
    names: set[str] = set()
    for el in doc.objects(mp["ForceSet"]) if "ForceSet" in mp else []:
        f = r.force(el, coords, kinds)
        if f.name in names:
            raise doc.error(el, f"duplicate force name {f.name!r}")
        names.add(f.name)
        {SmoothSphereHalfSpaceForce: contact, CoordinateLimitForce: limits, CoordinateActuator: actuators}[
            type(f)
        ].append(f)

    return OsimModel(
        str(path),
        doc.name(m_el),
        gravity,
        tuple(bodies),
        tuple(j for j, _ in joints),
        tuple(spheres),
        tuple(halves),
        tuple(contact),
        tuple(limits),
        tuple(actuators),
    )
