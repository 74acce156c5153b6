"""440-series framing: CRC, shared payload decoder, resynchronisation."""

from __future__ import annotations

import math
import random
import struct
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from roverd.drivers.fake_nav420 import FakeNav420
from roverd.drivers.nav420 import (
    FIELD_PACKET_TYPE,
    FIELD_RATE_DIVIDER,
    Nav420Decoder,
    Nav420Error,
    NavSample,
    PingReply,
    encode_nav_packet,
    encode_poll,
    encode_set_packet_type,
    encode_set_rate,
)
from roverd.drivers.nav420_device import (
    Nav420CommandParser,
    Nav440CommandParser,
    PollCommand,
    SetFieldsCommand,
)
from roverd.drivers.nav440 import (
    N1_PAYLOAD,
    Nav440Decoder,
    Nav440N1,
    Nav440Raw,
    Nav440Status,
    crc16_ccitt,
    encode_configure440,
    encode_n0_packet,
    encode_n1_payload,
    encode_ping440,
    encode_poll440,
    encode_set_fields440,
    frame440,
    nav_samples,
)

from .test_nav420 import sample


def test_crc_matches_the_manuals_ping_frame() -> None:
    assert crc16_ccitt(b"PK\x00") == 0x9EF4
    assert encode_ping440().hex(" ") == "55 55 50 4b 00 9e f4"


def test_n0_shares_the_nav420_payload_decoder() -> None:
    s = sample(4)
    (from440,) = Nav440Decoder().decode(encode_n0_packet(s))
    (from420,) = Nav420Decoder().decode(encode_nav_packet(s))
    assert isinstance(from440, NavSample) and isinstance(from420, NavSample)
    # the same fields; the status word is the 440 series' BITstatus
    assert replace(from440, status=from420.status) == from420
    assert isinstance(from440.status, Nav440Status)
    assert from440.status.raw == from420.status.raw


def test_whole_byte_by_byte_and_garbage() -> None:
    stream = b"".join(encode_n0_packet(sample(i)) for i in range(10))
    whole = Nav440Decoder().decode(stream)
    dec = Nav440Decoder()
    single = [e for i in range(len(stream)) for e in dec.decode(stream[i : i + 1])]
    assert whole == single and len(whole) == 10
    noisy = b"\x55\x55N0\x20" + bytes(10) + stream[:50] + stream
    dec2 = Nav440Decoder()
    events = dec2.decode(noisy)
    assert [e for e in events if isinstance(e, NavSample)][-10:] == whole
    assert dec2.checksum_errors >= 1


def _manual_n1() -> bytes:
    """An 'N1' payload laid out by hand from the manual's table (protocols.md section 2),
    independently of the decoder's struct: offset, type, raw value."""
    payload = bytearray(42)
    fields = [
        (0, ">h", 1000),  # roll
        (2, ">h", -2000),  # pitch
        (4, ">h", 16384),  # yaw: 2^14 counts = pi/2 (east)
        (6, ">h", 100),  # x rate
        (8, ">h", -100),  # y rate
        (10, ">h", 2979),  # z rate: 2979 * 7 pi / 2^16 = 1.0 rad/s
        (12, ">h", 30),  # x accel
        (14, ">h", -30),  # y accel
        (16, ">h", -3277),  # z accel: -1.0 g
        (18, ">h", 128),  # v north: 128 * 512 / 2^16 = 1.0 m/s
        (20, ">h", -256),  # v east: -2.0 m/s
        (22, ">h", 64),  # v down: 0.5 m/s
        (24, ">i", -1_456_345_331),  # longitude
        (28, ">i", 446_366_100),  # latitude
        (32, ">H", 65_136 + 200),  # altitude, shifted: (65336 - 65536) * 0.25 = -50 m
        (34, ">h", 8192),  # rate sensor temperature: 25 degC
        (36, ">I", 345_678_901),  # ITOW [ms]
        (40, ">H", 0x0801),  # BITstatus: softwareStatus | masterFail
    ]
    for offset, fmt, value in fields:
        struct.pack_into(fmt, payload, offset, value)
    return bytes(payload)


def test_n1_decodes_the_manuals_layout() -> None:
    (n1,) = Nav440Decoder().decode(frame440(b"N1", _manual_n1()))
    assert isinstance(n1, Nav440N1)
    assert n1.heading_rad == pytest.approx(math.pi / 2)
    assert n1.rates_rad_s[2] == pytest.approx(1.0, abs=1e-3)
    assert n1.accel_g[2] == pytest.approx(-1.0, abs=1e-3)
    assert (n1.v_north_m_s, n1.v_east_m_s, n1.v_down_m_s) == (1.0, -2.0, 0.5)
    assert n1.longitude_rad == pytest.approx(-1_456_345_331 * 2 * math.pi / 2**32)
    assert n1.latitude_rad == pytest.approx(446_366_100 * 2 * math.pi / 2**32)
    assert n1.altitude_m == -50.0
    assert n1.rate_temperature_c == pytest.approx(25.0)
    assert n1.itow_ms == 345_678_901
    assert n1.status.master_fail and n1.status.software_status
    assert n1.status.set_bits() == ["masterFail", "softwareStatus"]
    # the rover's view of it
    s = n1.nav_sample()
    assert s.yaw_rate_rad_s == n1.rates_rad_s[2] and s.gps_time_ms == 345_678_901 & 0xFFFF
    assert s.speed_m_s == pytest.approx(-2.0)  # heading east, moving 2 m/s west
    assert nav_samples([n1, PingReply()]) == [s]
    # the encoder writes what the manual's layout says
    assert encode_n1_payload(n1) == _manual_n1()


