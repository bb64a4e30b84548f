"""The UDP hardware adapter: a :class:`kneecosim.cosim.hardware.HardwareAdapter` that reaches a device over UDP.

``HILAdapter("udp://127.0.0.1:5005", name="actuator", channels=...)`` has the inputs and outputs its
:class:`HILChannels` name: which component input each command value carries and which output each reply value
(and the SATURATED status bit) is, plus a few link outputs. With the application's channels
(``kneecosim/hil_channels.py``) those are the actuator FMU's, so a system swaps the FMU for hardware by
configuration only (``udp = "udp://127.0.0.1:5005"`` instead of ``fmu = "actuator.fmu"``; the ``udp`` source kind
is registered by :mod:`kneecosim.cosim.system`). Without channels the outputs are the reply's fields
(:data:`kneecosim.cosim.hil_protocol.REPLY_FIELDS`, then ``saturated``) and the inputs ``effort_command``,
``sim_position``, ``sim_velocity``. The protocol is ``docs/hil-protocol.md``.

Each :meth:`HILAdapter.step` sends one command and waits up to ``deadline_s`` for the reply with its
sequence number. A reply that does not come in time leaves the previous outputs in place (held,
``hil_held = 1``) for at most ``max_hold_steps`` consecutive steps; the next miss faults the adapter:
it commands SAFE_STOP (three times, UDP may lose one), stops sending, outputs zero torque from then on
and records the reason. A device that reports FAULT, WATCHDOG or SAFE_STOP, or answers with an ERROR
(no session, unsupported version), faults it too. The fault latches until the next :meth:`setup`.
Choose ``deadline_s * (max_hold_steps + 1)`` below the device's watchdog time (announced in the
handshake, :attr:`HILAdapter.device_watchdog_s`) so the adapter gives up before the device does.

Every datagram that arrives is classified and counted (:class:`HILCounters`); only a well-formed reply
from the device's address, of this session, answering the command being waited for, is used.
"""

from __future__ import annotations

import importlib
import ipaddress
import math
import secrets
import socket
import time
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from kneecosim.checks import check_int, check_number
from kneecosim.cosim.component import ComponentError, DeviceUnavailable, SystemConfigError
from kneecosim.cosim.hil_protocol import (
    COMMAND_FIELDS,
    REPLY_FIELDS,
    VERSION,
    Command,
    Error,
    ErrorCode,
    Hello,
    Info,
    Mode,
    Packet,
    ProtocolError,
    Reply,
    Status,
    Welcome,
    decode,
    encode,
    seconds_to_us,
    seq_after,
    seq_age,
)

LINK_OUTPUTS = ("hil_held", "hil_faulted", "hil_round_trip")
"""Outputs after the channels': 1 while the outputs are held values, 1 once faulted, and the last reply's round trip
[s]."""
SATURATED = "saturated"
"""The reply source of :attr:`HILChannels.outputs` that is the SATURATED status bit (1 while set, else 0)."""

_HISTORY = 4096  # sequence numbers remembered for classifying late and duplicate replies
_STOP_COPIES = 3
_RECV_BYTES = 2048


