"""Lockstep closed-loop runner: plant, sensor, guidance and a controller, no wall clock.

Every error is measured against one yardstick for every controller: the
un-hedged reference models (the rover config's reference parameters) driven by
the commands the scenario issued, compared with the plant's true state.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from roverd.config import ControllerConfig, RoverConfig
from roverd.control.allocation import Allocator
from roverd.control.factory import Controller, ControllerKind, make_controller
from roverd.control.mathutil import FloatArray, wrap_angle
from roverd.control.reference import HeadingReference, SpeedReference
from roverd.control.types import Command, Diagnostics, StepResult, VehicleState
from roverd.flightlog import FlightRecorder, diagnostics_fields, state_fields
from roverd.guidance import Path, PathFollower, rounded_rectangle
from roverd.sim.scenario import PathSpec, Scenario
from roverd.sim.sensors import NavSensor, SensorParams
from roverd.sim.simplant import FaultSchedule, make_plant

REVERSAL_THRESHOLD_M_S = 0.05

# Controller, ControllerKind and make_controller live in roverd.control.factory
# now; they stay importable from here.
__all__ = [
    "REVERSAL_THRESHOLD_M_S",
    "CommandSchedule",
    "Controller",
    "ControllerKind",
    "OpenLoop",
    "RunResult",
    "Trace",
    "build_path",
    "compute_metrics",
    "count_sign_reversals",
    "make_controller",
    "run_scenario",
    "sim_tick_record",
]


def build_path(spec: PathSpec) -> Path:
    if spec.kind == "points":
        arr = np.array(spec.points, dtype=float)
        return Path(points=arr[:, :2], speeds_m_s=arr[:-1, 2])
    return rounded_rectangle(
        length_m=spec.length_m,
        width_m=spec.width_m,
        corner_radius_m=spec.corner_radius_m,
        straight_speed_m_s=spec.straight_speed_m_s,
        corner_speed_m_s=spec.corner_speed_m_s,
        laps=spec.laps,
    )


class CommandSchedule:
    """Piecewise-constant commands from the scenario's ``[[commands]]``."""

    def __init__(self, scenario: Scenario) -> None:
        self._steps = scenario.commands
        self._index = 0

    def at(self, t_s: float) -> Command:
        while self._index + 1 < len(self._steps) and self._steps[self._index + 1].at_s <= t_s:
            self._index += 1
        step = self._steps[self._index]
        if t_s < step.at_s:
            return Command(0.0, math.radians(step.heading_deg))
        return Command(step.speed_m_s, math.radians(step.heading_deg))


class OpenLoop:
    """The daemon's MANUAL mapping driven by the scenario's ``[[manual]]`` steps.

    It ignores state and command (identification manoeuvres are open loop)
    and keeps its own time from the ``dt`` it is given.
    """

    def __init__(self, scenario: Scenario, cfg: ControllerConfig) -> None:
        self._steps = scenario.manual
        self._allocator = Allocator(cfg.actuators)
        self._limits = (cfg.actuators.throttle_limit, cfg.actuators.steer_limit_rad)
        self._t = 0.0

    def step(self, state: VehicleState, command: Command, dt_s: float) -> StepResult:
        current = [s for s in self._steps if s.at_s <= self._t + 1e-9]
        throttle, steer = (current[-1].throttle, current[-1].steer) if current else (0.0, 0.0)
        self._t += dt_s
        alloc = self._allocator.allocate(throttle * self._limits[0], steer * self._limits[1], dt_s)
        return StepResult(alloc.outputs, Diagnostics(throttle_cmd=throttle, steer_cmd_rad=steer))


