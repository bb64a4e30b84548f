"""Direction one: the virtual subject's prosthetic knee as Open Source Leg hardware (``docs/osl.md``).

:func:`virtual_osl` returns the SDK's own ``OpenSourceLeg`` whose knee actuator (:class:`VirtualActuator`, an
``ActuatorBase``), joint encoder and load cell are backed by kneecosim's walker co-simulation, served by
``kneecosim virtual-leg`` in kneecosim's environment. A controller script written against the SDK (its
``OpenSourceLeg``, ``StateMachine``, ``SoftRealtimeLoop``) walks the virtual subject unchanged; only the construction
of the leg object differs.

Each ``update()`` of the actuator is one lock-step exchange: it computes the knee torque of its control mode
(torque or current: as commanded; impedance: ``K (θe − θ) − B ω`` from the last measurement, as a Dephy's firmware
does), sends it for the next ``1 / frequency`` s and waits for the co-simulation's answer. The sensors read that
answer. By default the SDK's loop and state machine read the simulated clock (:class:`SimulatedClock`), so the run
is deterministic and as fast as the co-simulation; ``realtime=True`` leaves them on the wall clock, which then paces
the walk.
"""

from __future__ import annotations

import contextlib
import ipaddress
import math
import secrets
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from opensourceleg.actuators.base import (
    CONTROL_MODE_CONFIGS,
    CONTROL_MODES,
    MOTOR_CONSTANTS,
    ActuatorBase,
    ControlModeConfig,
)
from opensourceleg.sensors.base import EncoderBase, LoadcellBase

from kneecosim_osl.protocol import hil_protocol as hp
from kneecosim_osl.realtime import realtime_scheduling

CHANNELS = ("loadcell_fz", "loadcell_fx", "intact_knee_angle", "intact_knee_velocity", "thigh_angle",
            "thigh_velocity", "intact_loadcell_fz", "fallen")
"""The virtual leg's SENSORS channels (kneecosim/virtual_leg.py, SENSOR_CHANNELS; docs/osl.md)."""
PHASES = ("STF", "STE", "SWF", "SWE")
"""The gait phases of a nominal impedance table, in the INFO packet's order: stance flexion and extension, swing
flexion and extension."""
INFO_CHANNELS = (*(f"nominal_{column}_{phase}" for phase in PHASES for column in ("K", "B", "theta_e")),
                 "body_mass", "walker_segments", "reserved", "layout")
"""The virtual leg's INFO values (kneecosim/virtual_leg.py, INFO_CHANNELS; docs/osl.md)."""
INFO_LAYOUT = 1.0
"""The virtual leg's INFO ``layout`` (its last value; the OSL bench's is 2)."""
TABLE_LAYOUT = 3.0
"""The ``layout`` of the INFO a leg hosting a tuning trial (``kneecosim tune --serve-leg``) sends whenever its tuner
changes the table: values 0–11 the table in :data:`INFO_CHANNELS`' order (kneecosim/virtual_leg.py, TABLE_LAYOUT)."""
GRAVITY = 9.81
"""[m/s²], to turn the body mass into the body weight a load cell reads."""
BASE_STEP_US = 1000
"""The co-simulation steps in whole milliseconds; an actuator's period must be a multiple."""
# A Dephy ActPack's constants, so that currents and impedance gains convert as on the OSL's own actuator.
VIRTUAL_CONSTANTS = MOTOR_CONSTANTS(MOTOR_COUNT_PER_REV=16384, NM_PER_AMP=0.1133, MAX_CASE_TEMPERATURE=80,
                                    MAX_WINDING_TEMPERATURE=110)


class LegLinkError(RuntimeError):
    """The co-simulation server did not answer, or refused: the virtual leg cannot go on."""


@dataclass(frozen=True)
class Measurement:
    """One answer of the co-simulation: the REPLY's fields and the SENSORS channels (SI), at ``time_s`` [s]."""

    time_s: float
    knee_angle: float
    knee_velocity: float
    knee_torque: float
    motor_current: float
    motor_voltage: float
    motor_speed: float
    status: int
    channels: dict[str, float]


