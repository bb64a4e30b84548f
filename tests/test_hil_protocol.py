"""The HIL wire protocol: round trips, the specific error for each kind of bad packet, fuzzing."""

from __future__ import annotations

import random
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

from kneecosim.cosim import hil_protocol as hp
from kneecosim.cosim.hil_protocol import (
    MAGIC,
    PACKET_SIZE,
    ChecksumError,
    Command,
    Error,
    ErrorCode,
    FieldError,
    Hello,
    Info,
    MagicError,
    Mode,
    PacketLengthError,
    PacketType,
    PacketTypeError,
    ProtocolError,
    Reply,
    Sensors,
    Status,
    TruncatedPacketError,
    VersionError,
    Welcome,
    decode,
    encode,
)

F32 = [float(np.float32(x)) for x in (0.0, 1.5, -0.25, 3.0e38, -1.0e-38, 123.125)]  # exact in float32


def _samples() -> list[hp.Packet]:
    return [
        Command(0xDEADBEEF, 0, 0, 0.0, 0.0, 0.0),
        Command(1, 0xFFFF_FFFF, 0xFFFF_FFFF_FFFF_FFFF, F32[3], -0.25, 123.125, Mode.SAFE_STOP),
        Command(7, 42, 1_000, -12.5, 0.5, -3.75, Mode.HOLD),
        Reply(7, 42, 1_000, *F32[:6], 123.125, 0.0490417480468750, Status(0)),
        Reply(0xFFFF_FFFF, 1, 2**40, *F32[::-1], -1.0, 2.0,
              Status.SATURATED | Status.OVER_TEMPERATURE | Status.FAULT | Status.WATCHDOG | Status.SAFE_STOP),
        Hello(99, 0),
        Hello(0xFFFF_FFFF, 2**63, 1, 7),
        Welcome(99, 123, 1, 3, 50_000),
        Error(99, 12, ErrorCode.NO_SESSION),
        Error(0, 0, ErrorCode.UNSUPPORTED_VERSION, 2, 5),
        Sensors(7, 42, 1_000, (*F32, -1.0, 2.0)),
        Info(7, (*F32, *F32[::-1], -1.0, 2.0, 0.5, 0.0)),
    ]


@pytest.mark.parametrize("packet", _samples(), ids=lambda p: type(p).__name__)
def test_round_trip_every_packet_type(packet: hp.Packet) -> None:
    data = encode(packet)
    assert len(data) == PACKET_SIZE[hp._TYPE_OF[type(packet)]]
    assert data[:2] == MAGIC
    assert decode(data) == packet
    typed_decode = {Command: hp.decode_command, Reply: hp.decode_reply, Hello: hp.decode_hello,
                    Welcome: hp.decode_welcome, Error: hp.decode_error, Sensors: hp.decode_sensors,
                    Info: hp.decode_info}[type(packet)]
    typed_encode = {Command: hp.encode_command, Reply: hp.encode_reply, Hello: hp.encode_hello,
                    Welcome: hp.encode_welcome, Error: hp.encode_error, Sensors: hp.encode,
                    Info: hp.encode}[type(packet)]
    assert typed_encode(packet) == data
    assert typed_decode(data) == packet


