"""The local frame's origin in status, the PATH target in telemetry, waypoint files in lat/lon."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from roverd.geodesy import EARTH_RADIUS_M, from_local, to_local
from roverd.log.foxglove_schemas import enu_yaw_quaternion, pose_messages
from roverd.tools.console.server import same_origin
from roverd.tools.roverctl import load_path_file
from roverd.tools.waypoints import WaypointError, parse

from .test_rover import Rig

ORIGIN: dict[str, Any] = {"lat_deg": 37.41, "lon_deg": -122.06, "source": "config"}


def _geo(north_m: float, east_m: float) -> tuple[float, float]:
    lat, lon = from_local(
        north_m, east_m, math.radians(ORIGIN["lat_deg"]), math.radians(ORIGIN["lon_deg"])
    )
    return math.degrees(lat), math.degrees(lon)


def test_status_gives_the_configured_origin_and_says_so() -> None:
    rig = Rig(nav420={"origin_lat_deg": 37.41, "origin_lon_deg": -122.06})
    rig.run(1.0)
    status = json.loads(rig.link.status[-1])
    origin = status["origin"]
    assert (origin["lat_deg"], origin["lon_deg"]) == pytest.approx((37.41, -122.06), abs=1e-9)
    assert origin["source"] == "config"


def test_without_a_configured_origin_the_first_fix_is_the_origin() -> None:
    rig = Rig()
    rig.run(1.0)
    status = json.loads(rig.link.status[-1])
    sample = rig.nav.sample
    assert sample is not None
    assert status["origin"]["source"] == "first fix"
    assert status["origin"]["lat_deg"] == pytest.approx(math.degrees(sample.latitude_rad))
    assert status["origin"]["lon_deg"] == pytest.approx(math.degrees(sample.longitude_rad))


def test_telemetry_carries_the_path_target_only_in_path_mode() -> None:
    rig = Rig()
    rig.send({"type": "arm"})
    assert rig.send({"type": "path", "points": [[0, 0, 1.0], [20, 0, 1.0]], "lookahead_m": 3.0})[
        "accepted"
    ]
    rig.run(0.2)
    assert json.loads(rig.link.telemetry[-1])["target_m"] is None
    assert rig.send({"type": "mode", "mode": "PATH"})["accepted"]
    rig.run(0.2)
    target = json.loads(rig.link.telemetry[-1])["target_m"]
    t = json.loads(rig.link.telemetry[-1])
    assert target[1] == pytest.approx(0.0, abs=1e-9)  # on the path (east 0)
    # a lookahead ahead: line of sight's, which grows with speed from lookahead_min_m
    # (the path's lookahead_m is pure pursuit's)
    assert target[0] == pytest.approx(t["north_m"] + 1.0, abs=0.2)


def test_lat_lon_csv_converts_with_the_rovers_geodesy() -> None:
    rows = [(0.0, 0.0, 1.0), (25.0, 0.0, 1.5), (25.0, -40.0, 0.8)]
    text = "# a field route\nlat,lon,speed\n" + "".join(
        f"{_geo(n, e)[0]:.10f},{_geo(n, e)[1]:.10f},{v}\n" for n, e, v in rows
    )
    waypoints = parse(text, "route.csv")
    assert waypoints.geographic
    local = waypoints.local(ORIGIN)
    for got, (n, e, v) in zip(local, rows, strict=True):
        assert got == pytest.approx([n, e, v], abs=1e-4)
    with pytest.raises(WaypointError, match="origin"):
        waypoints.local(None)


def test_local_csv_and_json_are_unchanged() -> None:
    assert parse("0,0,1\n10,5,1.2\n", "p.csv").local(None) == [[0, 0, 1], [10, 5, 1.2]]
    assert parse("north_m,east_m,speed_m_s\n1,2,0.5\n", "p.csv").local(None) == [[1, 2, 0.5]]
    assert parse('{"points": [[1, 2, 3], [4, 5, 0]]}', "p.json").local(None) == [
        [1, 2, 3],
        [4, 5, 0],
    ]


def test_geojson_linestring_points_and_speeds() -> None:
    a, b = _geo(10.0, 0.0), _geo(10.0, 10.0)
    line = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"speed_m_s": [1.0, 0.5]},
                "geometry": {"type": "LineString", "coordinates": [[a[1], a[0]], [b[1], b[0]]]},
            },
            {"type": "Feature", "geometry": {"type": "Point", "coordinates": [a[1], a[0]]}},
        ],
    }
    local = parse(json.dumps(line), "x.geojson", default_speed_m_s=0.7).local(ORIGIN)
    flat = [v for row in local for v in row]
    assert flat == pytest.approx([10, 0, 1.0, 10, 10, 0.5, 10, 0, 0.7], abs=1e-4)


@pytest.mark.parametrize(
    ("text", "name", "why"),
    [
        ("lat,lon,speed\n95,0,1\n", "r.csv", "out of range"),
        ("lat,lon,speed\n37,abc,1\n", "r.csv", "not a number"),
        ("lat,lon,speed\n37,nan,1\n", "r.csv", "not finite"),
        ('{"type": "Polygon", "coordinates": []}', "r.geojson", "Polygon"),
        ('{"type": "LineString", "coordinates": [[1]]}', "r.geojson", "not \\[lon, lat\\]"),
        ("{not json", "r.json", "not JSON"),
        ("[[1, 2]]", "r.json", "needs north_m"),
    ],
)
def test_bad_waypoint_files_say_why(text: str, name: str, why: str) -> None:
    with pytest.raises(WaypointError, match=why):
        parse(text, name).local(ORIGIN)


def test_roverctl_path_upload_reads_local_files_without_a_rover(tmp_path: Path) -> None:
    path = tmp_path / "p.csv"
    path.write_text("0,0,1\n5,0,1\n")
    assert load_path_file(path) == [[0, 0, 1], [5, 0, 1]]
    geo = tmp_path / "g.csv"
    geo.write_text("lat,lon\n37.41,-122.06\n")
    with pytest.raises(WaypointError, match="origin"):
        load_path_file(geo)  # lat/lon needs a rover's origin


def test_geodesy_round_trip_is_the_flat_earth_of_the_rover() -> None:
    lat0, lon0 = math.radians(37.41), math.radians(-122.06)
    lat, lon = from_local(123.0, -45.0, lat0, lon0)
    assert to_local(lat, lon, lat0, lon0) == pytest.approx((123.0, -45.0), abs=1e-9)
    assert (lat - lat0) * EARTH_RADIUS_M == pytest.approx(123.0)


def test_pose_messages_turn_ned_into_enu() -> None:
    msgs = pose_messages(1_500_000_000, 3.0, 4.0, math.pi / 2, ORIGIN)  # heading east
    tf = msgs["/tf"]
    assert tf["timestamp"] == {"sec": 1, "nsec": 500_000_000}
    assert (tf["translation"]["x"], tf["translation"]["y"]) == (4.0, 3.0)
    q = tf["rotation"]  # east in ENU is yaw 0: the identity rotation
    assert (q["z"], q["w"]) == pytest.approx((0.0, 1.0))
    north = enu_yaw_quaternion(0.0)  # north is ENU yaw +90 deg
    assert 2 * math.atan2(north["z"], north["w"]) == pytest.approx(math.pi / 2)
    assert msgs["/fix"]["latitude"] == pytest.approx(_geo(3.0, 4.0)[0])
    assert "/fix" not in pose_messages(0, 0.0, 0.0, 0.0, None)
    assert pose_messages(0, math.nan, 0.0, 0.0, ORIGIN) == {}


class _Request:
    def __init__(self, origin: str | None, host: str) -> None:
        self.headers = {} if origin is None else {"Origin": origin}
        self.host = host


def test_the_console_socket_refuses_pages_from_other_sites() -> None:
    assert same_origin(_Request("http://127.0.0.1:8080", "127.0.0.1:8080"))  # type: ignore[arg-type]
    assert not same_origin(_Request("http://evil.example", "127.0.0.1:8080"))  # type: ignore[arg-type]
    assert not same_origin(_Request("http://127.0.0.1:9999", "127.0.0.1:8080"))  # type: ignore[arg-type]
    assert same_origin(_Request(None, "127.0.0.1:8080"))  # type: ignore[arg-type]
