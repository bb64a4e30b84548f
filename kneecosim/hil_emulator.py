"""A hardware emulator: the actuator FMU served behind the HIL protocol on UDP, with injectable faults.

It plays the embedded motor controller of ``docs/hil-protocol.md`` so that :class:`kneecosim.cosim.hil.HILAdapter`
is tested end to end on loopback, and so that a trial can run "on hardware" before the hardware exists.

The device's clock is driven by the commands: each command carries the controller time at which the
master reads the reply, and the emulator integrates its FMU from its own time to that time with the
command held (one ``fmi2DoStep``), which is exactly what an in-process ``doStep(t, h)`` does. A command
whose time is not ahead of the device's steps nothing; one more than ``max_step_s`` ahead is a fault
(rather than integrating for minutes on one packet). A lost command therefore just makes the next one
step twice as far. The knee angle and velocity it reports are the ones the command carried (an
emulator has no encoder).

Injected faults apply to REPLY packets only (the handshake must work for a test to start):
``loss`` drops a reply with that probability, ``delay_ms + U(0, jitter_ms)`` delays it (replies are
queued, so a delayed reply never holds up the next command), ``duplicate`` sends it twice.

The watchdog: once a session has seen its first command, ``watchdog_s`` of wall clock without a valid
command trips it. The device then commands its model zero torque, integrates it over the watchdog
time (the time that really passed, so its current is back at zero) and latches ``WATCHDOG |
SAFE_STOP``: every later reply carries those bits and zero torque is applied until the next HELLO.

Run in a thread (``with HILEmulator(...) as emu:`` in tests) or as a process (:func:`main`, the
``kneecosim hil-emulator`` command), which stops cleanly on SIGINT or SIGTERM.
"""

from __future__ import annotations

import argparse
import heapq
import ipaddress
import math
import os
import random
import select
import socket
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from kneecosim.checks import check_int, check_number
from kneecosim.cosim.component import ComponentError
from kneecosim.cosim.hil_protocol import (
    VERSION,
    Command,
    Error,
    ErrorCode,
    Hello,
    Mode,
    PacketType,
    ProtocolError,
    Reply,
    Status,
    VersionError,
    Welcome,
    decode,
    encode,
    seconds_to_us,
    seq_age,
)
from kneecosim.cosim.realtime import realtime_scheduling
from kneecosim.fmus.locations import DEFAULT_FMU_DIR
from kneecosim.hil_channels import ACTUATOR_OUTPUTS, COMMAND_CHANNELS
from kneecosim.stopping import EXIT_INTERRUPTED, EXIT_TERMINATED, Terminated, signals_stop

DEVICE_INPUTS = COMMAND_CHANNELS
"""The FMU inputs a command's ``effort``, ``position``, ``velocity`` drive (:mod:`kneecosim.hil_channels`)."""
DEVICE_OUTPUTS = ACTUATOR_OUTPUTS
"""The FMU outputs a reply carries after the command's position and velocity (``saturated``: the status bit)."""
DEFAULT_FMU = DEFAULT_FMU_DIR / "actuator.fmu"
_LATCHES = Status.SAFE_STOP | Status.WATCHDOG | Status.FAULT
_RECV_BYTES = 2048  # anything longer than a packet is malformed anyway; the excess is cut by the kernel


@dataclass(frozen=True)
class EmulatorStats:
    """What the emulator saw and injected (counts since it started)."""

    hellos: int
    """HELLO packets accepted (each opens a session)."""
    commands: int
    """Valid commands of the current session that were executed."""
    replies_sent: int
    """Replies put on the wire (a duplicated reply counts once here)."""
    replies_dropped: int
    """Replies dropped by the injected loss."""
    replies_delayed: int
    """Replies held back by an injected delay > 0."""
    replies_duplicated: int
    """Replies sent a second time by the injected duplication."""
    stale_commands: int
    """Commands not newer than the last executed one (duplicated, reordered or replayed): dropped."""
    malformed: int
    """Datagrams that failed to decode (garbage, truncated, wrong version, bad checksum, bad field)."""
    unexpected: int
    """Valid packets a device does not take (replies, welcomes, errors)."""
    errors_sent: int
    """ERROR packets sent (unsupported version, command without a session)."""
    watchdog_trips: int
    """Times the watchdog tripped."""
    faults: int
    """Times the device latched FAULT (model failure, non-finite output, controller time jump)."""