def test_documented_sizes_and_crc() -> None:
    assert {t.name: n for t, n in PACKET_SIZE.items()} == \
        {"COMMAND": 40, "REPLY": 60, "HELLO": 24, "WELCOME": 28, "ERROR": 20, "SENSORS": 60, "INFO": 80}
    assert zlib.crc32(b"123456789") == 0xCBF43926  # the check value the document gives implementers
    # the layouts docs/hil-protocol.md gives, field by field, so a C implementation written from it interoperates
    layouts = [
        (Command(0x01020304, 5, 6_000, 1.5, -0.5, 2.0, Mode.HOLD),
         struct.pack("<2sBBIIQfffB3x", b"KC", 1, 1, 0x01020304, 5, 6_000, 1.5, -0.5, 2.0, 1)),
        (Reply(9, 5, 7_000, 0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 0.25, Status.SATURATED | Status.WATCHDOG),
         struct.pack("<2sBBIIQ8fH2x", b"KC", 1, 2, 9, 5, 7_000, 0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 0.25, 0x09)),
        (Hello(9, 123, 1, 4), struct.pack("<2sBBIQBB2x", b"KC", 1, 3, 9, 123, 1, 4)),
        (Welcome(9, 456, 1, 2, 50_000), struct.pack("<2sBBIQBBHI", b"KC", 1, 4, 9, 456, 1, 2, 0, 50_000)),
        (Error(9, 5, ErrorCode.NO_SESSION, 1, 3), struct.pack("<2sBBIIBBBx", b"KC", 1, 5, 9, 5, 2, 1, 3)),
        (Sensors(9, 5, 7_000, (0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 0.25)),
         struct.pack("<2sBBIIQ8f4x", b"KC", 1, 6, 9, 5, 7_000, 0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 0.25)),
        (Info(9, tuple(float(i) / 4 for i in range(16))),
         struct.pack("<2sBBI16f4x", b"KC", 1, 7, 9, *(float(i) / 4 for i in range(16)))),
    ]
    for packet, body in layouts:
        assert encode(packet) == body + struct.pack("<I", zlib.crc32(body)), type(packet).__name__


def test_example_in_the_document_is_what_the_encoder_produces() -> None:
    doc = (Path(__file__).resolve().parents[1] / "docs" / "hil-protocol.md").read_text()
    example = doc.split("<!-- example-command -->", 1)[1].split("```")[1].split()
    assert bytes.fromhex("".join(example)) == encode(Command(0x12345678, 1, 1000, 10.0, 0.25, -1.5, Mode.RUN))


def test_floats_travel_as_float32() -> None:
    c = Command(1, 2, 3, 0.1, 1 / 3, -2 / 3)
    d = decode(encode(c))
    assert d.effort == pytest.approx(0.1, rel=1e-7) and d.effort != 0.1
    assert d.effort == float(np.float32(0.1))
    assert encode(d) == encode(c)


def test_typed_decoder_rejects_other_type() -> None:
    with pytest.raises(PacketTypeError, match="expected a REPLY packet, got COMMAND"):
        hp.decode_reply(encode(_samples()[0]))
    with pytest.raises(TypeError, match="expected a Command"):
        hp.encode_command(Hello(1, 2))  # type: ignore[arg-type]


@pytest.mark.parametrize("bad, match", [
    (dict(seq=-1), "seq"), (dict(seq=2**32), "seq"), (dict(time_us=-5), "time_us"), (dict(session=1.0), "session"),
    (dict(effort=float("nan")), "effort"), (dict(position=float("inf")), "position"),
    (dict(velocity=1e39), "velocity"), (dict(mode=3), "mode"), (dict(seq=True), "seq"),
])
def test_constructing_an_invalid_packet_names_the_field(bad: dict, match: str) -> None:
    fields = dict(session=1, seq=2, time_us=3, effort=0.0, position=0.0, velocity=0.0, mode=0)
    fields.update(bad)
    with pytest.raises(ValueError, match=match):
        Command(**fields)


def _with_crc(body: bytes) -> bytes:
    return body + struct.pack("<I", zlib.crc32(body))


def test_each_bad_packet_raises_its_specific_error() -> None:
    good = encode(_samples()[3])  # a REPLY
    with pytest.raises(TruncatedPacketError):
        decode(b"")
    with pytest.raises(TruncatedPacketError):
        decode(b"KC\x01")
    for n in range(4, len(good)):
        with pytest.raises(TruncatedPacketError):
            decode(good[:n])
    with pytest.raises(PacketLengthError):
        decode(good + b"\0")
    with pytest.raises(MagicError):
        decode(b"XX" + good[2:])
    with pytest.raises(VersionError) as e:
        decode(good[:2] + b"\x02" + good[3:])
    assert (e.value.version, e.value.packet_type) == (2, PacketType.REPLY)
    with pytest.raises(VersionError):
        decode(_with_crc(b"KC\x00\x03" + encode(Hello(1, 2))[4:-4]))
    with pytest.raises(PacketTypeError):
        decode(b"KC\x01\x09" + good[4:])
    for i in range(4, len(good)):  # any single flipped bit after the header
        for bit in (0, 7):
            corrupted = bytearray(good)
            corrupted[i] ^= 1 << bit
            with pytest.raises(ChecksumError):
                decode(bytes(corrupted))