@dataclass(frozen=True)
class HILChannels:
    """What the protocol's values are to the component: its configuration, not the protocol's.

    ``inputs``: the component's three inputs, carried as a command's ``effort``, ``position``, ``velocity``
    (:data:`~kneecosim.cosim.hil_protocol.COMMAND_FIELDS`, in that order; default ``effort_command``,
    ``sim_position``, ``sim_velocity``: an input and an output cannot share a name). ``outputs``: ``(output, source)``
    pairs in the component's output order, a source being a reply field
    (:data:`~kneecosim.cosim.hil_protocol.REPLY_FIELDS`) or :data:`SATURATED` (a field may feed several outputs
    or none). ``zero_at_fault``: the outputs set to 0 once the adapter has faulted (the effort the device no
    longer delivers); the others keep the last reply's values."""

    inputs: tuple[str, ...] = ("effort_command", "sim_position", "sim_velocity")
    outputs: tuple[tuple[str, str], ...] = tuple((f, f) for f in REPLY_FIELDS) + ((SATURATED, SATURATED),)
    zero_at_fault: tuple[str, ...] = ("effort", "current", "voltage", SATURATED)

    def __post_init__(self) -> None:
        object.__setattr__(self, "inputs", tuple(self.inputs))
        object.__setattr__(self, "outputs", tuple((str(o), str(s)) for o, s in self.outputs))
        object.__setattr__(self, "zero_at_fault", tuple(self.zero_at_fault))
        if len(self.inputs) != len(COMMAND_FIELDS):
            raise ValueError(f"HILChannels inputs {self.inputs} must name {len(COMMAND_FIELDS)} inputs (a "
                             f"command's {', '.join(COMMAND_FIELDS)})")
        names = [*self.inputs, *(o for o, _ in self.outputs), *LINK_OUTPUTS]
        bad = [n for n in names if not n.isidentifier()]
        twice = sorted({n for n in names if names.count(n) > 1})
        if bad or twice:
            raise ValueError(f"HILChannels: names must be identifiers, once each (bad: {bad}, repeated: {twice}; "
                             f"{list(LINK_OUTPUTS)} are the adapter's own)")
        sources = (*REPLY_FIELDS, SATURATED)
        unknown = [s for _, s in self.outputs if s not in sources]
        if unknown:
            raise ValueError(f"HILChannels outputs' sources {unknown} are unknown; a source is one of {list(sources)}")
        missing = sorted(set(self.zero_at_fault) - {o for o, _ in self.outputs})
        if missing:
            raise ValueError(f"HILChannels zero_at_fault names {missing}, which are not outputs")

    @property
    def output_names(self) -> tuple[str, ...]:
        """The channels' outputs, in order (the adapter's outputs are these and then :data:`LINK_OUTPUTS`)."""
        return tuple(o for o, _ in self.outputs)


@dataclass(frozen=True)
class HILCounters:
    """Packet counts of one trial (since :meth:`HILAdapter.setup`).

    Once in-flight replies have been collected (:meth:`HILAdapter.drain`):
    ``sent == answered + timeouts`` and ``timeouts == late + lost``.
    """

    sent: int
    """RUN commands sent (one per step until the adapter faults)."""
    answered: int
    """Commands whose reply arrived before the deadline."""
    timeouts: int
    """Steps whose reply did not arrive before the deadline (the outputs were held or the adapter faulted)."""
    late: int
    """Replies that arrived after their deadline (counted when they arrive, and then dropped)."""
    lost: int
    """Replies never seen: ``timeouts - late``."""
    out_of_order: int
    """Replies that arrived after the reply to a newer command."""
    duplicate: int
    """Replies to a command whose reply had already arrived (duplicated or replayed)."""
    unexpected: int
    """Well-formed packets answering nothing sent: another sender, session, type, or an unknown sequence number."""
    malformed: int
    """Datagrams that failed to decode (garbage, truncated, wrong version, bad checksum, bad field)."""
    device_errors: int
    """ERROR packets from the device."""
    held_steps: int
    """Steps whose outputs were held values."""
    safe_stops: int
    """SAFE_STOP commands sent (at a fault and at close)."""
    safe_stop_replies: int
    """Replies to SAFE_STOP commands (not waited for)."""

    def as_dict(self) -> dict[str, int]:
        """The counts by name, e.g. for a trial's results table."""
        return asdict(self)


@dataclass(frozen=True)
class UDPAddress:
    """A device address: IPv4 ``host`` (dotted quad) and ``port`` 1..65535."""

    host: str
    port: int

    def __str__(self) -> str:
        return f"udp://{self.host}:{self.port}"

    @property
    def is_loopback(self) -> bool:
        return ipaddress.ip_address(self.host).is_loopback