@dataclass(frozen=True)
class SubjectInfo:
    """What the virtual leg tells of its subject when a session opens (its INFO packet): ``nominal``, the served
    walker's nominal knee impedance per phase of :data:`PHASES` as ``(K [N·m/rad], B [N·m·s/rad], θe [rad])`` (its
    intact knee's, which a prosthesis can mirror), ``body_mass`` [kg] and the walker's ``walker_segments`` (5: the
    walker without feet, 7: with feet)."""

    nominal: dict[str, tuple[float, float, float]]
    body_mass: float
    walker_segments: int

    @property
    def body_weight(self) -> float:
        """[N]: what a load cell under the subject's foot reads in quiet standing on it."""
        return self.body_mass * GRAVITY

    @classmethod
    def from_values(cls, values: tuple[float, ...]) -> SubjectInfo:
        """From the sixteen values of an INFO packet (:data:`INFO_CHANNELS`)."""
        v = dict(zip(INFO_CHANNELS, values, strict=True))
        if v["layout"] != INFO_LAYOUT:
            raise LegLinkError(f"virtual leg INFO of layout {v['layout']!r}, not the virtual leg's {INFO_LAYOUT:g}: "
                               "the address is another device (an OSL bench's layout is 2)")
        nominal = {ph: (v[f"nominal_K_{ph}"], v[f"nominal_B_{ph}"], v[f"nominal_theta_e_{ph}"]) for ph in PHASES}
        if not v["body_mass"] > 0 or v["walker_segments"] not in (5.0, 7.0):
            raise LegLinkError(f"virtual leg INFO: body_mass = {v['body_mass']!r} kg must be > 0 and walker_segments "
                               f"= {v['walker_segments']!r} must be 5 or 7; is the server kneecosim virtual-leg?")
        return cls(nominal, v["body_mass"], int(v["walker_segments"]))


class SimulatedClock:
    """Stands in for the ``time`` module inside the SDK's loop and state machine: ``monotonic()`` and ``time()``
    read the co-simulation's time [s], ``sleep`` returns at once (the co-simulation, not the wall clock, is what
    waits). A busy wait on ``monotonic()`` advances it by one microsecond per call so that it ends."""

    def __init__(self) -> None:
        self.sim_time = 0.0
        self._spin = 0.0

    def advance_to(self, t: float) -> None:
        self.sim_time, self._spin = t, 0.0

    def monotonic(self) -> float:
        self._spin += 1e-6
        return self.sim_time + self._spin

    time = perf_counter = monotonic

    def sleep(self, _seconds: float) -> None:
        return None

    def __getattr__(self, name: str) -> Any:  # anything else of the time module, unchanged
        return getattr(time, name)


