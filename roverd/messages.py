"""Wire schemas between the rover and ground stations (JSON over Zenoh).

Every message carries ``schema`` (this module's ``SCHEMA_VERSION``); a rover
refuses a command whose schema it does not speak, with a reason. Key space
and examples: ``docs/protocol.md``.

Parsing is strict: no type coercion (``"0.5"``, ``true`` and ``1.0`` are not
integers; a string is not a number), unknown fields refused, and duplicate
JSON keys refused before validation (``roverd.commands``). The published JSON
Schemas (``docs/schemas/``) are generated from these models, with every
field's description, unit and the order of array elements.
"""

from __future__ import annotations

import math
from enum import StrEnum
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field
from pydantic.json_schema import GenerateJsonSchema, JsonSchemaValue
from pydantic_core import CoreSchema

SCHEMA_VERSION: Literal[1] = 1
MAX_PATH_POINTS = 2000
STATION_NAME = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"


class Mode(StrEnum):
    DISARMED = "DISARMED"
    HOLD = "HOLD"
    MANUAL = "MANUAL"
    AUTO = "AUTO"
    PATH = "PATH"
    ESTOP = "ESTOP"


class FailsafeCode(StrEnum):
    """Why the rover is (or would be) held: one stable code per kind of failsafe, beside its
    human-readable reason (whose figures and wording may change). Table: docs/protocol.md."""

    NAV_NO_SAMPLE = "nav_no_sample"
    NAV_STALE = "nav_stale"
    NAV_NONFINITE = "nav_nonfinite"
    NAV_INVALID_SOLUTION = "nav_invalid_solution"
    NAV_ACCURACY = "nav_accuracy"
    NAV_IMPLAUSIBLE = "nav_implausible"
    MAESTRO_LINK_DOWN = "maestro_link_down"
    COMMAND_STREAM_STALE = "command_stream_stale"
    GROUND_STATION_LOST = "ground_station_lost"
    NOBODY_IN_CONTROL = "nobody_in_control"
    ADAPTATION_OFF = "adaptation_off"
    UNCOMMANDED_MOTION = "uncommanded_motion"


class RefusalCode(StrEnum):
    """Why a command was refused: one stable code per kind of refusal, beside the reply's
    human-readable reason. Table: docs/protocol.md."""

    INVALID = "invalid"
    TOO_LARGE = "too_large"
    SCHEMA_UNSUPPORTED = "schema_unsupported"
    NOT_OPERATOR = "not_operator"
    STATION_MISMATCH = "station_mismatch"
    RATE_LIMITED = "rate_limited"
    NOT_IN_CONTROL = "not_in_control"
    CONTROLLED_BY_OTHER = "controlled_by_other"
    WRONG_MODE = "wrong_mode"
    NOT_ARMED = "not_armed"
    ESTOP_LATCHED = "estop_latched"
    ARMING_CHECKS = "arming_checks"
    NEEDS_NAVIGATION = "needs_navigation"
    NO_PATH = "no_path"
    MAESTRO_NOT_CONNECTED = "maestro_not_connected"
    PATH_IN_USE = "path_in_use"
    INVALID_PATH = "invalid_path"
    PATH_NOT_DRIVABLE = "path_not_drivable"


class _Msg(BaseModel):
    # commands are validated with strict=True (roverd.commands.parse_command): no coercion
    model_config = ConfigDict(frozen=True, extra="forbid")


class WireSchema(GenerateJsonSchema):
    """Pydantic's JSON Schema with the ``$schema`` dialect named at the top."""

    def generate(self, schema: CoreSchema, mode: Any = "validation") -> JsonSchemaValue:
        out = super().generate(schema, mode=mode)
        for definition in [out, *out.get("$defs", {}).values()]:
            # a command's "type" has a default in Python, but on the wire it selects the
            # command: the schema requires it, as the parser does
            if "const" in definition.get("properties", {}).get("type", {}):
                required = definition.setdefault("required", [])
                if "type" not in required:
                    required.insert(0, "type")
        return {"$schema": JSON_SCHEMA_DIALECT, **out}


