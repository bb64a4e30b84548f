"""``python -m kneecosim_osl.bench``: an Open Source Leg actuator as a kneecosim HIL device (``docs/osl.md``).

One side speaks kneecosim's hardware-in-the-loop protocol (``docs/hil-protocol.md``, version 1) on UDP, as
``kneecosim hil-emulator`` does, so ``kneecosim tune --actuator udp://HOST:PORT`` runs unchanged against it; the
other side drives an ``opensourceleg`` actuator (``ActuatorBase``): each RUN command's knee torque goes to
``set_output_torque`` in the SDK's current mode, then ``update()`` (where the SDK's Dephy driver reads the device
and runs its thermal and I²t checks), and the reply carries what the actuator measured: output angle and
velocity, delivered torque, motor current, voltage and speed.

Safety, both the SDK's and the project's:

- An exception from the SDK (its ``ThermalLimitException``, ``I2tLimitException``, a lost USB link, ...)
  latches FAULT: zero torque, and every reply says so until the next HELLO. Temperatures above the SDK's soft
  limits (``MOTOR_CONSTANTS.WINDING_SOFT_LIMIT``, ``CASE_SOFT_LIMIT``) set OVER_TEMPERATURE.
- ``--max-torque`` clips the command (SATURATED set while it binds).
- The watchdog of the protocol (§5): once a session has had its first command, ``--watchdog-ms`` of wall clock
  without a valid command commands zero torque and latches WATCHDOG and SAFE_STOP until the next HELLO; so does
  a SAFE_STOP command. Between HELLO and the first command the actuator gets zero torque.

Each WELCOME comes just after an INFO packet (:data:`INFO_CHANNELS`): the bench says it is an OSL actuator, with
its gear ratio and declared inertia, so that ``kneecosim tune`` does not feed forward the actuator FMU's inertia on
it (``docs/osl.md``, "Compensation").

On hardware ``--actuator dephy`` builds the SDK's ``DephyActuator`` (``--device /dev/ttyACM0``, ``--gear-ratio``);
``--actuator simulated`` drives :class:`kneecosim_osl.simulated.SimulatedActuator`, a model of the physics behind
the same SDK base class (the tests, a dry run).
"""

from __future__ import annotations

import argparse
import ipaddress
import math
import select
import signal
import socket
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import FrameType
from typing import Any

from opensourceleg.actuators.base import CONTROL_MODES, ActuatorBase

from kneecosim_osl.protocol import hil_protocol as hp
from kneecosim_osl.realtime import realtime_scheduling

INFO_CHANNELS = ("gear_ratio", "output_inertia", "max_torque", "frequency", *(f"reserved_{i}" for i in range(11)),
                 "layout")
"""The bench's INFO values, sent just before each WELCOME (``docs/osl.md``): the actuator's gear ratio, its output
inertia [kg·m²] as the actuator declares it (``output_inertia``; 0 where it declares none, as the SDK's Dephy driver),
the torque limit [N·m], the update rate [Hz], zeros kept for later values, and :data:`INFO_LAYOUT`. A master can
tell from it that the device is an OSL actuator, not kneecosim's actuator FMU (whose inertia its controller's
compensation feeds forward)."""
INFO_LAYOUT = 2.0
"""The bench's INFO ``layout`` (its last value; the virtual leg's is 1)."""
MA_TO_A = 1e-3
MV_TO_V = 1e-3
_LATCHES = hp.Status.SAFE_STOP | hp.Status.WATCHDOG | hp.Status.FAULT
_RECV_BYTES = 2048


@dataclass(frozen=True)
class BenchStats:
    """What the bench saw (counts since it started)."""

    hellos: int
    commands: int
    """Commands of the current session that were executed."""
    stale_commands: int
    malformed: int
    errors_sent: int
    watchdog_trips: int
    faults: int


def _check_ip(host: str) -> str:
    """An IPv4 address to listen on (``localhost``: 127.0.0.1); host names are not resolved."""
    if host == "localhost":
        return "127.0.0.1"
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        raise ValueError(f"osl-bench host {host!r} must be an IPv4 address such as 127.0.0.1") from None
    if ip.version != 4:
        raise ValueError(f"osl-bench host {host!r} must be an IPv4 address")
    return str(ip)


