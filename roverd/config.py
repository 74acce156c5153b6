"""The rover's configuration: frozen pydantic models loaded once from TOML.

Every key has a default that is documented in ``config/rover.toml`` with its
unit. Unknown keys and out-of-range values are errors that name the dotted key
and the allowed range (:class:`roverd.errors.ConfigError`). Nothing rereads the
configuration behind the loop's back: these objects are immutable.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from roverd.control.params import (  # re-exported: config.py's public names stay
    ActuatorConfig,
    AdaptationConfig,
    BaselineConfig,
    ChannelConfig,
    ChannelStatus,
    ControllerConfig,
    FeedbackConfig,
    GuidanceConfig,
    ModelConfig,
    ReferenceConfig,
)
from roverd.errors import ConfigError

__all__ = [
    "ActuatorConfig",
    "AdaptationConfig",
    "BaselineConfig",
    "ChannelConfig",
    "ChannelStatus",
    "ControllerConfig",
    "FailsafeConfig",
    "FeedbackConfig",
    "GuidanceConfig",
    "LogConfig",
    "LoopConfig",
    "MaestroConfig",
    "ModelConfig",
    "Nav420Config",
    "PlausibilityConfig",
    "ReferenceConfig",
    "RoverConfig",
    "SecurityConfig",
    "ServoChannelConfig",
    "ZenohConfig",
    "deep_merge",
    "format_validation_error",
    "load_rover_config",
    "parse_rover_config",
    "read_toml",
    "require_finite",
]


Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class PlausibilityConfig(_Frozen):
    """What a sample may claim (``roverd/loop/navcheck.py``); defaults from the rover's physics,
    derived in docs/security-guide.md. A sample beyond them is refused and counted; ``max_refused``
    of them within ``window_s`` is the NAV420 failsafe."""

    max_speed_m_s: Positive = 6.0
    max_accel_m_s2: Positive = 15.0
    max_yaw_rate_rad_s: Positive = 6.0
    max_yaw_accel_rad_s2: Positive = 80.0
    velocity_tolerance_m_s: NonNegative = 0.3
    yaw_rate_tolerance_rad_s: NonNegative = 0.2
    heading_tolerance_rad: Annotated[float, Field(gt=0.0, le=math.pi)] = 0.05
    position_tolerance_m: Positive = 10.0
    window_s: Annotated[float, Field(gt=0.0, le=60.0)] = 1.0
    max_refused: Annotated[int, Field(ge=1, le=10_000)] = 5
    reanchor_after_s: Annotated[float, Field(gt=0.0, le=60.0)] = 1.0
    # the windowed consistency check: over up to consistency_window_s, the heading must
    # follow the integrated yaw rate and the position the integrated velocity, within
    # a fixed part (noise, a GPS update's step) plus a drift that grows with the span
    consistency_window_s: Annotated[float, Field(gt=0.0, le=60.0)] = 2.0
    heading_consistency_rad: Annotated[float, Field(gt=0.0, le=math.pi)] = 0.1
    heading_drift_rad_s: NonNegative = 0.05
    position_consistency_m: Positive = 5.0
    velocity_drift_m_s: NonNegative = 0.5


class Nav420Config(_Frozen):
    """The INS/GPS on its serial port. Status bits are unverified on hardware: configurable."""

    port: str = "/dev/serial/by-id/usb-FTDI_FT232R_USB_UART_NAV420-if00-port0"
    baud: Literal[9600, 19200, 38400, 57600] = 57600
    framing: Literal["nav420", "nav440"] = "nav420"
    rate_hz: Literal[2, 10, 20, 25, 50, 100] = 100
    configure_on_start: bool = True
    stale_after_s: Annotated[float, Field(gt=0.0, le=5.0)] = 0.1
    invalid_status_mask: Annotated[int, Field(ge=0, le=0xFFFF)] = 0x0100
    max_accuracy: Annotated[int, Field(ge=0, le=3)] = 2
    # NAV440 BITstatus (protocols.md section 2): masterFail (bit 0), softwareError (bit 3),
    # softwareStatus (bit 11: algorithm initialising or attitude only, no navigation)
    nav440_invalid_status_mask: Annotated[int, Field(ge=0, le=0xFFFF)] = 0x0809
    plausibility: PlausibilityConfig = PlausibilityConfig()
    origin_lat_deg: Annotated[float, Field(ge=-90.0, le=90.0)] | None = None
    origin_lon_deg: Annotated[float, Field(ge=-180.0, le=180.0)] | None = None


class ServoChannelConfig(_Frozen):
    """One Maestro channel: pulse widths [us] at full reverse/left, neutral, full forward/right."""

    channel: Annotated[int, Field(ge=0, le=23)]
    min_us: Annotated[float, Field(ge=400.0, le=3000.0)] = 1000.0
    neutral_us: Annotated[float, Field(ge=400.0, le=3000.0)] = 1500.0
    max_us: Annotated[float, Field(ge=400.0, le=3000.0)] = 2000.0
    reversed: bool = False

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if not self.min_us <= self.neutral_us <= self.max_us:
            raise ValueError("need min_us <= neutral_us <= max_us")
        return self


class MaestroConfig(_Frozen):
    """The servo controller on its serial port (USB command port in dual-port mode)."""

    port: str = (
        "/dev/serial/by-id/"
        "usb-Pololu_Corporation_Pololu_Mini_Maestro_6-Channel_USB_Servo_Controller-if00"
    )
    baud: Annotated[int, Field(ge=1200, le=250000)] = 115200
    protocol: Literal["compact", "pololu"] = "compact"
    device_number: Annotated[int, Field(ge=0, le=127)] = 12
    crc: bool = False
    set_multiple: bool = True
    error_poll_hz: Annotated[float, Field(gt=0.0, le=50.0)] = 2.0
    steer_full_scale_rad: Annotated[float, Field(gt=0.0, le=1.5)] = 0.5
    front_throttle: ServoChannelConfig = ServoChannelConfig(channel=0)
    rear_throttle: ServoChannelConfig = ServoChannelConfig(channel=1)
    front_steer: ServoChannelConfig = ServoChannelConfig(channel=2)
    rear_steer: ServoChannelConfig = ServoChannelConfig(channel=3)

    @model_validator(mode="after")
    def _distinct_channels(self) -> Self:
        used = [c.channel for c in self.channels()]
        if len(set(used)) != len(used):
            raise ValueError(f"two functions share a channel: {used}")
        return self

    def channels(self) -> tuple[ServoChannelConfig, ...]:
        """In the controller's order: front/rear throttle, front/rear steering."""
        return (self.front_throttle, self.rear_throttle, self.front_steer, self.rear_steer)