@dataclass
class Trace:
    """Per-step arrays of one run (true state, yardstick references, outputs)."""

    t_s: FloatArray
    speed_m_s: FloatArray
    heading_rad: FloatArray
    yaw_rate_rad_s: FloatArray
    north_m: FloatArray
    east_m: FloatArray
    speed_cmd_m_s: FloatArray
    heading_cmd_rad: FloatArray
    speed_ref_m_s: FloatArray
    heading_ref_rad: FloatArray
    yaw_rate_ref_rad_s: FloatArray
    throttle: FloatArray
    steer_rad: FloatArray
    outputs: FloatArray  # (n, 4)
    saturated: FloatArray
    weight_norm_speed: FloatArray
    weight_norm_yaw: FloatArray
    cross_track_m: FloatArray
    path_points: FloatArray | None = None

    @classmethod
    def empty(cls, n: int) -> Trace:
        names = [f for f in cls.__dataclass_fields__ if f not in ("outputs", "path_points")]
        arrays: dict[str, Any] = {name: np.zeros(n) for name in names}
        return cls(outputs=np.zeros((n, 4)), **arrays)


@dataclass
class RunResult:
    scenario: str
    controller: str
    trace: Trace
    metrics: dict[str, Any] = field(default_factory=dict)


def _rms(values: FloatArray) -> float:
    return float(np.sqrt(np.mean(values**2))) if len(values) else float("nan")


def count_sign_reversals(speed_m_s: FloatArray, threshold: float = REVERSAL_THRESHOLD_M_S) -> int:
    """Crossings from above +threshold to below -threshold, or back."""
    sign = 0
    reversals = 0
    for v in speed_m_s:
        now = 1 if v > threshold else -1 if v < -threshold else 0
        if now and sign and now != sign:
            reversals += 1
        if now:
            sign = now
    return reversals


def _error_metrics(tr: Trace, mask: NDArray[np.bool_], has_path: bool) -> dict[str, float]:
    out = {
        "rms_speed_error_m_s": _rms((tr.speed_m_s - tr.speed_ref_m_s)[mask]),
        "rms_heading_error_rad": _rms(
            np.array([wrap_angle(a) for a in (tr.heading_rad - tr.heading_ref_rad)[mask]])
        ),
        "rms_yaw_rate_error_rad_s": _rms((tr.yaw_rate_rad_s - tr.yaw_rate_ref_rad_s)[mask]),
    }
    if has_path:
        out["rms_cross_track_m"] = _rms(tr.cross_track_m[mask])
        out["max_cross_track_m"] = float(np.max(np.abs(tr.cross_track_m[mask])))
    return out


def compute_metrics(tr: Trace, has_path: bool, window_s: float) -> dict[str, Any]:
    everything = np.ones(len(tr.t_s), dtype=bool)
    metrics: dict[str, Any] = _error_metrics(tr, everything, has_path)
    metrics["speed_sign_reversals"] = count_sign_reversals(tr.speed_m_s)
    metrics["saturation_fraction"] = float(np.mean(tr.saturated))
    metrics["throttle_activity"] = _rms(np.diff(tr.throttle))
    metrics["steering_activity"] = _rms(np.diff(tr.steer_rad))
    metrics["max_weight_norm"] = float(
        max(np.max(tr.weight_norm_speed), np.max(tr.weight_norm_yaw))
    )
    windows = []
    t_end = float(tr.t_s[-1]) + (tr.t_s[1] - tr.t_s[0] if len(tr.t_s) > 1 else 0.0)
    t0 = 0.0
    while t0 < t_end - 1e-9:
        t1 = min(t0 + window_s, t_end)
        mask = (tr.t_s >= t0) & (tr.t_s < t1)
        windows.append({"t0_s": t0, "t1_s": t1, **_error_metrics(tr, mask, has_path)})
        t0 = t1
    metrics["windows"] = windows
    return metrics


