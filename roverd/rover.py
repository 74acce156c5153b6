"""One tick of the rover: drain inputs, run the modes and the controller, write pulses.

:class:`Rover` holds no thread and no clock: ``tick(now_s)`` is called by the
loop (``roverd/daemon.py``) at the fixed rate, or by a test with a fake clock.
Devices and the ground link are passed in (``roverd/ports.py``), so tests
run the same code against fakes.
"""

from __future__ import annotations

import base64
import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import structlog

from roverd.commands import RateLimiter, parse_command
from roverd.config import RoverConfig
from roverd.control.adaptive import AdaptiveController
from roverd.control.allocation import Allocator
from roverd.control.mathutil import all_finite
from roverd.control.types import NEUTRAL, ActuatorOutputs, Command, Diagnostics, VehicleState
from roverd.devices import calibrations, pulse_targets
from roverd.drivers.nav420 import NavSample
from roverd.flightlog import POSE_EVERY_TICKS, FlightRecorder, diagnostics_fields, state_fields
from roverd.foxglove_schemas import pose_messages
from roverd.geodesy import to_local
from roverd.guidance import Path, PathFollower
from roverd.messages import (
    Adapt,
    Arm,
    CommandReply,
    CommandRequest,
    Disarm,
    Drive,
    EStop,
    Heartbeat,
    LoopStats,
    Manual,
    Mode,
    Origin,
    PathUpload,
    Reset,
    SetMode,
    Status,
    Sysid,
    Telemetry,
)
from roverd.modes import DRIVING, Event, ModeMachine
from roverd.ports import GroundLink, NavSource, ServoSink
from roverd.sysid import manoeuvre_setpoint
from roverd.timing import RollingStats, Scheduler

log = structlog.get_logger("roverd")

MAX_COMMANDS_PER_TICK = 64
LOG_REPEAT_S = 1.0
PATH_DONE_SPEED_M_S = 0.1


@dataclass
class Counters:
    commands_accepted: int = 0
    commands_refused: int = 0
    commands_invalid: int = 0
    commands_rate_limited: int = 0
    failsafes: int = 0
    nonfinite_outputs: int = 0
    servo_write_failures: int = 0
    telemetry_published: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class Stations:
    alive: set[str] = field(default_factory=set)
    last_heard_s: dict[str, float] = field(default_factory=dict)

    def heard(self, station: str, now_s: float) -> None:
        self.last_heard_s[station] = now_s
        if len(self.last_heard_s) > 64:
            oldest = min(self.last_heard_s, key=self.last_heard_s.__getitem__)
            del self.last_heard_s[oldest]

    def any_present(self, now_s: float, timeout_s: float) -> bool:
        recent = any(now_s - t <= timeout_s for t in self.last_heard_s.values())
        return bool(self.alive) or recent

    def names(self) -> list[str]:
        return sorted(self.alive | set(self.last_heard_s))