def _field(description: str, **kwargs: Any) -> Any:
    return Field(description=description, **kwargs)


SchemaField = Annotated[
    Literal[1],
    Field(
        alias="schema",
        description="wire schema version; a rover refuses a command in a schema it does not speak",
    ),
]


class Arm(_Msg):
    """DISARMED -> HOLD, when the arming checks pass (NAV420 healthy, Maestro connected)."""

    type: Literal["arm"] = "arm"


class Disarm(_Msg):
    """Any mode but ESTOP -> DISARMED (neutral pulses)."""

    type: Literal["disarm"] = "disarm"


class EStop(_Msg):
    """Latch ESTOP: any operator, always, never rate-limited (also a put on its estop key)."""

    type: Literal["estop"] = "estop"


class Reset(_Msg):
    """ESTOP -> DISARMED; only by the station in control or a supervisor."""

    type: Literal["reset"] = "reset"


class Take(_Msg):
    """Take control of the rover: refused while another station holds it (its lease alive)."""

    type: Literal["take"] = "take"


class Release(_Msg):
    """Give control back (a driving rover goes to HOLD first)."""

    type: Literal["release"] = "release"


class SetMode(_Msg):
    """Change mode: HOLD, MANUAL, AUTO or PATH (armed; AUTO/PATH need navigation)."""

    type: Literal["mode"] = "mode"
    mode: Annotated[Literal["HOLD", "MANUAL", "AUTO", "PATH"], _field("the mode asked for")]


class Drive(_Msg):
    """AUTO setpoint: speed along the heading and the heading (NED, 0 = north, cw)."""

    type: Literal["drive"] = "drive"
    speed_m_s: Annotated[
        float,
        Field(ge=-3.0, le=5.0, allow_inf_nan=False, description="speed setpoint [m/s]"),
    ]
    heading_rad: Annotated[
        float,
        Field(
            ge=-2 * math.pi,
            le=2 * math.pi,
            allow_inf_nan=False,
            description="heading setpoint [rad], NED: 0 = north, positive clockwise",
        ),
    ]


class Manual(_Msg):
    """MANUAL setpoint: normalised throttle and steering in [-1, 1]."""

    type: Literal["manual"] = "manual"
    throttle: Annotated[
        float,
        Field(ge=-1.0, le=1.0, allow_inf_nan=False, description="throttle [1], -1 .. 1"),
    ]
    steer: Annotated[
        float,
        Field(ge=-1.0, le=1.0, allow_inf_nan=False, description="steering [1], -1 .. 1, + = right"),
    ]


class Adapt(_Msg):
    """Switch the adaptive element on or off, or zero its weights."""

    type: Literal["adapt"] = "adapt"
    action: Annotated[Literal["on", "off", "reset"], _field("what to do with the adaptation")]


MAX_POINT_M = 1e5  # waypoints lie within 100 km of the origin
Waypoint = Annotated[
    tuple[
        Annotated[
            float,
            Field(
                ge=-MAX_POINT_M,
                le=MAX_POINT_M,
                allow_inf_nan=False,
                description="north [m] in the rover's local frame",
            ),
        ],
        Annotated[
            float,
            Field(
                ge=-MAX_POINT_M,
                le=MAX_POINT_M,
                allow_inf_nan=False,
                description="east [m] in the rover's local frame",
            ),
        ],
        Annotated[
            float,
            Field(
                ge=0.0,
                le=5.0,
                allow_inf_nan=False,
                description="speed to the next waypoint [m/s], 0 .. 5",
            ),
        ],
    ],
    _field("one waypoint: [north_m, east_m, speed_m_s]"),
]


