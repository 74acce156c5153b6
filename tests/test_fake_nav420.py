"""The fake NAV420 behaves like the unit: pacing, commands, faults."""

from __future__ import annotations

from roverd.drivers.fake_nav420 import FakeNav420
from roverd.drivers.nav420 import (
    Nav420Decoder,
    NavSample,
    PingReply,
    encode_ping,
    encode_poll,
    encode_set_rate,
)

from .test_nav420 import sample


def run(fake: FakeNav420, seconds: float, start_s: float = 0.0, step_s: float = 0.001) -> bytes:
    out = b""
    for k in range(1, round(seconds / step_s) + 1):
        out += fake.output(start_s + k * step_s)
    return out


def test_rate_and_byte_pacing() -> None:
    fake = FakeNav420(baud=57600, rate_hz=100.0)
    fake.set_sample(sample())
    out = run(fake, 2.0)
    events = Nav420Decoder().decode(out)
    assert 198 <= len(events) <= 200
    # at 38400 baud 100 packets/s need 96% of the line: pacing must show
    slow = FakeNav420(baud=9600, rate_hz=100.0)
    slow.set_sample(sample())
    assert len(run(slow, 1.0)) <= 960 + 37


def test_a_packets_last_byte_leaves_after_its_wire_time() -> None:
    fake = FakeNav420(baud=57600, rate_hz=1.0)
    fake.set_sample(sample())
    first = fake.output(0.0)  # schedules the packet at t = 0
    assert first == b""
    assert len(fake.output(0.0032)) == 18  # 37 bytes take 6.4 ms
    assert len(fake.output(0.0070)) == 19


def test_answers_ping_poll_and_set_field() -> None:
    fake = FakeNav420(rate_hz=0.0)
    fake.set_sample(sample(5))
    fake.receive(encode_ping() + encode_poll("N"), 0.0)
    events = Nav420Decoder().decode(run(fake, 0.05))
    assert isinstance(events[0], PingReply)
    assert isinstance(events[1], NavSample)
    fake.receive(encode_set_rate(2), 0.05)
    assert fake.rate_hz == 50.0


def test_faults_silence_status_and_corruption() -> None:
    fake = FakeNav420(rate_hz=100.0, seed=1)
    fake.set_sample(sample())
    fake.faults.silent = True
    assert run(fake, 0.2) == b""
    fake.faults.silent = False
    fake.faults.status_bits = 1 << 8
    dec = Nav420Decoder()
    events = dec.decode(run(fake, 0.2, start_s=0.2))
    assert events and all(
        isinstance(e, NavSample) and bool(e.status.raw & (1 << 8)) for e in events
    )
    fake.faults.status_bits = 0
    fake.faults.corrupt_checksum_fraction = 1.0
    dec2 = Nav420Decoder()
    assert dec2.decode(run(fake, 0.2, start_s=0.4)) == []
    assert dec2.checksum_errors > 10


def test_dropped_bytes_cost_packets_not_the_stream() -> None:
    fake = FakeNav420(rate_hz=100.0, seed=5)
    fake.set_sample(sample())
    fake.faults.drop_byte_probability = 0.005
    dec = Nav420Decoder()
    events = dec.decode(run(fake, 2.0))
    assert 100 < len(events) < 200  # some packets lost a byte, most did not
    assert dec.bytes_discarded > 0