def _check_host(host: str) -> str:
    if host == "localhost":  # as the adapter takes it (docs/hil-protocol.md, section 1): loopback, not resolved
        return "127.0.0.1"
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        raise ValueError(f"HILEmulator host {host!r} must be an IPv4 address such as 127.0.0.1") from None
    if ip.version != 4 or ip.is_multicast or str(ip) == "255.255.255.255":
        raise ValueError(f"HILEmulator host {host!r} must be a unicast IPv4 address (0.0.0.0 serves every interface)")
    return str(ip)


class HILEmulator:
    """Serve the actuator FMU at ``fmu_path`` on UDP ``host:port`` (``port=0``: a free port, see :attr:`port`).

    ``loss`` [0, 1): probability of dropping a reply; ``delay_ms``, ``jitter_ms`` [ms]: each reply
    leaves ``delay_ms + U(0, jitter_ms)`` after its command; ``duplicate`` [0, 1): probability of
    sending a reply twice; ``seed``: for the injection's random numbers (``None``: fresh).
    ``watchdog_s`` [s]: wall time without commands after which the device goes to zero torque.
    ``parameters``: FMU parameters of the emulated device (names as the FMU's). ``max_step_s`` [s]:
    the largest step of the device's clock one command may ask for.
    """

    def __init__(self, fmu_path: str | os.PathLike[str] = DEFAULT_FMU, port: int = 0, *, host: str = "127.0.0.1",
                 loss: float = 0.0, delay_ms: float = 0.0, jitter_ms: float = 0.0, duplicate: float = 0.0,
                 seed: int | None = None, watchdog_s: float = 0.05, parameters: Mapping[str, float] | None = None,
                 max_step_s: float = 1.0) -> None:
        check_int("HILEmulator port", port, 0, 65535, hint="0: any free port")
        self.host = _check_host(host)
        self._requested_port = port
        for what, value in (("loss", loss), ("duplicate", duplicate)):
            check_number(f"HILEmulator {what}", value, 0.0, 1.0, high_open=True, what="a probability")
        self.loss, self.duplicate = float(loss), float(duplicate)
        self.delay_s = check_number("HILEmulator delay_ms", delay_ms, 0.0, unit="ms") / 1e3
        self.jitter_s = check_number("HILEmulator jitter_ms", jitter_ms, 0.0, unit="ms") / 1e3
        self.watchdog_s = check_number("HILEmulator watchdog_s", watchdog_s, 0.0, low_open=True, unit="s")
        self.max_step_s = check_number("HILEmulator max_step_s", max_step_s, 0.0, low_open=True, unit="s")
        if not 1e-4 <= self.watchdog_s <= 4294.0:
            raise ValueError(f"HILEmulator watchdog_s = {watchdog_s!r} must be in 1e-4..4294 s (sent as u32 µs)")
        self._rng = random.Random(seed)
        self.parameters = dict(parameters or {})

        from kneecosim.cosim.fmu_component import FMUComponent  # here, so that add_arguments() stays cheap for the CLI

        self._fmu = FMUComponent(fmu_path, "actuator")
        missing = [n for n in DEVICE_INPUTS if n not in self._fmu.inputs] + \
                  [n for n in DEVICE_OUTPUTS if n not in self._fmu.outputs]
        if missing:
            self._fmu.close()
            raise ValueError(f"FMU {str(fmu_path)!r} is not an actuator: it lacks {missing} (inputs "
                             f"{list(self._fmu.inputs)}, outputs {list(self._fmu.outputs)})")
        unknown = sorted(set(self.parameters) - set(self._fmu.parameters))
        if unknown:
            self._fmu.close()
            raise ValueError(f"HILEmulator parameters {unknown} are not parameters of {str(fmu_path)!r}; its "
                             f"parameters are {list(self._fmu.parameters)}")
        self._in_index = [self._fmu.inputs.index(n) for n in DEVICE_INPUTS]
        self._out_index = [self._fmu.outputs.index(n) for n in DEVICE_OUTPUTS]
        self._u = np.zeros(len(self._fmu.inputs))
        self._u[:] = self._fmu.input_start
        try:
            self._fmu.setup(0.0, self.parameters)  # bad parameters fail here, not at the first HELLO
        except BaseException:
            self._fmu.close()
            raise

        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sock: socket.socket | None = None
        self.on_session: Callable[[int, tuple[str, int]], None] | None = None
        """Called (on the serving thread) when a client opens a session: ``(session, (host, port))``."""
        self._wake_r, self._wake_w = socket.socketpair()
        self._pending: list[tuple[float, int, bytes, tuple[str, int]]] = []
        self._pending_n = 0
        self._counts = dict.fromkeys(EmulatorStats.__dataclass_fields__, 0)
        self._closed = False
        self.fault_reason: str | None = None
        """Why the device last latched FAULT (``None`` if it has not)."""
        self._new_session(None, None, 0)

    # -- life cycle ------------------------------------------------------------------------------

    def bind(self) -> None:
        """Open the UDP socket (done by :meth:`start`/:meth:`serve_forever`; call early to learn :attr:`port`)."""
        if self._closed:
            raise RuntimeError("HILEmulator: cannot bind after stop()")
        if self._sock is not None:
            return
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)  # fuzzing bursts must not overflow it
            s.bind((self.host, self._requested_port))
        except OSError as e:
            s.close()
            raise OSError(f"HILEmulator cannot bind udp://{self.host}:{self._requested_port}: {e}") from e
        s.setblocking(False)
        self._sock = s

    @property
    def port(self) -> int:
        """The UDP port served (bound: the real one even when 0 was asked)."""
        self.bind()
        assert self._sock is not None
        return int(self._sock.getsockname()[1])

    @property
    def address(self) -> str:
        """``udp://host:port`` as :class:`kneecosim.cosim.hil.HILAdapter` takes it (0.0.0.0 is given as 127.0.0.1)."""
        host = "127.0.0.1" if self.host == "0.0.0.0" else self.host
        return f"udp://{host}:{self.port}"

    def start(self) -> HILEmulator:
        """Serve in a daemon thread; returns ``self``."""
        if self._thread is not None:
            raise RuntimeError("HILEmulator already started")
        self.bind()
        self._thread = threading.Thread(target=self.serve_forever, name=f"hil-emulator:{self.port}", daemon=True)
        self._thread.start()
        return self

    def request_stop(self) -> None:
        """Ask :meth:`serve_forever` to return (safe from a signal handler or another thread)."""
        self._stop.set()
        try:
            self._wake_w.send(b"\0")
        except OSError:  # already closed or full: the loop's poll timeout still notices
            pass

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop serving, join the thread, close the socket and the FMU (idempotent)."""
        self.request_stop()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                raise RuntimeError(f"HILEmulator thread did not stop within {timeout_s} s")
        self._close()

    def _close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._sock is not None:
            self._sock.close()
        self._wake_r.close()
        self._wake_w.close()
        self._fmu.close()

    def __enter__(self) -> HILEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- state seen from outside -----------------------------------------------------------------

    @property
    def stats(self) -> EmulatorStats:
        """A consistent snapshot of the counts."""
        with self._lock:
            return EmulatorStats(**self._counts)

    @property
    def status(self) -> Status:
        """The latched status bits of the current session (SAFE_STOP, WATCHDOG, FAULT)."""
        with self._lock:
            return self._latched

    @property
    def applied_torque_command(self) -> float:
        """The torque command [N·m] the device applies to its model now (0 once latched)."""
        with self._lock:
            return self._torque

    @property
    def outputs(self) -> dict[str, float]:
        """The model's outputs after the last step, by name (SI)."""
        with self._lock:
            if self._closed:
                raise RuntimeError("HILEmulator.outputs after stop(): the model is closed")
            y = self._fmu.get_outputs()
            return {n: float(y[i]) for n, i in zip(DEVICE_OUTPUTS, self._out_index, strict=True)}

    # -- the loop --------------------------------------------------------------------------------

    def serve_forever(self) -> None:
        """Serve until :meth:`request_stop` (or :meth:`stop`); in the calling thread, under real-time scheduling
        where the OS grants it, since a device answers within its slot
        (:func:`kneecosim.cosim.realtime.realtime_scheduling`)."""
        with realtime_scheduling():
            self._serve()

    def _serve(self) -> None:
        self.bind()
        sock = self._sock
        assert sock is not None
        while not self._stop.is_set():
            now = time.monotonic()
            wait = 0.05
            if self._pending:
                wait = min(wait, self._pending[0][0] - now)
            if self._armed and not self._latched & Status.WATCHDOG:
                wait = min(wait, self._last_command_at + self.watchdog_s - now)
            try:
                readable, _, _ = select.select([sock, self._wake_r], [], [], max(wait, 0.0))
            except (OSError, ValueError):  # closed under us by stop()
                return
            if self._wake_r in readable:
                self._wake_r.recv(64)
            if sock in readable:
                self._drain(sock)
            self._release_due(sock, time.monotonic())
            self._check_watchdog(time.monotonic())

    def _drain(self, sock: socket.socket) -> None:
        for _ in range(256):  # bounded so that due replies and the watchdog are served during a flood
            try:
                data, addr = sock.recvfrom(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. an ICMP error queued on the socket: not a packet
                continue
            with self._lock:
                self._handle(sock, data, addr, time.monotonic())

    def _count(self, key: str, n: int = 1) -> None:
        self._counts[key] += n

    def _send_now(self, sock: socket.socket, packet: Hello | Welcome | Error | Reply, addr: tuple[str, int]) -> None:
        try:
            sock.sendto(encode(packet), addr)
        except OSError:  # the peer went away; a device does not care
            pass

    def _handle(self, sock: socket.socket, data: bytes, addr: tuple[str, int], now: float) -> None:
        try:
            packet = decode(data)
        except ProtocolError as e:
            self._count("malformed")
            if isinstance(e, VersionError) and e.packet_type in (PacketType.COMMAND, PacketType.HELLO):
                self._send_now(sock, Error(0, 0, ErrorCode.UNSUPPORTED_VERSION), addr)
                self._count("errors_sent")
            return
        if isinstance(packet, Hello):
            self._on_hello(sock, packet, addr)
        elif isinstance(packet, Command):
            self._on_command(sock, packet, addr, now)
        else:
            self._count("unexpected")

    def _new_session(self, session: int | None, client: tuple[str, int] | None, start_us: int) -> None:
        self._session = session
        self._client = client
        self._last_seq: int | None = None
        self._time_us = start_us
        self._armed = False
        self._last_command_at = 0.0
        self._latched = Status(0)
        self._torque = 0.0
        self._pending.clear()  # replies of an old session are never delivered into a new one

    def _on_hello(self, sock: socket.socket, hello: Hello, addr: tuple[str, int]) -> None:
        if not hello.min_version <= VERSION <= hello.max_version:
            self._send_now(sock, Error(hello.session, 0, ErrorCode.UNSUPPORTED_VERSION), addr)
            self._count("errors_sent")
            return
        if hello.session == self._session and addr == self._client:
            # a retried HELLO (its WELCOME was slow or lost): answer again, do not reset a running trial
            self._send_now(sock, Welcome(hello.session, self._time_us, VERSION, VERSION,
                                         seconds_to_us(self.watchdog_s)), addr)
            return
        self._new_session(hello.session, addr, hello.start_time_us)
        self.fault_reason = None
        self._u[:] = self._fmu.input_start
        try:
            self._fmu.setup(hello.start_time_us / 1e6, self.parameters)
        except (ComponentError, ValueError) as e:
            self._fault(f"model set-up failed: {e}")
        self._count("hellos")
        self._send_now(sock, Welcome(hello.session, self._time_us, VERSION, VERSION,
                                     seconds_to_us(self.watchdog_s)), addr)
        if self.on_session is not None:
            self.on_session(hello.session, addr)

    def _fault(self, reason: str) -> None:
        self._latched |= Status.FAULT | Status.SAFE_STOP
        self._torque = 0.0
        self.fault_reason = reason
        self._count("faults")

    def _on_command(self, sock: socket.socket, cmd: Command, addr: tuple[str, int], now: float) -> None:
        if self._session is None or cmd.session != self._session or addr != self._client:
            self._send_now(sock, Error(cmd.session, cmd.seq, ErrorCode.NO_SESSION), addr)
            self._count("errors_sent")
            return
        if self._last_seq is not None and seq_age(self._last_seq, cmd.seq) >= 0:
            self._count("stale_commands")
            return
        self._last_seq = cmd.seq
        self._count("commands")
        self._armed = True
        self._last_command_at = now
        if cmd.mode is Mode.SAFE_STOP:
            self._latched |= Status.SAFE_STOP
        if self._latched:
            self._torque = 0.0
        elif cmd.mode is Mode.RUN:
            self._torque = cmd.effort
        # HOLD keeps self._torque
        dt_us = max(cmd.time_us - self._time_us, 0)
        if dt_us > seconds_to_us(self.max_step_s) and not self._latched & Status.FAULT:
            self._fault(f"command {cmd.seq} asks to step the device clock by {dt_us / 1e6:.6g} s "
                        f"(more than max_step_s = {self.max_step_s} s)")
        self._step_model(self._torque, cmd.position, cmd.velocity, dt_us)
        self._queue_reply(sock, self._reply(cmd), addr, now)

    def _step_model(self, torque: float, angle: float, velocity: float, dt_us: int) -> None:
        """Hold the inputs and integrate the model ``dt_us`` µs; after a FAULT only the clock moves."""
        if not self._latched & Status.FAULT:
            u = self._u
            u[self._in_index[0]], u[self._in_index[1]], u[self._in_index[2]] = torque, angle, velocity
            try:
                self._fmu.set_inputs(u)
                if dt_us > 0:
                    self._fmu.step(self._time_us / 1e6, dt_us / 1e6)
            except ComponentError as e:
                self._fault(f"model step failed: {e}")
        self._time_us += dt_us

    def _reply(self, cmd: Command) -> Reply:
        y = self._fmu.get_outputs()
        v = [float(y[i]) for i in self._out_index]
        if not all(math.isfinite(x) and abs(x) < 3e38 for x in v):
            if not self._latched & Status.FAULT:
                self._fault(f"model output non-finite or out of range: {dict(zip(DEVICE_OUTPUTS, v, strict=True))}")
            v = [0.0] * len(v)
        if self._latched & Status.FAULT:
            # a failed device delivers nothing; its model's last values cannot be trusted
            for i in (0, 1, 2, 4, 6):
                v[i] = 0.0
        status = self._latched | (Status.SATURATED if v[6] > 0.5 else Status(0))
        return Reply(cmd.session, cmd.seq, self._time_us, cmd.position, cmd.velocity, *v[:6], status)

    def _queue_reply(self, sock: socket.socket, reply: Reply, addr: tuple[str, int], now: float) -> None:
        rng = self._rng
        # draw all three every time so a seed gives the same faults whatever the settings
        lost, extra, dup = rng.random() < self.loss, rng.random() * self.jitter_s, rng.random() < self.duplicate
        if lost:
            self._count("replies_dropped")
            return
        data = encode(reply)
        copies = 2 if dup else 1
        if dup:
            self._count("replies_duplicated")
        delay = self.delay_s + extra
        self._count("replies_sent")
        if delay <= 0:
            for _ in range(copies):
                self._sendto(sock, data, addr)
            return
        self._count("replies_delayed")
        for _ in range(copies):
            self._pending_n += 1
            heapq.heappush(self._pending, (now + delay, self._pending_n, data, addr))

    @staticmethod
    def _sendto(sock: socket.socket, data: bytes, addr: tuple[str, int]) -> None:
        try:
            sock.sendto(data, addr)
        except OSError:
            pass

    def _release_due(self, sock: socket.socket, now: float) -> None:
        with self._lock:
            while self._pending and self._pending[0][0] <= now:
                _, _, data, addr = heapq.heappop(self._pending)
                self._sendto(sock, data, addr)

    def _check_watchdog(self, now: float) -> None:
        with self._lock:
            if not self._armed or self._latched & Status.WATCHDOG:
                return
            if now - self._last_command_at < self.watchdog_s:
                return
            self._latched |= Status.WATCHDOG | Status.SAFE_STOP
            self._torque = 0.0
            self._count("watchdog_trips")
            # zero torque over the time that passed, so the model's current has decayed as a real one would
            u = self._u
            self._step_model(0.0, float(u[self._in_index[1]]), float(u[self._in_index[2]]),
                             seconds_to_us(self.watchdog_s))


# ---------------------------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``kneecosim hil-emulator`` (for the project's CLI to reuse)."""
    parser.add_argument("--fmu", default=str(DEFAULT_FMU), help="the actuator FMU to serve (default: %(default)s)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="IPv4 address (or localhost) to listen on (default: %(default)s)")
    parser.add_argument("--port", type=int, required=True, help="UDP port to listen on (0: any free port)")
    parser.add_argument("--loss", type=float, default=0.0, help="probability of dropping a reply (default: 0)")
    parser.add_argument("--delay-ms", type=float, default=0.0, help="delay of every reply in ms (default: 0)")
    parser.add_argument("--jitter-ms", type=float, default=0.0,
                        help="extra random delay, uniform in [0, J] ms (default: 0)")
    parser.add_argument("--duplicate", type=float, default=0.0, help="probability of sending a reply twice")
    parser.add_argument("--seed", type=int, default=None, help="seed of the injected faults")
    parser.add_argument("--watchdog-ms", type=float, default=50.0,
                        help="zero torque after this long without commands (default: %(default)s ms)")


def run(args: argparse.Namespace) -> int:
    """Serve as configured by :func:`add_arguments` until SIGINT/SIGTERM, then print the statistics and raise
    ``KeyboardInterrupt`` (SIGINT) or :class:`kneecosim.stopping.Terminated` (SIGTERM), as every command stopped
    by a signal does (its caller prints one line and exits 130 or 143)."""
    emulator = HILEmulator(args.fmu, args.port, host=args.host, loss=args.loss, delay_ms=args.delay_ms,
                           jitter_ms=args.jitter_ms, duplicate=args.duplicate, seed=args.seed,
                           watchdog_s=args.watchdog_ms / 1e3)

    emulator.on_session = lambda session, addr: print(f"hil-emulator: session {session} from {addr[0]}:{addr[1]}",
                                                      flush=True)
    try:
        # a signal is raised after the loop returns, not from its handler mid-reply; the socket is closed after it
        with signals_stop(emulator.request_stop, "hil-emulator"):
            emulator.bind()
            print(f"hil-emulator: serving {args.fmu} on {emulator.address} (loss {emulator.loss:g}, delay "
                  f"{args.delay_ms:g} ms, jitter {args.jitter_ms:g} ms, watchdog {args.watchdog_ms:g} ms)", flush=True)
            emulator.serve_forever()
            s = emulator.stats
            print(f"hil-emulator: stopped after {s.commands} commands, {s.replies_sent} replies "
                  f"({s.replies_dropped} dropped), {s.malformed} malformed packets, {s.watchdog_trips} watchdog "
                  "trips", flush=True)
    finally:
        emulator.stop()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m kneecosim.hil_emulator --port P [...]``: serve until SIGINT/SIGTERM; returns the exit code."""
    parser = argparse.ArgumentParser(prog="kneecosim hil-emulator",
                                     description="Serve the actuator FMU behind the HIL protocol on UDP.")
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except Terminated:
        print("hil-emulator: terminated (SIGTERM)", file=sys.stderr)
        return EXIT_TERMINATED
    except KeyboardInterrupt:
        print("hil-emulator: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (ValueError, OSError, ComponentError) as e:
        print(f"hil-emulator: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
