"""The hardware-in-the-loop wire protocol: fixed little-endian packets over UDP (``docs/hil-protocol.md``).

Seven packet types share a 4-byte header (magic ``b"KC"``, version, type) and end with a CRC-32 of
everything before it (``zlib.crc32``, the CRC of Ethernet and zip). The master sends ``HELLO`` and then
one ``COMMAND`` per actuator step; the device answers ``WELCOME`` and one ``REPLY`` per command, or
``ERROR`` when it cannot serve a packet. A device with more sensors than a reply carries (the virtual leg of
``docs/osl.md``) sends a ``SENSORS`` packet of the same command just before each ``REPLY``, and a device with
something to tell about the session (the virtual leg: its walker's nominal impedance and body mass) an ``INFO``
packet just before each ``WELCOME``; a master that has no use for either counts it as unexpected. Every encoder
and decoder here is a pure function; a decoder raises a subclass of :class:`ProtocolError` (and nothing else)
for any byte string that is not a valid packet, so callers can drop and count bad input with one ``except``.

Physical values travel as float32 (an embedded controller's FPU is single precision; 24 bits are far
below any sensor's resolution), times as unsigned microseconds (integer arithmetic on the device,
exact 1 ms steps).
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, fields
from enum import IntEnum, IntFlag

MAGIC = b"KC"
VERSION = 1
"""The command/reply layout version this module speaks."""
HANDSHAKE_VERSION = 1
"""HELLO, WELCOME and ERROR keep this layout and this version byte in every protocol version."""

COMMAND_FIELDS = ("effort", "position", "velocity")
"""The values a command carries besides its header fields (docs/hil-protocol.md §2, COMMAND), in wire order: the
effort to deliver and the position and velocity the simulation measured. What they are of a device (kneecosim's
actuator: ``torque_command``, ``knee_angle``, ``knee_velocity``) is the master's configuration
(``kneecosim/hil_channels.py``), not the protocol's."""
REPLY_FIELDS = ("position", "velocity", "effort", "current", "voltage", "speed", "aux_0", "aux_1")
"""The values a reply carries besides its header fields and status (docs/hil-protocol.md §2, REPLY), in wire
order: measured position, velocity, delivered effort, drive current, voltage, speed and two more channels whose
meaning the device documents (kneecosim's actuator: its ball screw's force and moment arm)."""

_HEADER = struct.Struct("<2sBB")
_CRC = struct.Struct("<I")
_U32_MAX = 0xFFFF_FFFF
_U64_MAX = 0xFFFF_FFFF_FFFF_FFFF
_F32_MAX = 3.4028234663852886e38


class PacketType(IntEnum):
    """The header's type byte."""

    COMMAND = 1
    REPLY = 2
    HELLO = 3
    WELCOME = 4
    ERROR = 5
    SENSORS = 6
    INFO = 7


class Mode(IntEnum):
    """What a command asks of the device."""

    RUN = 0
    """Apply ``effort``."""
    HOLD = 1
    """Keep applying the last RUN torque; this packet's torque is ignored (a keep-alive)."""
    SAFE_STOP = 2
    """Zero torque now, latched until the next HELLO."""


class Status(IntFlag):
    """Status bits of a reply."""

    SATURATED = 0x01
    """A limit (voltage, current, screw force) binds: the delivered torque falls short of the command."""
    OVER_TEMPERATURE = 0x02
    """The device derates because of its temperature (informational)."""
    FAULT = 0x04
    """The device failed internally and delivers zero torque (latched until HELLO)."""
    WATCHDOG = 0x08
    """Commands stopped for longer than the watchdog time; zero torque (latched until HELLO)."""
    SAFE_STOP = 0x10
    """Zero torque is latched (by a SAFE_STOP command, the watchdog or a fault) until the next HELLO."""


_STATUS_ALL = int(Status.SATURATED | Status.OVER_TEMPERATURE | Status.FAULT | Status.WATCHDOG | Status.SAFE_STOP)


class ErrorCode(IntEnum):
    """Why a device refused a packet (an ERROR packet)."""

    UNSUPPORTED_VERSION = 1
    """The packet's version (or the HELLO's version range) is outside what the device speaks."""
    NO_SESSION = 2
    """A command arrived without a current session (no HELLO yet, another session id, or a device restart)."""


# ------------------------------------------------------------------------------------------ errors


class ProtocolError(ValueError):
    """A byte string is not a valid packet (base class of every decoding error)."""


class TruncatedPacketError(ProtocolError):
    """Fewer bytes than the packet type needs (or than the header)."""


