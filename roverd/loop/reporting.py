"""What the rover reports: telemetry and status, and the flight log through its feed.

:class:`Reporter` reads the state a :class:`~roverd.loop.rover.Rover` tick left
behind and builds the messages from it; it decides nothing about the rover.
It owns the cadence of publishing (telemetry and status every so many
ticks) and the statistics the status carries (sample age); the flight log's
records are its :class:`~roverd.loop.logfeed.LogFeed`'s (``Reporter.log``).

In the tick, :meth:`Reporter.after_tick` only takes a snapshot of what the
tick did (immutable values, fresh copies); building the messages from it (the
JSON, the status's model, the flight log's records) is a job for ``run``: at
once by default (tests, tools), on the daemon's post-tick thread once
:meth:`Reporter.defer_to` has been called (``roverd/loop/posttick.py``).
"""

from __future__ import annotations

import math
import re
from typing import Any, Literal, Protocol

import orjson
import structlog

from roverd.codes import Failsafe, failsafe_code
from roverd.config import RoverConfig
from roverd.control.adaptive import AdaptiveController
from roverd.control.guidance import Path, PathFollower
from roverd.control.mission import MissionClock
from roverd.control.types import ActuatorOutputs, Command, Diagnostics, VehicleState
from roverd.drivers.maestro import ChannelCalibration
from roverd.log.flightlog import FlightRecorder
from roverd.loop.authority import Authority
from roverd.loop.logfeed import LogFeed, origin_of
from roverd.loop.modes import ModeMachine
from roverd.loop.navintake import NavIntake
from roverd.loop.ports import GroundLink, NavSource, ServoSink
from roverd.loop.posttick import Runner, run_now
from roverd.loop.snapshot import Counters, TickSnapshot
from roverd.loop.timing import SAMPLE_AGE_EDGES_MS, Histogram, RollingStats, Scheduler
from roverd.messages import (
    SCHEMA_VERSION,
    FailsafeCode,
    LoopStats,
    Mode,
    Origin,
    ProcessStatus,
    Status,
    Telemetry,
)

log = structlog.get_logger("roverd")


class ReportSource(Protocol):
    """The rover's state after a tick, as the reports read it (the rover satisfies this)."""

    cfg: RoverConfig
    cals: tuple[ChannelCalibration, ...]
    link: GroundLink | None
    recorder: FlightRecorder | None
    counters: Counters
    scheduler: Scheduler | None
    controller: AdaptiveController
    follower: PathFollower | None
    mission_clock: MissionClock | None
    failsafes: list[str]
    command: Command
    diagnostics: Diagnostics
    outputs: ActuatorOutputs
    targets: dict[int, int]
    authority: Authority
    modes: ModeMachine
    servo: ServoSink
    nav_intake: NavIntake
    path_id: int
    path_points: list[tuple[float, float, float]]
    lookahead_m: float

    @property
    def path(self) -> Path | None: ...
    @property
    def ticks(self) -> int: ...
    @property
    def mode(self) -> Mode: ...
    @property
    def hold_stopped(self) -> bool: ...
    @property
    def state(self) -> VehicleState | None: ...
    @property
    def servo_connected(self) -> bool: ...
    @property
    def nav(self) -> NavSource: ...
    @property
    def origin(self) -> tuple[float, float] | None: ...
    @property
    def origin_source(self) -> Literal["config", "first fix"]: ...


_NO_STATE = VehicleState(math.nan, math.nan, math.nan, math.nan, math.nan)


