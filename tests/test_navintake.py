"""The navigation intake on its own: samples in, a trusted state or the fault that stops."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from roverd.config import RoverConfig
from roverd.drivers.nav420 import NavSample
from roverd.loop.navintake import NO_SAMPLE_YET, NavIntake
from tests.fakes import ORIGIN, FakeNav, nav_sample


@dataclass
class BatchNav(FakeNav):
    """Returns the queued batch once per poll, its newest arrived 1 ms before the poll."""

    batches: list[list[NavSample]] = field(default_factory=list)

    def poll(self, now_s: float) -> list[NavSample]:
        batch = self.batches.pop(0) if self.batches else []
        if batch:
            self.last_arrival_s = now_s - 0.001
        return batch


def _intake(**nav: object) -> tuple[NavIntake, BatchNav, list[str]]:
    cfg = RoverConfig.model_validate({"security": {"mode": "none"}, "nav420": nav}).nav420
    source = BatchNav()
    refused: list[str] = []
    return NavIntake(cfg, source, lambda reason, _t: refused.append(reason)), source, refused


def test_no_sample_is_a_fault_and_no_state() -> None:
    intake, _, _ = _intake()
    intake.read(1.0, disarmed=True)
    assert intake.fault == NO_SAMPLE_YET and intake.state is None


def test_first_fix_sets_the_origin_and_the_state_is_local() -> None:
    intake, source, _ = _intake()
    first = nav_sample(speed=1.0, heading=0.5)
    source.batches.append([first])
    intake.read(1.0, disarmed=True)
    assert intake.fault == "" and intake.origin_source == "first fix"
    assert intake.origin == (first.latitude_rad, first.longitude_rad)
    assert intake.state is not None
    assert math.isclose(intake.state.heading_rad, 0.5)
    assert abs(intake.state.north_m) < 1e-9 and abs(intake.state.east_m) < 1e-9
    assert math.isclose(intake.arrival_s, 0.999)
    # 1 m north of the origin a tick later
    source.batches.append([replace(first, latitude_rad=first.latitude_rad + 1.0 / 6_378_137.0)])
    intake.read(1.01, disarmed=True)
    assert intake.state is not None and 0.99 < intake.state.north_m < 1.01


def test_configured_origin_is_kept() -> None:
    intake, source, _ = _intake(
        origin_lat_deg=math.degrees(ORIGIN[0]) + 0.001, origin_lon_deg=math.degrees(ORIGIN[1])
    )
    source.batches.append([nav_sample()])
    intake.read(1.0, disarmed=True)
    assert intake.origin_source == "config"
    assert intake.state is not None and intake.state.north_m < -100.0  # 111 m south of it


def test_newest_of_a_batch_is_the_state_and_every_sample_is_checked() -> None:
    intake, source, refused = _intake()
    a, b = nav_sample(heading=0.10), nav_sample(heading=0.11)
    source.batches.append([a, b])
    intake.read(1.0, disarmed=True)
    assert intake.sample is b and intake.samples_in_tick == 2 and not refused


def test_an_implausible_sample_is_refused_and_the_last_good_one_kept() -> None:
    intake, source, refused = _intake()
    good = nav_sample(speed=1.0)
    source.batches.append([good])
    intake.read(1.0, disarmed=False)
    source.batches.append([nav_sample(speed=50.0)])  # beyond any rover's speed
    intake.read(1.01, disarmed=False)
    assert len(refused) == 1 and "speed" in refused[0]
    assert intake.refused_newest and intake.sample is good and intake.fault == ""
    source.batches.append([nav_sample(speed=1.0)])
    intake.read(1.02, disarmed=False)
    assert not intake.refused_newest


def test_stale_nonfinite_and_invalid_solutions_are_faults() -> None:
    intake, source, _ = _intake()
    source.batches.append([nav_sample()])
    intake.read(1.0, disarmed=True)
    intake.read(1.0 + intake.cfg.stale_after_s + 0.05, disarmed=True)
    assert intake.fault.startswith("nav420: stale") and intake.state is None

    intake, source, _ = _intake()
    source.batches.append([replace(nav_sample(), heading_rad=math.nan)])
    intake.read(1.0, disarmed=True)
    assert intake.fault == "nav420: non-finite sample" and intake.state is None

    intake, source, _ = _intake()
    source.batches.append([nav_sample(status=intake.cfg.invalid_status_mask)])
    intake.read(1.0, disarmed=True)
    assert intake.fault.startswith("nav420: invalid solution") and intake.state is None
