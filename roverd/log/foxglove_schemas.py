"""Foxglove's well-known schemas (JSON encoding) and the rover's pose in them; pure.

Used by the live bridge (``roverctl foxglove``), by ``roverctl record`` and by
the daemon's flight log, so that the live view and a log look the same in
Foxglove: the 3D panel follows ``/tf`` (``foxglove.FrameTransform``), the Map
panel ``/fix`` (``foxglove.LocationFix``, only when the origin is known).

Frames: ``map`` is the rover's local frame turned to ENU for Foxglove's 3D
panel (x east, y north, z up; the rover's own frame is NED: north, east,
down), ``base_link`` the rover. A NED heading psi (0 north, clockwise) is an
ENU yaw of pi/2 - psi about z.
"""

from __future__ import annotations

import math
from typing import Any

from roverd.geodesy import from_local

_NUM = {"type": "number"}
_TIME = {
    "title": "time",
    "type": "object",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0},
    },
}
_VEC3 = {"type": "object", "properties": {"x": _NUM, "y": _NUM, "z": _NUM}}
_QUAT = {"type": "object", "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM}}
_STR = {"type": "string"}

FRAME_TRANSFORM: dict[str, Any] = {
    "title": "foxglove.FrameTransform",
    "description": "A transform between two reference frames in 3D space",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "parent_frame_id": _STR,
        "child_frame_id": _STR,
        "translation": _VEC3,
        "rotation": _QUAT,
    },
}
POSE_IN_FRAME: dict[str, Any] = {
    "title": "foxglove.PoseInFrame",
    "description": "A timestamped pose for an object or reference frame in 3D space",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": _STR,
        "pose": {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}},
    },
}
LOCATION_FIX: dict[str, Any] = {
    "title": "foxglove.LocationFix",
    "description": "A navigation satellite fix for any Global Navigation Satellite System",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": _STR,
        "latitude": _NUM,
        "longitude": _NUM,
        "altitude": _NUM,
        "position_covariance": {"type": "array", "items": _NUM, "minItems": 9, "maxItems": 9},
        "position_covariance_type": {"type": "integer", "enum": [0, 1, 2, 3]},
    },
}

# topic -> schema, for every writer of these channels
POSE_SCHEMAS: dict[str, dict[str, Any]] = {
    "/tf": FRAME_TRANSFORM,
    "/pose": POSE_IN_FRAME,
    "/fix": LOCATION_FIX,
}
PARENT_FRAME = "map"
CHILD_FRAME = "base_link"


def stamp(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def enu_yaw_quaternion(heading_rad: float) -> dict[str, float]:
    yaw = math.pi / 2.0 - heading_rad
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2.0), "w": math.cos(yaw / 2.0)}


def pose_messages(
    t_ns: int,
    north_m: float,
    east_m: float,
    heading_rad: float,
    origin: dict[str, Any] | None,
) -> dict[str, dict[str, Any]]:
    """``/tf``, ``/pose`` and (with an origin ``{lat_deg, lon_deg}``) ``/fix`` messages."""
    if not all(math.isfinite(v) for v in (north_m, east_m, heading_rad)):
        return {}
    ts = stamp(t_ns)
    translation = {"x": east_m, "y": north_m, "z": 0.0}
    rotation = enu_yaw_quaternion(heading_rad)
    out: dict[str, dict[str, Any]] = {
        "/tf": {
            "timestamp": ts,
            "parent_frame_id": PARENT_FRAME,
            "child_frame_id": CHILD_FRAME,
            "translation": translation,
            "rotation": rotation,
        },
        "/pose": {
            "timestamp": ts,
            "frame_id": PARENT_FRAME,
            "pose": {"position": translation, "orientation": rotation},
        },
    }
    if origin is not None:
        lat, lon = from_local(
            north_m, east_m, math.radians(origin["lat_deg"]), math.radians(origin["lon_deg"])
        )
        out["/fix"] = {
            "timestamp": ts,
            "frame_id": CHILD_FRAME,
            "latitude": math.degrees(lat),
            "longitude": math.degrees(lon),
            "altitude": 0.0,
            "position_covariance": [0.0] * 9,
            "position_covariance_type": 0,  # unknown: the NAV420 reports no covariance
        }
    return out