class LegLink:
    """The UDP session with ``kneecosim virtual-leg`` at ``address`` (``udp://HOST:PORT``, IPv4 or localhost).

    ``timeout_s`` [s]: how long one exchange waits for its answer (lock-step: the co-simulation's time to step).
    """

    def __init__(self, address: str, timeout_s: float = 5.0) -> None:
        scheme, _, rest = address.partition("://")
        host, _, port = rest.rpartition(":")
        if scheme != "udp" or not port.isdigit() or not 1 <= int(port) <= 65535:
            raise ValueError(f"virtual leg address {address!r} must be udp://HOST:PORT")
        host = "127.0.0.1" if host == "localhost" else host
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise ValueError(f"virtual leg address {address!r}: host {host!r} must be an IPv4 address") from None
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"virtual leg timeout_s = {timeout_s!r} must be a positive number of seconds")
        self.address, self.timeout_s = address, float(timeout_s)
        self._server = (host, int(port))
        self._sock: socket.socket | None = None
        self._session = 0
        self._seq = 0
        self.time_us = 0
        self.info: SubjectInfo | None = None
        """The session's INFO (None until :meth:`open`, or if the server sent none)."""
        self.table: dict[str, tuple[float, float, float]] | None = None
        """The latest table a tuning trial's leg sent (phase → K [N·m/rad], B [N·m·s/rad], θe [rad]; None: none)."""
        self.table_updates = 0
        """How many tables it sent this session."""

    def open(self, welcomes_without_info: int = 3) -> None:
        """HELLO/WELCOME: a fresh walk of the virtual subject from its start. The server sends its INFO just
        before the WELCOME; a WELCOME without it (the INFO lost) is answered by a HELLO retry, which the server
        answers with both again without restarting the walk, up to ``welcomes_without_info`` times (then
        :attr:`info` stays None: a server that sends none)."""
        if self._sock is None:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.bind(("127.0.0.1" if self._server[0].startswith("127.") else "0.0.0.0", 0))
        self._session, self._seq, self.time_us = secrets.randbits(32) or 1, 0, 0
        self.info, self.table, self.table_updates = None, None, 0
        hello = hp.encode(hp.Hello(self._session, 0))
        deadline = time.monotonic() + max(self.timeout_s, 30.0)  # the server builds the system (FMUs) first
        bare = 0  # WELCOMEs that came without an INFO

        def handshake(p: Any) -> bool:
            return isinstance(p, hp.Welcome | hp.Error | hp.Info) and p.session == self._session

        while time.monotonic() < deadline:
            self._sock.sendto(hello, self._server)
            packet = self._receive(min(deadline, time.monotonic() + 2.0), handshake)
            while isinstance(packet, hp.Info):  # just before its WELCOME
                self.info = SubjectInfo.from_values(packet.values)
                packet = self._receive(min(deadline, time.monotonic() + 2.0), handshake)
            if isinstance(packet, hp.Welcome):
                bare += self.info is None
                if self.info is not None or bare > welcomes_without_info:
                    return
                continue
            if isinstance(packet, hp.Error):
                raise LegLinkError(f"virtual leg {self.address} refused the session: {packet.code.name}")
        raise LegLinkError(f"no WELCOME from the virtual leg at {self.address}; is `kneecosim virtual-leg --port "
                           f"{self._server[1]}` running?")

    def exchange(self, torque: float, step_us: int, mode: int = hp.Mode.RUN) -> Measurement:
        """Command ``torque`` [N·m] for the next ``step_us`` µs and return what the co-simulation measured then."""
        if self._sock is None:
            raise LegLinkError("virtual leg: exchange() before open() (start the OpenSourceLeg first)")
        self._seq = hp.seq_after(self._seq)
        self.time_us += step_us
        self._sock.sendto(hp.encode(hp.Command(self._session, self._seq, self.time_us, float(torque), 0.0, 0.0,
                                               hp.Mode(mode))), self._server)
        sensors: hp.Sensors | None = None
        until = time.monotonic() + self.timeout_s
        while True:
            packet = self._receive(until, lambda p: getattr(p, "session", None) == self._session
                                   and (getattr(p, "seq", None) == self._seq or isinstance(p, hp.Info)))
            if isinstance(packet, hp.Info):  # a tuning trial's new table, just before the REPLY it goes with
                if packet.values[-1] == TABLE_LAYOUT:
                    v = packet.values
                    self.table = {phase: (v[3 * i], v[3 * i + 1], v[3 * i + 2]) for i, phase in enumerate(PHASES)}
                    self.table_updates += 1
                continue
            if packet is None:
                raise LegLinkError(f"no answer from the virtual leg at {self.address} to command {self._seq} within "
                                   f"{self.timeout_s} s")
            if isinstance(packet, hp.Error):
                raise LegLinkError(f"virtual leg {self.address}: ERROR {packet.code.name} for command {self._seq}")
            if isinstance(packet, hp.Sensors):
                sensors = packet
                continue
            assert isinstance(packet, hp.Reply)
            if sensors is None:
                raise LegLinkError(f"virtual leg {self.address}: the REPLY to command {self._seq} came without its "
                                   "SENSORS packet")
            # the reply's fields as the virtual leg fills them (docs/osl.md): the prosthesis knee and its actuator
            return Measurement(packet.device_time_us / 1e6, packet.position, packet.velocity,
                               packet.effort, packet.current, packet.voltage, packet.speed,
                               int(packet.status), dict(zip(CHANNELS, sensors.channels, strict=True)))

    def _receive(self, until: float, wanted: Callable[[Any], bool]) -> Any:
        assert self._sock is not None
        while True:
            remaining = until - time.monotonic()
            if remaining <= 0:
                return None
            self._sock.settimeout(remaining)
            try:
                data, addr = self._sock.recvfrom(2048)
            except TimeoutError:
                return None
            if addr[:2] != self._server:
                continue
            try:
                packet = hp.decode(data)
            except hp.ProtocolError:
                continue
            if wanted(packet):
                return packet

    def close(self) -> None:
        """SAFE_STOP (zero torque) and close the socket."""
        if self._sock is not None:
            self._seq = hp.seq_after(self._seq)
            try:
                self._sock.sendto(hp.encode(hp.Command(self._session, self._seq, self.time_us, 0.0, 0.0, 0.0,
                                                       hp.Mode.SAFE_STOP)), self._server)
            except OSError:
                pass
            self._sock.close()
            self._sock = None


