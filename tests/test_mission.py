"""What the rover tells an operator about its mission and its stations: the path it holds
(readable back from the status), progress along it in telemetry, and stations that age out."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from roverd.control.guidance import Path
from roverd.control.mission import MissionClock
from roverd.messages import Mode

from .fakes import nav_sample
from .test_rover import Rig

SQUARE = [[0.0, 0.0, 1.0], [10.0, 0.0, 0.5], [10.0, 10.0, 0.0]]  # speed: to the next point


def _path(points: list[list[float]]) -> Path:
    arr = np.array(points, dtype=float)
    return Path(points=arr[:, :2], speeds_m_s=arr[:-1, 2])


def test_progress_along_a_path_reads_segment_distance_and_time_to_go() -> None:
    profile = MissionClock(_path(SQUARE))
    segment, to_go, eta = profile.at(0.0)
    assert (segment, to_go) == (0, 20.0) and eta == pytest.approx(30.0)  # 10 m at 1, 10 at 0.5
    segment, to_go, eta = profile.at(12.5)
    assert segment == 1 and to_go == pytest.approx(7.5) and eta == pytest.approx(15.0)
    assert profile.at(20.0)[1:] == (0.0, 0.0)
    # a waypoint speed of 0 ahead: no time to go can be given
    stop = MissionClock(_path([[0, 0, 0.0], [5, 0, 1.0], [9, 0, 1.0]]))
    assert stop.at(1.0)[2] is None
    assert stop.at(6.0)[2] == pytest.approx(3.0)


def test_the_path_is_read_back_from_the_status_and_followed_in_telemetry() -> None:
    rig = Rig()
    assert rig.rover.status(rig.t).path is None
    rig.send({"type": "arm"})
    assert rig.send({"type": "path", "points": SQUARE, "lookahead_m": 3.0})["accepted"]
    info = rig.rover.status(rig.t).path
    assert info is not None
    assert info.path_id == 1 and info.state == "uploaded" and info.lookahead_m == 3.0
    # the points as uploaded; the length as driven: the corner's 2 m fillet (20 - 4 + pi)
    assert [list(p) for p in info.points] == SQUARE
    assert info.length_m == pytest.approx(16.0 + math.pi, abs=0.01)  # (chords of the arc)
    assert json.loads(rig.link.telemetry[-1])["path"] is None  # not in PATH

    assert rig.send({"type": "mode", "mode": "PATH"})["accepted"]
    rig.run(0.1)
    progress = json.loads(rig.link.telemetry[-1])["path"]
    assert progress["path_id"] == 1 and progress["segment"] == 0
    assert progress["to_go_m"] == pytest.approx(16.0 + math.pi, abs=0.1)
    # the speed profile's time: 7.25 m at 1 m/s, 0.75 m braking to 0.5 (1 s), the arc
    # (pi m) and 7.75 m at 0.5, the last 0.25 m braking to a stop (1 s)
    assert progress["eta_s"] == pytest.approx(7.25 + 1.0 + 2 * math.pi + 15.5 + 1.0, abs=0.2)
    assert progress["cross_track_m"] == pytest.approx(0.0, abs=0.05)
    assert progress["finished"] is False
    assert rig.rover.status(rig.t).path.state == "running"  # type: ignore[union-attr]

    # a path that ends where the rover stands: done at once, and the status says so
    rig.send({"type": "mode", "mode": "HOLD"})
    assert rig.send({"type": "path", "points": [[-10, 0, 1.0], [0, 0, 1.0]]})["accepted"]
    assert rig.rover.status(rig.t).path.path_id == 2  # type: ignore[union-attr]
    rig.send({"type": "mode", "mode": "PATH"})
    rig.time_to(lambda: rig.rover.mode is Mode.HOLD, 2.0)
    info = rig.rover.status(rig.t).path
    assert info is not None and info.state == "done" and info.path_id == 2
    assert "path complete" in rig.rover.modes.last_transition


def test_stations_age_out_of_the_status() -> None:
    rig = Rig()
    rig.send({"type": "heartbeat"}, station="visitor")  # refused, but heard
    status = rig.rover.status(rig.t)
    assert status.stations == ["laptop", "visitor"]
    links = {s.name: s for s in status.station_links}
    assert links["laptop"].alive and not links["visitor"].alive
    assert links["visitor"].heard_s_ago == pytest.approx(0.0, abs=0.05)
    rig.run(rig.cfg.failsafe.station_timeout_s + 0.5)
    assert rig.rover.status(rig.t).stations == ["laptop"]  # present by its token
    rig.link.presence.append(("laptop", False))
    rig.run(rig.cfg.failsafe.station_timeout_s + 0.5)
    assert rig.rover.status(rig.t).stations == []


def test_the_status_gives_the_gps_fix() -> None:
    rig = Rig()
    gps = rig.rover.status(rig.t).gps
    assert gps is not None and gps.fix == "ok" and gps.accuracy is not None
    rig.nav.silent = True
    rig.run(0.5)
    assert rig.rover.status(rig.t).gps.fix == "stale"  # type: ignore[union-attr]
    rig.nav.silent = False
    rig.nav.sample = nav_sample(status=0x0100)  # the default mask's invalid-solution bit
    rig.run(0.05)
    gps = rig.rover.status(rig.t).gps
    assert gps is not None and gps.fix == "invalid" and gps.status_word == 0x0100


def test_roverctl_shows_headings_as_the_console_does() -> None:
    from roverd.tools.roverctl import format_telemetry, heading_deg  # noqa: PLC0415

    assert heading_deg(-math.pi / 2) == pytest.approx(270.0)
    assert heading_deg(2 * math.pi + 0.1) == pytest.approx(math.degrees(0.1))
    telemetry = json.loads(Rig().link.telemetry[-1]) | {"heading_rad": -2.76}  # -158 deg
    line = format_telemetry(telemetry)
    assert "hdg 201.9 deg" in line, line


def test_a_mode_change_is_published_at_once_not_at_the_next_period() -> None:
    rig = Rig()
    every = round(rig.cfg.rate_hz / rig.cfg.zenoh.telemetry_hz)
    assert every > 1  # else there is no period to wait for
    while (rig.rover.ticks + 1) % every == 0:  # the next tick is off the telemetry cadence
        rig.run(0.01)
    sent = len(rig.link.telemetry)
    rig.link.estops.append("laptop")
    rig.run(0.01)  # one tick, off cadence
    assert len(rig.link.telemetry) == sent + 1
    assert json.loads(rig.link.telemetry[-1])["mode"] == "ESTOP"
    rig.run(0.01)
    quiet = len(rig.link.telemetry)
    rig.run(0.01 * every * 10)
    assert len(rig.link.telemetry) == quiet + 10  # then the cadence again