def test_valid_checksum_with_invalid_fields_is_a_field_error() -> None:
    nan = struct.pack("<f", float("nan"))
    cmd = encode(Command(1, 2, 3, 0.0, 0.0, 0.0))[:-4]
    with pytest.raises(FieldError, match="effort"):
        decode(_with_crc(cmd[:20] + nan + cmd[24:]))
    with pytest.raises(FieldError, match="mode"):
        decode(_with_crc(cmd[:32] + b"\x07" + cmd[33:]))
    with pytest.raises(FieldError, match="padding"):
        decode(_with_crc(cmd[:33] + b"\x00\x01\x00"))
    rep = encode(_samples()[3])[:-4]
    with pytest.raises(FieldError, match="status"):
        decode(_with_crc(rep[:52] + struct.pack("<H", 0x8000) + rep[54:]))
    hello = encode(Hello(1, 2))[:-4]
    with pytest.raises(FieldError, match="version range"):
        decode(_with_crc(hello[:16] + b"\x03\x02" + hello[18:]))


def test_decoders_raise_only_protocol_errors_on_random_bytes() -> None:
    rng = random.Random(1234)
    valid = [encode(p) for p in _samples()]
    decoders = (decode, hp.decode_command, hp.decode_reply, hp.decode_hello, hp.decode_welcome, hp.decode_error)
    kinds: dict[str, int] = {}
    decoded = 0
    for i in range(6000):
        r = i % 3
        if r == 0:  # pure noise
            data = rng.randbytes(rng.randrange(0, 80))
        elif r == 1:  # a valid header so the decoder goes deeper, noise after it
            t = rng.choice(list(PacketType))
            data = b"KC\x01" + bytes([t]) + rng.randbytes(PACKET_SIZE[t] - 4 + rng.choice((-1, 0, 0, 0, 1)))
        else:  # a valid packet with a few random bytes changed, or its CRC recomputed over the damage
            data = bytearray(rng.choice(valid))
            for _ in range(rng.randrange(1, 4)):
                data[rng.randrange(len(data))] = rng.randrange(256)
            if rng.random() < 0.5:
                data = bytearray(_with_crc(bytes(data[:-4])))
            data = bytes(data)
        for dec in decoders:
            try:
                dec(data)
                decoded += 1
            except ProtocolError as e:
                kinds[type(e).__name__] = kinds.get(type(e).__name__, 0) + 1
    # every error kind was reached, so the fuzzing went past the header checks
    assert set(kinds) >= {"TruncatedPacketError", "PacketLengthError", "MagicError", "VersionError",
                          "ChecksumError", "FieldError", "PacketTypeError"}
    assert decoded > 0  # recomputed CRCs over harmless changes give valid packets, which decode


def test_sequence_arithmetic_wraps() -> None:
    assert hp.seq_after(0xFFFF_FFFF) == 0
    assert hp.seq_age(5, 3) == 2 and hp.seq_age(3, 5) == -2
    assert hp.seq_age(1, 0xFFFF_FFFF) == 2  # 0xFFFFFFFF came just before 1
    assert hp.seconds_to_us(0.001) == 1000 and hp.seconds_to_us(2.0000004) == 2_000_000
    with pytest.raises(ValueError, match="time -1"):
        hp.seconds_to_us(-1.0)


def test_sensors_needs_eight_finite_channels() -> None:
    with pytest.raises(ValueError, match="Sensors.channels has 7 values; it must have 8"):
        Sensors(1, 1, 0, (0.0,) * 7)
    with pytest.raises(ValueError, match=r"Sensors.channels\[2\] = nan must be a finite number"):
        Sensors(1, 1, 0, (0.0, 0.0, float("nan"), 0.0, 0.0, 0.0, 0.0, 0.0))


def test_an_info_packet_needs_sixteen_finite_values() -> None:
    with pytest.raises(ValueError, match=r"Info.values has 3 values; it must have 16"):
        Info(1, (1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match=r"Info.values\[15\] = inf"):
        Info(1, (*[0.0] * 15, float("inf")))
    with pytest.raises(FieldError, match="INFO packet has non-zero padding"):
        decode(_with_crc(encode(Info(1, (0.0,) * 16))[:-5] + b"\x01"))