class VirtualLeg:
    """What the actuator and the sensors share: the link, the latest measurement, and the clock.

    ``clock`` None: the controller is paced to the wall clock (``realtime``); then, from :meth:`open` to
    :meth:`close`, the thread that opened the leg (the controller's loop) runs under real-time scheduling where the
    OS grants it (:mod:`kneecosim_osl.realtime`; :attr:`realtime_scheduled`), as kneecosim's paced loops do. A
    lock-step leg is not paced, and a loop that never sleeps is no business of SCHED_FIFO."""

    def __init__(self, link: LegLink, clock: SimulatedClock | None) -> None:
        self.link, self.clock = link, clock
        self.latest: Measurement | None = None
        self.opened = False
        self.realtime_scheduled: bool | None = None
        """Whether the paced leg's thread ran under SCHED_FIFO (None: lock-step, or not opened)."""
        self._scheduling = contextlib.ExitStack()

    def open(self) -> None:
        if not self.opened:
            if self.clock is None:
                self.realtime_scheduled = self._scheduling.enter_context(realtime_scheduling())
            try:
                self.link.open()
            except BaseException:
                self._scheduling.close()  # the previous policy back
                raise
            self.opened = True
            self.latest = self.link.exchange(0.0, 0)  # the walker's state at t = 0, nothing stepped
            if self.clock is not None:
                self.clock.advance_to(0.0)

    def step(self, torque: float, step_us: int) -> Measurement:
        m = self.link.exchange(torque, step_us)
        bad = hp.Status(m.status) & (hp.Status.FAULT | hp.Status.WATCHDOG)
        if bad:  # the leg delivers zero torque from now on: a controller must not walk on as if it did not
            raise LegLinkError(f"the virtual leg at {self.link.address} reports {bad!r} at t = {m.time_s:.3f} s "
                               "(zero torque, latched until a new session)")
        self.latest = m
        if self.clock is not None:
            self.clock.advance_to(m.time_s)
        return m

    def close(self) -> None:
        if self.opened:
            try:
                self.link.close()
            finally:
                self.opened = False
                self._scheduling.close()  # the thread's previous policy back

    @property
    def info(self) -> SubjectInfo:
        """The subject's INFO of the current session (the served walker's nominal table, the body mass)."""
        if not self.opened:
            raise LegLinkError("virtual leg: subject read before the OpenSourceLeg was started")
        if self.link.info is None:
            raise LegLinkError(f"the virtual leg at {self.link.address} sent no INFO packet with its WELCOME (the "
                               "subject's nominal impedance and body mass); kneecosim virtual-leg sends one")
        return self.link.info

    def value(self, name: str) -> float:
        if self.latest is None:
            raise LegLinkError("virtual leg: read before the OpenSourceLeg was started")
        return self.latest.channels[name]


def _noop(_actuator: Any) -> None:
    """Mode entry and exit: nothing to tell a simulation."""


_CONFIGS = CONTROL_MODE_CONFIGS(
    IDLE=ControlModeConfig(entry_callback=_noop, exit_callback=_noop),
    VOLTAGE=ControlModeConfig(entry_callback=_noop, exit_callback=_noop),
    CURRENT=ControlModeConfig(entry_callback=_noop, exit_callback=_noop),
    TORQUE=ControlModeConfig(entry_callback=_noop, exit_callback=_noop),
    IMPEDANCE=ControlModeConfig(entry_callback=_noop, exit_callback=_noop),
)