class PathUpload(_Msg):
    """Waypoints ``[north_m, east_m, speed_m_s]`` in the rover's local frame."""

    type: Literal["path"] = "path"
    points: Annotated[
        list[Waypoint],
        Field(
            min_length=2,
            max_length=MAX_PATH_POINTS,
            description="waypoints in order, each [north_m, east_m, speed_m_s]",
        ),
    ]
    lookahead_m: Annotated[
        float,
        Field(
            gt=0.2,
            le=20.0,
            description="pure-pursuit look-ahead distance [m] ([guidance] law pure-pursuit)",
        ),
    ] = 2.0


class Heartbeat(_Msg):
    """Keeps the command stream (and the sender's lease on control) alive."""

    type: Literal["heartbeat"] = "heartbeat"


class Sysid(_Msg):
    """Run an identification manoeuvre of section 5.1 in MANUAL (a manual command aborts it)."""

    type: Literal["sysid"] = "sysid"
    manoeuvre: Annotated[
        Literal["throttle-steps", "steering-steps"], _field("which scripted manoeuvre")
    ]


CommandBody = Annotated[
    Arm
    | Disarm
    | EStop
    | Reset
    | Take
    | Release
    | SetMode
    | Drive
    | Manual
    | Adapt
    | PathUpload
    | Heartbeat
    | Sysid,
    Field(discriminator="type", description="the command, selected by its type"),
]


class CommandRequest(_Msg):
    """The payload of a query on ``rover/<name>/cmd/<station>``.

    Who sent it is the key it came on (bound to the station's certificate or
    user name by the rover's access list), never this JSON: ``station``, if
    given, must be that same name.
    """

    schema_: SchemaField = SCHEMA_VERSION
    station: Annotated[
        str | None,
        Field(
            pattern=STATION_NAME,
            description="optional: the sender's station name; must match the key it came on",
        ),
    ] = None
    seq: Annotated[
        int, Field(ge=0, description="the sender's sequence number, echoed in the reply")
    ] = 0
    command: CommandBody

    model_config = ConfigDict(frozen=True, extra="forbid", populate_by_name=True)


class CommandReply(_Msg):
    """The rover's one answer to a command, on the key the command came on."""

    schema_: SchemaField = SCHEMA_VERSION
    accepted: Annotated[bool, _field("whether the command was carried out")]
    reason: Annotated[str, _field("why not, when refused (at most 200 characters)")] = ""
    code: Annotated[
        RefusalCode | None,
        _field("why not, as a stable code (docs/protocol.md); null when accepted"),
    ] = None
    mode: Annotated[Mode, _field("the rover's mode after the command")]
    seq: Annotated[int, _field("the request's seq")] = 0
    controller: Annotated[
        str | None, _field("the station in control after the command (null: nobody)")
    ] = None

    model_config = ConfigDict(frozen=True, extra="forbid", populate_by_name=True)


Triple = Annotated[
    tuple[
        Annotated[float, _field("median (p50)")],
        Annotated[float, _field("99th percentile (p99)")],
        Annotated[float, _field("maximum")],
    ],
    _field("[p50, p99, max] over the last 2,000 ticks"),
]


class Histogram(_Msg):
    """Counts over the whole run: ``counts[i]`` is values below ``edges[i]`` (and at or
    above the edge before it); the last count is everything at or above the last edge."""

    edges: Annotated[tuple[float, ...], _field("bin upper edges, ascending")]
    counts: Annotated[tuple[int, ...], _field("counts per bin; one more than edges")]


class LoopStats(_Msg):
    """Timing of the fixed-rate loop."""

    period_error_us: Annotated[Triple, _field("tick start lateness [us]: [p50, p99, max]")]
    exec_time_us: Annotated[Triple, _field("tick execution time [us]: [p50, p99, max]")]
    sample_age_ms: Annotated[Triple, _field("NAV420 sample age at actuation [ms]: [p50, p99, max]")]
    overruns: Annotated[int, _field("ticks that ran past their period")]
    missed_periods: Annotated[int, _field("periods skipped because a tick ran late")]
    ticks: Annotated[int, _field("ticks since start")]
    # the whole run
    run_max: Annotated[
        dict[str, float],
        _field("whole-run maxima: period_error_us [us], exec_time_us [us], sample_age_ms [ms]"),
    ] = {}
    period_error_hist_us: Annotated[
        Histogram | None, _field("whole-run histogram of tick start lateness [us]")
    ] = None
    sample_age_hist_ms: Annotated[
        Histogram | None, _field("whole-run histogram of sample age at actuation [ms]")
    ] = None
    sample_ticks: Annotated[
        int, _field("ticks a NAV420 sample started (the rest ran on their deadline)")
    ] = 0
    failsafes_by_reason: Annotated[
        dict[str, int], _field("failsafes since start, counted by reason")
    ] = {}


