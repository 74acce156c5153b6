"""The NAV420 starts the tick: latency measured from outside the daemon, on real ptys.

The rig (``tools.dev.latency_rig``) has its own NAV420 encoder on a clock
250 ppm slow and its own Maestro decoder; figures here have loaded-machine
margins (the benchmark prints the real ones).
"""

from __future__ import annotations

import math
import os
import statistics
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import pytest

from roverd.drivers.nav420_link import Nav420Link
from roverd.messages import Mode
from roverd.tools.pty_device import PtyDevice
from tools.dev.latency_rig import HEADING_RAD, latency_rig, nav_packet

from .fakes import FakeNav, nav_sample
from .test_rover import Rig


def _packet(heading: float, ms: int = 0) -> bytes:
    return nav_packet(heading, 0.0, 1.0, 0.0, math.radians(37.41), math.radians(-122.06), ms)


def test_two_packets_read_at_once_are_both_decoded_and_the_newest_is_the_state(
    tmp_path: Path,
) -> None:
    device = PtyDevice(tmp_path / "nav420")
    link = Nav420Link(str(device.link), configure=False)
    try:
        assert link.pump(0.0) is None  # opens the port
        assert device.master_fd is not None
        os.write(device.master_fd, _packet(0.1, 10) + _packet(0.2, 20))
        fd = link.fileno()
        assert fd is not None
        import select  # noqa: PLC0415

        assert select.select([fd], [], [], 2.0)[0]
        arrival = link.pump(0.0)
        assert arrival is not None
        samples = link.poll(0.0)
        assert [round(s.heading_rad, 3) for s in samples] == [0.1, 0.2]
        assert link.last_arrivals_ns == [arrival, arrival]  # read together: one arrival
        assert link.last_arrival_s == arrival / 1e9
        assert link.poll(0.0) == []  # delivered once
        assert link.samples == 2
    finally:
        link.close()
        device.unplug()


class TwoAtOnce(FakeNav):
    def poll(self, now_s: float) -> list:  # type: ignore[type-arg]
        out = super().poll(now_s)
        return [replace(out[0]), *out] if out else out  # an equal sample, read before it


def test_the_rover_acts_on_the_newest_of_two_samples_in_one_tick() -> None:
    rig = Rig()
    rig.nav = TwoAtOnce(sample=nav_sample(heading=0.0))  # where the rig's FakeNav was
    rig.rover.nav = rig.nav
    rig.run(0.05)
    assert rig.rover.samples_in_tick == 2
    assert rig.rover.counters.nav_samples_refused == 0
    assert rig.rover.state is not None
    # the newest (an equal, older one came first)
    assert rig.rover.nav_intake.sample is rig.nav.sample


@pytest.mark.skipif(sys.platform != "linux", reason="pseudo-terminals and /proc")
def test_a_heading_pulse_reaches_the_maestro_within_a_few_milliseconds() -> None:
    with latency_rig(seed=11) as rig:
        rig.run(pulses=60)
        result = rig.result()
    lat = result.latencies_ms
    # a pulse the loop took in one tick with the packet after it has no reaction (the
    # newest sample is the state): on a loaded machine some are, so "most", not all
    assert len(lat) >= 0.7 * len(result.pulses), "most pulses reach the steering"
    # on its own clock the loop acted 0-10 ms after a packet (median about 5-6 ms);
    # driven by the packet it acts within the tick's execution time
    assert statistics.median(lat) < 3.0, lat
    assert sum(x > 5.0 for x in lat) < len(lat) / 4, lat
    loop = result.status["loop"]
    assert loop["sample_ticks"] > 0.8 * loop["ticks"]


@pytest.mark.skipif(sys.platform != "linux", reason="pseudo-terminals")
def test_the_rig_drives_on_after_a_sensor_dropout_and_says_how_long_it_was() -> None:
    with latency_rig(seed=5) as rig:
        rig.run(pulses=30, silence=(2.5, 0.3))
        result = rig.result()
    silence_ms, ended_s = result.longest_silence()
    assert 290.0 <= silence_ms < 450.0 and 2.7 <= ended_s < 3.5, (silence_ms, ended_s)
    loop = result.status["loop"]
    assert loop["failsafes_by_reason"].get("nav420: stale", 0) >= 1  # the dropout was seen
    # the rig's operator asked for AUTO again once navigation came back, and drove on
    assert result.reengaged >= 1 and result.status["mode"] == Mode.AUTO
    after = [p for p in result.pulses if p.written_ns > result.driving_ns + 3.5e9]
    assert len(after) >= 10
    assert sum(p.latency_ms is not None for p in after) >= 0.7 * len(after)


@pytest.mark.skipif(sys.platform != "linux", reason="pseudo-terminals")
@pytest.mark.parametrize(
    ("nav_hz", "loop_hz"), [(50, 100.0), (100, 50.0)], ids=["sensor-half", "sensor-twice"]
)
def test_a_sensor_at_half_or_twice_the_loop_rate(nav_hz: int, loop_hz: float) -> None:
    with latency_rig(nav_rate_hz=nav_hz, loop_rate_hz=loop_hz) as rig:
        rig.run(seconds=4.0)
        result = rig.result()
        mode = result.status["mode"]
    assert mode == Mode.AUTO  # no stale-sensor failsafe at either rate
    loop, nav = result.status["loop"], result.status["nav420"]
    # every packet sent was decoded: all those written 50 ms before the status's tick (the
    # status is up to a second old when the rig's station last saw it, so the count is
    # taken against the status's own time); a rover that dropped one packet in two or in
    # ten would be a hundred or dozens short
    sent_by_then = result.packets_sent_before(result.status["t_s"] - 0.05)
    assert sent_by_then > 2.0 * nav_hz  # the run was long enough to say anything
    assert sent_by_then <= nav["packets"] <= result.packets_sent
    assert nav["checksum_errors"] == 0
    intervals = result.command_intervals_ms()
    # the loop keeps its own rate either way
    assert statistics.median(intervals) == pytest.approx(1000.0 / loop_hz, rel=0.2)
    share = loop["sample_ticks"] / loop["ticks"]
    if nav_hz < loop_hz:
        assert 0.3 < share < 0.7  # every other tick has a new sample
    else:
        assert share > 0.8  # each tick starts on a sample (and takes the one before too)


def test_the_rig_encoder_speaks_what_roverd_decodes() -> None:
    from roverd.drivers.nav420 import Nav420Decoder, NavSample  # noqa: PLC0415

    decoded = [
        e for e in Nav420Decoder().decode(_packet(HEADING_RAD, 1234)) if isinstance(e, NavSample)
    ]
    assert len(decoded) == 1
    s = decoded[0]
    assert s.heading_rad == pytest.approx(HEADING_RAD, abs=1e-4)
    assert s.v_north_m_s == pytest.approx(1.0, abs=0.01) and s.gps_time_ms == 1234
    assert s.latitude_rad == pytest.approx(math.radians(37.41), abs=1e-8)
    assert tempfile.gettempdir()  # (the rig cleans its own directory)