def parse_udp_address(address: str) -> UDPAddress:
    """Parse ``udp://HOST:PORT``. HOST is an explicit unicast IPv4 address or ``localhost`` (which means
    127.0.0.1; no name is looked up, so a typo cannot send torque commands to another machine)."""
    if not isinstance(address, str):
        raise ValueError(f"HIL address {address!r} must be a string 'udp://HOST:PORT'")
    scheme, sep, rest = address.partition("://")
    if not sep or scheme.lower() != "udp":
        raise ValueError(f"HIL address {address!r} must start with 'udp://' (e.g. udp://127.0.0.1:5005)")
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise ValueError(f"HIL address {address!r} must be 'udp://HOST:PORT' with both parts")
    if any(c in rest for c in "/?#@[]"):
        raise ValueError(f"HIL address {address!r} must be just 'udp://HOST:PORT' (no path, query, user or IPv6)")
    if not port_text.isdigit() or not 1 <= int(port_text) <= 65535:
        raise ValueError(f"HIL address {address!r}: port {port_text!r} must be an integer in 1..65535")
    if host.lower() == "localhost":
        host = "127.0.0.1"
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        raise ValueError(f"HIL address {address!r}: host {host!r} must be an IPv4 address (such as 127.0.0.1) or "
                         "'localhost'; host names are not resolved") from None
    if ip.version != 4 or ip.is_unspecified or ip.is_multicast or str(ip) == "255.255.255.255":
        raise ValueError(f"HIL address {address!r}: host {host!r} must be one device's unicast IPv4 address "
                         "(not 0.0.0.0, broadcast or multicast)")
    return UDPAddress(str(ip), int(port_text))


def device_info(address: str, timeout_s: float = 1.0) -> tuple[float, ...] | None:
    """The INFO values the device at ``address`` (``udp://HOST:PORT``) sends with its WELCOME
    (``docs/hil-protocol.md``, INFO), or None if it sends none (the emulator) or does not answer within
    ``timeout_s`` [s] (the trial's own handshake then reports it). It opens a session of its own with no command,
    which the device's next HELLO replaces (nothing is driven: a device delivers zero torque before its first
    command)."""
    device = parse_udp_address(address)
    session = secrets.randbits(32) or 1
    info: tuple[float, ...] | None = None
    deadline = time.monotonic() + check_number("device_info timeout_s", timeout_s, 0.0, low_open=True, unit="s")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1" if device.is_loopback else "0.0.0.0", 0))
        sock.sendto(encode(Hello(session, 0)), (device.host, device.port))
        while (remaining := deadline - time.monotonic()) > 0:
            sock.settimeout(remaining)
            try:
                data, addr = sock.recvfrom(_RECV_BYTES)
            except (TimeoutError, OSError):  # nothing in time, or an ICMP error: no device there
                return info
            try:
                packet = decode(data)
            except ProtocolError:
                continue
            if addr[:2] != (device.host, device.port) or getattr(packet, "session", None) != session:
                continue
            if isinstance(packet, Info):
                info = packet.values
            elif isinstance(packet, Welcome | Error):  # the INFO comes before its WELCOME, or never
                return info
    return info