class PacketLengthError(ProtocolError):
    """More bytes than the packet type has."""


class MagicError(ProtocolError):
    """The first two bytes are not ``b"KC"``: not a packet of this protocol."""


class VersionError(ProtocolError):
    """The version byte is not one this module decodes; ``version`` and ``packet_type`` say what arrived."""

    def __init__(self, message: str, version: int, packet_type: int) -> None:
        super().__init__(message)
        self.version = version
        self.packet_type = packet_type


class PacketTypeError(ProtocolError):
    """An unknown type byte, or a valid packet of another type than the decoder expects."""


class ChecksumError(ProtocolError):
    """The CRC-32 does not match the bytes: corrupted in transit or forged."""


class FieldError(ProtocolError):
    """The checksum holds but a field is invalid (non-finite value, unknown mode or status bit, padding)."""


# ------------------------------------------------------------------------------------------ packets


def _check_uint(owner: str, name: str, value: object, limit: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= limit:
        raise ValueError(f"{owner}.{name} = {value!r} must be an integer in 0..{limit}")


def _check_f32(owner: str, name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or abs(value) > _F32_MAX:
        raise ValueError(f"{owner}.{name} = {value!r} must be a finite number within the float32 range")


def _set_f32_tuple(obj: object, name: str, count: int) -> None:
    """Check that field ``name`` of the frozen ``obj`` holds ``count`` float32-range finite numbers; store them as a
    tuple of floats."""
    owner = type(obj).__name__
    values = tuple(getattr(obj, name))
    if len(values) != count:
        raise ValueError(f"{owner}.{name} has {len(values)} values; it must have {count}")
    for i, value in enumerate(values):
        _check_f32(owner, f"{name}[{i}]", value)
    object.__setattr__(obj, name, tuple(float(v) for v in values))


def _validate(obj: object, uints: dict[str, int]) -> None:
    owner = type(obj).__name__
    for f in fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        if f.name in uints:
            _check_uint(owner, f.name, value, uints[f.name])
        else:
            _check_f32(owner, f.name, value)


@dataclass(frozen=True)
class Command:
    """Master → device, one per actuator step.

    ``time_us``: the controller time [µs] at the end of the step, i.e. when the master reads the reply.
    ``effort``: what to deliver (a torque [N·m] or force [N]); ``position`` [rad or m] and ``velocity`` are what
    the simulation measured: an emulator needs them to drive its model, a real device measures its own and
    ignores them.
    """

    session: int
    seq: int
    time_us: int
    effort: float
    position: float
    velocity: float
    mode: Mode = Mode.RUN

    def values(self) -> tuple[float, float, float]:
        """``(effort, position, velocity)``: the fields of :data:`COMMAND_FIELDS`, in their order."""
        return (self.effort, self.position, self.velocity)

    def __post_init__(self) -> None:
        _validate(self, {"session": _U32_MAX, "seq": _U32_MAX, "time_us": _U64_MAX, "mode": 255})
        if self.mode not in Mode._value2member_map_:
            raise ValueError(f"Command.mode = {self.mode!r} must be one of {[m.value for m in Mode]}")
        object.__setattr__(self, "mode", Mode(self.mode))


@dataclass(frozen=True)
class Reply:
    """Device → master, answering command ``seq`` of ``session``; values as the device measured them (SI).

    ``device_time_us`` [µs] is the device's clock when it measured; ``status`` a :class:`Status` set; the values
    those of :data:`REPLY_FIELDS` (``aux_0``, ``aux_1``: as the device documents them, 0 when it has none).
    """

    session: int
    seq: int
    device_time_us: int
    position: float
    velocity: float
    effort: float
    current: float
    voltage: float
    speed: float
    aux_0: float
    aux_1: float
    status: Status = Status(0)

    def values(self) -> tuple[float, ...]:
        """The eight values of :data:`REPLY_FIELDS`, in their order."""
        return (self.position, self.velocity, self.effort, self.current, self.voltage, self.speed, self.aux_0,
                self.aux_1)

    def __post_init__(self) -> None:
        _validate(self, {"session": _U32_MAX, "seq": _U32_MAX, "device_time_us": _U64_MAX, "status": 0xFFFF})
        if self.status & ~_STATUS_ALL:
            raise ValueError(f"Reply.status = {self.status:#06x} has bits outside the defined {_STATUS_ALL:#06x}")
        object.__setattr__(self, "status", Status(self.status))


@dataclass(frozen=True)
class Hello:
    """Master → device: open ``session`` starting at controller time ``start_time_us`` [µs].

    ``min_version``..``max_version``: the command/reply versions the master speaks.
    """

    session: int
    start_time_us: int
    min_version: int = VERSION
    max_version: int = VERSION

    def __post_init__(self) -> None:
        _validate(self, {"session": _U32_MAX, "start_time_us": _U64_MAX, "min_version": 255, "max_version": 255})
        if not 1 <= self.min_version <= self.max_version:
            raise ValueError(f"Hello version range {self.min_version}..{self.max_version} must satisfy "
                             "1 <= min_version <= max_version")


@dataclass(frozen=True)
class Welcome:
    """Device → master: ``session`` is open, commands use ``version``; the device's clock reads
    ``device_time_us`` [µs]; its watchdog trips after ``watchdog_us`` [µs] without commands."""

    session: int
    device_time_us: int
    version: int
    max_version: int
    watchdog_us: int

    def __post_init__(self) -> None:
        _validate(self, {"session": _U32_MAX, "device_time_us": _U64_MAX, "version": 255, "max_version": 255,
                         "watchdog_us": _U32_MAX})
        if not 1 <= self.version <= self.max_version:
            raise ValueError(f"Welcome.version {self.version} must be in 1..max_version ({self.max_version})")


@dataclass(frozen=True)
class Error:
    """Device → master: the packet of ``session``/``seq`` (0 when unknown) was refused for ``code``;
    the device speaks command/reply versions ``min_version``..``max_version``."""

    session: int
    seq: int
    code: ErrorCode
    min_version: int = VERSION
    max_version: int = VERSION

    def __post_init__(self) -> None:
        _validate(self, {"session": _U32_MAX, "seq": _U32_MAX, "code": 255, "min_version": 255,
                         "max_version": 255})
        if self.code not in ErrorCode._value2member_map_:
            raise ValueError(f"Error.code = {self.code!r} must be one of {[c.value for c in ErrorCode]}")
        object.__setattr__(self, "code", ErrorCode(self.code))


SENSOR_CHANNELS = 8
"""How many values a :class:`Sensors` packet carries."""


@dataclass(frozen=True)
class Sensors:
    """Device → master, just before the REPLY to command ``seq`` of ``session``: ``channels``, eight more
    measurements (SI, float32 on the wire) whose meaning the device documents (the virtual leg's:
    ``docs/osl.md``); ``device_time_us`` [µs] as in the reply. An optional packet: a device that has nothing
    beyond a reply's fields never sends it."""

    session: int
    seq: int
    device_time_us: int
    channels: tuple[float, ...]

    def __post_init__(self) -> None:
        for name, limit in (("session", _U32_MAX), ("seq", _U32_MAX), ("device_time_us", _U64_MAX)):
            _check_uint("Sensors", name, getattr(self, name), limit)
        _set_f32_tuple(self, "channels", SENSOR_CHANNELS)


INFO_VALUES = 16
"""How many values an :class:`Info` packet carries."""


@dataclass(frozen=True)
class Info:
    """Device → master, just before the WELCOME to ``session`` (and before each WELCOME to a HELLO retry):
    ``values``, sixteen numbers about the session (SI, float32 on the wire) whose meaning the device documents
    (the virtual leg's: ``docs/osl.md``). A handshake packet, so its version byte is :data:`HANDSHAKE_VERSION`;
    optional: a device with nothing to tell never sends it, and a master without use for it drops it."""

    session: int
    values: tuple[float, ...]

    def __post_init__(self) -> None:
        _check_uint("Info", "session", self.session, _U32_MAX)
        _set_f32_tuple(self, "values", INFO_VALUES)


Packet = Command | Reply | Hello | Welcome | Error | Sensors | Info

# body layouts (after the header, before the CRC); padding bytes are zero and checked
_BODY = {
    PacketType.COMMAND: struct.Struct("<IIQfffB3s"),
    PacketType.REPLY: struct.Struct("<IIQffffffffH2s"),
    PacketType.HELLO: struct.Struct("<IQBB2s"),
    PacketType.WELCOME: struct.Struct("<IQBBHI"),
    PacketType.ERROR: struct.Struct("<IIBBBs"),
    PacketType.SENSORS: struct.Struct(f"<IIQ{SENSOR_CHANNELS}f4s"),
    PacketType.INFO: struct.Struct(f"<I{INFO_VALUES}f4s"),
}
_TYPE_OF = {Command: PacketType.COMMAND, Reply: PacketType.REPLY, Hello: PacketType.HELLO,
            Welcome: PacketType.WELCOME, Error: PacketType.ERROR, Sensors: PacketType.SENSORS, Info: PacketType.INFO}
_CLASS_OF = {v: k for k, v in _TYPE_OF.items()}
_VERSION_OF = {PacketType.COMMAND: VERSION, PacketType.REPLY: VERSION, PacketType.HELLO: HANDSHAKE_VERSION,
               PacketType.WELCOME: HANDSHAKE_VERSION, PacketType.ERROR: HANDSHAKE_VERSION,
               PacketType.SENSORS: VERSION, PacketType.INFO: HANDSHAKE_VERSION}

PACKET_SIZE = {t: _HEADER.size + s.size + _CRC.size for t, s in _BODY.items()}
"""Total bytes of each packet type (header + body + CRC): COMMAND 40, REPLY 60, HELLO 24, WELCOME 28, ERROR 20,
SENSORS 60, INFO 80."""
MAX_PACKET_SIZE = max(PACKET_SIZE.values())


# ------------------------------------------------------------------------------------------ encoding


def _fields_of(packet: Packet) -> tuple:
    t = _TYPE_OF[type(packet)]
    p = packet
    if t is PacketType.COMMAND:
        return (p.session, p.seq, p.time_us, p.effort, p.position, p.velocity, int(p.mode), b"\0" * 3)
    if t is PacketType.REPLY:
        return (p.session, p.seq, p.device_time_us, *p.values(), int(p.status), b"\0" * 2)
    if t is PacketType.HELLO:
        return (p.session, p.start_time_us, p.min_version, p.max_version, b"\0" * 2)
    if t is PacketType.WELCOME:
        return (p.session, p.device_time_us, p.version, p.max_version, 0, p.watchdog_us)
    if t is PacketType.SENSORS:
        return (p.session, p.seq, p.device_time_us, *p.channels, b"\0" * 4)
    if t is PacketType.INFO:
        return (p.session, *p.values, b"\0" * 4)
    return (p.session, p.seq, int(p.code), p.min_version, p.max_version, b"\0")


def encode(packet: Packet) -> bytes:
    """The wire bytes of any packet (header, body, CRC-32)."""
    t = _TYPE_OF.get(type(packet))
    if t is None:
        raise TypeError(f"cannot encode {packet!r}: not one of {[c.__name__ for c in _CLASS_OF.values()]}")
    data = _HEADER.pack(MAGIC, _VERSION_OF[t], int(t)) + _BODY[t].pack(*_fields_of(packet))
    return data + _CRC.pack(zlib.crc32(data))


def _encode_as(cls: type, packet: Packet) -> bytes:
    if not isinstance(packet, cls):
        raise TypeError(f"expected a {cls.__name__}, got {packet!r}")
    return encode(packet)


def encode_command(command: Command) -> bytes:
    """The 40 wire bytes of a :class:`Command`."""
    return _encode_as(Command, command)


def encode_reply(reply: Reply) -> bytes:
    """The 60 wire bytes of a :class:`Reply`."""
    return _encode_as(Reply, reply)


def encode_hello(hello: Hello) -> bytes:
    """The 24 wire bytes of a :class:`Hello`."""
    return _encode_as(Hello, hello)


def encode_welcome(welcome: Welcome) -> bytes:
    """The 28 wire bytes of a :class:`Welcome`."""
    return _encode_as(Welcome, welcome)


def encode_error(error: Error) -> bytes:
    """The 20 wire bytes of an :class:`Error`."""
    return _encode_as(Error, error)


# ------------------------------------------------------------------------------------------ decoding


def peek_header(data: bytes) -> tuple[int, int]:
    """``(version, type)`` of a packet after checking its length and magic only (for replying to a
    packet of an unsupported version). Raises :class:`TruncatedPacketError` or :class:`MagicError`."""
    if len(data) < _HEADER.size:
        raise TruncatedPacketError(f"packet of {len(data)} bytes is shorter than the {_HEADER.size}-byte header")
    magic, version, ptype = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise MagicError(f"packet starts with {magic!r}, not the magic {MAGIC!r}")
    return version, ptype


def decode(data: bytes) -> Packet:
    """Decode any packet. Checks, in this order: header length, magic, version, type, length, CRC, fields.

    Raises the matching :class:`ProtocolError` subclass; never anything else for a ``bytes`` argument.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise TypeError(f"decode needs bytes, got {type(data).__name__}")
    data = bytes(data)
    version, raw_type = peek_header(data)
    if raw_type not in PacketType._value2member_map_:
        # the version decides the meaning of the type byte, so judge the version first
        if version != VERSION:
            raise VersionError(f"packet version {version} is not supported (this side speaks {VERSION})",
                               version, raw_type)
        raise PacketTypeError(f"unknown packet type {raw_type} (known: {[t.value for t in PacketType]})")
    ptype = PacketType(raw_type)
    want = _VERSION_OF[ptype]
    if version != want:
        raise VersionError(f"{ptype.name} packet of version {version}; this side speaks version {want}",
                           version, raw_type)
    size = PACKET_SIZE[ptype]
    if len(data) < size:
        raise TruncatedPacketError(f"{ptype.name} packet of {len(data)} bytes; it has {size}")
    if len(data) > size:
        raise PacketLengthError(f"{ptype.name} packet of {len(data)} bytes; it has {size}")
    (crc,) = _CRC.unpack_from(data, size - _CRC.size)
    if zlib.crc32(data[: size - _CRC.size]) != crc:
        raise ChecksumError(f"{ptype.name} packet fails its CRC-32 check")
    values = list(_BODY[ptype].unpack_from(data, _HEADER.size))
    if ptype is PacketType.WELCOME:
        reserved = values.pop(4)
        if reserved:
            raise FieldError(f"WELCOME packet has reserved field {reserved}, not 0")
    else:
        pad = values.pop()
        if any(pad):
            raise FieldError(f"{ptype.name} packet has non-zero padding {pad!r}")
    if ptype is PacketType.SENSORS:
        values = [*values[:3], tuple(values[3:])]
    elif ptype is PacketType.INFO:
        values = [values[0], tuple(values[1:])]
    try:
        return _CLASS_OF[ptype](*values)
    except ValueError as e:
        raise FieldError(f"{ptype.name} packet: {e}") from None


def _decode_as(cls: type, data: bytes) -> Packet:
    p = decode(data)
    if not isinstance(p, cls):
        raise PacketTypeError(f"expected a {_TYPE_OF[cls].name} packet, got {_TYPE_OF[type(p)].name}")
    return p


def decode_command(data: bytes) -> Command:
    """Decode a COMMAND (:class:`PacketTypeError` if the bytes are another valid packet)."""
    return _decode_as(Command, data)  # type: ignore[return-value]


def decode_reply(data: bytes) -> Reply:
    """Decode a REPLY (:class:`PacketTypeError` if the bytes are another valid packet)."""
    return _decode_as(Reply, data)  # type: ignore[return-value]


def decode_hello(data: bytes) -> Hello:
    """Decode a HELLO (:class:`PacketTypeError` if the bytes are another valid packet)."""
    return _decode_as(Hello, data)  # type: ignore[return-value]


def decode_welcome(data: bytes) -> Welcome:
    """Decode a WELCOME (:class:`PacketTypeError` if the bytes are another valid packet)."""
    return _decode_as(Welcome, data)  # type: ignore[return-value]


def decode_error(data: bytes) -> Error:
    """Decode an ERROR (:class:`PacketTypeError` if the bytes are another valid packet)."""
    return _decode_as(Error, data)  # type: ignore[return-value]


def decode_sensors(data: bytes) -> Sensors:
    """Decode a SENSORS (:class:`PacketTypeError` if the bytes are another valid packet)."""
    return _decode_as(Sensors, data)  # type: ignore[return-value]


def decode_info(data: bytes) -> Info:
    """Decode an INFO (:class:`PacketTypeError` if the bytes are another valid packet)."""
    return _decode_as(Info, data)  # type: ignore[return-value]


# ------------------------------------------------------------------------------------------ helpers


def seconds_to_us(t: float) -> int:
    """A non-negative time [s] as whole microseconds (rounded to nearest), as the packets carry it."""
    if not (isinstance(t, (int, float)) and math.isfinite(t) and 0.0 <= t <= _U64_MAX / 1e6):
        raise ValueError(f"time {t!r} s must be finite and in 0..{_U64_MAX / 1e6:.6g} s to travel as microseconds")
    return int(round(t * 1e6))


def seq_after(seq: int, n: int = 1) -> int:
    """The sequence number ``n`` after ``seq`` (u32, wrapping)."""
    return (seq + n) & _U32_MAX


def seq_age(newest: int, seq: int) -> int:
    """How many sequence numbers ``seq`` lies before ``newest`` (0 = same; negative = ``seq`` is newer).

    Wrap-safe: u32 distances below 2**31 count as older, the rest as newer.
    """
    d = (newest - seq) & _U32_MAX
    return d if d < 0x8000_0000 else d - (1 << 32)