def test_ping_n1_and_unknown_types() -> None:
    n1 = N1_PAYLOAD.pack(*([10] * 12), 1000, 2000, 40, 0, 123456, 0x0008)
    events = Nav440Decoder().decode(encode_ping440() + frame440(b"N1", n1) + frame440(b"ZZ", b"ab"))
    assert isinstance(events[0], PingReply)
    assert isinstance(events[1], Nav440N1) and events[1].itow_ms == 123456
    assert events[1].status.software_error and not events[1].status.master_fail
    assert events[2] == Nav440Raw("ZZ", b"ab")


@settings(max_examples=100)
@given(st.lists(st.tuples(st.integers(0, 500), st.binary(max_size=40)), min_size=1, max_size=8))
def test_property_packets_survive_garbage(items: list[tuple[int, bytes]]) -> None:
    stream = b"".join(g + encode_n0_packet(sample(i)) for i, g in items)
    got = iter(e.gps_time_ms for e in Nav440Decoder().decode(stream) if isinstance(e, NavSample))
    assert all(any(g == sample(i).gps_time_ms for g in got) for i, _ in items)


def test_random_bytes_raise_nothing() -> None:
    rng = random.Random(2)
    dec = Nav440Decoder()
    for _ in range(50):
        dec.decode(bytes(rng.getrandbits(8) for _ in range(2000)))
    assert dec.buffered < 300
    assert encode_nav_packet(sample())  # the 400-series encoder is unaffected


def test_configuration_is_spoken_in_the_440_framing() -> None:
    """The link's start-up sequence for a NAV440 is 440 frames with valid CRCs that the
    unit side parses into quiet, two polls of 'N0', packet type 'N0' and the rate."""
    sequence = encode_configure440(1)
    commands = list(Nav440CommandParser().feed(sequence))
    assert commands == [
        SetFieldsCommand(((FIELD_RATE_DIVIDER, 0),), permanent=False),
        PollCommand("N0"),
        PollCommand("N0"),
        SetFieldsCommand(((FIELD_PACKET_TYPE, 0x4E30),), permanent=False),
        SetFieldsCommand(((FIELD_RATE_DIVIDER, 1),), permanent=False),
    ]
    # the first frame by hand: 55 55 'S' 'F' len=5 count=1 id=0x0001 value=0x0000 CRC
    body = b"SF" + bytes([5, 1, 0, 1, 0, 0])
    assert sequence.startswith(b"\x55\x55" + body + crc16_ccitt(body).to_bytes(2, "big"))
    assert encode_set_fields440([(1, 2)], permanent=True)[2:4] == b"WF"
    with pytest.raises(Nav420Error):
        encode_configure440(3)  # not a divider the unit knows
    with pytest.raises(Nav420Error):
        encode_poll440(b"N")


def test_each_framing_ignores_the_others_commands() -> None:
    """A 440 unit given 400-series commands does nothing (and the other way round):
    the fake cannot hide a host that speaks the wrong framing."""
    nav420_commands = encode_set_rate(0) + encode_poll("N") + encode_set_packet_type("N")
    assert list(Nav440CommandParser().feed(nav420_commands)) == []
    assert list(Nav420CommandParser().feed(encode_configure440(2))) == []
    fake = FakeNav420(rate_hz=100.0, framing="nav440")
    fake.receive(nav420_commands, 0.0)
    assert fake.rate_hz == 100.0
    fake.receive(encode_configure440(2), 0.0)
    assert fake.rate_hz == 50.0 and fake.packet_type == "N0"


def test_440_command_parser_skips_garbage_and_bad_crcs() -> None:
    good = encode_poll440(b"N1")
    bad = bytearray(encode_ping440())
    bad[-1] ^= 0xFF
    parser = Nav440CommandParser()
    stream = b"\x00\x55\x13" + bytes(bad) + good[:4]
    assert list(parser.feed(stream)) == []
    assert list(parser.feed(good[4:])) == [PollCommand("N1")]
    assert parser.rejected_bytes > 0
    rng = random.Random(4)
    assert list(Nav440CommandParser().feed(bytes(rng.getrandbits(8) for _ in range(20000)))) == []
