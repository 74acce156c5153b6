"""What a flight log holds: its topics, their JSON Schemas, the tick record's fields.

A log is MCAP whose channels carry JSON messages with JSON Schemas, so
Foxglove opens one as is. ``roverd.log.flightlog`` writes them,
``roverd.log.flightlog_reader`` reads them back.

Topics:
``/meta`` (source, schema version, rate), ``/config`` (the rover config as
TOML), ``/tick`` (one record a tick, the NAV420 bytes read in it included, as
received, base64: see ``TICK_FIELDS``), ``/command`` (payload and reply),
``/presence`` (ground stations coming and going); ``/tf``, ``/pose`` and
``/fix`` (Foxglove's well-known FrameTransform, PoseInFrame and LocationFix,
from ``roverd.log.foxglove_schemas``) for Foxglove's 3D and Map panels, at
``POSE_EVERY_TICKS`` in the daemon's log and with every telemetry message in
``roverctl record``; replay reads none of them.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import orjson

from roverd.control.types import Diagnostics, VehicleState
from roverd.log.foxglove_schemas import POSE_SCHEMAS
from roverd.messages import Status, Telemetry

LOG_SCHEMA_VERSION = 1
_NUMBER = {"type": "number"}
_STRING = {"type": "string"}
_BOOL = {"type": "boolean"}
_INT = {"type": "integer"}

TICK_FIELDS: dict[str, dict[str, Any]] = {
    "t_s": _NUMBER,
    "tick": _INT,
    "dt_s": _NUMBER,
    "mode": _STRING,
    "hold_stopped": _BOOL,
    "failsafes": {"type": "array", "items": _STRING},
    # "adaptive", "fixed" or "baseline": the controller that ran ("" when none was stepped)
    "controller_active": _STRING,
    "state_valid": _BOOL,
    "speed_m_s": _NUMBER,
    "heading_rad": _NUMBER,
    "yaw_rate_rad_s": _NUMBER,
    "north_m": _NUMBER,
    "east_m": _NUMBER,
    "speed_cmd_m_s": _NUMBER,
    "heading_cmd_rad": _NUMBER,
    "speed_ref_m_s": _NUMBER,
    "speed_ref_accel_m_s2": _NUMBER,
    "heading_ref_rad": _NUMBER,
    "yaw_rate_ref_rad_s": _NUMBER,
    "yaw_accel_ref_rad_s2": _NUMBER,
    "speed_error_m_s": _NUMBER,
    "heading_error_rad": _NUMBER,
    "yaw_rate_error_rad_s": _NUMBER,
    "pseudo_control_speed_m_s2": _NUMBER,
    "pseudo_control_yaw_rad_s2": _NUMBER,
    "nn_speed_m_s2": _NUMBER,
    "nn_yaw_rad_s2": _NUMBER,
    "weight_norm_speed": _NUMBER,
    "weight_norm_yaw": _NUMBER,
    "adapting": _BOOL,
    "hedge_speed_m_s2": _NUMBER,
    "hedge_yaw_rad_s2": _NUMBER,
    "throttle_saturated": _BOOL,
    "steer_saturated": _BOOL,
    "outputs": {"type": "array", "items": _NUMBER, "minItems": 4, "maxItems": 4},
    "pulses_us": {"type": "array", "items": _NUMBER},
    "servo_connected": _BOOL,
    "period_error_us": _NUMBER,
    "exec_time_us": _NUMBER,
    "by_sample": _BOOL,  # a NAV420 sample's arrival started the tick (else its deadline)
    "sample_age_us": _NUMBER,  # that sample's age at the servo write; null: none acted on
    "nav420_raw_b64": _STRING,  # the NAV420 bytes read this tick, as received
}


def _object(properties: dict[str, Any], title: str) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": properties}


SCHEMAS: dict[str, dict[str, Any]] = {
    "/meta": _object(
        {
            "source": _STRING,
            "log_schema": _INT,
            "rate_hz": _NUMBER,
            "controller": _STRING,
            "scenario": _STRING,
        },
        "roverd.Meta",
    ),
    "/config": _object({"toml": _STRING}, "roverd.Config"),
    "/tick": _object(TICK_FIELDS, "roverd.Tick"),
    # payload: as received, cut to 256 bytes when refused (payload_bytes: its full length);
    # station: the authenticated sender; via: "query" (cmd key) or "put" (estop key)
    "/command": _object(
        {
            "t_s": _NUMBER,
            "tick": _INT,
            "station": _STRING,
            "via": _STRING,
            "payload": _STRING,
            "payload_bytes": _INT,
            "reply": _STRING,
        },
        "roverd.Command",
    ),
    "/presence": _object(
        {"t_s": _NUMBER, "tick": _INT, "station": _STRING, "alive": _BOOL}, "roverd.Presence"
    ),
    # what a ground station receives (roverctl record): the wire schemas of roverd.messages
    "/telemetry": {"title": "roverd.Telemetry", **Telemetry.model_json_schema(by_alias=True)},
    "/status": {"title": "roverd.Status", **Status.model_json_schema(by_alias=True)},
    **POSE_SCHEMAS,  # Foxglove's well-known schemas: the same as the live bridge
}
POSE_EVERY_TICKS = 20  # 5 Hz at 100 Hz: enough for the 3D and Map panels; 10 Hz cost ~5 us a tick


# a diagnostic value as logged: float32, whose shortest repr orjson writes (about 9
# digits against 17; a log at 100 Hz compresses to 0.7 times the bytes with it)
f32 = np.float32


def to_json(record: dict[str, Any]) -> bytes:
    """JSON bytes; non-finite numbers become null (JSON has none; Foxglove reads JSON).

    orjson, not the standard library: at 1.2 us a tick record instead of 10 us,
    it is what keeps the recorder inside its CPU budget at 100 Hz.
    """
    try:
        return orjson.dumps(record, option=orjson.OPT_SERIALIZE_NUMPY)
    except TypeError:  # a key that is not a string (the same bytes otherwise; this is dearer)
        return orjson.dumps(record, option=orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS)


def state_fields(state: VehicleState | None) -> dict[str, Any]:
    """The state part of a tick record (nulls when there was no trusted state)."""
    return {
        "state_valid": state is not None,
        "speed_m_s": state.speed_m_s if state else None,
        "heading_rad": state.heading_rad if state else None,
        "yaw_rate_rad_s": state.yaw_rate_rad_s if state else None,
        "north_m": state.north_m if state else None,
        "east_m": state.east_m if state else None,
    }


def diagnostics_fields(d: Diagnostics) -> dict[str, Any]:
    """The controller part of a tick record: references, errors, network, hedge.

    At float32 precision (``f32``), as PX4's ULog logs its estimates: seven
    significant digits say everything these hold, in about half the bytes; the state,
    the commands and the outputs, which replay compares to the bit, stay float64.
    """
    return {
        "speed_ref_m_s": f32(d.speed_ref_m_s),
        "speed_ref_accel_m_s2": f32(d.speed_ref_accel_m_s2),
        "heading_ref_rad": f32(d.heading_ref_rad),
        "yaw_rate_ref_rad_s": f32(d.yaw_rate_ref_rad_s),
        "yaw_accel_ref_rad_s2": f32(d.yaw_accel_ref_rad_s2),
        "speed_error_m_s": f32(d.speed_error_m_s),
        "heading_error_rad": f32(d.heading_error_rad),
        "yaw_rate_error_rad_s": f32(d.yaw_rate_error_rad_s),
        "pseudo_control_speed_m_s2": f32(d.pseudo_control_speed_m_s2),
        "pseudo_control_yaw_rad_s2": f32(d.pseudo_control_yaw_rad_s2),
        "nn_speed_m_s2": f32(d.nn_speed_m_s2),
        "nn_yaw_rad_s2": f32(d.nn_yaw_rad_s2),
        "weight_norm_speed": f32(d.weight_norm_speed),
        "weight_norm_yaw": f32(d.weight_norm_yaw),
        "hedge_speed_m_s2": f32(d.hedge_speed_m_s2),
        "hedge_yaw_rad_s2": f32(d.hedge_yaw_rad_s2),
        "throttle_saturated": d.throttle_saturated,
        "steer_saturated": d.steer_saturated,
    }
