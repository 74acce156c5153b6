"""Local tangent plane about an origin: flat-earth, good to centimetres over a field."""

from __future__ import annotations

import math

EARTH_RADIUS_M = 6_378_137.0


def to_local(
    lat_rad: float, lon_rad: float, lat0_rad: float, lon0_rad: float
) -> tuple[float, float]:
    """(north_m, east_m) of a point relative to the origin."""
    north = (lat_rad - lat0_rad) * EARTH_RADIUS_M
    east = math.remainder(lon_rad - lon0_rad, math.tau) * EARTH_RADIUS_M * math.cos(lat0_rad)
    return north, east


def from_local(
    north_m: float, east_m: float, lat0_rad: float, lon0_rad: float
) -> tuple[float, float]:
    """(lat_rad, lon_rad) of a local point."""
    lat = lat0_rad + north_m / EARTH_RADIUS_M
    lon = lon0_rad + east_m / (EARTH_RADIUS_M * math.cos(lat0_rad))
    return lat, lon