class HILAdapter:
    """A UDP device speaking the HIL protocol, as a component (:class:`kneecosim.cosim.hardware.HardwareAdapter`).

    ``address``: ``udp://HOST:PORT`` of the device; ``name``: the component's name in the system; ``channels``:
    its inputs and outputs (:class:`HILChannels`; default: the protocol's field names);
    ``deadline_s`` [s]: how long a step waits for its reply; ``max_hold_steps``: how many consecutive
    steps may hold the last reply before the adapter faults; ``handshake_timeout_s`` [s]: how long
    :meth:`setup` tries to reach the device; ``local_port``: the adapter's own UDP port (0: any).
    """

    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    parameters: tuple[str, ...] = ()
    """A device keeps its parameters itself; none are set over the link."""
    input_start: tuple[float, ...] = (0.0, 0.0, 0.0)
    faulted_output: str = "hil_faulted"
    """The output that reads 1 once the adapter has faulted (:class:`kneecosim.cosim.hardware.HardwareAdapter`)."""
    paced: bool = True
    """A device keeps its own clock: runs on it are paced to the wall clock."""

    def __init__(self, address: str = "udp://127.0.0.1:5005", name: str = "device", *,
                 channels: HILChannels | None = None, deadline_s: float = 0.002, max_hold_steps: int = 20,
                 handshake_timeout_s: float = 1.0, local_port: int = 0) -> None:
        if not isinstance(name, str) or not name.isidentifier():
            raise ValueError(f"component name {name!r} must be an identifier (letters, digits, _)")
        self.name = name
        channels = HILChannels() if channels is None else channels
        if not isinstance(channels, HILChannels):
            raise ValueError(f"HILAdapter channels = {channels!r} must be a HILChannels")
        self.channels = channels
        self.inputs = channels.inputs
        self.outputs = channels.output_names + LINK_OUTPUTS
        n = len(channels.outputs)
        sources = (*REPLY_FIELDS, SATURATED)
        self._source = np.array([sources.index(s) for _, s in channels.outputs], dtype=np.intp)
        self._zero = np.array([self.outputs.index(o) for o in channels.zero_at_fault], dtype=np.intp)
        self._held, self._faulted_at, self._round_trip = n, n + 1, n + 2
        self._reply = np.zeros(len(sources))
        self.address = parse_udp_address(address)
        self.deadline_s = check_number("HILAdapter deadline_s", deadline_s, 0.0, low_open=True, unit="s")
        self.handshake_timeout_s = check_number("HILAdapter handshake_timeout_s", handshake_timeout_s, 0.0,
                                                low_open=True, unit="s")
        self.max_hold_steps = check_int("HILAdapter max_hold_steps", max_hold_steps, 0)
        self.local_port = check_int("HILAdapter local_port", local_port, 0, 65535, hint="0: any")
        self._device = (self.address.host, self.address.port)
        self._sock: socket.socket | None = None
        self._session: int | None = None
        self._closed = False
        self._u = np.zeros(len(self.inputs))
        self._y = np.zeros(len(self.outputs))
        self.device_watchdog_s: float | None = None
        """The device's watchdog time [s] from the handshake."""
        self._reset_trial()

    # -- state seen from outside -----------------------------------------------------------------

    @property
    def faulted(self) -> bool:
        """True once the adapter has given up on the device (latched until :meth:`setup`)."""
        return self._fault_reason is not None

    @property
    def fault_reason(self) -> str | None:
        """Why the adapter faulted (``None`` while it has not)."""
        return self._fault_reason

    @property
    def fault_time(self) -> float | None:
        """Simulation time [s] at the end of the step in which the adapter faulted."""
        return self._fault_time

    @property
    def counters(self) -> HILCounters:
        """The packet counts so far (a frozen snapshot)."""
        c = self._c
        return HILCounters(lost=c["timeouts"] - c["late"], **c)

    def link_counters(self) -> dict[str, int]:
        """:attr:`counters` by name (:class:`kneecosim.cosim.hardware.HardwareAdapter`)."""
        return self.counters.as_dict()

    # -- life cycle ------------------------------------------------------------------------------

    def _reset_trial(self) -> None:
        self._c = {k: 0 for k in HILCounters.__dataclass_fields__ if k != "lost"}
        self._seq = 0
        self._waiting: OrderedDict[int, bool] = OrderedDict()  # seq -> awaited (RUN) or not (SAFE_STOP)
        self._arrived: OrderedDict[int, None] = OrderedDict()
        self._newest_arrived: int | None = None
        self._holding = 0
        self._fault_reason: str | None = None
        self._fault_time: float | None = None
        self._t_end: float | None = None
        self._awaiting: int | None = None
        self._last_time_us = 0
        self._y[:] = 0.0

    def setup(self, start_time: float, parameters: Mapping[str, float]) -> None:
        """Open a session with the device (HELLO/WELCOME) starting at ``start_time`` [s]; resets the counts.

        Raises :class:`kneecosim.cosim.component.ComponentError` if the device does not answer within
        ``handshake_timeout_s`` or refuses the protocol version.
        """
        if self._closed:
            raise ComponentError(f"HILAdapter {self.name!r}: setup() after close()")
        if parameters:
            raise ValueError(f"HILAdapter {self.name!r} takes no parameters (a device keeps its own); got "
                             f"{sorted(parameters)}")
        try:
            start_us = seconds_to_us(start_time)
        except ValueError as e:
            raise ValueError(f"HILAdapter {self.name!r}: start_time: {e}") from None
        if self._sock is None:
            self._sock = self._open_socket()
        self._reset_trial()
        self._last_time_us = start_us
        self._discard_queued()
        session = secrets.randbits(32) or 1
        hello = encode(Hello(session, start_us))
        self._session = session
        deadline = time.perf_counter() + self.handshake_timeout_s
        retry = self.handshake_timeout_s / 5  # UDP may lose a HELLO or its WELCOME
        welcome: Welcome | None = None
        while welcome is None and time.perf_counter() < deadline:
            self._send(hello)
            welcome = self._await_welcome(session, min(deadline, time.perf_counter() + retry))
        if welcome is None:
            self._session = None
            raise DeviceUnavailable(
                f"HILAdapter {self.name!r}: no WELCOME from {self.address} within {self.handshake_timeout_s} s; "
                f"is the device (or 'kneecosim hil-emulator --port {self.address.port}') running?"
            )
        if welcome.version != VERSION:
            self._session = None
            raise ComponentError(f"HILAdapter {self.name!r}: device {self.address} chose protocol version "
                                 f"{welcome.version}; this adapter speaks {VERSION}")
        self.device_watchdog_s = welcome.watchdog_us / 1e6

    def _open_socket(self) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind(("127.0.0.1" if self.address.is_loopback else "0.0.0.0", self.local_port))
        except OSError as e:
            s.close()
            raise ComponentError(f"HILAdapter {self.name!r}: cannot bind local UDP port {self.local_port}: {e}") \
                from e
        return s

    def _discard_queued(self) -> None:
        # datagrams of an earlier session belong to no one; they are not this trial's to count
        assert self._sock is not None
        self._sock.setblocking(False)
        try:
            while True:
                self._sock.recvfrom(_RECV_BYTES)
        except OSError:  # BlockingIOError: nothing (more) queued
            pass

    def _await_welcome(self, session: int, until: float) -> Welcome | None:
        while True:
            got = self._receive(until)
            if got is None:
                return None
            packet = self._vet(*got)
            if isinstance(packet, Welcome) and packet.session == session:
                return packet
            if isinstance(packet, Error) and packet.session in (session, 0) and \
                    packet.code is ErrorCode.UNSUPPORTED_VERSION:
                self._c["device_errors"] += 1
                self._session = None
                raise ComponentError(
                    f"HILAdapter {self.name!r}: device {self.address} speaks protocol versions "
                    f"{packet.min_version}..{packet.max_version}; this adapter speaks {VERSION}"
                )
            if packet is not None:
                self._c["unexpected"] += 1

    def close(self) -> None:
        """Command SAFE_STOP (if a session is open and healthy) and close the socket (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._sock is not None:
            if self._session is not None and not self.faulted:
                self._send_safe_stop(1)
            self._sock.close()
            self._sock = None

    def __enter__(self) -> HILAdapter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the hot path ----------------------------------------------------------------------------

    def set_inputs(self, values: np.ndarray) -> None:
        """The command's values, in the order of :attr:`inputs` (``effort``, ``position``, ``velocity`` on the wire)."""
        self._u[:] = values

    def step(self, t: float, h: float) -> None:
        """Send the command for ``[t, t + h]`` and wait for its reply (see the module doc for misses)."""
        if self._session is None or self._sock is None:
            raise ComponentError(f"HILAdapter {self.name!r}: step() before setup()")
        if self.faulted:
            self._collect(0.0)  # keep counting what still arrives
            return
        self._t_end = t + h
        effort, position, velocity = (float(x) for x in self._u)
        try:
            cmd = Command(self._session, seq_after(self._seq), seconds_to_us(t + h), effort, position, velocity,
                          Mode.RUN)
        except ValueError as e:
            raise ComponentError(f"HILAdapter {self.name!r} at t = {t:.9g} s: inputs "
                                 f"{dict(zip(self.inputs, self._u.tolist(), strict=True))} cannot be sent: {e}") \
                from None
        self._seq = cmd.seq
        self._last_time_us = cmd.time_us
        self._remember_waiting(cmd.seq, awaited=True)
        sent_at = time.perf_counter()
        self._send(encode(cmd))
        self._c["sent"] += 1
        reply = self._await_reply(cmd.seq, sent_at + self.deadline_s)
        y = self._y
        if reply is None:
            self._c["timeouts"] += 1
            if self.faulted:  # the device refused the session while we waited
                return
            self._holding += 1
            if self._holding > self.max_hold_steps:
                self._fault(f"no reply from {self.address} for {self._holding} consecutive steps "
                            f"(deadline {self.deadline_s * 1e3:g} ms each, at most {self.max_hold_steps} held)")
            else:
                self._c["held_steps"] += 1
                y[self._held] = 1.0  # hil_held: the other outputs keep the last reply's values
            return
        self._holding = 0
        r = self._reply
        r[:-1] = reply.values()
        r[-1] = 1.0 if reply.status & Status.SATURATED else 0.0
        n = len(self._source)
        y[:n] = r[self._source]
        y[self._held] = y[self._faulted_at] = 0.0
        y[self._round_trip] = time.perf_counter() - sent_at
        bad = reply.status & (Status.FAULT | Status.WATCHDOG | Status.SAFE_STOP)
        if bad:
            self._fault(f"device {self.address} reports {bad!r} (status {int(reply.status):#06x})")

    def get_outputs(self) -> np.ndarray:
        """The outputs in the order of :attr:`outputs` (a view the next step overwrites)."""
        return self._y

    def drain(self, duration_s: float = 0.05) -> HILCounters:
        """Receive for ``duration_s`` [s] so that replies still in flight are counted; returns the counts."""
        if self._sock is not None:
            self._collect(time.perf_counter() + max(0.0, duration_s))
        return self.counters

    # -- receiving -------------------------------------------------------------------------------

    def _send(self, data: bytes) -> None:
        assert self._sock is not None
        try:
            self._sock.sendto(data, self._device)
        except OSError:  # an unreachable device shows up as missing replies, which are handled
            pass

    def _receive(self, until: float) -> tuple[bytes, tuple[str, int]] | None:
        """One datagram, or None once ``until`` (perf_counter) has passed with nothing queued."""
        sock = self._sock
        assert sock is not None
        while True:
            remaining = until - time.perf_counter()
            try:
                if remaining > 0:
                    sock.settimeout(remaining)
                else:
                    sock.setblocking(False)
                data, addr = sock.recvfrom(_RECV_BYTES)
                return data, addr[:2]
            except (TimeoutError, BlockingIOError):
                return None
            except InterruptedError:
                continue
            except OSError:  # an ICMP error queued on the socket: not a datagram, keep listening
                if remaining <= 0:
                    return None

    def _vet(self, data: bytes, addr: tuple[str, int]) -> Packet | None:
        """The decoded packet if it is well formed and from the device; otherwise count it and return None."""
        try:
            packet = decode(data)
        except ProtocolError:
            self._c["malformed"] += 1
            return None
        if addr != self._device:
            self._c["unexpected"] += 1
            return None
        return packet

    def _await_reply(self, seq: int, until: float) -> Reply | None:
        self._awaiting = seq
        try:
            while True:
                got = self._receive(until)
                if got is None:
                    return None
                reply = self._classify(*got)
                if reply is not None:
                    return reply
                if self.faulted:
                    return None
        finally:
            self._awaiting = None

    def _collect(self, until: float) -> None:
        while self._receive_one(until):
            pass

    def _receive_one(self, until: float) -> bool:
        got = self._receive(until)
        if got is None:
            return False
        self._classify(*got)
        return True

    def _classify(self, data: bytes, addr: tuple[str, int]) -> Reply | None:
        """Count one datagram; return it only if it is the reply being waited for (``self._awaiting``)."""
        packet = self._vet(data, addr)
        if packet is None:
            return None
        c = self._c
        if isinstance(packet, Error) and packet.session == self._session:
            c["device_errors"] += 1
            if not self.faulted:
                why = "has no session for us (restarted?)" if packet.code is ErrorCode.NO_SESSION else \
                    f"refuses our protocol version {VERSION} (it speaks {packet.min_version}..{packet.max_version})"
                self._fault(f"device {self.address} {why}: ERROR {packet.code.name} for command {packet.seq}")
            return None
        if not isinstance(packet, Reply) or packet.session != self._session:
            c["unexpected"] += 1
            return None
        seq = packet.seq
        if seq in self._arrived:
            c["duplicate"] += 1
            return None
        awaited = self._waiting.pop(seq, None)
        if awaited is None:  # never sent, or older than the adapter remembers
            c["unexpected"] += 1
            return None
        self._arrived[seq] = None
        if len(self._arrived) > _HISTORY:
            self._arrived.popitem(last=False)
        if self._newest_arrived is not None and seq_age(self._newest_arrived, seq) > 0:
            c["out_of_order"] += 1
        else:
            self._newest_arrived = seq
        if not awaited:
            c["safe_stop_replies"] += 1
            return None
        if seq != self._awaiting:
            c["late"] += 1
            return None
        c["answered"] += 1
        return packet

    def _remember_waiting(self, seq: int, awaited: bool) -> None:
        self._waiting[seq] = awaited
        if len(self._waiting) > _HISTORY:
            self._waiting.popitem(last=False)

    # -- faults ----------------------------------------------------------------------------------

    def _send_safe_stop(self, copies: int) -> None:
        effort, position, velocity = 0.0, *(float(x) if math.isfinite(x) else 0.0 for x in self._u[1:])
        for _ in range(copies):
            self._seq = seq_after(self._seq)
            self._remember_waiting(self._seq, awaited=False)
            # the last command's time: a SAFE_STOP does not advance the device's clock
            self._send(encode(Command(self._session or 0, self._seq, self._last_time_us, effort, position, velocity,
                                      Mode.SAFE_STOP)))
            self._c["safe_stops"] += 1

    def _fault(self, reason: str) -> None:
        self._fault_reason = reason
        self._fault_time = self._t_end
        self._send_safe_stop(_STOP_COPIES)
        y = self._y
        y[self._zero] = 0.0
        y[self._held], y[self._faulted_at] = 0.0, 1.0

    def __repr__(self) -> str:
        return f"HILAdapter({str(self.address)!r}, name={self.name!r})"


