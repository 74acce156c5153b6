"""Maestro codec, parser, calibration, and the fake device's register and timeout."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from roverd.drivers.fake_maestro import FakeMaestro
from roverd.drivers.maestro import (
    ChannelCalibration,
    GetErrors,
    GoHome,
    MaestroCommandParser,
    MaestroEncoder,
    MaestroError,
    MaestroErrors,
    Protocol,
    ProtocolViolation,
    SetMultipleTargets,
    SetTarget,
    crc7,
    decode_u16_reply,
)


def test_compact_set_target_bytes() -> None:
    assert MaestroEncoder().set_target(0, 6000).hex(" ") == "84 00 70 2e"
    assert MaestroEncoder().set_target(5, 0).hex(" ") == "84 05 00 00"


def test_pololu_form_and_crc() -> None:
    enc = MaestroEncoder(protocol=Protocol.POLOLU, device_number=12)
    assert enc.set_target(1, 6000).hex(" ") == "aa 0c 04 01 70 2e"
    assert crc7(bytes([0x83, 0x01])) == 0x17  # Pololu's documented example
    with_crc = MaestroEncoder(crc=True).get_errors()
    assert with_crc == bytes([0xA1, crc7(b"\xa1")])


def test_encoder_refuses_out_of_range() -> None:
    with pytest.raises(MaestroError):
        MaestroEncoder().set_target(24, 6000)
    with pytest.raises(MaestroError):
        MaestroEncoder().set_target(0, 0x4000)
    with pytest.raises(MaestroError):
        MaestroEncoder().set_multiple_targets(22, [6000, 6000, 6000])


def _commands() -> bytes:
    enc = MaestroEncoder()
    return (
        enc.set_target(0, 6000)
        + enc.set_multiple_targets(1, [5000, 7000])
        + enc.get_errors()
        + enc.go_home()
    )


EXPECTED = [SetTarget(0, 6000), SetMultipleTargets(1, (5000, 7000)), GetErrors(), GoHome()]


def test_parser_whole_byte_by_byte_and_garbage() -> None:
    stream = _commands()
    assert list(MaestroCommandParser().feed(stream)) == EXPECTED
    parser = MaestroCommandParser()
    assert [c for i in range(len(stream)) for c in parser.feed(stream[i : i + 1])] == EXPECTED
    noisy = list(MaestroCommandParser().feed(b"\x01\x02" + stream))
    assert [c for c in noisy if not isinstance(c, ProtocolViolation)] == EXPECTED
    assert ProtocolViolation(MaestroErrors.SERIAL_PROTOCOL) in noisy


def test_a_command_cut_short_by_another_is_dropped_and_the_next_kept() -> None:
    enc = MaestroEncoder()
    items = list(MaestroCommandParser().feed(enc.set_target(0, 6000)[:2] + enc.set_target(1, 6100)))
    assert items == [ProtocolViolation(MaestroErrors.SERIAL_PROTOCOL), SetTarget(1, 6100)]


def test_parser_checks_crc_and_device_number() -> None:
    good = MaestroEncoder(crc=True).set_target(0, 6000)
    bad = good[:-1] + bytes([good[-1] ^ 1])
    items = list(MaestroCommandParser(crc=True).feed(bad + good))
    assert items == [ProtocolViolation(MaestroErrors.SERIAL_CRC), SetTarget(0, 6000)]
    other = MaestroEncoder(protocol=Protocol.POLOLU, device_number=5).set_target(0, 6000)
    mine = MaestroEncoder(protocol=Protocol.POLOLU).set_target(0, 6100)
    assert list(MaestroCommandParser().feed(other + mine)) == [SetTarget(0, 6100)]


@given(st.binary(max_size=300))
def test_parser_never_raises(data: bytes) -> None:
    list(MaestroCommandParser(crc=True).feed(data))


def test_calibration_maps_and_clamps() -> None:
    throttle = ChannelCalibration(channel=0, min_us=1100, neutral_us=1500, max_us=1900)
    assert throttle.to_us(0.0) == 1500
    assert throttle.to_us(1.0) == 1900
    assert throttle.to_us(-0.5) == 1300
    assert throttle.to_us(3.0) == 1900
    assert throttle.to_us(math.nan) == 1500
    steer = ChannelCalibration(
        channel=2, min_us=1000, neutral_us=1520, max_us=2000, reversed=True, full_scale=0.5
    )
    assert steer.to_us(0.25) == pytest.approx(1520 - 0.5 * 520)
    assert steer.from_us(steer.to_us(0.1)) == pytest.approx(0.1)
    assert throttle.to_quarter_us(1.0) == 7600
    with pytest.raises(MaestroError):
        ChannelCalibration(channel=0, min_us=1600, neutral_us=1500, max_us=2000)


def test_fake_error_register_is_cleared_by_reading() -> None:
    fake = FakeMaestro()
    fake.receive(b"\x05", 0.0)  # a data byte with no command
    reply = fake.receive(MaestroEncoder().get_errors(), 0.0)
    assert MaestroErrors(decode_u16_reply(reply)) == MaestroErrors.SERIAL_PROTOCOL
    assert decode_u16_reply(fake.receive(MaestroEncoder().get_errors(), 0.0)) == 0


def test_fake_serial_timeout_sends_channels_home() -> None:
    fake = FakeMaestro(home_quarter_us={0: 6000, 2: 6000}, serial_timeout_s=0.2)
    fake.receive(MaestroEncoder().set_multiple_targets(0, [7000, 7000, 7000]), 0.0)
    fake.tick(0.1)
    assert fake.pulse_us(0) == 1750.0
    assert not fake.errors & MaestroErrors.SERIAL_TIMEOUT
    fake.tick(0.25)
    assert fake.timed_out
    assert (fake.pulse_us(0), fake.pulse_us(1), fake.pulse_us(2)) == (1500.0, 0.0, 1500.0)
    reply = fake.receive(MaestroEncoder().get_errors(), 0.3)
    assert MaestroErrors(decode_u16_reply(reply)) & MaestroErrors.SERIAL_TIMEOUT