def run_scenario(
    scenario: Scenario,
    kind: ControllerKind = ControllerKind.ADAPTIVE,
    rover: RoverConfig | None = None,
    window_s: float = 100.0,
    controller: Controller | None = None,
    recorder: FlightRecorder | None = None,
) -> RunResult:
    """Run ``scenario`` in lockstep with the controller ``kind`` and measure it.

    With a ``recorder``, every tick goes to the flight log as the daemon's
    do (mode "SIM"), with the exact state the controller saw, for replay.
    """
    cfg = scenario.controller_config(rover)
    ctrl = controller or (
        OpenLoop(scenario, cfg) if scenario.manual else make_controller(kind, cfg)
    )
    plant = make_plant(scenario.plant, scenario.initial)
    faults = FaultSchedule(scenario.faults)
    sensor = NavSensor(
        SensorParams(**scenario.sensor.model_dump()), np.random.default_rng(scenario.seed)
    )
    follower = (
        PathFollower(build_path(scenario.path), scenario.path.lookahead_m)
        if scenario.path
        else None
    )
    schedule = CommandSchedule(scenario) if scenario.commands else None
    yard_speed = SpeedReference(cfg.reference)
    yard_heading = HeadingReference(cfg.reference)
    yard_speed.reset(float(plant.state[2]))
    yard_heading.reset(float(plant.state[3]))

    dt = 1.0 / scenario.rate_hz
    n = round(scenario.duration_s * scenario.rate_hz)
    tr = Trace.empty(n)
    wall0 = time.perf_counter()
    for k in range(n):
        t = k * dt
        x = plant.state
        meas = sensor.measure(x)
        if follower is not None:
            cmd = follower.update(meas.north_m, meas.east_m)
            tr.cross_track_m[k] = follower.cross_track_m
        elif schedule is not None:
            cmd = schedule.at(t)
        else:
            cmd = Command(0.0, meas.heading_rad)
        result = ctrl.step(meas, cmd, dt)
        u = np.array(result.outputs.as_tuple())
        _record(tr, k, t, x, cmd, yard_speed, yard_heading, result)
        if recorder is not None:
            recorder.log("/tick", round(t * 1e9), sim_tick_record(k, t, dt, meas, cmd, result))
        yard_speed.advance(cmd.speed_m_s, dt)
        yard_heading.advance(cmd.heading_rad, dt)
        plant.step(faults.apply(t, u, plant), dt)
    wall = time.perf_counter() - wall0
    if follower is not None:
        tr.path_points = follower.path.points
    metrics = compute_metrics(tr, follower is not None, window_s)
    metrics["realtime_factor"] = scenario.duration_s / wall if wall > 0 else math.inf
    return RunResult(scenario.name, str(kind), tr, metrics)


def sim_tick_record(
    k: int, t: float, dt: float, meas: VehicleState, cmd: Command, result: StepResult
) -> dict[str, Any]:
    """A lockstep tick in the daemon's record layout (mode "SIM"), the exact state included."""
    d = result.diagnostics
    return {
        "t_s": t,
        "tick": k,
        "dt_s": dt,
        "mode": "SIM",
        "hold_stopped": False,
        "failsafes": [],
        **state_fields(meas),
        "speed_cmd_m_s": cmd.speed_m_s,
        "heading_cmd_rad": cmd.heading_rad,
        **diagnostics_fields(d),
        "adapting": d.adapting_speed or d.adapting_yaw,
        "outputs": list(result.outputs.as_tuple()),
        "pulses_us": [],
        "servo_connected": True,
        "period_error_us": 0.0,
        "exec_time_us": 0.0,
        "nav420_raw_b64": "",
    }


def _record(
    tr: Trace,
    k: int,
    t: float,
    x: FloatArray,
    cmd: Command,
    yard_speed: SpeedReference,
    yard_heading: HeadingReference,
    result: StepResult,
) -> None:
    d = result.diagnostics
    out = result.outputs
    tr.t_s[k] = t
    tr.north_m[k], tr.east_m[k], tr.speed_m_s[k], tr.heading_rad[k], tr.yaw_rate_rad_s[k] = x[:5]
    tr.speed_cmd_m_s[k] = cmd.speed_m_s
    tr.heading_cmd_rad[k] = cmd.heading_rad
    tr.speed_ref_m_s[k] = yard_speed.speed_m_s
    tr.heading_ref_rad[k] = yard_heading.heading_rad
    tr.yaw_rate_ref_rad_s[k] = yard_heading.yaw_rate_rad_s
    tr.outputs[k] = out.as_tuple()
    tr.throttle[k] = 0.5 * (out.throttle_front + out.throttle_rear)
    tr.steer_rad[k] = 0.5 * (out.steer_front_rad + out.steer_rear_rad)
    tr.saturated[k] = d.throttle_saturated or d.steer_saturated
    tr.weight_norm_speed[k] = d.weight_norm_speed
    tr.weight_norm_yaw[k] = d.weight_norm_yaw
