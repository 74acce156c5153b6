"""The flight log's feed: what each tick, command and pose leaves for the recorder.

:class:`LogFeed` turns a tick's snapshot (``roverd.loop.reporting.TickSnapshot``)
into the flight log's ``/tick`` record, every ``POSE_EVERY_TICKS`` ticks the
pose in Foxglove's schemas, and passes on the ``/command`` and ``/presence``
records; the :class:`~roverd.loop.reporting.Reporter` feeds it after each tick.

The records wait in one queue, in order, and are encoded ``batch_ticks`` ticks
at a time (``[log] batch_ticks``, 1 as shipped) by the runner (the daemon's
post-tick thread): a batch's records run one after another, so that all but
the first find their code warm, where one record a tick runs cold every time.
The price is what a process killed outright loses: the ticks of the batch not
yet encoded. A loop that stops ticking (a stall) has its queue encoded by the
post-tick thread's idle call (:meth:`LogFeed.drain`), and a stopping one
hands it over at shutdown (:meth:`LogFeed.flush`).
"""

from __future__ import annotations

import binascii
import math
from collections import deque
from collections.abc import Callable
from typing import Any, Literal, Protocol

from roverd.control.types import VehicleState
from roverd.drivers.maestro import ChannelCalibration
from roverd.log.flightlog import FlightRecorder
from roverd.log.foxglove_schemas import pose_messages
from roverd.log.logformat import POSE_EVERY_TICKS, f32
from roverd.loop.posttick import Runner, log_now_and_then, run_now
from roverd.loop.snapshot import TickSnapshot
from roverd.messages import Origin


class FeedSource(Protocol):
    """What the feed reads of the rover besides a tick's snapshot (the rover satisfies this)."""

    cals: tuple[ChannelCalibration, ...]
    recorder: FlightRecorder | None

    @property
    def state(self) -> VehicleState | None: ...
    @property
    def origin(self) -> tuple[float, float] | None: ...
    @property
    def origin_source(self) -> Literal["config", "first fix"]: ...


LogItem = tuple[Callable[[Any], None], Any]
QUEUE_LIMIT = 4096  # records waiting for the runner; beyond, dropped and counted