FrontRear = tuple[
    Annotated[float, _field("front axle")],
    Annotated[float, _field("rear axle")],
]


Pulses = Annotated[
    tuple[
        Annotated[float, _field("front throttle pulse [us]")],
        Annotated[float, _field("rear throttle pulse [us]")],
        Annotated[float, _field("front steering pulse [us]")],
        Annotated[float, _field("rear steering pulse [us]")],
    ],
    _field("pulse widths written [us]: [front throttle, rear throttle, front steer, rear steer]"),
]
Failsafes = Annotated[
    list[str],
    _field(
        "why the rover is (or would be) held: one reason per failsafe; a reason that begins"
        " 'in HOLD after: ' sent the rover to the HOLD it is in and its cause has gone"
    ),
]
FailsafeCodes = Annotated[
    list[FailsafeCode],
    _field("the code of each entry of failsafes, in the same order (docs/protocol.md)"),
]
HeldAfter = Annotated[
    list[FailsafeCode],
    _field(
        "codes of the failsafes that sent the rover to the HOLD it is in and whose cause has"
        " gone (kept until the next mode change)"
    ),
]


class PathProgress(_Msg):
    """PATH: how far along the path the guidance is."""

    path_id: Annotated[int, _field("the path's id, as in the status's path")]
    segment: Annotated[int, _field("the segment the rover is on, 0 = first waypoint to second")]
    progress_m: Annotated[float, _field("distance along the path from its start [m]")]
    to_go_m: Annotated[float, _field("distance along the path still to go [m]")]
    eta_s: Annotated[
        float | None,
        _field(
            "time to the end at the configured speed profile (pure pursuit: the waypoints' "
            "speeds) [s]; after a slide the rover is slower (null: a speed of 0 ahead)"
        ),
    ]
    cross_track_m: Annotated[float, _field("distance from the path [m]")]
    finished: Annotated[bool, _field("the end of the path is reached")]
    slides: Annotated[
        int,
        _field(
            "slides seen since PATH was entered (the heading held off the guidance's "
            "reference); PATH entered again starts from 0 and the configured profile"
        ),
    ] = 0
    lateral_accel_limit_m_s2: Annotated[
        float | None,
        _field(
            "the lateral acceleration the speed profile plans for [m/s^2]: below the "
            "configured limit after a slide (null: pure pursuit, which plans for none)"
        ),
    ] = None


