"""NAV420 codec: whole buffers, byte by byte, garbage, trailing bytes, properties."""

from __future__ import annotations

import math
import random
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from roverd.drivers.nav420 import (
    ALTITUDE_SCALE,
    ANGLE_SCALE,
    POSITION_SCALE,
    RATE_SCALE,
    VELOCITY_SCALE,
    AnglePacket,
    Nav420Decoder,
    Nav420Error,
    Nav420Status,
    NavSample,
    PingReply,
    ScaledPacket,
    encode_nav_packet,
    encode_ping,
    encode_poll,
    encode_set_baud,
    encode_set_fields,
    encode_set_packet_type,
    encode_set_rate,
    frame,
)


def sample(i: int = 0, status: int = 0) -> NavSample:
    return NavSample(
        roll_rad=0.01 * i,
        pitch_rad=-0.02,
        heading_rad=math.radians(10.0 + i),
        roll_rate_rad_s=0.0,
        pitch_rate_rad_s=0.001,
        yaw_rate_rad_s=0.1,
        v_north_m_s=1.2,
        v_east_m_s=-0.4,
        v_down_m_s=0.0,
        longitude_rad=math.radians(-122.06),
        latitude_rad=math.radians(37.41),
        altitude_m=12.5,
        gps_time_ms=(1000 * i) & 0xFFFF,
        status=Nav420Status(status),
    )


def packets(n: int) -> list[bytes]:
    return [encode_nav_packet(sample(i)) for i in range(n)]


def test_known_command_frames() -> None:
    assert encode_set_rate(0).hex(" ") == "55 55 53 46 01 00 01 00 00 00 9b"
    assert encode_set_rate(1).hex(" ") == "55 55 53 46 01 00 01 00 01 00 9c"
    assert encode_set_rate(2).hex(" ") == "55 55 53 46 01 00 01 00 02 00 9d"
    assert encode_set_packet_type("N").hex(" ") == "55 55 53 46 01 00 03 00 4e 00 eb"
    assert encode_poll("N").hex(" ") == "55 55 47 50 4e 00 e5"
    assert encode_ping() == b"\x55\x55PK"
    assert encode_set_rate(1, permanent=True)[2:4] == b"WF"
    assert encode_set_baud(57600)[5:9] == b"\x00\x02\x00\x03"


def test_encoders_refuse_what_they_cannot_represent() -> None:
    with pytest.raises(Nav420Error):
        encode_set_rate(3)
    with pytest.raises(Nav420Error):
        encode_set_baud(115200)
    with pytest.raises(Nav420Error):
        encode_set_fields([])
    with pytest.raises(Nav420Error):
        encode_poll("X")
    with pytest.raises(Nav420Error, match="v north"):
        encode_nav_packet(replace(sample(), v_north_m_s=300.0))


def test_nav_packet_is_37_bytes_with_a_valid_checksum() -> None:
    pkt = encode_nav_packet(sample())
    assert len(pkt) == 37
    assert pkt[:3] == b"\x55\x55N"
    assert int.from_bytes(pkt[-2:], "big") == sum(pkt[2:-2]) & 0xFFFF


def test_round_trip_within_one_quantisation_step() -> None:
    s = sample(3)
    (decoded,) = Nav420Decoder().decode(encode_nav_packet(s))
    assert isinstance(decoded, NavSample)
    assert decoded.heading_rad == pytest.approx(s.heading_rad, abs=ANGLE_SCALE)
    assert decoded.yaw_rate_rad_s == pytest.approx(s.yaw_rate_rad_s, abs=RATE_SCALE)
    assert decoded.v_north_m_s == pytest.approx(s.v_north_m_s, abs=VELOCITY_SCALE)
    assert decoded.latitude_rad == pytest.approx(s.latitude_rad, abs=POSITION_SCALE)
    assert decoded.longitude_rad == pytest.approx(s.longitude_rad, abs=POSITION_SCALE)
    assert decoded.altitude_m == pytest.approx(s.altitude_m, abs=ALTITUDE_SCALE)
    assert decoded.gps_time_ms == s.gps_time_ms


@given(
    st.floats(-math.pi, math.pi),
    st.floats(-10.0, 10.0),
    st.floats(-60.0, 60.0),
    st.floats(-99.0, 16000.0),
)
def test_round_trip_property(heading: float, rate: float, v: float, alt: float) -> None:
    s = replace(sample(), heading_rad=heading, yaw_rate_rad_s=rate, v_east_m_s=v, altitude_m=alt)
    (d,) = Nav420Decoder().decode(encode_nav_packet(s))
    assert isinstance(d, NavSample)
    assert abs(math.remainder(d.heading_rad - heading, math.tau)) <= ANGLE_SCALE
    assert d.yaw_rate_rad_s == pytest.approx(rate, abs=RATE_SCALE)
    assert d.v_east_m_s == pytest.approx(v, abs=VELOCITY_SCALE)
    assert d.altitude_m == pytest.approx(alt, abs=ALTITUDE_SCALE)


def test_negative_altitude_uses_the_shifted_encoding() -> None:
    (d,) = Nav420Decoder().decode(encode_nav_packet(replace(sample(), altitude_m=-50.0)))
    assert isinstance(d, NavSample)
    assert d.altitude_m == -50.0