class LogFeed:
    def __init__(self, rover: FeedSource) -> None:
        self.rover = rover
        self._run: Runner = run_now
        self._queue: deque[LogItem] = deque()  # appended by the loop, drained by the runner
        self._batch = 1
        self._ticks_queued = 0
        self.dropped = 0  # records the queue had no room for (a starved runner)
        self.errors = 0  # records whose building or encoding raised (counted, logged, skipped)
        self._channels = tuple(c.channel for c in rover.cals)
        self._pose_origin_key: tuple[Any, Any] = (None, None)
        self._pose_origin: dict[str, Any] | None = None

    def defer_to(self, run: Runner, batch_ticks: int = 1) -> None:
        """Encode through ``run(job, arg)``, ``batch_ticks`` ticks at a time."""
        self._run = run
        self._batch = max(1, batch_ticks)

    def after_tick(self, snap: TickSnapshot) -> None:
        """The tick's record, and on every ``POSE_EVERY_TICKS``-th tick its pose (in the tick:
        ``_queue_item`` written out, a call fewer, cold; both go in one hand-over)."""
        queue = self._queue
        if len(queue) >= QUEUE_LIMIT:
            self._drop()
            return
        queue.append((self._log_tick, snap))
        rover = self.rover
        if snap.tick % POSE_EVERY_TICKS == 0 and rover.state is not None:
            queue.append(
                (self._log_pose, (snap.t_s, rover.state, rover.origin, rover.origin_source))
            )
        self._ticks_queued += 1
        if self._ticks_queued >= self._batch:
            self._ticks_queued = 0
            self._run(self._drain, None)

    def record(self, topic: str, t_ns: int, record: dict[str, Any]) -> None:
        """A record of its own (commands, presence), in its place among the ticks'."""
        self._queue_item(self._log_record, (topic, t_ns, record))

    def flush(self) -> None:
        """Hand the records still queued to the runner (from the loop's side, at a stop)."""
        if self._queue:
            self._ticks_queued = 0
            self._run(self._drain, None)

    def drain(self) -> None:
        """Encode every record queued so far, oldest first, on the runner's thread (the
        post-tick thread's idle call: a loop that stopped ticking leaves none waiting)."""
        queue = self._queue
        while queue:
            job, arg = queue.popleft()
            try:
                job(arg)
            except Exception as err:  # one bad record must not hold back the rest of its batch
                self.errors += 1
                log_now_and_then("flight log record failed", err, self.errors)

    def _drain(self, _: Any) -> None:
        self.drain()

    def _drop(self) -> None:
        """The queue is full: count the record, and ask for a drain again (the one that was
        asked for may have been dropped by a full runner)."""
        self.dropped += 1
        self._ticks_queued = 0
        self._run(self._drain, None)

    def _queue_item(self, job: Callable[[Any], None], arg: Any) -> None:
        """A record between the ticks': handed over at once without batching, else with the
        next batch."""
        queue = self._queue
        if len(queue) >= QUEUE_LIMIT:
            self._drop()
            return
        queue.append((job, arg))  # deque.append is atomic: the runner's popleft needs no lock
        if self._batch == 1:
            self._run(self._drain, None)

    # -- the jobs (on the runner's thread) -----------------------------------------------

    def _log_tick(self, snap: TickSnapshot) -> None:
        recorder = self.rover.recorder
        if recorder is not None:
            t_ns = round(snap.t_s * 1e9)  # ns() written out: a call fewer, cold
            recorder.log("/tick", t_ns if t_ns > 0 else 0, self.tick_record(snap))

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
            origin = origin_of(latlon, source)
            self._pose_origin = None if origin is None else origin.model_dump()
            self._pose_origin_key = (latlon, source)
        t_ns = ns(now_s)
        log = recorder.log
        for topic, pose in pose_messages(
            t_ns, state.north_m, state.east_m, state.heading_rad, self._pose_origin
        ).items():
            log(topic, t_ns, pose)

    def tick_record(self, snap: TickSnapshot) -> dict[str, Any]:
        """Everything the tick did, flat (``roverd.log.logformat.TICK_FIELDS``)."""
        # The diagnostics at float32 (logformat.diagnostics_fields says why).
        # One flat literal, not state_fields/diagnostics_fields merged: on the post-tick
        # thread the code runs cold every tick, where each call and merge costs several
        # times its warm price (34 us against 3 us in all, measured); the same record
        # (tests/test_flightlog.py holds it equal to the composed one).
        raw = snap.nav_raw
        cmd = snap.command
        s = snap.state
        d = snap.diagnostics
        targets = snap.targets
        age = snap.sample_age_us
        ft, rt, fs, rs = self._channels
        return {
            "t_s": snap.t_s,
            "tick": snap.tick,
            "dt_s": snap.dt_s,
            "mode": str(snap.mode),
            "hold_stopped": snap.hold_stopped,
            "failsafes": snap.failsafes,
            "controller_active": snap.controller_active,
            "state_valid": s is not None,
            "speed_m_s": s.speed_m_s if s else None,
            "heading_rad": s.heading_rad if s else None,
            "yaw_rate_rad_s": s.yaw_rate_rad_s if s else None,
            "north_m": s.north_m if s else None,
            "east_m": s.east_m if s else None,
            "speed_cmd_m_s": cmd.speed_m_s,
            "heading_cmd_rad": cmd.heading_rad,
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
            "sample_age_us": None if age is None else f32(age),
            # binascii, not base64.b64encode (a Python wrapper round it: a call more, cold)
            "nav420_raw_b64": binascii.b2a_base64(raw, newline=False).decode() if raw else "",
        }


def origin_of(latlon: tuple[float, float] | None, source: Any) -> Origin | None:
    """The navigation origin as the messages carry it (None: not set yet)."""
    if latlon is None:
        return None
    return Origin(lat_deg=math.degrees(latlon[0]), lon_deg=math.degrees(latlon[1]), source=source)


def ns(t_s: float) -> int:
    """Seconds to the flight log's integer nanoseconds (never negative)."""
    return max(0, round(t_s * 1e9))
