"""What the rover reports: telemetry, status and the flight log's tick record.

:class:`Reporter` reads the state a :class:`~roverd.rover.Rover` tick left
behind and builds the messages from it; it decides nothing about the rover.
It owns the cadence of publishing (telemetry and status every so many
ticks) and the statistics the status carries (sample age).
"""

from __future__ import annotations

import base64
import math
import re
from typing import TYPE_CHECKING, Any

import orjson

from roverd.control.types import VehicleState
from roverd.flightlog import diagnostics_fields, state_fields
from roverd.messages import SCHEMA_VERSION, LoopStats, Mode, Status, Telemetry
from roverd.timing import SAMPLE_AGE_EDGES_MS, Histogram, RollingStats

if TYPE_CHECKING:
    from roverd.rover import Rover


class Reporter:
    def __init__(self, rover: Rover) -> None:
        self.rover = rover
        self.sample_age_ms = RollingStats()
        self.sample_age_hist_ms = Histogram(SAMPLE_AGE_EDGES_MS)
        self.failsafes_by_reason: dict[str, int] = {}
        self._telemetry_seq = 0
        rate = rover.cfg.rate_hz
        self._telemetry_every = max(1, round(rate / rover.cfg.zenoh.telemetry_hz))
        self._status_every = max(1, round(rate / rover.cfg.zenoh.status_hz))
        self._status_phase = 1 % self._status_every if self._telemetry_every > 1 else 0

    def sample_age(self, age_s: float) -> None:
        """The age at actuation of the sample a tick acted on."""
        self.sample_age_ms.add(age_s * 1000.0)
        self.sample_age_hist_ms.add(age_s * 1000.0)

    def after_tick(self, now_s: float, dt: float) -> None:
        """Publish what is due this tick and write the tick to the flight log."""
        self.publish(now_s)
        recorder = self.rover.recorder
        if recorder is not None:
            recorder.log("/tick", ns(now_s), self.tick_record(now_s, dt))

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
        return Telemetry.model_validate(self._telemetry_fields(now_s))

    def telemetry_json(self, now_s: float) -> bytes:
        """The telemetry message's JSON as ``Telemetry`` would write it, without its validation.

        Every value comes from the rover's own typed state; pydantic's construction and
        dump cost about 30 us a message, orjson about 3 us (``tests/test_reporting.py``
        holds the two equal).
        """
        return orjson.dumps(self._telemetry_fields(now_s), option=orjson.OPT_SERIALIZE_NUMPY)

    def _telemetry_fields(self, now_s: float) -> dict[str, Any]:
        rover = self.rover
        s = rover.state or VehicleState(math.nan, math.nan, math.nan, math.nan, math.nan)
        d, out = rover.diagnostics, rover.outputs
        self._telemetry_seq += 1

        def num(x: float) -> float:
            return x if math.isfinite(x) else 0.0

        return {
            "schema": SCHEMA_VERSION,
            "t_s": now_s,
            "seq": self._telemetry_seq,
            "mode": rover.mode,
            "hold_stopped": rover.hold_stopped,
            "speed_m_s": num(s.speed_m_s),
            "heading_rad": num(s.heading_rad),
            "yaw_rate_rad_s": num(s.yaw_rate_rad_s),
            "north_m": num(s.north_m),
            "east_m": num(s.east_m),
            "speed_cmd_m_s": rover.command.speed_m_s,
            "heading_cmd_rad": rover.command.heading_rad,
            "speed_ref_m_s": d.speed_ref_m_s,
            "heading_ref_rad": d.heading_ref_rad,
            "yaw_rate_ref_rad_s": d.yaw_rate_ref_rad_s,
            "nn_speed_m_s2": d.nn_speed_m_s2,
            "nn_yaw_rad_s2": d.nn_yaw_rad_s2,
            "weight_norm_speed": d.weight_norm_speed,
            "weight_norm_yaw": d.weight_norm_yaw,
            "throttle": (out.throttle_front, out.throttle_rear),
            "steer_rad": (out.steer_front_rad, out.steer_rear_rad),
            "pulses_us": self.pulses_us(),
            "failsafes": rover.failsafes,
            "adapting": rover.controller.adapting,
            "controller_active": rover.controller.active.value,
            "fallback_reason": rover.controller.fallback_reason,
            "controller": rover.authority.controller,
        }

    def pulses_us(self) -> tuple[float, float, float, float]:
        """The pulse widths written this tick (front/rear throttle, front/rear steering)."""
        targets = self.rover.targets
        ft, rt, fs, rs = (targets.get(c.channel, 0) / 4.0 for c in self.rover.cals)
        return (ft, rt, fs, rs)

    def failsafe(self, reasons: list[str]) -> None:
        """A failsafe was taken for these reasons: count each by its kind."""
        for reason in reasons:
            kind = failsafe_kind(reason)
            if kind not in self.failsafes_by_reason and len(self.failsafes_by_reason) >= 32:
                kind = "other"
            self.failsafes_by_reason[kind] = self.failsafes_by_reason.get(kind, 0) + 1

    def loop_stats(self) -> LoopStats:
        age = self.sample_age_ms
        common: dict[str, Any] = {
            "sample_age_ms": age.summary(),
            "sample_age_hist_ms": self.sample_age_hist_ms.message(),
            "failsafes_by_reason": dict(self.failsafes_by_reason),
        }
        sched = self.rover.scheduler
        if sched is None:
            return LoopStats(
                period_error_us=(0, 0, 0),
                exec_time_us=(0, 0, 0),
                overruns=0,
                missed_periods=0,
                ticks=self.rover.ticks,
                run_max={"sample_age_ms": age.max_ever},
                **common,
            )
        return LoopStats(
            period_error_us=sched.period_error_us.summary(),
            exec_time_us=sched.exec_time_us.summary(),
            overruns=sched.overruns,
            missed_periods=sched.missed_periods,
            ticks=sched.ticks,
            run_max={
                "period_error_us": sched.period_error_us.max_ever,
                "exec_time_us": sched.exec_time_us.max_ever,
                "sample_age_ms": age.max_ever,
            },
            period_error_hist_us=sched.period_error_hist.message(),
            sample_ticks=sched.sample_ticks,
            **common,
        )

    def status(self, now_s: float) -> Status:
        rover = self.rover
        controller = rover.controller
        return Status(
            rover=rover.cfg.name,
            t_s=now_s,
            mode=rover.mode,
            estop_latched=rover.mode is Mode.ESTOP,
            failsafes=rover.failsafes,
            last_transition=rover.modes.last_transition,
            adaptation={
                "enabled": controller.adaptation_enabled,
                "fault": controller.adaptation_fault,
                "controller_active": controller.active.value,
                "fallback_reason": controller.fallback_reason,
                "fallbacks": controller.fallbacks,
                "weight_norm_speed": controller.nn_speed.weight_norm,
                "weight_norm_yaw": controller.nn_yaw.weight_norm,
            },
            nav420=finite_dict(slots(rover.nav.health(now_s))),
            maestro=finite_dict(slots(rover.servo.health())),
            loop=self.loop_stats(),
            stations=rover.authority.stations.names(),
            controller=rover.authority.controller,
            counters=rover.counters.as_dict(),
        )

    def tick_record(self, now_s: float, dt: float) -> dict[str, Any]:
        """Everything the tick did, flat, for the flight log (``roverd.flightlog.TICK_FIELDS``)."""
        rover = self.rover
        sched = rover.scheduler
        raw = rover.nav.last_raw
        return {
            "t_s": now_s,
            "tick": rover.ticks,
            "dt_s": dt,
            "mode": str(rover.mode),
            "hold_stopped": rover.hold_stopped,
            "failsafes": rover.failsafes,
            **state_fields(rover.state),
            "speed_cmd_m_s": rover.command.speed_m_s,
            "heading_cmd_rad": rover.command.heading_rad,
            **diagnostics_fields(rover.diagnostics),
            "adapting": rover.controller.adapting,
            "outputs": list(rover.outputs.as_tuple()),
            "pulses_us": list(self.pulses_us()),
            "servo_connected": rover.servo_connected,
            "period_error_us": sched.last_period_error_us if sched else 0.0,
            "exec_time_us": sched.last_exec_time_us if sched else 0.0,
            "nav420_raw_b64": base64.b64encode(raw).decode() if raw else "",
        }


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
