"""What the rover reports: telemetry, status and the flight log's tick record.

:class:`Reporter` reads the state a :class:`~roverd.rover.Rover` tick left
behind and builds the messages from it; it decides nothing about the rover.
It owns the cadence of publishing (telemetry and status every so many
ticks) and the statistics the status carries (sample age).

In the tick, :meth:`Reporter.after_tick` only takes a snapshot of what the
tick did (immutable values, fresh copies); building the messages from it (the
JSON, the status's model, the flight log's records) is a job for ``run``: at
once by default (tests, tools), on the daemon's post-tick thread once
:meth:`Reporter.defer_to` has been called (``roverd/posttick.py``).

The flight log's records wait in one queue, in order, and are encoded
``batch_ticks`` ticks at a time (``[log] batch_ticks``, 1 as shipped): on the
post-tick thread a batch's records run one after another, so that all but the
first find their code warm, where one record a tick runs cold every time. The
price is what a process killed outright loses: the ticks of the batch not yet
encoded. A loop that stops ticking (a stall) has its queue encoded by the
post-tick thread's idle call (:meth:`Reporter.drain_log`), and a stopping one
hands it over at shutdown (:meth:`Reporter.flush_log`).
"""

from __future__ import annotations

import binascii
import math
import re
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import orjson

from roverd.control.types import ActuatorOutputs, Command, Diagnostics, VehicleState
from roverd.foxglove_schemas import pose_messages
from roverd.logformat import POSE_EVERY_TICKS
from roverd.messages import (
    SCHEMA_VERSION,
    LoopStats,
    Mode,
    Origin,
    ProcessStatus,
    Status,
    Telemetry,
)
from roverd.timing import SAMPLE_AGE_EDGES_MS, Histogram, RollingStats

if TYPE_CHECKING:
    from roverd.rover import Rover

Runner = Callable[[Callable[[Any], None], Any], None]
LogItem = tuple[Callable[[Any], None], Any]
LOG_QUEUE_LIMIT = 4096  # records waiting for the post-tick thread; beyond, dropped and counted
_NO_STATE = VehicleState(math.nan, math.nan, math.nan, math.nan, math.nan)


def run_now(job: Callable[[Any], None], arg: Any) -> None:
    job(arg)


@dataclass(slots=True)
class TickSnapshot:
    """What one tick did, as the reports need it: values that the next tick replaces, never
    mutates (frozen dataclasses, a fresh list and dict each tick), so another thread may read
    them after the tick."""

    t_s: float
    tick: int
    dt_s: float
    mode: Mode
    hold_stopped: bool
    failsafes: list[str]
    state: VehicleState | None
    command: Command
    diagnostics: Diagnostics
    outputs: ActuatorOutputs
    targets: dict[int, int]
    adapting: bool
    controller_active: str
    fallback_reason: str
    controller: str | None
    target_m: tuple[float, float] | None
    servo_connected: bool
    period_error_us: float
    exec_time_us: float
    by_sample: bool
    sample_age_us: float | None  # None: the tick acted on no sample
    nav_raw: bytes