class Telemetry(_Msg):
    """Published on ``rover/<name>/telemetry`` at ``telemetry_hz`` (dropped on congestion)."""

    schema_: SchemaField = SCHEMA_VERSION
    t_s: Annotated[float, _field("rover monotonic time [s]")]
    seq: Annotated[int, _field("telemetry sequence number (gaps: samples dropped)")]
    mode: Annotated[Mode, _field("current mode")]
    hold_stopped: Annotated[bool, _field("in HOLD: the rover has come to rest")]
    speed_m_s: Annotated[float, _field("measured speed [m/s] (0 when navigation is invalid)")]
    heading_rad: Annotated[float, _field("measured heading [rad], NED: 0 north, clockwise")]
    yaw_rate_rad_s: Annotated[float, _field("measured yaw rate [rad/s], + clockwise")]
    north_m: Annotated[float, _field("position north of the origin [m]")]
    east_m: Annotated[float, _field("position east of the origin [m]")]
    speed_cmd_m_s: Annotated[float, _field("speed command [m/s]")]
    heading_cmd_rad: Annotated[float, _field("heading command [rad]")]
    speed_ref_m_s: Annotated[float, _field("speed reference model output [m/s]")]
    heading_ref_rad: Annotated[float, _field("heading reference model output [rad]")]
    yaw_rate_ref_rad_s: Annotated[float, _field("yaw-rate reference [rad/s]")]
    nn_speed_m_s2: Annotated[
        float,
        _field("adaptive element, speed channel [m/s^2]; 0 unless adaptation.speed_network"),
    ]
    nn_yaw_rad_s2: Annotated[float, _field("adaptive element, yaw channel [rad/s^2]")]
    weight_norm_speed: Annotated[
        float, _field("norm of the speed network's weights [1]; 0 unless adaptation.speed_network")
    ]
    weight_norm_yaw: Annotated[float, _field("norm of the yaw network's weights [1]")]
    throttle: Annotated[FrontRear, _field("throttle written [1], -1 .. 1: [front, rear]")]
    steer_rad: Annotated[FrontRear, _field("road-wheel angle [rad], + right: [front, rear]")]
    pulses_us: Pulses
    failsafes: Failsafes
    failsafe_codes: FailsafeCodes = []
    held_after: HeldAfter = []
    adapting: Annotated[bool, _field("the adaptive element is learning")]
    controller_active: Annotated[
        Literal["adaptive", "fixed", "baseline"],
        _field("the controller driving: adaptive, or the one it fell back to"),
    ] = "adaptive"
    fallback_reason: Annotated[
        str, _field("why the adaptive controller is not the one running ('' when it is)")
    ] = ""
    controller: Annotated[str | None, _field("the station in control (null: nobody)")] = None
    target_m: Annotated[
        tuple[
            Annotated[float, _field("north [m]")],
            Annotated[float, _field("east [m]")],
        ]
        | None,
        _field("PATH: the point the guidance aims at (null in other modes)"),
    ] = None
    path: Annotated[
        PathProgress | None, _field("PATH: progress along the path (null in other modes)")
    ] = None

    model_config = ConfigDict(frozen=True, extra="forbid", populate_by_name=True)


class Origin(_Msg):
    """The local frame's origin: north/east metres are measured from here."""

    lat_deg: Annotated[float, _field("latitude of the origin [deg]")]
    lon_deg: Annotated[float, _field("longitude of the origin [deg]")]
    source: Annotated[
        Literal["config", "first fix"],
        _field("how it was chosen: nav420.origin_lat_deg/lon_deg, or the first valid fix"),
    ]


class ProcessSetting(_Msg):
    """One [loop] process setting: what the configuration asked for and what took effect."""

    state: Annotated[
        Literal["applied", "off", "refused"],
        _field("applied; off (not requested by the configuration); refused (see reason)"),
    ]
    requested: Annotated[
        int | None,
        _field("the value asked for: priority, CPU, latency [us] (null: off, or a yes/no)"),
    ] = None
    effective: Annotated[
        int | None, _field("the value in effect, read back where it can be (null: none)")
    ] = None
    reason: Annotated[str | None, _field("why it was refused, as the system said")] = None


class ProcessStatus(_Msg):
    """The process settings the daemon applied at start-up ([loop] of the configuration)."""

    realtime: Annotated[
        ProcessSetting, _field("SCHED_FIFO for the loop thread (loop.realtime_priority)")
    ]
    memory_locked: Annotated[ProcessSetting, _field("mlockall of the process (loop.lock_memory)")]
    cpu_pinned: Annotated[ProcessSetting, _field("the loop thread on one CPU (loop.cpu)")]
    cpu_latency: Annotated[
        ProcessSetting,
        _field("CPU wake-up latency bound held on /dev/cpu_dma_latency (loop.cpu_dma_latency_us)"),
    ]
    gc_frozen: Annotated[
        ProcessSetting, _field("start-up objects frozen out of the GC (loop.gc_freeze)")
    ]