def test_whole_buffer_and_byte_by_byte_give_the_same_events() -> None:
    stream = b"".join(packets(20))
    whole = Nav420Decoder().decode(stream)
    dec = Nav420Decoder()
    one_by_one = [e for i in range(len(stream)) for e in dec.decode(stream[i : i + 1])]
    assert whole == one_by_one
    assert len(whole) == 20
    assert dec.packets["N"] == 20 and dec.checksum_errors == 0 and dec.bytes_discarded == 0


def test_trailing_partial_packet_is_kept_for_later() -> None:
    pkts = packets(2)
    dec = Nav420Decoder()
    assert len(dec.decode(pkts[0] + pkts[1][:20])) == 1
    assert dec.buffered == 20
    assert len(dec.decode(pkts[1][20:])) == 1
    assert dec.bytes_discarded == 0


def test_garbage_with_headers_in_it_is_skipped() -> None:
    pkts = packets(3)
    garbage = b"\x55\x55N\x00\x01" + b"\x55" * 7 + b"UUX" + bytes(range(40))
    dec = Nav420Decoder()
    events = dec.decode(garbage + pkts[0] + b"\x55" + pkts[1] + b"\x55\x55" + pkts[2])
    assert events == Nav420Decoder().decode(b"".join(pkts))
    assert dec.bytes_discarded > 0


def test_bad_checksum_is_counted_and_the_next_packet_survives() -> None:
    pkts = packets(3)
    corrupt = bytearray(pkts[1])
    corrupt[10] ^= 0xFF
    dec = Nav420Decoder()
    events = dec.decode(pkts[0] + bytes(corrupt) + pkts[2])
    assert [e.gps_time_ms for e in events if isinstance(e, NavSample)] == [0, 2000]
    assert dec.checksum_errors >= 1


def test_dropped_byte_loses_only_that_packet() -> None:
    pkts = packets(3)
    damaged = pkts[1][:15] + pkts[1][16:]
    events = Nav420Decoder().decode(pkts[0] + damaged + pkts[2])
    assert [e.gps_time_ms for e in events if isinstance(e, NavSample)] == [0, 2000]


def test_packet_hidden_inside_a_truncated_one_is_found() -> None:
    """A frame cut short by a lost tail: the next header starts inside it."""
    pkts = packets(2)
    events = Nav420Decoder().decode(pkts[0][:20] + pkts[1])
    assert [e.gps_time_ms for e in events if isinstance(e, NavSample)] == [1000]


def test_angle_scaled_and_ping_packets() -> None:
    a_payload = (
        (100).to_bytes(2, "big", signed=True) * 13
        + (7).to_bytes(2, "big")
        + (0x4100).to_bytes(2, "big")
    )
    s_payload = (
        (-200).to_bytes(2, "big", signed=True) * 13
        + (9).to_bytes(2, "big")
        + (0).to_bytes(2, "big")
    )
    dec = Nav420Decoder()
    events = dec.decode(frame(b"A", a_payload) + b"\x55\x55PK" + frame(b"S", s_payload))
    assert isinstance(events[0], AnglePacket)
    assert events[0].roll_rad == pytest.approx(100 * ANGLE_SCALE)
    assert events[0].time_ms == 7
    assert events[0].status.accuracy == 1 and events[0].status.algorithm_uninitialised
    assert isinstance(events[1], PingReply)
    assert isinstance(events[2], ScaledPacket)
    assert events[2].rates_rad_s[0] == pytest.approx(-200 * RATE_SCALE)
    assert dict(dec.packets) == {"A": 1, "P": 1, "S": 1}


def test_status_flags() -> None:
    flags = Nav420Status((1 << 6) | (1 << 8) | (3 << 14)).flags()
    assert flags["gps_invalid"] and flags["algorithm_uninitialised"]
    assert flags["accuracy"] == 3
    assert not flags["eeprom_corrupt"]


@settings(max_examples=200)
@given(
    st.lists(
        st.tuples(st.integers(0, 1000), st.binary(max_size=60)),
        min_size=1,
        max_size=12,
    )
)
def test_every_packet_garbage_did_not_overwrite_comes_back_in_order(
    items: list[tuple[int, bytes]],
) -> None:
    stream = b""
    sent = []
    for i, garbage in items:
        s = sample(i)
        sent.append(s.gps_time_ms)
        stream += garbage + encode_nav_packet(s)
    events = Nav420Decoder().decode(stream)
    got = iter(e.gps_time_ms for e in events if isinstance(e, NavSample))
    # the sent packets are a subsequence of what came back (garbage may itself hold a frame)
    assert all(any(g == want for g in got) for want in sent)


def test_random_bytes_raise_nothing() -> None:
    rng = random.Random(1)
    dec = Nav420Decoder()
    for _ in range(100):
        chunk = bytes(rng.getrandbits(8) for _ in range(2000))
        dec.decode(chunk)
    assert dec.bytes_discarded > 190_000
    assert dec.buffered < Nav420Decoder.MAX_BUFFER + 64
