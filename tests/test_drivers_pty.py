"""The real drivers against the fakes, over real pseudo-terminals."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from roverd.drivers.fake_maestro import FakeMaestro
from roverd.drivers.fake_nav420 import FakeNav420
from roverd.drivers.maestro import MaestroErrors
from roverd.drivers.maestro_link import MaestroLink
from roverd.drivers.nav420 import NavSample
from roverd.drivers.nav420_link import Nav420Link
from roverd.tools.pty_device import PtyDevice

from .test_nav420 import sample


@pytest.fixture
def nav_device(tmp_path: Path) -> Iterator[PtyDevice]:
    device = PtyDevice(tmp_path / "nav420")
    yield device
    device.close()


@pytest.fixture
def maestro_device(tmp_path: Path) -> Iterator[PtyDevice]:
    device = PtyDevice(tmp_path / "maestro")
    yield device
    device.close()


def pump_nav(
    device: PtyDevice, fake: FakeNav420, link: Nav420Link, seconds: float
) -> tuple[list[NavSample], float]:
    """Run fake and driver together on the wall clock; return samples and the worst poll time."""
    got: list[NavSample] = []
    worst = 0.0
    end = time.monotonic() + seconds
    while (now := time.monotonic()) < end:
        fake.receive(device.read(), now)
        device.write(fake.output(now))
        c0 = time.perf_counter()
        got += link.poll(now)
        worst = max(worst, time.perf_counter() - c0)
        time.sleep(0.001)
    return got, worst


def test_nav420_link_configures_the_unit_and_reads_samples(nav_device: PtyDevice) -> None:
    fake = FakeNav420(rate_hz=10.0)
    fake.packet_type = "A"  # the unit starts in another mode; the link must change it
    fake.set_sample(sample(7))
    link = Nav420Link(str(nav_device.link), rate_hz=100.0)
    try:
        got, worst = pump_nav(nav_device, fake, link, 2.0)
        assert fake.rate_hz == 100.0 and fake.packet_type == "N"
        assert len(got) > 120  # 100 Hz for most of 2 s, on a loaded machine
        assert all(s.gps_time_ms == sample(7).gps_time_ms for s in got)
        health = link.health(time.monotonic())
        assert health.connected and health.checksum_errors == 0
        assert worst < 0.1  # poll never waits for the device
    finally:
        link.close()


def test_nav420_unplug_and_replug_recovered_without_blocking(nav_device: PtyDevice) -> None:
    fake = FakeNav420(rate_hz=100.0)
    fake.set_sample(sample(1))
    link = Nav420Link(str(nav_device.link), rate_hz=100.0)
    try:
        before, _ = pump_nav(nav_device, fake, link, 0.5)
        assert before
        nav_device.unplug()
        during, worst_unplugged = pump_nav(nav_device, fake, link, 0.7)
        assert not during
        assert not link.serial.connected
        assert link.serial.counters.disconnects >= 1
        nav_device.replug()
        deadline = time.monotonic() + 8.0
        after: list[NavSample] = []
        while not after and time.monotonic() < deadline:
            got, worst = pump_nav(nav_device, fake, link, 0.3)
            after += got
            assert worst < 0.1
        assert after, "no samples after replug"
        assert link.health(0.0).reconnects >= 1
        assert worst_unplugged < 0.1
    finally:
        link.close()


def test_nav420_link_counts_corrupt_packets(nav_device: PtyDevice) -> None:
    fake = FakeNav420(rate_hz=100.0, seed=3)
    fake.set_sample(sample(2))
    fake.faults.corrupt_checksum_fraction = 0.3
    fake.inject_garbage(200)
    link = Nav420Link(str(nav_device.link), rate_hz=100.0)
    try:
        got, _ = pump_nav(nav_device, fake, link, 1.5)
        health = link.health(time.monotonic())
        assert got
        assert health.checksum_errors > 5
        assert health.bytes_discarded >= 200
    finally:
        link.close()


def pump_maestro(
    device: PtyDevice,
    fake: FakeMaestro,
    link: MaestroLink | None,
    seconds: float,
    targets: dict[int, int] | None = None,
) -> None:
    """Link (None: the daemon is dead) and fake together on the monotonic clock."""
    end = time.monotonic() + seconds
    while (now := time.monotonic()) < end:
        if link is not None:
            if targets is not None:
                link.write_targets(targets, now)
            link.service(now)
        device.write(fake.receive(device.read(), now))
        fake.tick(now)
        time.sleep(0.005)


def test_maestro_link_drives_the_fake_and_sees_its_serial_timeout(
    maestro_device: PtyDevice,
) -> None:
    fake = FakeMaestro(home_quarter_us={0: 6000, 1: 6000, 2: 6000, 3: 6000}, serial_timeout_s=0.3)
    link = MaestroLink(str(maestro_device.link), error_poll_period_s=0.1)
    targets = {0: 6400, 1: 6400, 2: 5600, 3: 6000}
    try:
        pump_maestro(maestro_device, fake, link, 0.5, targets)
        assert [fake.pulse_us(c) for c in range(4)] == [1600.0, 1600.0, 1400.0, 1500.0]
        assert link.health().last_errors == 0
        # the daemon dies: the Maestro's own timeout brings the channels home
        pump_maestro(maestro_device, fake, None, 1.0)
        assert fake.timed_out
        assert [fake.pulse_us(c) for c in range(4)] == [1500.0] * 4
        # a driver that comes back sees the latched timeout in the error register
        pump_maestro(maestro_device, fake, link, 0.5)
        assert link.serial_timeouts_seen >= 1
        assert link.errors_seen & MaestroErrors.SERIAL_TIMEOUT
    finally:
        link.close()


def test_maestro_unplug_and_replug(maestro_device: PtyDevice) -> None:
    fake = FakeMaestro(serial_timeout_s=None)
    link = MaestroLink(str(maestro_device.link))
    try:
        pump_maestro(maestro_device, fake, link, 0.3, {0: 6100})
        assert fake.pulse_us(0) == 1525.0
        maestro_device.unplug()
        pump_maestro(maestro_device, fake, link, 0.5, {0: 6200})
        assert not link.serial.connected
        maestro_device.replug()
        fake2 = FakeMaestro(serial_timeout_s=None)
        deadline = time.monotonic() + 8.0
        while fake2.pulse_us(0) != 1575.0 and time.monotonic() < deadline:
            pump_maestro(maestro_device, fake2, link, 0.3, {0: 6300})
        assert fake2.pulse_us(0) == 1575.0
    finally:
        link.close()


def test_nav440_link_configures_a_440_unit_in_its_own_framing(nav_device: PtyDevice) -> None:
    fake = FakeNav420(rate_hz=10.0, framing="nav440")
    fake.packet_type = "A0"  # the unit starts in another mode; the link must change it
    fake.set_sample(sample(3))
    link = Nav420Link(str(nav_device.link), rate_hz=100.0, framing="nav440")
    try:
        got, _ = pump_nav(nav_device, fake, link, 2.0)
        assert fake.rate_hz == 100.0 and fake.packet_type == "N0"
        assert len(got) > 120
        assert all(s.gps_time_ms == sample(3).gps_time_ms for s in got)
        assert link.health(time.monotonic()).checksum_errors == 0
    finally:
        link.close()
