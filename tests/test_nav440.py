"""440-series framing: CRC, shared payload decoder, resynchronisation."""

from __future__ import annotations

import random

from hypothesis import given, settings
from hypothesis import strategies as st

from roverd.drivers.nav420 import Nav420Decoder, NavSample, PingReply, encode_nav_packet
from roverd.drivers.nav440 import (
    N1_PAYLOAD,
    Nav440Decoder,
    Nav440N1,
    Nav440Raw,
    crc16_ccitt,
    encode_n0_packet,
    encode_ping440,
    frame440,
)

from .test_nav420 import sample


def test_crc_matches_the_manuals_ping_frame() -> None:
    assert crc16_ccitt(b"PK\x00") == 0x9EF4
    assert encode_ping440().hex(" ") == "55 55 50 4b 00 9e f4"


def test_n0_shares_the_nav420_payload_decoder() -> None:
    s = sample(4)
    (from440,) = Nav440Decoder().decode(encode_n0_packet(s))
    (from420,) = Nav420Decoder().decode(encode_nav_packet(s))
    assert from440 == from420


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


def test_ping_n1_and_unknown_types() -> None:
    n1 = N1_PAYLOAD.pack(*([10] * 12), 1000, 2000, 40, 0, 123456, 0x0040)
    events = Nav440Decoder().decode(encode_ping440() + frame440(b"N1", n1) + frame440(b"ZZ", b"ab"))
    assert isinstance(events[0], PingReply)
    assert isinstance(events[1], Nav440N1) and events[1].itow_ms == 123456
    assert events[1].status.gps_invalid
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