# ---------------------------------------------------------------------------------------------- registry


_OPTIONS = ("channels", "deadline_s", "max_hold_steps", "handshake_timeout_s", "local_port")


def _channels(value: object) -> HILChannels | None:
    """A ``channels`` option: a :class:`HILChannels`, ``"module:attribute"`` naming one (a system file's), or None."""
    if value is None or isinstance(value, HILChannels):
        return value
    module, sep, attr = value.partition(":") if isinstance(value, str) else ("", "", "")
    if not (sep and module and attr):
        raise ValueError(f"channels = {value!r} must be a HILChannels or 'module:attribute' naming one")
    try:
        found = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as e:
        raise ValueError(f"channels = {value!r}: {e}") from None
    if not isinstance(found, HILChannels):
        raise ValueError(f"channels = {value!r} names {found!r}, not a HILChannels")
    return found


def udp_source(name: str, value: str, base_dir: Path, options: Mapping[str, Any]) -> HILAdapter:
    """The ``udp`` component source of :mod:`kneecosim.cosim.system`: ``udp = "udp://HOST:PORT"`` with ``options``
    among ``channels`` (:class:`HILChannels`, or ``"module:attribute"`` naming one), ``deadline_s``,
    ``max_hold_steps``, ``handshake_timeout_s``, ``local_port``."""
    unknown = sorted(set(options) - set(_OPTIONS))
    if unknown:
        raise SystemConfigError(f"component {name!r}: udp options {unknown} are unknown; allowed: {list(_OPTIONS)}")
    try:
        kwargs = dict(options)
        kwargs["channels"] = _channels(kwargs.get("channels"))
        return HILAdapter(value, name=name, **kwargs)
    except ValueError as e:
        raise SystemConfigError(f"component {name!r}: {e}") from e