class VirtualActuator(ActuatorBase):
    """The virtual subject's prosthetic knee as an SDK actuator. Units as the SDK's Dephy driver: current mA,
    voltage mV, angles rad, torques N·m; ``gear_ratio`` converts motor to joint as there. The joint angle is
    the walker's knee (flexion positive, 0 straight), so ``home()`` has nothing to find."""

    def __init__(self, leg: VirtualLeg, tag: str = "knee", gear_ratio: float = 41.5, frequency: int = 1000,
                 **kwargs: Any) -> None:
        if not isinstance(frequency, int) or frequency <= 0 or 1_000_000 % frequency or \
                (1_000_000 // frequency) % BASE_STEP_US:
            raise ValueError(f"VirtualActuator frequency = {frequency!r} Hz must divide 1000 Hz (the co-simulation "
                             "steps whole milliseconds): 1000, 500, 250, 200, 100, ...")
        super().__init__(tag=tag, gear_ratio=gear_ratio, motor_constants=VIRTUAL_CONSTANTS, frequency=frequency,
                         **kwargs)
        self._leg = leg
        self._step_us = 1_000_000 // frequency
        self._torque = 0.0  # TORQUE/CURRENT: the joint torque commanded [N·m]
        self._k = self._b = 0.0  # IMPEDANCE: joint stiffness [N·m/rad] and damping [N·m·s/rad]
        self._theta_e = 0.0  # IMPEDANCE: joint equilibrium [rad]

    @property
    def _CONTROL_MODE_CONFIGS(self) -> CONTROL_MODE_CONFIGS:  # noqa: N802 - the SDK's name
        return _CONFIGS

    def start(self) -> None:
        self._leg.open()
        self._is_open = self._is_streaming = True
        self.set_control_mode(CONTROL_MODES.VOLTAGE)  # as a Dephy starts: no torque until a mode asks for one

    def stop(self) -> None:
        self._torque = self._k = self._b = 0.0
        self._leg.close()
        self._is_open = self._is_streaming = False

    def commanded_torque(self) -> float:
        """The joint torque [N·m] this update sends: the mode's law on the last measurement."""
        m = self._leg.latest
        if self.mode is CONTROL_MODES.IMPEDANCE and m is not None:
            return self._k * (self._theta_e - m.knee_angle) - self._b * m.knee_velocity
        if self.mode in (CONTROL_MODES.TORQUE, CONTROL_MODES.CURRENT):
            return self._torque
        return 0.0

    def update(self) -> None:
        """One lock-step exchange: ``1 / frequency`` s of the co-simulation with this update's torque."""
        self._leg.step(self.commanded_torque(), self._step_us)

    def home(self, homing_voltage: int = 2000, homing_frequency: int | None = None, homing_direction: int = -1,
             output_position_offset: float = 0.0, current_threshold: int = 5000, velocity_threshold: float = 0.001,
             callback: Callable[[], None] | None = None) -> None:
        """The walker's knee angle is absolute: homing finds nothing to correct."""
        self._is_homed = True
        if callback is not None:
            callback()

    # -- commands ----------------------------------------------------------------------------------

    def set_motor_current(self, value: float) -> None:
        """[mA] at the motor: the joint torque ``value · NM_PER_MILLIAMP · gear_ratio``."""
        self._torque = value * self.MOTOR_CONSTANTS.NM_PER_MILLIAMP * self.gear_ratio

    def set_motor_torque(self, value: float) -> None:
        """[N·m] at the rotor."""
        self._torque = value * self.gear_ratio

    def set_output_torque(self, value: float) -> None:
        """[N·m] at the joint, flexion positive."""
        self._torque = float(value)

    def set_motor_voltage(self, value: float) -> None:
        """Voltage control is not simulated; 0 mV (what the SDK sends to stop) is accepted."""
        if value != 0:
            raise ValueError(f"VirtualActuator {self.tag}: motor voltage {value!r} mV; only 0 is simulated")

    def set_motor_position(self, value: float) -> None:
        """IMPEDANCE mode: the equilibrium at the motor [rad] (the SDK's ``set_output_position`` divides in)."""
        self._theta_e = (value - self.motor_zero_position) / self.gear_ratio

    def set_output_impedance(self, k: float = 100.0, b: float = 3.0) -> None:
        """Joint stiffness ``k`` [N·m/rad] and damping ``b`` [N·m·s/rad], both ≥ 0."""
        if not (math.isfinite(k) and k >= 0 and math.isfinite(b) and b >= 0):
            raise ValueError(f"VirtualActuator {self.tag}: impedance k = {k!r}, b = {b!r} must be finite and >= 0")
        self._k, self._b = float(k), float(b)

    def set_motor_impedance(self, k: float = 0.08922, b: float = 0.0038070) -> None:
        """At the motor [N·m/rad, N·m·s/rad]: the joint's ``k · gear_ratio²``, ``b · gear_ratio²``."""
        self.set_output_impedance(k * self.gear_ratio**2, b * self.gear_ratio**2)

    def _set_impedance_gains(self, k: float, b: float) -> None:
        self.set_motor_impedance(k, b)

    def set_current_gains(self, kp: float = 40, ki: float = 400, kd: float = 0, ff: float = 128) -> None:
        """The actuator FMU's current loop has its own gains; these are accepted and not used."""

    def set_position_gains(self, kp: float = 30, ki: float = 0, kd: float = 0, ff: float = 0) -> None:
        raise NotImplementedError(f"VirtualActuator {self.tag}: position control is not simulated; use impedance")

    # -- measurements ------------------------------------------------------------------------------

    def _m(self) -> Measurement:
        if self._leg.latest is None:
            raise LegLinkError(f"VirtualActuator {self.tag}: read before start()")
        return self._leg.latest

    @property
    def motor_position(self) -> float:
        return self._m().knee_angle * self.gear_ratio + self.motor_zero_position

    @property
    def output_position(self) -> float:
        return (self.motor_position - self.motor_zero_position) / self.gear_ratio

    @property
    def motor_velocity(self) -> float:
        return self._m().knee_velocity * self.gear_ratio

    @property
    def motor_voltage(self) -> float:
        return self._m().motor_voltage * 1e3

    @property
    def motor_current(self) -> float:
        return self._m().motor_current * 1e3

    @property
    def motor_torque(self) -> float:
        return self._m().knee_torque / self.gear_ratio

    @property
    def case_temperature(self) -> float:
        return 25.0  # the actuator FMU has no thermal model

    @property
    def winding_temperature(self) -> float:
        return 25.0

    @property
    def subject(self) -> SubjectInfo:
        """What the virtual leg told of its subject at the start (kneecosim's addition: a real leg's controller is
        given its user's body mass and a clinician's starting impedances): :class:`SubjectInfo`."""
        return self._leg.info

    @property
    def realtime_scheduled(self) -> bool | None:
        """Whether a paced leg's controller thread runs under SCHED_FIFO (None: lock-step, or not started)."""
        return self._leg.realtime_scheduled

    @property
    def fallen(self) -> bool:
        """Whether the virtual subject fell (kneecosim's addition: a real leg's user would say so)."""
        return self._leg.value("fallen") > 0.5

    @property
    def tuned_table(self) -> dict[str, tuple[float, float, float]] | None:
        """The table kneecosim's tuner sent last (``kneecosim tune --serve-leg``: phase → K [N·m/rad], B [N·m·s/rad],
        θe [rad]), None before its first update; :attr:`table_updates` counts them."""
        return self._leg.link.table

    @property
    def table_updates(self) -> int:
        """How many tables the tuner has sent this session."""
        return self._leg.link.table_updates

    @property
    def stopped(self) -> bool:
        """Whether the leg answered SAFE_STOP: it delivers zero torque (a tuning trial that ended stops so)."""
        m = self._leg.latest
        return m is not None and bool(hp.Status(m.status) & hp.Status.SAFE_STOP)


class VirtualEncoder(EncoderBase):
    """A joint encoder of the virtual subject: ``which`` is ``"knee"`` (the prosthesis) or ``"intact_knee"``
    (the other leg's knee, as a goniometer on it would read); position [rad], velocity [rad/s]."""

    def __init__(self, leg: VirtualLeg, tag: str = "joint_encoder_knee", which: str = "knee") -> None:
        if which not in ("knee", "intact_knee"):
            raise ValueError(f"VirtualEncoder which = {which!r} must be 'knee' or 'intact_knee'")
        super().__init__(tag=tag)
        self._leg, self._which = leg, which
        self._pos = self._vel = 0.0

    @property
    def data(self) -> Any:
        return (self._pos, self._vel)

    def start(self) -> None:
        self._leg.open()

    def stop(self) -> None:
        pass

    def update(self) -> None:
        m = self._leg.latest
        if m is None:
            raise LegLinkError(f"{self.tag}: update() before the leg started")
        if self._which == "knee":
            self._pos, self._vel = m.knee_angle, m.knee_velocity
        else:
            self._pos, self._vel = m.channels["intact_knee_angle"], m.channels["intact_knee_velocity"]

    @property
    def position(self) -> float:
        return self._pos

    @property
    def velocity(self) -> float:
        return self._vel

    @property
    def is_streaming(self) -> bool:
        return self._leg.opened


class VirtualLoadcell(LoadcellBase):
    """The prosthesis's shank load cell: ``fz`` the axial force [N], negative in compression (body weight), as an
    OSL's reads; ``fx`` the fore-aft force [N]; the planar walker has no other components (0). ``which =
    "intact"``: the same reading under the other foot (``fz`` only), e.g. to segment the intact knee's cycles."""

    def __init__(self, leg: VirtualLeg, tag: str = "loadcell", which: str = "prosthesis") -> None:
        if which not in ("prosthesis", "intact"):
            raise ValueError(f"VirtualLoadcell which = {which!r} must be 'prosthesis' or 'intact'")
        super().__init__(tag=tag)
        self._leg, self._which = leg, which
        self._fz = self._fx = 0.0

    @property
    def data(self) -> Any:
        return (self._fx, 0.0, self._fz, 0.0, 0.0, 0.0)

    def start(self) -> None:
        self._leg.open()

    def stop(self) -> None:
        pass

    def update(self) -> None:
        if self._which == "prosthesis":
            self._fz, self._fx = self._leg.value("loadcell_fz"), self._leg.value("loadcell_fx")
        else:
            self._fz = self._leg.value("intact_loadcell_fz")

    def calibrate(self) -> None:
        """A simulated load cell has no offset to remove."""

    def reset(self) -> None:
        pass

    @property
    def fx(self) -> float:
        return self._fx

    @property
    def fy(self) -> float:
        return 0.0

    @property
    def fz(self) -> float:
        return self._fz

    @property
    def mx(self) -> float:
        return 0.0

    @property
    def my(self) -> float:
        return 0.0

    @property
    def mz(self) -> float:
        return 0.0

    @property
    def is_calibrated(self) -> bool:
        return True

    @property
    def is_streaming(self) -> bool:
        return self._leg.opened


def install_clock(clock: Any) -> None:
    """Point the SDK's soft real-time loop and state machine at ``clock``: a :class:`SimulatedClock` (lock-step: the
    co-simulation's time) or the ``time`` module (the wall clock, the SDK's own)."""
    from opensourceleg.control import fsm
    from opensourceleg.utilities import softrealtimeloop

    softrealtimeloop.time = clock  # type: ignore[assignment]
    fsm.time = clock  # type: ignore[assignment]


def virtual_osl(address: str, *, frequency: int = 200, gear_ratio: float = 41.5, realtime: bool = False,
                timeout_s: float = 5.0) -> Any:
    """The SDK's ``OpenSourceLeg`` with a virtual knee: actuator ``knee``, sensors ``joint_encoder_knee``,
    ``loadcell``, and the other leg's ``intact_knee`` (an encoder) and ``intact_loadcell``, served by
    ``kneecosim virtual-leg`` at ``address``.

    ``frequency`` [Hz]: the actuator's update rate (each ``update()`` steps the co-simulation ``1 / frequency``
    s); give the SDK loop the same ``dt``. ``realtime``: leave the SDK's loop and state machine on the wall clock
    (paced) instead of the co-simulation's (lock-step, deterministic, as fast as it goes)."""
    from opensourceleg.robots.osl import OpenSourceLeg

    clock = None if realtime else SimulatedClock()
    install_clock(time if clock is None else clock)  # the SDK's own clock back after a lock-step leg
    leg = VirtualLeg(LegLink(address, timeout_s), clock)
    knee = VirtualActuator(leg, tag="knee", gear_ratio=gear_ratio, frequency=frequency)
    sensors = {"joint_encoder_knee": VirtualEncoder(leg), "loadcell": VirtualLoadcell(leg),
               "intact_knee": VirtualEncoder(leg, tag="intact_knee", which="intact_knee"),
               "intact_loadcell": VirtualLoadcell(leg, tag="intact_loadcell", which="intact")}
    return OpenSourceLeg(tag="virtual_osl", actuators={"knee": knee}, sensors=sensors)