class ZenohConfig(_Frozen):
    """The rover's Zenoh session. Multicast scouting is off unless asked for."""

    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] = Field(default_factory=lambda: ["tls/0.0.0.0:7447"])
    connect: list[str] = Field(default_factory=list)
    multicast_scouting: bool = False
    lease_s: Annotated[float, Field(ge=0.5, le=60.0)] = 2.5
    telemetry_hz: Annotated[float, Field(gt=0.0, le=200.0)] = 50.0
    status_hz: Annotated[float, Field(gt=0.0, le=10.0)] = 1.0
    # the transport's limits (docs/security-guide.md, "Sessions and memory"): what one
    # session may make the rover hold, and how long a connection may take to become one.
    # A message (a query, a put) over this is dropped by Zenoh unread; a path upload is
    # at most 160 kB of JSON (roverd.commands.MAX_PATH_BYTES)
    max_message_bytes: Annotated[int, Field(ge=4096, le=1 << 30)] = 262_144
    batch_bytes: Annotated[int, Field(ge=1024, le=65_535)] = 65_535  # one link batch
    queue_batches: Annotated[int, Field(ge=1, le=16)] = 2  # batches queued per priority
    max_sessions: Annotated[int, Field(ge=1, le=10_000)] = 32  # open at once
    accept_pending: Annotated[int, Field(ge=1, le=10_000)] = 100  # handshakes in progress
    accept_timeout_s: Annotated[float, Field(gt=0.0, le=60.0)] = 2.0  # Zenoh's handshake
    tls_handshake_timeout_s: Annotated[float, Field(gt=0.0, le=60.0)] = 2.0  # TLS's, before
    json5: dict[str, Any] = Field(default_factory=dict)  # expert: extra session settings