class Rover:
    def __init__(
        self,
        cfg: RoverConfig,
        nav: NavSource,
        servo: ServoSink,
        link: GroundLink | None,
        scheduler: Scheduler | None = None,
        recorder: FlightRecorder | None = None,
    ) -> None:
        self.cfg = cfg
        self.nav = nav
        self.servo = servo
        self.link = link
        self.scheduler = scheduler
        self.recorder = recorder
        self.controller = AdaptiveController(cfg.controller)
        self.manual_allocator = Allocator(cfg.controller.actuators)
        self.modes = ModeMachine()
        self.cals = calibrations(cfg.maestro)
        self.limiter = RateLimiter(cfg.failsafe.command_rate_limit_hz, cfg.failsafe.command_burst)
        self.stations = Stations()
        self.counters = Counters()
        self.sample_age_ms = RollingStats()
        self._origin: tuple[float, float] | None = None
        self._origin_source: Literal["config", "first fix"] = "config"
        if cfg.nav420.origin_lat_deg is not None and cfg.nav420.origin_lon_deg is not None:
            self._origin = (
                math.radians(cfg.nav420.origin_lat_deg),
                math.radians(cfg.nav420.origin_lon_deg),
            )
        self._sample: NavSample | None = None
        self._sample_s = -math.inf
        self.state: VehicleState | None = None
        self.nav_fault = "nav420: no sample yet"
        self.failsafes: list[str] = []
        self._last_tick_s: float | None = None
        self._last_operator_s = -math.inf
        self._drive = Command(0.0, 0.0)
        self._manual = (0.0, 0.0)
        self.manoeuvre: str | None = None
        self._manoeuvre_start_s = 0.0
        self._hold_heading = 0.0
        self._hold_slow_since_s: float | None = None
        self.hold_stopped = True
        self.path: Path | None = None
        self._lookahead_m = 2.0
        self.follower: PathFollower | None = None
        self.outputs = NEUTRAL
        self.targets: dict[int, int] = {}
        self.diagnostics = Diagnostics()
        self.command = Command(0.0, 0.0)
        self._ticks = 0
        self._servo_connected = False
        self._telemetry_seq = 0
        self._last_logged: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    # -- the tick ------------------------------------------------------------------------

    def tick(self, now_s: float) -> None:
        dt = 0.0 if self._last_tick_s is None else now_s - self._last_tick_s
        self._last_tick_s = now_s
        # one reading of the servo link per tick, so every decision in it agrees (and replays)
        self._servo_connected = self.servo.health().connected
        self._read_nav(now_s)
        self._drain_ground_link(now_s)
        self._apply_failsafes(now_s)
        outputs = self._control(now_s, dt)
        self._write_servos(outputs, now_s)
        self._publish(now_s)
        if self.recorder is not None:
            self._record(now_s, dt)
        self._ticks += 1

    @property
    def mode(self) -> Mode:
        return self.modes.mode

    # -- inputs --------------------------------------------------------------------------

    def _read_nav(self, now_s: float) -> None:
        samples = self.nav.poll(now_s)
        if samples:
            self._sample = samples[-1]
            self._sample_s = now_s
        self.nav_fault = self._nav_fault(now_s)
        if self._sample is not None and not self.nav_fault:
            self.state = self._state_from(self._sample)
            self.sample_age_ms.add((now_s - self._sample_s) * 1000.0)
        elif self.nav_fault:
            self.state = None

    def _nav_fault(self, now_s: float) -> str:
        nav_cfg = self.cfg.nav420
        if self._sample is None:
            return "nav420: no sample yet"
        age = now_s - self._sample_s
        if age > nav_cfg.stale_after_s:
            return f"nav420: stale, last sample {age:.2f} s ago"
        s = self._sample
        if not all_finite(
            s.heading_rad,
            s.yaw_rate_rad_s,
            s.v_north_m_s,
            s.v_east_m_s,
            s.latitude_rad,
            s.longitude_rad,
        ):
            return "nav420: non-finite sample"
        status = s.status
        if status.raw & nav_cfg.invalid_status_mask:
            return f"nav420: invalid solution (status {status.raw:#06x})"
        if status.accuracy > nav_cfg.max_accuracy:
            return f"nav420: accuracy code {status.accuracy} above {nav_cfg.max_accuracy}"
        return ""

    def _state_from(self, s: NavSample) -> VehicleState:
        if self._origin is None:
            self._origin = (s.latitude_rad, s.longitude_rad)
            self._origin_source = "first fix"
            log.info(
                "nav origin set from first valid fix",
                lat_deg=math.degrees(s.latitude_rad),
                lon_deg=math.degrees(s.longitude_rad),
            )
        north, east = to_local(s.latitude_rad, s.longitude_rad, *self._origin)
        return VehicleState(
            s.speed_m_s, math.remainder(s.heading_rad, math.tau), s.yaw_rate_rad_s, north, east
        )

    def _drain_ground_link(self, now_s: float) -> None:
        if self.link is None:
            return
        for station, alive in self.link.poll_presence():
            if self.recorder is not None:
                self.recorder.log(
                    "/presence",
                    _ns(now_s),
                    {"t_s": now_s, "tick": self._ticks, "station": station, "alive": alive},
                )
            if alive:
                self.stations.alive.add(station)
                log.info("ground station present", station=station)
            else:
                self.stations.alive.discard(station)
                log.warning("ground station gone", station=station)
        for incoming in self.link.poll_commands(MAX_COMMANDS_PER_TICK):
            reply = self.handle_command(incoming.payload, now_s)
            encoded = reply.model_dump_json(by_alias=True).encode()
            incoming.reply(encoded)
            if self.recorder is not None:
                self.recorder.log(
                    "/command",
                    _ns(now_s),
                    {
                        "t_s": now_s,
                        "tick": self._ticks,
                        "payload": incoming.payload.decode("utf-8", "replace"),
                        "reply": encoded.decode(),
                    },
                )

    # -- commands ------------------------------------------------------------------------

    def handle_command(self, payload: bytes, now_s: float) -> CommandReply:
        parsed = parse_command(payload)
        if parsed.request is None:
            self.counters.commands_invalid += 1
            self._log_throttled("command refused", now_s, reason=parsed.error)
            return self._reply(False, parsed.error, 0)
        request = parsed.request
        if not self.limiter.allow(request.station, now_s):
            self.counters.commands_rate_limited += 1
            self._log_throttled(
                "command refused", now_s, reason="rate limited", station=request.station
            )
            return self._reply(False, "rate limited", request.seq)
        self.stations.heard(request.station, now_s)
        accepted, reason = self._dispatch(request, now_s)
        if accepted:
            self.counters.commands_accepted += 1
        else:
            self.counters.commands_refused += 1
            self._log_throttled(
                "command refused",
                now_s,
                reason=reason,
                station=request.station,
                command=request.command.type,
            )
        return self._reply(accepted, reason, request.seq)

    def _reply(self, accepted: bool, reason: str, seq: int) -> CommandReply:
        return CommandReply(accepted=accepted, reason=reason, mode=self.mode, seq=seq)

    def _dispatch(self, request: CommandRequest, now_s: float) -> tuple[bool, str]:
        cmd = request.command
        if isinstance(cmd, Heartbeat):
            self._last_operator_s = now_s
            return True, ""
        if isinstance(cmd, Drive):
            return self._setpoint(Mode.AUTO, now_s, drive=Command(cmd.speed_m_s, cmd.heading_rad))
        if isinstance(cmd, Manual):
            if self.manoeuvre is not None:
                log.info("sysid manoeuvre aborted by a manual command", manoeuvre=self.manoeuvre)
                self.manoeuvre = None
            return self._setpoint(Mode.MANUAL, now_s, manual=(cmd.throttle, cmd.steer))
        if isinstance(cmd, Sysid):
            return self._start_manoeuvre(cmd.manoeuvre, now_s)
        if isinstance(cmd, Adapt):
            return self._adapt(cmd.action)
        if isinstance(cmd, PathUpload):
            return self._upload_path(cmd)
        event = self._event_for(cmd)
        return self._transition(event, now_s, why=f"by {request.station}")

    @staticmethod
    def _event_for(cmd: Arm | Disarm | EStop | Reset | SetMode) -> Event:
        if isinstance(cmd, SetMode):
            return Event(f"mode {cmd.mode}")
        return {Arm: Event.ARM, Disarm: Event.DISARM, EStop: Event.ESTOP, Reset: Event.RESET}[
            type(cmd)
        ]

    def _setpoint(
        self,
        mode: Mode,
        now_s: float,
        *,
        drive: Command | None = None,
        manual: tuple[float, float] | None = None,
    ) -> tuple[bool, str]:
        if self.mode is not mode:
            return False, f"{'drive' if drive else 'manual'} needs mode {mode}; mode is {self.mode}"
        self._last_operator_s = now_s
        if drive is not None:
            self._drive = drive
        if manual is not None:
            self._manual = manual
        return True, ""

    def _start_manoeuvre(self, name: str, now_s: float) -> tuple[bool, str]:
        if self.mode is not Mode.MANUAL:
            return False, f"sysid needs mode MANUAL; mode is {self.mode}"
        self.manoeuvre, self._manoeuvre_start_s = name, now_s
        self._last_operator_s = now_s
        log.info("sysid manoeuvre started", manoeuvre=name)
        return True, ""

    def _adapt(self, action: str) -> tuple[bool, str]:
        if action == "reset":
            self.controller.reset_adaptation()
        else:
            self.controller.set_adaptation(action == "on")
        log.info("adaptation", action=action)
        return True, ""

    def _upload_path(self, cmd: PathUpload) -> tuple[bool, str]:
        if self.mode is Mode.PATH:
            return False, "cannot replace the path while following it: send mode HOLD first"
        arr = np.array(cmd.points, dtype=float)
        try:
            path = Path(points=arr[:, :2], speeds_m_s=arr[:-1, 2])
        except ValueError as err:
            return False, f"invalid path: {err}"
        if path.length_m < 0.5:
            return False, "invalid path: shorter than 0.5 m"
        self.path, self._lookahead_m = path, cmd.lookahead_m
        log.info("path uploaded", points=len(cmd.points), length_m=round(path.length_m, 1))
        return True, ""

    def arming_failure(self) -> str:
        if self.nav_fault:
            return f"cannot arm: {self.nav_fault}"
        if not self._servo_connected:
            return "cannot arm: maestro not connected"
        return ""

    def _guard(self, event: Event) -> str:
        if event is Event.ARM:
            return self.arming_failure()
        if event in (Event.AUTO, Event.PATH) and self.nav_fault:
            return f"{event} needs navigation: {self.nav_fault}"
        if event is Event.PATH and self.path is None:
            return "no path uploaded"
        if event is Event.MANUAL and not self._servo_connected:
            return "maestro not connected"
        return ""

    def _transition(self, event: Event, now_s: float, why: str = "") -> tuple[bool, str]:
        before = self.mode
        outcome = self.modes.handle(event, guard_failure=self._guard(event), why=why)
        if outcome.accepted and self.mode is not before:
            self._enter(self.mode, now_s)
            log.info("mode", transition=self.modes.last_transition)
        return outcome.accepted, "" if outcome.accepted else outcome.reason

    def _enter(self, mode: Mode, now_s: float) -> None:
        self.manoeuvre = None  # any mode change ends an identification manoeuvre
        state = self.state
        heading = state.heading_rad if state else 0.0
        self._last_operator_s = now_s
        if mode is Mode.HOLD:
            self._hold_heading = heading
            self._hold_slow_since_s = None
            self.hold_stopped = False
        elif mode is Mode.AUTO:
            self._drive = Command(0.0, heading)
        elif mode is Mode.MANUAL:
            self._manual = (0.0, 0.0)
            self.manual_allocator.reset(self.outputs)
        elif mode is Mode.PATH and self.path is not None:
            self.follower = PathFollower(self.path, self._lookahead_m)
        if mode in (Mode.AUTO, Mode.PATH):
            self.controller.reset(state)

    # -- failsafes -----------------------------------------------------------------------

    def _current_failsafes(self, now_s: float) -> list[str]:
        reasons = []
        if self.nav_fault:
            reasons.append(self.nav_fault)
        if not self._servo_connected:
            reasons.append("maestro: link down")
        if self.mode in (Mode.MANUAL, Mode.AUTO):
            silence = now_s - self._last_operator_s
            if silence > self.cfg.failsafe.command_timeout_s:
                reasons.append(
                    f"command stream stale: nothing from an operator for {silence:.2f} s"
                )
        if self.link is not None and not self.stations.any_present(
            now_s, self.cfg.failsafe.station_timeout_s
        ):
            reasons.append("ground station lost")
        if self.controller.adaptation_fault:
            reasons.append(f"adaptation off: {self.controller.adaptation_fault}")
        return reasons

    def _apply_failsafes(self, now_s: float) -> None:
        reasons = self._current_failsafes(now_s)
        self.failsafes = reasons
        stopping = [r for r in reasons if not r.startswith("adaptation off")]
        if self.mode in DRIVING and stopping:
            self.counters.failsafes += 1
            log.warning("failsafe", reasons=stopping, mode=str(self.mode))
            self._transition(Event.FAILSAFE, now_s, why="; ".join(stopping))

    # -- control -------------------------------------------------------------------------

    def _control(self, now_s: float, dt: float) -> ActuatorOutputs:
        mode, state = self.mode, self.state
        if mode in (Mode.DISARMED, Mode.ESTOP):
            self.command = Command(0.0, state.heading_rad if state else 0.0)
            return NEUTRAL
        if state is None:
            return NEUTRAL  # no trusted navigation: throttle neutral, steering centred
        if mode is Mode.MANUAL:
            return self._manual_outputs(now_s, dt)
        if mode is Mode.HOLD:
            return self._hold(state, now_s, dt)
        if mode is Mode.AUTO:
            return self._controlled(state, self._drive, dt)
        return self._follow_path(state, now_s, dt)

    def _controlled(self, state: VehicleState, command: Command, dt: float) -> ActuatorOutputs:
        self.command = command
        result = self.controller.step(state, command, dt if dt > 0 else 1.0 / self.cfg.rate_hz)
        self.diagnostics = result.diagnostics
        return result.outputs

    def _manual_outputs(self, now_s: float, dt: float) -> ActuatorOutputs:
        throttle, steer = self._manual
        if self.manoeuvre is not None:
            scripted = manoeuvre_setpoint(self.manoeuvre, now_s - self._manoeuvre_start_s)
            if scripted is None:
                log.info("sysid manoeuvre done", manoeuvre=self.manoeuvre)
                self.manoeuvre = None
                self._manual = (0.0, 0.0)
                throttle, steer = self._manual
            else:
                throttle, steer = scripted
        act = self.cfg.controller.actuators
        alloc = self.manual_allocator.allocate(
            throttle * act.throttle_limit, steer * act.steer_limit_rad, max(dt, 1e-3)
        )
        return alloc.outputs

    def _hold(self, state: VehicleState, now_s: float, dt: float) -> ActuatorOutputs:
        if self.hold_stopped:
            return NEUTRAL
        if abs(state.speed_m_s) < self.cfg.failsafe.hold_stop_speed_m_s:
            if self._hold_slow_since_s is None:
                self._hold_slow_since_s = now_s
            if now_s - self._hold_slow_since_s >= self.cfg.failsafe.hold_settle_s:
                self.hold_stopped = True
                log.info("hold: stopped")
                return NEUTRAL
        else:
            self._hold_slow_since_s = None
        return self._controlled(state, Command(0.0, self._hold_heading), dt)

    def _follow_path(self, state: VehicleState, now_s: float, dt: float) -> ActuatorOutputs:
        follower = self.follower
        if follower is None:
            self._transition(Event.HOLD, now_s, why="no path")
            return NEUTRAL
        command = follower.update(state.north_m, state.east_m)
        if follower.finished and abs(state.speed_m_s) < PATH_DONE_SPEED_M_S:
            self._transition(Event.HOLD, now_s, why="path complete")
        return self._controlled(state, command, dt)

    # -- outputs -------------------------------------------------------------------------

    def _write_servos(self, outputs: ActuatorOutputs, now_s: float) -> None:
        if not all_finite(*outputs.as_tuple()):
            self.counters.nonfinite_outputs += 1
            outputs = NEUTRAL
        self.outputs = outputs
        self.targets = pulse_targets(outputs, self.cals)
        if not self.servo.write_targets(self.targets, now_s):
            self.counters.servo_write_failures += 1
        self.servo.service(now_s)

    def _publish(self, now_s: float) -> None:
        if self.link is None:
            return
        rate = self.cfg.rate_hz
        if self._ticks % max(1, round(rate / self.cfg.zenoh.telemetry_hz)) == 0:
            self.link.publish_telemetry(
                self.telemetry(now_s).model_dump_json(by_alias=True).encode()
            )
            self.counters.telemetry_published += 1
        if self._ticks % max(1, round(rate / self.cfg.zenoh.status_hz)) == 0:
            self.link.publish_status(self.status(now_s).model_dump_json(by_alias=True).encode())

    def telemetry(self, now_s: float) -> Telemetry:
        s = self.state or VehicleState(math.nan, math.nan, math.nan, math.nan, math.nan)
        d, out = self.diagnostics, self.outputs
        self._telemetry_seq += 1

        def num(x: float) -> float:
            return x if math.isfinite(x) else 0.0

        return Telemetry(
            t_s=now_s,
            seq=self._telemetry_seq,
            mode=self.mode,
            hold_stopped=self.hold_stopped,
            speed_m_s=num(s.speed_m_s),
            heading_rad=num(s.heading_rad),
            yaw_rate_rad_s=num(s.yaw_rate_rad_s),
            north_m=num(s.north_m),
            east_m=num(s.east_m),
            speed_cmd_m_s=self.command.speed_m_s,
            heading_cmd_rad=self.command.heading_rad,
            speed_ref_m_s=d.speed_ref_m_s,
            heading_ref_rad=d.heading_ref_rad,
            yaw_rate_ref_rad_s=d.yaw_rate_ref_rad_s,
            nn_speed_m_s2=d.nn_speed_m_s2,
            nn_yaw_rad_s2=d.nn_yaw_rad_s2,
            weight_norm_speed=d.weight_norm_speed,
            weight_norm_yaw=d.weight_norm_yaw,
            throttle=(out.throttle_front, out.throttle_rear),
            steer_rad=(out.steer_front_rad, out.steer_rear_rad),
            pulses_us=self._pulses_us(),
            failsafes=self.failsafes,
            adapting=self.controller.adapting,
            target_m=self.follower.target
            if self.follower is not None and self.mode is Mode.PATH
            else None,
        )

    def _pulses_us(self) -> tuple[float, float, float, float]:
        ft, rt, fs, rs = (self.targets.get(c.channel, 0) / 4.0 for c in self.cals)
        return (ft, rt, fs, rs)

    def status(self, now_s: float) -> Status:
        nav = self.nav.health(now_s)
        servo = self.servo.health()
        loop = self.scheduler.stats(self.sample_age_ms) if self.scheduler else None
        return Status(
            rover=self.cfg.name,
            t_s=now_s,
            mode=self.mode,
            estop_latched=self.mode is Mode.ESTOP,
            failsafes=self.failsafes,
            last_transition=self.modes.last_transition,
            adaptation={
                "enabled": self.controller.adaptation_enabled,
                "fault": self.controller.adaptation_fault,
                "weight_norm_speed": self.controller.nn_speed.weight_norm,
                "weight_norm_yaw": self.controller.nn_yaw.weight_norm,
            },
            nav420=_finite_dict(_slots(nav)),
            maestro=_finite_dict(_slots(servo)),
            loop=loop
            or LoopStats(
                period_error_us=(0, 0, 0),
                exec_time_us=(0, 0, 0),
                sample_age_ms=self.sample_age_ms.summary(),
                overruns=0,
                missed_periods=0,
                ticks=self._ticks,
            ),
            stations=self.stations.names(),
            counters=self.counters.as_dict(),
            origin=self.status_origin(),
        )

    def status_origin(self) -> Origin | None:
        if self._origin is None:
            return None
        return Origin(
            lat_deg=math.degrees(self._origin[0]),
            lon_deg=math.degrees(self._origin[1]),
            source=self._origin_source,
        )

    def tick_record(self, now_s: float, dt: float) -> dict[str, Any]:
        """Everything the tick did, flat, for the flight log (``roverd.flightlog.TICK_FIELDS``)."""
        sched = self.scheduler
        return {
            "t_s": now_s,
            "tick": self._ticks,
            "dt_s": dt,
            "mode": str(self.mode),
            "hold_stopped": self.hold_stopped,
            "failsafes": self.failsafes,
            **state_fields(self.state),
            "speed_cmd_m_s": self.command.speed_m_s,
            "heading_cmd_rad": self.command.heading_rad,
            **diagnostics_fields(self.diagnostics),
            "adapting": self.controller.adapting,
            "outputs": list(self.outputs.as_tuple()),
            "pulses_us": list(self._pulses_us()),
            "servo_connected": self._servo_connected,
            "period_error_us": sched.last_period_error_us if sched else 0.0,
            "exec_time_us": sched.last_exec_time_us if sched else 0.0,
            "nav420_raw_b64": base64.b64encode(self.nav.last_raw).decode()
            if self.nav.last_raw
            else "",
        }

    def _record(self, now_s: float, dt: float) -> None:
        assert self.recorder is not None
        self.recorder.log("/tick", _ns(now_s), self.tick_record(now_s, dt))
        if self._ticks % POSE_EVERY_TICKS == 0 and self.state is not None:
            origin = self.status_origin()
            for topic, pose in pose_messages(
                _ns(now_s),
                self.state.north_m,
                self.state.east_m,
                self.state.heading_rad,
                None if origin is None else origin.model_dump(),
            ).items():
                self.recorder.log(topic, _ns(now_s), pose)

    def _log_throttled(self, event: str, now_s: float, **fields: Any) -> None:
        """At most one line a second per event and station, with what it held back."""
        key = f"{event}:{fields.get('station', '')}"
        if now_s - self._last_logged.get(key, -math.inf) >= LOG_REPEAT_S:
            self._last_logged[key] = now_s
            if len(self._last_logged) > 256:
                self._last_logged.clear()
            log.warning(event, suppressed=self._suppressed.pop(key, 0), **fields)
        else:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1


def _ns(t_s: float) -> int:
    return max(0, round(t_s * 1e9))


def _slots(obj: object) -> dict[str, Any]:
    return {name: getattr(obj, name) for name in getattr(obj, "__slots__", ())}


def _finite_dict(values: dict[str, Any]) -> dict[str, Any]:
    """JSON has no inf/nan: such numbers go out as null."""
    return {
        k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in values.items()
    }