class PathInfo(_Msg):
    """The path the rover holds, as it was accepted: what PATH follows."""

    path_id: Annotated[int, _field("1 for the first path accepted since start, then 2, ...")]
    points: Annotated[
        list[Waypoint], _field("the waypoints as uploaded, each [north_m, east_m, speed_m_s]")
    ]
    lookahead_m: Annotated[float, _field("pure-pursuit look-ahead distance [m]")]
    length_m: Annotated[
        float, _field("length of the path as driven (line of sight rounds its corners) [m]")
    ]
    state: Annotated[
        Literal["uploaded", "running", "done"],
        _field("uploaded (not followed since), running (in PATH), done (its last run ended)"),
    ]


class GpsFix(_Msg):
    """The NAV420's solution as the rover judges it, from its newest accepted sample."""

    fix: Annotated[
        Literal["ok", "none", "stale", "invalid", "poor"],
        _field(
            "ok; none (no sample yet); stale (none lately); invalid (the status word says so);"
            " poor (accuracy code above nav420.max_accuracy)"
        ),
    ]
    accuracy: Annotated[
        int | None, _field("the sample's accuracy code (lower is better; null: no sample)")
    ]
    status_word: Annotated[int | None, _field("the sample's status word (null: no sample)")]


class StationInfo(_Msg):
    """One ground station as the rover sees it."""

    name: Annotated[str, _field("the station's authenticated name")]
    alive: Annotated[bool, _field("its liveliness token is present")]
    heard_s_ago: Annotated[float | None, _field("time since its last command [s] (null: none yet)")]


class Status(_Msg):
    """Published on ``rover/<name>/status`` at 1 Hz."""

    schema_: SchemaField = SCHEMA_VERSION
    rover: Annotated[str, _field("the rover's name")]
    t_s: Annotated[float, _field("rover monotonic time [s]")]
    mode: Annotated[Mode, _field("current mode")]
    estop_latched: Annotated[bool, _field("ESTOP is latched (reset needed)")]
    failsafes: Failsafes
    failsafe_codes: FailsafeCodes = []
    held_after: HeldAfter = []
    last_transition: Annotated[str, _field("the last mode change and why")]
    adaptation: Annotated[
        dict[str, Any],
        _field(
            "adaptation state: enabled, fault, controller_active, fallback_reason, fallbacks,"
            " weight norms, steering_delay_s (the steering's transport delay the yaw"
            " estimate found and allows for, 0: none) [s], speed_changes (the changes of"
            " the speed plant the estimate has seen and relearned since the start)"
        ),
    ]
    nav420: Annotated[
        dict[str, Any], _field("NAV420 link health (a value of null in it: none yet)")
    ]
    maestro: Annotated[dict[str, Any], _field("Maestro link health")]
    loop: Annotated[LoopStats, _field("loop timing")]
    stations: Annotated[
        list[str],
        _field(
            "authenticated stations present (liveliness) or heard from within"
            " failsafe.station_timeout_s, sorted"
        ),
    ]
    station_links: Annotated[
        list[StationInfo], _field("the same stations, each with its presence and silence")
    ] = []
    controller: Annotated[str | None, _field("the station in control (null: nobody)")] = None
    counters: Annotated[dict[str, int], _field("event counters since start")]
    origin: Annotated[
        Origin | None,
        _field("the local frame's origin (null until configured or a first valid fix)"),
    ] = None
    process: Annotated[
        ProcessStatus | None,
        _field("process settings in effect (null: this runner applies none, e.g. a simulation)"),
    ] = None
    path: Annotated[
        PathInfo | None, _field("the path the rover holds (null: none uploaded since start)")
    ] = None
    gps: Annotated[GpsFix | None, _field("the NAV420's fix (null: a runner without one)")] = None

    model_config = ConfigDict(frozen=True, extra="forbid", populate_by_name=True)