class SecurityConfig(_Frozen):
    """Who may talk to the rover. ``mtls``: mutual TLS, roles by certificate common name;
    ``usrpwd``: user names and passwords, roles by user name; ``none``: anyone (demo only).

    The rover's own Zenoh session enforces access control with default deny:
    operators may command, observers may only read telemetry and status,
    nobody else gets anything.
    """

    mode: Literal["mtls", "usrpwd", "none"] = "mtls"
    ca_certificate: str = "/etc/roverd/tls/ca.pem"
    certificate: str = "/etc/roverd/tls/rover.pem"
    private_key: str = "/etc/roverd/tls/rover.key"
    user: str = "rover"
    password_file: str = "/etc/roverd/rover.password"
    credentials_file: str = "/etc/roverd/credentials"  # "user:password" lines of the stations
    operators: list[Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")]] = Field(
        default_factory=list
    )
    observers: list[Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")]] = Field(
        default_factory=list
    )
    # operators who may also reset an ESTOP latched while another station is in control
    supervisors: list[Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")]] = Field(
        default_factory=list
    )

    # Zenoh routers (certificate common names / user names) trusted to carry the stations'
    # traffic: the router, not the rover, then enforces which station speaks on which key
    routers: list[Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")]] = Field(
        default_factory=list
    )
    # station names (certificate common names or user names) refused whatever the lists
    # above say: they never enter the rover's access list
    revoked: list[Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")]] = Field(
        default_factory=list
    )

    @model_validator(mode="after")
    def _roles_disjoint(self) -> Self:
        both = sorted(set(self.operators) & set(self.observers))
        if both:
            raise ValueError(f"{both} are listed as both operators and observers")
        strangers = sorted(set(self.supervisors) - set(self.operators))
        if strangers and self.mode != "none":
            raise ValueError(f"supervisors {strangers} must be operators too")
        return self

    @property
    def active_operators(self) -> list[str]:
        """Operators minus the revoked: what the access list lets command."""
        return [name for name in self.operators if name not in self.revoked]

    @property
    def active_observers(self) -> list[str]:
        return [name for name in self.observers if name not in self.revoked]


class FailsafeConfig(_Frozen):
    """Timeouts that send a driving rover to HOLD, each with a logged reason."""

    command_timeout_s: Annotated[float, Field(gt=0.0, le=10.0)] = 0.5
    station_timeout_s: Annotated[float, Field(gt=0.0, le=60.0)] = 3.0
    hold_stop_speed_m_s: Annotated[float, Field(gt=0.0, le=1.0)] = 0.1
    hold_settle_s: Annotated[float, Field(ge=0.0, le=10.0)] = 0.5
    command_rate_limit_hz: Annotated[float, Field(gt=0.0, le=1000.0)] = 50.0
    command_burst: Annotated[int, Field(ge=1, le=1000)] = 20
    # control is lost when the station in control has neither a liveliness token nor sent
    # anything for this long (then another operator may take it)
    control_lease_s: Annotated[float, Field(gt=0.0, le=60.0)] = 3.0
    # uncommanded motion (roverd.loop.motionwatch): moving while the outputs say stand still
    # (DISARMED, ESTOP, HOLD once stopped) faster than a coast-down from where it was, by
    # more than these, for uncommanded_time_s: ESTOP and no throttle pulses until reset
    uncommanded_motion: bool = True
    uncommanded_speed_m_s: Annotated[float, Field(gt=0.0, le=10.0)] = 0.1
    uncommanded_yaw_rate_rad_s: Annotated[float, Field(gt=0.0, le=10.0)] = 0.1
    uncommanded_time_s: Annotated[float, Field(gt=0.0, le=10.0)] = 0.3
    uncommanded_coast_s: Annotated[float, Field(gt=0.0, le=30.0)] = 2.5