class Reporter:
    def __init__(self, rover: ReportSource) -> None:
        self.rover = rover
        self.sample_age_ms = RollingStats()
        self.sample_age_hist_ms = Histogram(SAMPLE_AGE_EDGES_MS)
        self.failsafes_by_reason: dict[str, int] = {}
        self.last_sample_age_us: float | None = None  # this tick's, for its flight-log record
        self._telemetry_seq = 0
        rate = rover.cfg.rate_hz
        self._telemetry_every = max(1, round(rate / rover.cfg.zenoh.telemetry_hz))
        self._status_every = max(1, round(rate / rover.cfg.zenoh.status_hz))
        self._status_phase = 1 % self._status_every if self._telemetry_every > 1 else 0
        self._run: Runner = run_now
        self.log = LogFeed(rover)  # the flight log's records
        self._channels = tuple(c.channel for c in rover.cals)
        self._last_mode: Mode | None = None  # the mode of the tick before
        self._slides = 0  # the follower's slides last told of
        self._lateral = math.inf  # and the lateral acceleration its profile was planned for
        self._steering_delay_s = 0.0  # the steering delay the controller found, last told of
        self._speed_changes = 0  # the speed plant's changes the estimate saw, last told of
        # the daemon sets it once, before the loop starts (roverd.loop.realtime.prepare_process)
        self.process: ProcessStatus | None = None

    def defer_to(self, run: Runner, batch_ticks: int = 1) -> None:
        """Build and hand over the messages through ``run(job, arg)`` (the post-tick thread),
        the flight log's ``batch_ticks`` ticks at a time."""
        self._run = run
        self.log.defer_to(run, batch_ticks)

    def sample_age(self, age_s: float | None) -> None:
        """The age at actuation of the sample a tick acted on (None: it acted on none)."""
        self.last_sample_age_us = None if age_s is None else age_s * 1e6
        if age_s is None:
            return
        self.sample_age_ms.add(age_s * 1000.0)
        self.sample_age_hist_ms.add(age_s * 1000.0)

    def after_tick(self, now_s: float, dt: float) -> None:
        """Publish what is due this tick and write the tick to the flight log."""
        rover = self.rover
        link, recorder, ticks = rover.link, rover.recorder, rover.ticks
        run = self._run
        # on its cadence, and at once on a mode change (an ESTOP is seen a period sooner)
        mode = rover.mode
        changed, self._last_mode = mode is not self._last_mode, mode
        telemetry_due = link is not None and (ticks % self._telemetry_every == 0 or changed)
        if telemetry_due or recorder is not None:
            snap = self.snapshot(now_s, dt)
            if telemetry_due:
                run(self._publish_telemetry, snap)
                rover.counters.telemetry_published += 1
            if recorder is not None:
                self.log.after_tick(snap)
        follower = rover.follower
        if follower is not None:
            slides, lateral = follower.slides, follower.lateral_accel_limit_m_s2
            if slides != self._slides or lateral != self._lateral:
                # a slide (0 slides: a new path or PATH entered again, told of by its mode),
                # or the profile stepping back up as the grip figure grows
                if slides > self._slides or (slides and lateral > self._lateral):
                    run(self._tell_of_grip, (slides > self._slides, slides, lateral))
                self._slides, self._lateral = slides, lateral
        delay_s = rover.controller.steering_delay_s
        if delay_s != self._steering_delay_s:
            run(self._tell_of_steering_delay, (delay_s, self._steering_delay_s))
            self._steering_delay_s = delay_s
        speed_changes = rover.controller.speed_changes
        if speed_changes != self._speed_changes:
            if speed_changes > self._speed_changes:
                run(self._tell_of_speed_change, speed_changes)
            self._speed_changes = speed_changes
        # the status (the dearest message) goes out on a tick without telemetry when it can
        if link is not None and ticks % self._status_every == self._status_phase:
            run(self._publish_status, self._status_parts(now_s))

    def record(self, topic: str, t_ns: int, record: dict[str, Any]) -> None:
        """A record for the flight log (commands, presence), handed over like the tick's."""
        if self.rover.recorder is not None:
            self.log.record(topic, t_ns, record)

    def snapshot(self, now_s: float, dt: float) -> TickSnapshot:
        rover = self.rover
        sched = rover.scheduler
        controller = rover.controller
        follower, clock = rover.follower, rover.mission_clock
        mode = rover.mode
        return TickSnapshot(
            now_s,
            rover.ticks,
            dt,
            mode,
            rover.hold_stopped,
            rover.failsafes,
            rover.state,
            rover.command,
            rover.diagnostics,
            rover.outputs,
            rover.targets,
            controller.adapting,
            controller.active.value,
            controller.fallback_reason,
            rover.authority.controller,
            follower.target if follower is not None and mode is Mode.PATH else None,
            rover.servo_connected,
            sched.last_period_error_us if sched else 0.0,
            sched.last_exec_time_us if sched else 0.0,
            sched.last_by_sample if sched else False,
            self.last_sample_age_us,
            rover.nav.last_raw,
            (
                (rover.path_id, clock, follower.progress_m, follower.cross_track_m,
                 follower.finished, follower.slides, follower.lateral_accel_limit_m_s2)
                if follower is not None and clock is not None and mode is Mode.PATH
                else None
            ),
        )  # fmt: skip

    # -- the jobs (on the post-tick thread in the daemon) --------------------------------

    @staticmethod
    def _tell_of_grip(seen: tuple[bool, int, float]) -> None:
        slid, slides, lateral = seen
        if slid:
            log.warning(
                "slide: the heading fell behind its reference; the path is driven slower",
                slides=slides,
                lateral_accel_limit_m_s2=round(lateral, 3),
            )
        else:
            log.info(
                "grip: the path's speed profile steps back up",
                slides=slides,
                lateral_accel_limit_m_s2=round(lateral, 3),
            )

    @staticmethod
    def _tell_of_steering_delay(seen: tuple[float, float]) -> None:
        delay_s, before_s = seen
        if delay_s > 0.0:
            log.warning(
                "steering delay: the steering answers late; the yaw estimate allows for it",
                steering_delay_s=round(delay_s, 3),
                previous_s=round(before_s, 3),
            )
        else:
            log.info("steering delay: back to none", previous_s=round(before_s, 3))

    @staticmethod
    def _tell_of_speed_change(changes: int) -> None:
        log.warning(
            "speed plant changed: the speed estimate's innovations left their bound;"
            " it relearns at its whole rate",
            speed_changes=changes,
        )

    def _publish_telemetry(self, snap: TickSnapshot) -> None:
        link = self.rover.link
        if link is not None:
            link.publish_telemetry(self._telemetry_json(snap))

    def _publish_status(self, parts: dict[str, Any]) -> None:
        link = self.rover.link
        if link is not None:
            link.publish_status(self._status_from(parts).model_dump_json(by_alias=True).encode())

    def origin(self) -> Origin | None:
        return origin_of(self.rover.origin, self.rover.origin_source)

    def publish(self, now_s: float) -> None:
        rover = self.rover
        link = rover.link
        if link is None:
            return
        ticks = rover.ticks
        if ticks % self._telemetry_every == 0:
            link.publish_telemetry(self.telemetry_json(now_s))
            rover.counters.telemetry_published += 1
        # the status (the dearest message) goes out on a tick without telemetry when it can
        if ticks % self._status_every == self._status_phase:
            link.publish_status(self.status(now_s).model_dump_json(by_alias=True).encode())

    def telemetry(self, now_s: float) -> Telemetry:
        """The telemetry message, validated (tests, tools); the loop sends ``telemetry_json``."""
        return Telemetry.model_validate(self._telemetry_fields(self.snapshot(now_s, 0.0)))

    def telemetry_json(self, now_s: float) -> bytes:
        """The telemetry message's JSON as ``Telemetry`` would write it (this tick's state)."""
        return self._telemetry_json(self.snapshot(now_s, 0.0))

    def _telemetry_json(self, snap: TickSnapshot) -> bytes:
        """Without the model's validation: every value comes from the rover's own typed
        state; pydantic's construction and dump cost about 30 us a message, orjson about
        3 us (``tests/test_reporting.py`` holds the two equal)."""
        return orjson.dumps(self._telemetry_fields(snap), option=orjson.OPT_SERIALIZE_NUMPY)

    def _telemetry_fields(self, snap: TickSnapshot) -> dict[str, Any]:
        s = snap.state or _NO_STATE
        d, out, cmd = snap.diagnostics, snap.outputs, snap.command
        self._telemetry_seq += 1

        def num(x: float) -> float:
            return x if math.isfinite(x) else 0.0

        return {
            "schema": SCHEMA_VERSION,
            "t_s": snap.t_s,
            "seq": self._telemetry_seq,
            "mode": snap.mode,
            "hold_stopped": snap.hold_stopped,
            "speed_m_s": num(s.speed_m_s),
            "heading_rad": num(s.heading_rad),
            "yaw_rate_rad_s": num(s.yaw_rate_rad_s),
            "north_m": num(s.north_m),
            "east_m": num(s.east_m),
            "speed_cmd_m_s": cmd.speed_m_s,
            "heading_cmd_rad": cmd.heading_rad,
            "speed_ref_m_s": d.speed_ref_m_s,
            "heading_ref_rad": d.heading_ref_rad,
            "yaw_rate_ref_rad_s": d.yaw_rate_ref_rad_s,
            "nn_speed_m_s2": d.nn_speed_m_s2,
            "nn_yaw_rad_s2": d.nn_yaw_rad_s2,
            "weight_norm_speed": d.weight_norm_speed,
            "weight_norm_yaw": d.weight_norm_yaw,
            "throttle": (out.throttle_front, out.throttle_rear),
            "steer_rad": (out.steer_front_rad, out.steer_rear_rad),
            "pulses_us": self._pulses_us(snap.targets),
            "failsafes": snap.failsafes,
            "failsafe_codes": [failsafe_code(r) for r in snap.failsafes],
            "held_after": held_after(snap.failsafes),
            "adapting": snap.adapting,
            "controller_active": snap.controller_active,
            "fallback_reason": snap.fallback_reason,
            "controller": snap.controller,
            "target_m": snap.target_m,
            "path": self._progress(snap.path_progress),
        }

    def _progress(
        self, progress: tuple[int, MissionClock, float, float, bool, int, float] | None
    ) -> dict[str, Any] | None:
        """Mission progress from the follower's figures (on the post-tick thread)."""
        if progress is None:
            return None
        path_id, clock, progress_m, cross_track_m, finished, slides, lateral = progress
        segment, to_go_m, eta_s = clock.at(progress_m)
        return {
            "path_id": path_id,
            "segment": segment,
            "progress_m": progress_m,
            "to_go_m": to_go_m,
            "eta_s": eta_s,
            "cross_track_m": abs(cross_track_m),
            "finished": finished,
            "slides": slides,
            "lateral_accel_limit_m_s2": lateral if math.isfinite(lateral) else None,
        }

    def pulses_us(self) -> tuple[float, float, float, float]:
        """The pulse widths written this tick (front/rear throttle, front/rear steering)."""
        return self._pulses_us(self.rover.targets)

    def _pulses_us(self, targets: dict[int, int]) -> tuple[float, float, float, float]:
        ft, rt, fs, rs = (targets.get(c, 0) / 4.0 for c in self._channels)
        return (ft, rt, fs, rs)

    def failsafe(self, reasons: list[str]) -> None:
        """A failsafe was taken for these reasons: count each by its kind."""
        for reason in reasons:
            kind = failsafe_kind(reason)
            if kind not in self.failsafes_by_reason and len(self.failsafes_by_reason) >= 32:
                kind = "other"
            self.failsafes_by_reason[kind] = self.failsafes_by_reason.get(kind, 0) + 1

    def _loop_parts(self) -> dict[str, Any]:
        """Copies of the loop's figures (the loop goes on adding to the originals)."""
        sched = self.rover.scheduler
        parts: dict[str, Any] = {
            "sample_age": self.sample_age_ms.copy(),
            "sample_age_hist": self.sample_age_hist_ms.message(),
            "failsafes_by_reason": dict(self.failsafes_by_reason),
            "ticks": self.rover.ticks,
        }
        if sched is not None:
            parts.update(
                period_error=sched.period_error_us.copy(),
                exec_time=sched.exec_time_us.copy(),
                period_error_hist=sched.period_error_hist.message(),
                overruns=sched.overruns,
                missed_periods=sched.missed_periods,
                ticks=sched.ticks,
                sample_ticks=sched.sample_ticks,
            )
        return parts

    @staticmethod
    def _loop_stats(parts: dict[str, Any]) -> LoopStats:
        age: RollingStats = parts["sample_age"]
        common: dict[str, Any] = {
            "sample_age_ms": age.summary(),
            "sample_age_hist_ms": parts["sample_age_hist"],
            "failsafes_by_reason": parts["failsafes_by_reason"],
        }
        if "period_error" not in parts:
            return LoopStats(
                period_error_us=(0, 0, 0),
                exec_time_us=(0, 0, 0),
                overruns=0,
                missed_periods=0,
                ticks=parts["ticks"],
                run_max={"sample_age_ms": age.max_ever},
                **common,
            )
        period_error: RollingStats = parts["period_error"]
        exec_time: RollingStats = parts["exec_time"]
        return LoopStats(
            period_error_us=period_error.summary(),
            exec_time_us=exec_time.summary(),
            overruns=parts["overruns"],
            missed_periods=parts["missed_periods"],
            ticks=parts["ticks"],
            run_max={
                "period_error_us": period_error.max_ever,
                "exec_time_us": exec_time.max_ever,
                "sample_age_ms": age.max_ever,
            },
            period_error_hist_us=parts["period_error_hist"],
            sample_ticks=parts["sample_ticks"],
            **common,
        )

    def status(self, now_s: float) -> Status:
        return self._status_from(self._status_parts(now_s))

    def _status_parts(self, now_s: float) -> dict[str, Any]:
        """In the tick: what the status says, as values and copies; the model is built after."""
        rover = self.rover
        controller = rover.controller
        timeout_s = rover.cfg.failsafe.station_timeout_s
        return {
            "rover": rover.cfg.name,
            "t_s": now_s,
            "mode": rover.mode,
            "estop_latched": rover.mode is Mode.ESTOP,
            "failsafes": rover.failsafes,  # a new list each tick; its codes are read after
            "last_transition": rover.modes.last_transition,
            "adaptation": {
                "enabled": controller.adaptation_enabled,
                "fault": controller.adaptation_fault,
                "controller_active": controller.active.value,
                "fallback_reason": controller.fallback_reason,
                "fallbacks": controller.fallbacks,
                "steering_delay_s": controller.steering_delay_s,
                "speed_changes": controller.speed_changes,
                "weight_norm_speed": controller.nn_speed.weight_norm,
                "weight_norm_yaw": controller.nn_yaw.weight_norm,
            },
            "nav420": rover.nav.health(now_s),
            "maestro": rover.servo.health(),
            "loop": self._loop_parts(),
            "stations": rover.authority.stations.names(now_s, timeout_s),
            "station_links": rover.authority.stations.links(now_s, timeout_s),
            "controller": rover.authority.controller,
            "counters": rover.counters.as_dict(),
            "origin": rover.origin,
            "origin_source": rover.origin_source,
            "process": self.process,
            "path": self._path_info(),
            "gps": self._gps(),
        }

    def _gps(self) -> dict[str, Any]:
        rover = self.rover
        sample = rover.nav_intake.sample
        fault = rover.nav_intake.fault
        code = getattr(fault, "code", None)  # (in the tick: never raises)
        fix = {
            None: "ok",
            FailsafeCode.NAV_NO_SAMPLE: "none",
            FailsafeCode.NAV_STALE: "stale",
            FailsafeCode.NAV_INVALID_SOLUTION: "invalid",
            FailsafeCode.NAV_ACCURACY: "poor",
        }.get(code, "invalid")
        if sample is None:
            return {"fix": "none", "accuracy": None, "status_word": None}
        status = sample.status
        return {"fix": fix, "accuracy": int(status.accuracy), "status_word": int(status.raw)}

    def _path_info(self) -> dict[str, Any] | None:
        """The path the rover holds (its points as uploaded: a list no one changes)."""
        rover = self.rover
        path = rover.path
        if path is None:
            return None
        follower = rover.follower
        ran = follower is not None and follower.source is path
        if rover.mode is Mode.PATH and ran:
            state = "running"
        elif ran and follower is not None and follower.finished:
            state = "done"
        else:
            state = "uploaded"
        return {
            "path_id": rover.path_id,
            "points": rover.path_points,
            "lookahead_m": rover.lookahead_m,
            "length_m": path.length_m,
            "state": state,
        }

    def _status_from(self, parts: dict[str, Any]) -> Status:
        origin = parts.pop("origin")
        source = parts.pop("origin_source")
        failsafes = parts["failsafes"]
        return Status(
            **parts
            | {
                "failsafe_codes": [failsafe_code(r) for r in failsafes],
                "held_after": held_after(failsafes),
                "nav420": finite_dict(slots(parts["nav420"])),
                "maestro": finite_dict(slots(parts["maestro"])),
                "loop": self._loop_stats(parts["loop"]),
                "origin": origin_of(origin, source),
            }
        )

    def tick_record(self, now_s: float, dt: float) -> dict[str, Any]:
        """Everything the tick did, flat, for the flight log (``logformat.TICK_FIELDS``)."""
        return self.log.tick_record(self.snapshot(now_s, dt))


def held_after(failsafes: list[str]) -> list[str]:
    """The codes of the reasons kept because they sent the rover to the HOLD it is in."""
    return [r.code for r in failsafes if isinstance(r, Failsafe) and r.held]


def failsafe_kind(reason: str) -> str:
    """A reason without its figures: 'nav420: stale, last sample 0.12 s ago' -> 'nav420: stale'.

    A device prefix ('nav420:') is kept with the words after it; a reason of its own
    ('command stream stale: nothing from an operator for 1.20 s') keeps its first clause.
    """
    head = re.split(r",|\(| -?\d", reason, maxsplit=1)[0]
    parts = [p.strip() for p in head.split(":")]
    if len(parts) > 1 and " " not in parts[0] and parts[1]:
        return f"{parts[0]}: {parts[1]}"
    return parts[0] or reason[:40]


def slots(obj: object) -> dict[str, Any]:
    return {name: getattr(obj, name) for name in getattr(obj, "__slots__", ())}


def finite_dict(values: dict[str, Any]) -> dict[str, Any]:
    """JSON has no inf/nan: such numbers go out as null."""
    return {
        k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in values.items()
    }