class OSLBench:
    """Serve ``actuator`` (an SDK ``ActuatorBase``, already constructed) on UDP ``host:port`` (0: a free port).

    ``watchdog_s`` [s]: wall time without commands after which the actuator gets zero torque; ``max_torque``
    [N·m]: the largest joint torque passed on; ``log``: where one-line events go (sessions, trips, faults).
    """

    def __init__(self, actuator: ActuatorBase, port: int = 0, *, host: str = "127.0.0.1", watchdog_s: float = 0.05,
                 max_torque: float = 80.0, log: Callable[[str], None] | None = None) -> None:
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ValueError(f"osl-bench port = {port!r} must be an integer in 0..65535 (0: any free port)")
        if not (isinstance(watchdog_s, int | float) and math.isfinite(watchdog_s) and 1e-3 <= watchdog_s <= 10.0):
            raise ValueError(f"osl-bench watchdog = {watchdog_s!r} s must be in 0.001..10 s")
        if not (isinstance(max_torque, int | float) and math.isfinite(max_torque) and max_torque > 0):
            raise ValueError(f"osl-bench max_torque = {max_torque!r} N·m must be a positive finite number")
        if not isinstance(actuator, ActuatorBase):
            raise TypeError(f"osl-bench actuator {actuator!r} must be an opensourceleg ActuatorBase")
        self.actuator = actuator
        self.host = _check_ip(host)
        self.watchdog_s = float(watchdog_s)
        self.max_torque = float(max_torque)
        self._log = log or (lambda _line: None)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((self.host, port))
        except OSError as e:
            self._sock.close()
            raise OSError(f"osl-bench cannot bind udp://{self.host}:{port}: {e}") from e
        self._sock.setblocking(False)
        self._stop = False
        self._counts = dict.fromkeys(BenchStats.__dataclass_fields__, 0)
        self.fault_reason: str | None = None
        """Why the bench last latched FAULT (None if it has not)."""
        self._session: int | None = None
        self._client: tuple[str, int] | None = None
        self.realtime_scheduled: bool | None = None
        """Whether :meth:`serve_forever` ran under SCHED_FIFO (None before it ran)."""
        self._reset_session()

    # -- seen from outside -------------------------------------------------------------------------

    @property
    def port(self) -> int:
        return int(self._sock.getsockname()[1])

    @property
    def address(self) -> str:
        """``udp://host:port`` as ``kneecosim tune --actuator`` takes it."""
        return f"udp://{'127.0.0.1' if self.host == '0.0.0.0' else self.host}:{self.port}"

    @property
    def stats(self) -> BenchStats:
        return BenchStats(**self._counts)

    @property
    def status(self) -> hp.Status:
        """The latched bits of the current session (SAFE_STOP, WATCHDOG, FAULT)."""
        return self._latched

    # -- life cycle --------------------------------------------------------------------------------

    def start_actuator(self) -> None:
        """Start the actuator and put it in current control at zero torque (the SDK's mode for output torque)."""
        self.actuator.start()
        self.actuator.set_control_mode(CONTROL_MODES.CURRENT)
        self.actuator.set_current_gains()  # the SDK's default current-loop gains (a Dephy needs them set)
        self._command_torque(0.0)

    def request_stop(self) -> None:
        """Ask :meth:`serve_forever` to return (safe from a signal handler)."""
        self._stop = True

    def close(self) -> None:
        """Zero torque, stop the actuator, close the socket."""
        try:
            self._command_torque(0.0)
            self.actuator.stop()
        finally:
            self._sock.close()

    def serve_forever(self, poll_s: float = 0.005) -> None:
        """Serve until :meth:`request_stop`; the watchdog is checked at least every ``poll_s`` [s]. In the calling
        thread, under real-time scheduling where the OS grants it (:mod:`kneecosim_osl.realtime`, recorded in
        :attr:`realtime_scheduled`): a device answers within its master's 2 ms deadline, and the normal scheduler
        may wake a sleeping thread milliseconds late."""
        with realtime_scheduling() as granted:
            self.realtime_scheduled = granted
            self._serve(poll_s)

    def _serve(self, poll_s: float) -> None:
        while not self._stop:
            wait = poll_s
            if self._armed and not self._latched & hp.Status.WATCHDOG:
                wait = max(0.0, min(wait, self._last_command_at + self.watchdog_s - time.monotonic()))
            try:
                readable, _, _ = select.select([self._sock], [], [], wait)
            except InterruptedError:
                continue
            if readable:
                self._drain()
            self._check_watchdog(time.monotonic())

    # -- the protocol ------------------------------------------------------------------------------

    def _reset_session(self) -> None:
        self._last_seq: int | None = None
        self._armed = False
        self._last_command_at = 0.0
        self._latched = hp.Status(0)
        self._torque = 0.0
        self._start_us = 0
        self._opened_at = time.monotonic()

    def _drain(self) -> None:
        for _ in range(256):  # bounded, so that the watchdog is checked during a flood
            try:
                data, addr = self._sock.recvfrom(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # an ICMP error queued on the socket: not a packet
                continue
            self._handle(data, addr[:2])

    def _send(self, packet: Any, addr: tuple[str, int]) -> None:
        try:
            self._sock.sendto(hp.encode(packet), addr)
        except OSError:  # the master went away; the watchdog takes care of the actuator
            pass

    def _handle(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            packet = hp.decode(data)
        except hp.ProtocolError as e:
            self._counts["malformed"] += 1
            if isinstance(e, hp.VersionError) and e.packet_type in (hp.PacketType.COMMAND, hp.PacketType.HELLO):
                self._send(hp.Error(0, 0, hp.ErrorCode.UNSUPPORTED_VERSION), addr)
                self._counts["errors_sent"] += 1
            return
        if isinstance(packet, hp.Hello):
            self._on_hello(packet, addr)
        elif isinstance(packet, hp.Command):
            self._on_command(packet, addr)

    def _device_time_us(self) -> int:
        return self._start_us + int((time.monotonic() - self._opened_at) * 1e6)

    def info_values(self) -> tuple[float, ...]:
        """The values of the bench's INFO packet (:data:`INFO_CHANNELS`)."""
        a = self.actuator
        inertia = float(getattr(a, "output_inertia", 0.0) or 0.0)  # an SDK actuator declares none
        values = (float(a.gear_ratio), inertia, self.max_torque, float(a.frequency), *[0.0] * 11, INFO_LAYOUT)
        assert len(values) == len(INFO_CHANNELS) == hp.INFO_VALUES
        return values

    def _send_welcome(self, session: int, addr: tuple[str, int]) -> None:
        # the INFO just before the WELCOME, so that a master holds it when the WELCOME arrives
        self._send(hp.Info(session, self.info_values()), addr)
        self._send(hp.Welcome(session, self._device_time_us(), hp.VERSION, hp.VERSION, int(self.watchdog_s * 1e6)),
                   addr)

    def _on_hello(self, hello: hp.Hello, addr: tuple[str, int]) -> None:
        if not hello.min_version <= hp.VERSION <= hello.max_version:
            self._send(hp.Error(hello.session, 0, hp.ErrorCode.UNSUPPORTED_VERSION), addr)
            self._counts["errors_sent"] += 1
            return
        if hello.session == self._session and addr == self._client:  # a retry: answer, do not reset the trial
            self._send_welcome(hello.session, addr)
            return
        self._session, self._client = hello.session, addr
        self._reset_session()
        self._start_us = hello.start_time_us
        self.fault_reason = None
        self._counts["hellos"] += 1
        self._command_torque(0.0)  # not armed yet: zero torque until the first command
        self._send_welcome(hello.session, addr)
        self._log(f"osl-bench: session {hello.session} from {addr[0]}:{addr[1]}")

    def _on_command(self, cmd: hp.Command, addr: tuple[str, int]) -> None:
        if self._session is None or cmd.session != self._session or addr != self._client:
            self._send(hp.Error(cmd.session, cmd.seq, hp.ErrorCode.NO_SESSION), addr)
            self._counts["errors_sent"] += 1
            return
        if self._last_seq is not None and hp.seq_age(self._last_seq, cmd.seq) >= 0:
            self._counts["stale_commands"] += 1
            return
        self._last_seq = cmd.seq
        self._counts["commands"] += 1
        self._armed = True
        self._last_command_at = time.monotonic()
        if cmd.mode is hp.Mode.SAFE_STOP:
            self._latched |= hp.Status.SAFE_STOP
        saturated = False
        if self._latched:
            self._torque = 0.0
        elif cmd.mode is hp.Mode.RUN:
            clipped = max(-self.max_torque, min(self.max_torque, cmd.effort))
            saturated = clipped != cmd.effort
            self._torque = clipped
        # HOLD keeps self._torque
        self._command_torque(self._torque)
        self._update_actuator()
        self._send(self._reply(cmd, saturated), addr)

    def _command_torque(self, torque: float) -> None:
        try:
            self.actuator.set_output_torque(torque)
        except Exception as e:  # the SDK refused (a mode, a limit, the link): nothing more may be commanded
            if torque != 0.0:
                self._fault(f"set_output_torque({torque:.6g}) failed: {type(e).__name__}: {e}")

    def _update_actuator(self) -> None:
        try:
            self.actuator.update()  # the SDK's read, thermal model and I2t check
        except Exception as e:
            self._fault(f"the actuator's update() failed: {type(e).__name__}: {e}")

    def _fault(self, reason: str) -> None:
        if self._latched & hp.Status.FAULT:
            return
        self._latched |= hp.Status.FAULT | hp.Status.SAFE_STOP
        self._torque = 0.0
        self.fault_reason = reason
        self._counts["faults"] += 1
        self._log(f"osl-bench: FAULT, zero torque: {reason}")
        try:
            self.actuator.set_output_torque(0.0)
        except Exception:  # already the fault being reported
            pass

    def _reply(self, cmd: hp.Command, saturated: bool) -> hp.Reply:
        a = self.actuator
        status = self._latched
        try:
            values = [a.output_position, a.output_velocity, a.motor_torque * a.gear_ratio, a.motor_current * MA_TO_A,
                      a.motor_voltage * MV_TO_V, a.motor_velocity]
            constants = a.MOTOR_CONSTANTS
            if a.winding_temperature > constants.WINDING_SOFT_LIMIT or a.case_temperature > constants.CASE_SOFT_LIMIT:
                status |= hp.Status.OVER_TEMPERATURE
        except Exception as e:
            self._fault(f"reading the actuator failed: {type(e).__name__}: {e}")
            values, status = [0.0] * 6, self._latched
        if not all(math.isfinite(v) and abs(v) < 3e38 for v in values):
            self._fault(f"the actuator measured non-finite values {values}")
            values, status = [0.0] * 6, self._latched
        if saturated:
            status |= hp.Status.SATURATED
        # an OSL actuator has no ball screw or slider-crank: those two fields are 0 (docs/osl.md)
        return hp.Reply(cmd.session, cmd.seq, self._device_time_us(), *values, 0.0, 0.0, status)

    def _check_watchdog(self, now: float) -> None:
        if not self._armed or self._latched & hp.Status.WATCHDOG:
            return
        quiet = now - self._last_command_at
        if quiet < self.watchdog_s:
            return
        self._latched |= hp.Status.WATCHDOG | hp.Status.SAFE_STOP
        self._torque = 0.0
        self._command_torque(0.0)
        self._update_actuator()  # so the zero reaches the device now, not at the next command
        self._counts["watchdog_trips"] += 1
        self._log(f"osl-bench: watchdog: no command for {quiet * 1e3:.1f} ms (watchdog {self.watchdog_s * 1e3:g} ms): "
                  "zero torque, latched until the next HELLO")


# ---------------------------------------------------------------------------------------------- CLI


def make_actuator(kind: str, *, port: str = "/dev/ttyACM0", gear_ratio: float = 41.5,
                  frequency: int = 1000) -> ActuatorBase:
    """The actuator the bench drives: ``dephy`` (the SDK's DephyActuator on ``port``) or ``simulated``."""
    if kind == "dephy":
        from opensourceleg.actuators.dephy import DephyActuator

        try:
            return DephyActuator(tag="knee", port=port, gear_ratio=gear_ratio, frequency=frequency)
        except Exception as e:  # flexsea's errors name neither the device nor the SDK class
            raise OSError(f"the SDK's DephyActuator on {port} could not be made: {type(e).__name__}: {e}") from e
    if kind == "simulated":
        from kneecosim_osl.simulated import SimulatedActuator

        return SimulatedActuator(tag="knee", gear_ratio=gear_ratio, frequency=frequency)
    raise ValueError(f"osl-bench --actuator {kind!r} must be one of 'dephy', 'simulated'")


def main(argv: Sequence[str] | None = None) -> int:
    """Serve until SIGINT or SIGTERM, then exit 130 or 143 as kneecosim's commands do (``docs/faults.md``); 2 for a
    bad setting, a port in use or an actuator the SDK cannot open."""
    p = argparse.ArgumentParser(prog="python -m kneecosim_osl.bench",
                                description="An Open Source Leg actuator behind kneecosim's HIL protocol.")
    p.add_argument("--host", default="127.0.0.1", help="IPv4 address to listen on (default: %(default)s)")
    p.add_argument("--port", type=int, required=True, help="UDP port to listen on (0: any free port)")
    p.add_argument("--actuator", choices=("dephy", "simulated"), default="dephy",
                   help="the SDK's DephyActuator, or the physics double (default: %(default)s)")
    p.add_argument("--device", default="/dev/ttyACM0",
                   help="the Dephy actuator's serial port (default: %(default)s)")
    p.add_argument("--gear-ratio", type=float, default=41.5, help="motor turns per joint turn (default: %(default)s)")
    p.add_argument("--frequency", type=int, default=1000, help="the actuator's update rate [Hz] (default: %(default)s)")
    p.add_argument("--watchdog-ms", type=float, default=50.0,
                   help="zero torque after this long without commands (default: %(default)s ms)")
    p.add_argument("--max-torque", type=float, default=80.0, help="joint torque limit [N·m] (default: %(default)s)")
    args = p.parse_args(argv)

    def log(line: str) -> None:
        print(line, flush=True)

    try:
        actuator = make_actuator(args.actuator, port=args.device, gear_ratio=args.gear_ratio, frequency=args.frequency)
        bench = OSLBench(actuator, args.port, host=args.host, watchdog_s=args.watchdog_ms / 1e3,
                         max_torque=args.max_torque, log=log)
    except (ValueError, TypeError, OSError, ImportError) as e:
        print(f"osl-bench: error: {e}", file=sys.stderr)
        return 2

    stopped_by: list[int] = []

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stopped_by.append(signum)  # acted on between packets, not inside one
        bench.request_stop()

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, on_signal)
    code = 0
    try:
        bench.start_actuator()
        log(f"osl-bench: serving the {args.actuator} actuator on {bench.address} (watchdog {args.watchdog_ms:g} ms, "
            f"max torque {args.max_torque:g} N·m)")
        bench.serve_forever()
    except Exception as e:  # the SDK could not start the actuator: nothing was served
        print(f"osl-bench: error: the {args.actuator} actuator: {type(e).__name__}: {e}", file=sys.stderr)
        code = 1
    finally:
        try:
            bench.close()
        except Exception as e:
            print(f"osl-bench: error: stopping the actuator failed: {type(e).__name__}: {e}", file=sys.stderr)
            code = 1
    s = bench.stats
    scheduling = {True: "SCHED_FIFO", False: "normal scheduling (SCHED_FIFO not permitted)", None: "not served"}
    log(f"osl-bench: stopped after {s.commands} commands, {s.watchdog_trips} watchdog trips, {s.faults} faults "
        f"({scheduling[bench.realtime_scheduled]})")
    return 128 + stopped_by[0] if stopped_by and not code else code


if __name__ == "__main__":
    sys.exit(main())