class Reporter:
    def __init__(self, rover: Rover) -> None:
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
        self._log_queue: deque[LogItem] = deque()  # appended by the loop, drained by the runner
        self._log_batch = 1
        self._ticks_queued = 0
        self.log_dropped = 0  # records the queue had no room for (a post-tick thread starved)
        self._channels = tuple(c.channel for c in rover.cals)
        self._pose_origin_key: tuple[Any, Any] = (None, None)
        # the daemon sets it once, before the loop starts (roverd.realtime.prepare_process)
        self.process: ProcessStatus | None = None
        self._pose_origin: dict[str, Any] | None = None

    def defer_to(self, run: Runner, batch_ticks: int = 1) -> None:
        """Build and hand over the messages through ``run(job, arg)`` (the post-tick thread),
        the flight log's ``batch_ticks`` ticks at a time."""
        self._run = run
        self._log_batch = max(1, batch_ticks)

    def flush_log(self) -> None:
        """Hand the records still queued to the runner (from the loop's side, at a stop)."""
        if self._log_queue:
            self._ticks_queued = 0
            self._run(self._drain_log, None)

    def _queue_log(self, job: Callable[[Any], None], arg: Any, tick: bool = False) -> None:
        queue = self._log_queue
        if len(queue) >= LOG_QUEUE_LIMIT:
            self.log_dropped += 1
            return
        queue.append((job, arg))  # deque.append is atomic: the runner's popleft needs no lock
        if tick:
            self._ticks_queued += 1
        if self._ticks_queued >= self._log_batch or self._log_batch == 1:
            self._ticks_queued = 0
            self._run(self._drain_log, None)

    def drain_log(self) -> None:
        """Encode every record queued so far, oldest first, on the runner's thread (the
        post-tick thread's idle call: a loop that stopped ticking leaves none waiting)."""
        queue = self._log_queue
        while queue:
            job, arg = queue.popleft()
            job(arg)

    def _drain_log(self, _: Any) -> None:
        self.drain_log()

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
        telemetry_due = link is not None and ticks % self._telemetry_every == 0
        if telemetry_due or recorder is not None:
            snap = self.snapshot(now_s, dt)
            if telemetry_due:
                run(self._publish_telemetry, snap)
                rover.counters.telemetry_published += 1
            if recorder is not None:
                self._queue_log(self._log_tick, snap, tick=True)
                if ticks % POSE_EVERY_TICKS == 0 and rover.state is not None:
                    pose = (now_s, rover.state, rover.origin, rover.origin_source)
                    self._queue_log(self._log_pose, pose)
        # the status (the dearest message) goes out on a tick without telemetry when it can
        if link is not None and ticks % self._status_every == self._status_phase:
            run(self._publish_status, self._status_parts(now_s))

    def record(self, topic: str, t_ns: int, record: dict[str, Any]) -> None:
        """A record for the flight log (commands, presence), handed over like the tick's."""
        if self.rover.recorder is not None:
            self._queue_log(self._log_record, (topic, t_ns, record))

    def snapshot(self, now_s: float, dt: float) -> TickSnapshot:
        rover = self.rover
        sched = rover.scheduler
        controller = rover.controller
        follower = rover.follower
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
        )

    # -- the jobs (on the post-tick thread in the daemon) --------------------------------

    def _publish_telemetry(self, snap: TickSnapshot) -> None:
        link = self.rover.link
        if link is not None:
            link.publish_telemetry(self._telemetry_json(snap))

    def _publish_status(self, parts: dict[str, Any]) -> None:
        link = self.rover.link
        if link is not None:
            link.publish_status(self._status_from(parts).model_dump_json(by_alias=True).encode())

    def _log_tick(self, snap: TickSnapshot) -> None:
        recorder = self.rover.recorder
        if recorder is not None:
            t_ns = round(snap.t_s * 1e9)  # ns() written out: a call fewer, cold
            recorder.log("/tick", t_ns if t_ns > 0 else 0, self._tick_record(snap))

    def _log_record(self, item: tuple[str, int, dict[str, Any]]) -> None:
        recorder = self.rover.recorder
        if recorder is not None:
            recorder.log(*item)

    def _log_pose(self, item: tuple[float, VehicleState, Any, Any]) -> None:
        """The pose in Foxglove's well-known schemas, for its 3D and Map panels."""
        now_s, state, latlon, source = item
        recorder = self.rover.recorder
        if recorder is None:
            return
        if (latlon, source) != self._pose_origin_key:  # the model built once per origin
            origin = _origin(latlon, source)
            self._pose_origin = None if origin is None else origin.model_dump()
            self._pose_origin_key = (latlon, source)
        t_ns = ns(now_s)
        log = recorder.log
        for topic, pose in pose_messages(
            t_ns, state.north_m, state.east_m, state.heading_rad, self._pose_origin
        ).items():
            log(topic, t_ns, pose)

    def origin(self) -> Origin | None:
        return _origin(self.rover.origin, self.rover.origin_source)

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
            "adapting": snap.adapting,
            "controller_active": snap.controller_active,
            "fallback_reason": snap.fallback_reason,
            "controller": snap.controller,
            "target_m": snap.target_m,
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

    def loop_stats(self) -> LoopStats:
        return self._loop_stats(self._loop_parts())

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
        return {
            "rover": rover.cfg.name,
            "t_s": now_s,
            "mode": rover.mode,
            "estop_latched": rover.mode is Mode.ESTOP,
            "failsafes": rover.failsafes,
            "last_transition": rover.modes.last_transition,
            "adaptation": {
                "enabled": controller.adaptation_enabled,
                "fault": controller.adaptation_fault,
                "controller_active": controller.active.value,
                "fallback_reason": controller.fallback_reason,
                "fallbacks": controller.fallbacks,
                "weight_norm_speed": controller.nn_speed.weight_norm,
                "weight_norm_yaw": controller.nn_yaw.weight_norm,
            },
            "nav420": rover.nav.health(now_s),
            "maestro": rover.servo.health(),
            "loop": self._loop_parts(),
            "stations": rover.authority.stations.names(),
            "controller": rover.authority.controller,
            "counters": rover.counters.as_dict(),
            "origin": rover.origin,
            "origin_source": rover.origin_source,
            "process": self.process,
        }

    def _status_from(self, parts: dict[str, Any]) -> Status:
        origin = parts.pop("origin")
        source = parts.pop("origin_source")
        return Status(
            **parts
            | {
                "nav420": finite_dict(slots(parts["nav420"])),
                "maestro": finite_dict(slots(parts["maestro"])),
                "loop": self._loop_stats(parts["loop"]),
                "origin": _origin(origin, source),
            }
        )

    def tick_record(self, now_s: float, dt: float) -> dict[str, Any]:
        """Everything the tick did, flat, for the flight log (``roverd.logformat.TICK_FIELDS``)."""
        return self._tick_record(self.snapshot(now_s, dt))

    def _tick_record(self, snap: TickSnapshot) -> dict[str, Any]:
        # One flat literal, not state_fields/diagnostics_fields merged: on the post-tick
        # thread the code runs cold every tick, where each call and merge costs several
        # times its warm price (34 us against 3 us in all, measured); the same record
        # (tests/test_flightlog.py holds it equal to the composed one).
        raw = snap.nav_raw
        cmd = snap.command
        s = snap.state
        d = snap.diagnostics
        targets = snap.targets
        ft, rt, fs, rs = self._channels
        return {
            "t_s": snap.t_s,
            "tick": snap.tick,
            "dt_s": snap.dt_s,
            "mode": str(snap.mode),
            "hold_stopped": snap.hold_stopped,
            "failsafes": snap.failsafes,
            "state_valid": s is not None,
            "speed_m_s": s.speed_m_s if s else None,
            "heading_rad": s.heading_rad if s else None,
            "yaw_rate_rad_s": s.yaw_rate_rad_s if s else None,
            "north_m": s.north_m if s else None,
            "east_m": s.east_m if s else None,
            "speed_cmd_m_s": cmd.speed_m_s,
            "heading_cmd_rad": cmd.heading_rad,
            "speed_ref_m_s": d.speed_ref_m_s,
            "speed_ref_accel_m_s2": d.speed_ref_accel_m_s2,
            "heading_ref_rad": d.heading_ref_rad,
            "yaw_rate_ref_rad_s": d.yaw_rate_ref_rad_s,
            "yaw_accel_ref_rad_s2": d.yaw_accel_ref_rad_s2,
            "speed_error_m_s": d.speed_error_m_s,
            "heading_error_rad": d.heading_error_rad,
            "yaw_rate_error_rad_s": d.yaw_rate_error_rad_s,
            "pseudo_control_speed_m_s2": d.pseudo_control_speed_m_s2,
            "pseudo_control_yaw_rad_s2": d.pseudo_control_yaw_rad_s2,
            "nn_speed_m_s2": d.nn_speed_m_s2,
            "nn_yaw_rad_s2": d.nn_yaw_rad_s2,
            "weight_norm_speed": d.weight_norm_speed,
            "weight_norm_yaw": d.weight_norm_yaw,
            "hedge_speed_m_s2": d.hedge_speed_m_s2,
            "hedge_yaw_rad_s2": d.hedge_yaw_rad_s2,
            "throttle_saturated": d.throttle_saturated,
            "steer_saturated": d.steer_saturated,
            "adapting": snap.adapting,
            "outputs": list(snap.outputs.as_tuple()),
            "pulses_us": [
                targets.get(ft, 0) / 4.0,
                targets.get(rt, 0) / 4.0,
                targets.get(fs, 0) / 4.0,
                targets.get(rs, 0) / 4.0,
            ],
            "servo_connected": snap.servo_connected,
            "period_error_us": snap.period_error_us,
            "exec_time_us": snap.exec_time_us,
            "by_sample": snap.by_sample,
            "sample_age_us": snap.sample_age_us,
            # binascii, not base64.b64encode (a Python wrapper round it: a call more, cold)
            "nav420_raw_b64": binascii.b2a_base64(raw, newline=False).decode() if raw else "",
        }


def _origin(latlon: tuple[float, float] | None, source: Any) -> Origin | None:
    if latlon is None:
        return None
    return Origin(lat_deg=math.degrees(latlon[0]), lon_deg=math.degrees(latlon[1]), source=source)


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


def ns(t_s: float) -> int:
    """Seconds to the flight log's integer nanoseconds (never negative)."""
    return max(0, round(t_s * 1e9))


def slots(obj: object) -> dict[str, Any]:
    return {name: getattr(obj, name) for name in getattr(obj, "__slots__", ())}


def finite_dict(values: dict[str, Any]) -> dict[str, Any]:
    """JSON has no inf/nan: such numbers go out as null."""
    return {
        k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in values.items()
    }