class LoopConfig(_Frozen):
    realtime_priority: Annotated[int, Field(ge=0, le=99)] = 20  # SCHED_FIFO; 0 = off
    lock_memory: bool = True
    gc_freeze: bool = True
    switch_interval_s: Annotated[float, Field(gt=0.0, le=0.1)] = 0.0005
    # the loop thread runs on this CPU only (sched_setaffinity); None: wherever the kernel puts it
    cpu: Annotated[int, Field(ge=0, le=1023)] | None = None
    # the NAV420's packets start the ticks (deadlines still bound them); false: the loop
    # sleeps to its own deadlines and takes whatever bytes arrived
    sensor_driven: bool = True
    # while waiting for a tick, commands are answered this often (0: only in the tick)
    command_poll_s: Annotated[float, Field(ge=0.0, le=0.1)] = 0.002
    # a PM QoS request (/dev/cpu_dma_latency) held while the daemon runs: the CPUs enter no
    # idle state slower to leave than this; 0 keeps them polling when idle (what cyclictest
    # asks; it costs power). -1: the machine's own idle states (a halted or deep one
    # loses the caches the tick needs). Refused (no write access): logged, and off
    cpu_dma_latency_us: Annotated[int, Field(ge=-1, le=2_000_000_000)] = 0


class LogConfig(_Frozen):
    """The flight recorder (MCAP, JSON channels; Foxglove opens it as is)."""

    enabled: bool = True
    directory: str = "/var/lib/roverd/logs"
    max_file_mb: Annotated[float, Field(gt=0.0, le=100_000.0)] = 256.0
    # the live segment rotates after this long (or max_file_mb of data, whichever first)
    segment_s: Annotated[float, Field(ge=1.0, le=86_400.0)] = 600.0
    # closed segments rewritten as compressed, indexed MCAP (roverd.log.compact)
    compact: bool = True
    # the directory's *.mcap files together: beyond it the oldest are deleted
    max_total_mb: Annotated[float, Field(gt=0.0, le=10_000_000.0)] = 4096.0
    queue_size: Annotated[int, Field(ge=16, le=1_000_000)] = 8192
    # tick records encoded this many at a time on the post-tick thread (the first of each
    # batch runs cold, the rest warm): cheaper, but a process killed outright loses up to
    # this many ticks less one (a loop that stops ticking, none). 1: none lost to a kill -9,
    # as tests/test_faults.py holds the shipped daemon to (roverd.loop.logfeed)
    batch_ticks: Annotated[int, Field(ge=1, le=100)] = 1

    @model_validator(mode="after")
    def _total_holds_a_file(self) -> Self:
        if self.max_total_mb < 2 * self.max_file_mb:
            raise ValueError("max_total_mb must hold at least two files of max_file_mb")
        return self


class RoverConfig(_Frozen):
    """The whole rover configuration file."""

    name: Annotated[str, Field(pattern=r"^[a-z0-9][a-z0-9_-]{0,31}$")] = "max1"
    rate_hz: Annotated[float, Field(ge=10.0, le=1000.0)] = 100.0
    controller: ControllerConfig = ControllerConfig()
    guidance: GuidanceConfig = GuidanceConfig()
    nav420: Nav420Config = Nav420Config()
    maestro: MaestroConfig = MaestroConfig()
    zenoh: ZenohConfig = ZenohConfig()
    security: SecurityConfig = SecurityConfig()
    failsafe: FailsafeConfig = FailsafeConfig()
    loop: LoopConfig = LoopConfig()
    log: LogConfig = LogConfig()


def format_validation_error(err: ValidationError, source: str) -> str:
    """One line per problem: ``source: dotted.key: message``."""
    lines = []
    for problem in err.errors():
        key = ".".join(str(part) for part in problem["loc"]) or "<root>"
        lines.append(f"{source}: {key}: {problem['msg']}")
    return "\n".join(lines)


def read_toml(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError as err:
        raise ConfigError(f"{path}: no such file") from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from err


def parse_rover_config(data: dict[str, Any], source: str = "<config>") -> RoverConfig:
    """Validate a parsed TOML mapping; raise ConfigError naming every bad key."""
    try:
        return RoverConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, source)) from err


def load_rover_config(path: Path) -> RoverConfig:
    return parse_rover_config(read_toml(path), str(path))


def deep_merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """Return ``base`` with ``override`` merged in, table by table."""
    merged = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = deep_merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def require_finite(name: str, value: float) -> float:
    if not math.isfinite(value):
        raise ConfigError(f"{name}: must be a finite number, got {value}")
    return value
