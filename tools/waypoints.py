"""Waypoint files for ``roverctl path upload`` and the console: local or geographic.

Formats (``#`` lines and blank lines are ignored in CSV):

- CSV in the rover's local frame, rows ``north_m, east_m, speed_m_s`` (an
  optional header row whose first cell is not a number);
- CSV in latitude/longitude: a header row ``lat, lon, speed`` (``latitude``,
  ``longitude``, ``lat_deg``, ``lon_deg``, ``speed_m_s`` also accepted), then
  decimal degrees and m/s;
- JSON: a list of ``[north_m, east_m, speed_m_s]`` rows, or ``{"points": ...}``;
- GeoJSON: a ``LineString``, ``MultiPoint``, ``Point`` features or a
  ``FeatureCollection`` of them; coordinates are ``[lon, lat]`` as GeoJSON
  orders them; speeds from the ``speed_m_s`` property (a number, or a list
  with one speed per vertex), else ``default_speed_m_s``.

Geographic points are turned into the local frame here, on the station, with
:func:`roverd.geodesy.to_local` about the origin the rover publishes in its
status: the same arithmetic the rover applies to its own fixes.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from typing import Any

from roverd.geodesy import to_local

LAT_NAMES = {"lat", "latitude", "lat_deg"}
LON_NAMES = {"lon", "lng", "long", "longitude", "lon_deg"}
GEOJSON_TYPES = {  # every GeoJSON type, so that an unsupported one is named, not misread
    "FeatureCollection",
    "Feature",
    "LineString",
    "MultiPoint",
    "Point",
    "Polygon",
    "MultiLineString",
    "MultiPolygon",
    "GeometryCollection",
}


class WaypointError(ValueError):
    """A waypoint file that cannot be read; the message says where and why."""


@dataclass(frozen=True)
class Waypoints:
    """Rows as read: local ``(north_m, east_m, speed)`` or geographic ``(lat, lon, speed)``."""

    rows: list[tuple[float, float, float]]
    geographic: bool

    def local(self, origin: dict[str, Any] | None) -> list[list[float]]:
        """``[north_m, east_m, speed_m_s]`` rows; geographic ones need the rover's origin."""
        if not self.geographic:
            return [[a, b, v] for a, b, v in self.rows]
        if origin is None:
            raise WaypointError(
                "latitude/longitude waypoints need the rover's origin, and its status has "
                "none yet (set nav420.origin_lat_deg/lon_deg, or wait for a first valid fix)"
            )
        lat0, lon0 = math.radians(origin["lat_deg"]), math.radians(origin["lon_deg"])
        out = []
        for lat, lon, v in self.rows:
            north, east = to_local(math.radians(lat), math.radians(lon), lat0, lon0)
            out.append([north, east, v])
        return out


def _number(text: str, where: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise WaypointError(f"{where}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise WaypointError(f"{where}: {text!r} is not finite")
    return value


def _check_geo(lat: float, lon: float, where: str) -> None:
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise WaypointError(f"{where}: latitude {lat}, longitude {lon} out of range")


def parse_csv(text: str, default_speed_m_s: float = 1.0) -> Waypoints:
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    rows = list(csv.reader(lines))
    geographic = False
    lat_i, lon_i, speed_i = 0, 1, 2
    if rows and rows[0]:
        try:
            float(rows[0][0])
        except ValueError:
            header = [c.strip().lower() for c in rows.pop(0)]
            lat_i = next((i for i, c in enumerate(header) if c in LAT_NAMES), -1)
            lon_i = next((i for i, c in enumerate(header) if c in LON_NAMES), -1)
            geographic = lat_i >= 0 and lon_i >= 0
            if not geographic:
                lat_i, lon_i = 0, 1
            speed_i = next((i for i, c in enumerate(header) if c.startswith("speed")), 2)
    out: list[tuple[float, float, float]] = []
    for n, row in enumerate(rows, start=1):
        where = f"row {n}"
        if len(row) <= max(lat_i, lon_i):
            raise WaypointError(f"{where}: needs at least {max(lat_i, lon_i) + 1} columns")
        a, b = _number(row[lat_i], where), _number(row[lon_i], where)
        speed = _number(row[speed_i], where) if len(row) > speed_i else default_speed_m_s
        if geographic:
            _check_geo(a, b, where)
        out.append((a, b, speed))
    return Waypoints(out, geographic)


def _geojson_vertices(obj: Any, where: str) -> list[tuple[float, float, float | None]]:
    """(lon, lat, speed or None) of every vertex, in file order."""
    if not isinstance(obj, dict):
        raise WaypointError(f"{where}: not a GeoJSON object")
    kind = obj.get("type")
    if kind == "FeatureCollection":
        out = []
        for i, feature in enumerate(obj.get("features") or []):
            out += _geojson_vertices(feature, f"{where}.features[{i}]")
        return out
    if kind == "Feature":
        props = obj.get("properties") or {}
        vertices = _geojson_vertices(obj.get("geometry"), f"{where}.geometry")
        speed = props.get("speed_m_s")
        if isinstance(speed, list):
            if len(speed) != len(vertices):
                raise WaypointError(f"{where}: {len(speed)} speeds for {len(vertices)} vertices")
            return [(lon, lat, float(v)) for (lon, lat, _), v in zip(vertices, speed, strict=True)]
        if isinstance(speed, int | float):
            return [(lon, lat, float(speed)) for lon, lat, _ in vertices]
        return vertices
    coords = obj.get("coordinates")
    if kind == "Point":
        coords = [coords]
    elif kind not in ("LineString", "MultiPoint"):
        raise WaypointError(f"{where}: geometry {kind!r} (LineString, MultiPoint or Point only)")
    out = []
    for i, c in enumerate(coords or []):
        if not isinstance(c, list) or len(c) < 2:
            raise WaypointError(f"{where}.coordinates[{i}]: not [lon, lat]")
        out.append((_number(str(c[0]), where), _number(str(c[1]), where), None))
    return out


def parse_json(text: str, default_speed_m_s: float = 1.0) -> Waypoints:
    try:
        data = json.loads(text)
    except ValueError as err:
        raise WaypointError(f"not JSON: {err}") from None
    if isinstance(data, dict) and data.get("type") in GEOJSON_TYPES:
        rows = []
        for i, (lon, lat, speed) in enumerate(_geojson_vertices(data, "GeoJSON")):
            _check_geo(lat, lon, f"vertex {i}")
            rows.append((lat, lon, default_speed_m_s if speed is None else speed))
        return Waypoints(rows, geographic=True)
    if isinstance(data, dict):
        data = data.get("points")
    if not isinstance(data, list):
        raise WaypointError("JSON waypoints: a list of [north_m, east_m, speed_m_s] rows")
    out = []
    for i, row in enumerate(data):
        if not isinstance(row, list) or len(row) != 3:
            raise WaypointError(f"row {i}: needs north_m, east_m, speed_m_s")
        out.append(tuple(_number(str(v), f"row {i}") for v in row))
    return Waypoints([(a, b, c) for a, b, c in out], geographic=False)


def parse(text: str, filename: str, default_speed_m_s: float = 1.0) -> Waypoints:
    """By the file's name: ``.json``/``.geojson`` as JSON, anything else as CSV."""
    if filename.lower().endswith((".json", ".geojson")) or text.lstrip().startswith(("{", "[")):
        return parse_json(text, default_speed_m_s)
    return parse_csv(text, default_speed_m_s)
