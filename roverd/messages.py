"""Wire schemas between the rover and ground stations (JSON over Zenoh).

Every message carries ``schema`` (this module's ``SCHEMA_VERSION``); a rover
refuses a command whose schema it does not speak, with a reason. Key space
and examples: ``docs/zenoh.md``.
"""

from __future__ import annotations

import math
from enum import StrEnum
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

SCHEMA_VERSION = 1
MAX_PATH_POINTS = 2000
STATION_NAME = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


class Mode(StrEnum):
    DISARMED = "DISARMED"
    HOLD = "HOLD"
    MANUAL = "MANUAL"
    AUTO = "AUTO"
    PATH = "PATH"
    ESTOP = "ESTOP"


class _Msg(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class Arm(_Msg):
    type: Literal["arm"] = "arm"


class Disarm(_Msg):
    type: Literal["disarm"] = "disarm"


class EStop(_Msg):
    type: Literal["estop"] = "estop"


class Reset(_Msg):
    type: Literal["reset"] = "reset"


class SetMode(_Msg):
    type: Literal["mode"] = "mode"
    mode: Literal["HOLD", "MANUAL", "AUTO", "PATH"]


class Drive(_Msg):
    """AUTO setpoint: speed along the heading and the heading (NED, 0 = north, cw)."""

    type: Literal["drive"] = "drive"
    speed_m_s: Annotated[float, Field(ge=-3.0, le=5.0, allow_inf_nan=False)]
    heading_rad: Annotated[float, Field(ge=-2 * math.pi, le=2 * math.pi, allow_inf_nan=False)]


class Manual(_Msg):
    """MANUAL setpoint: normalised throttle and steering in [-1, 1]."""

    type: Literal["manual"] = "manual"
    throttle: Annotated[float, Field(ge=-1.0, le=1.0, allow_inf_nan=False)]
    steer: Annotated[float, Field(ge=-1.0, le=1.0, allow_inf_nan=False)]


class Adapt(_Msg):
    type: Literal["adapt"] = "adapt"
    action: Literal["on", "off", "reset"]


class PathUpload(_Msg):
    """Waypoints ``[north_m, east_m, speed_m_s]`` in the rover's local frame."""

    type: Literal["path"] = "path"
    points: Annotated[
        list[tuple[FiniteFloat, FiniteFloat, FiniteFloat]],
        Field(min_length=2, max_length=MAX_PATH_POINTS),
    ]
    lookahead_m: Annotated[float, Field(gt=0.2, le=20.0)] = 2.0

    @field_validator("points")
    @classmethod
    def _sane(cls, points: list[tuple[float, float, float]]) -> list[tuple[float, float, float]]:
        for north, east, speed in points:
            if abs(north) > 1e5 or abs(east) > 1e5:
                raise ValueError("points must lie within 100 km of the origin")
            if not 0.0 <= speed <= 5.0:
                raise ValueError("waypoint speeds must be within 0..5 m/s")
        return points


class Heartbeat(_Msg):
    type: Literal["heartbeat"] = "heartbeat"


class Sysid(_Msg):
    """Run an identification manoeuvre of section 5.1 in MANUAL (a manual command aborts it)."""

    type: Literal["sysid"] = "sysid"
    manoeuvre: Literal["throttle-steps", "steering-steps"]


CommandBody = Annotated[
    Arm
    | Disarm
    | EStop
    | Reset
    | SetMode
    | Drive
    | Manual
    | Adapt
    | PathUpload
    | Heartbeat
    | Sysid,
    Field(discriminator="type"),
]


class CommandRequest(_Msg):
    """The payload of a query on ``rover/<name>/cmd``."""

    schema_: Annotated[int, Field(alias="schema")] = SCHEMA_VERSION
    station: Annotated[str, Field(pattern=STATION_NAME)]
    seq: Annotated[int, Field(ge=0)] = 0
    command: CommandBody

    model_config = ConfigDict(frozen=True, extra="forbid", populate_by_name=True)


class CommandReply(_Msg):
    schema_: Annotated[int, Field(alias="schema")] = SCHEMA_VERSION
    accepted: bool
    reason: str = ""
    mode: Mode
    seq: int = 0

    model_config = ConfigDict(frozen=True, extra="forbid", populate_by_name=True)


class LoopStats(_Msg):
    period_error_us: tuple[float, float, float]  # p50, p99, max
    exec_time_us: tuple[float, float, float]
    sample_age_ms: tuple[float, float, float]
    overruns: int
    missed_periods: int
    ticks: int


class Telemetry(_Msg):
    """Published on ``rover/<name>/telemetry`` at ``telemetry_hz`` (dropped on congestion)."""

    schema_: Annotated[int, Field(alias="schema")] = SCHEMA_VERSION
    t_s: float
    seq: int
    mode: Mode
    hold_stopped: bool
    speed_m_s: float
    heading_rad: float
    yaw_rate_rad_s: float
    north_m: float
    east_m: float
    speed_cmd_m_s: float
    heading_cmd_rad: float
    speed_ref_m_s: float
    heading_ref_rad: float
    yaw_rate_ref_rad_s: float
    nn_speed_m_s2: float
    nn_yaw_rad_s2: float
    weight_norm_speed: float
    weight_norm_yaw: float
    throttle: tuple[float, float]
    steer_rad: tuple[float, float]
    pulses_us: tuple[float, float, float, float]
    failsafes: list[str]
    adapting: bool
    # PATH: the point the guidance aims at (north_m, east_m); None in other modes
    target_m: tuple[float, float] | None = None

    model_config = ConfigDict(frozen=True, extra="forbid", populate_by_name=True)


class Origin(_Msg):
    """The local frame's origin: north/east metres are measured from here."""

    lat_deg: float
    lon_deg: float
    source: Literal["config", "first fix"]  # nav420.origin_*_deg, or the first valid fix


class Status(_Msg):
    """Published on ``rover/<name>/status`` at 1 Hz."""

    schema_: Annotated[int, Field(alias="schema")] = SCHEMA_VERSION
    rover: str
    t_s: float
    mode: Mode
    estop_latched: bool
    failsafes: list[str]
    last_transition: str
    adaptation: dict[str, Any]
    nav420: dict[str, Any]
    maestro: dict[str, Any]
    loop: LoopStats
    stations: list[str]
    counters: dict[str, int]
    origin: Origin | None = None  # None until configured or a first valid fix

    model_config = ConfigDict(frozen=True, extra="forbid", populate_by_name=True)
