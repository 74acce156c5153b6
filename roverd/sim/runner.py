"""Lockstep closed-loop runner: plant, sensor, guidance and a controller, no wall clock.

Every error is measured against one yardstick for every controller: the
un-hedged reference models (the rover config's reference parameters) driven by
the commands the scenario issued, compared with the plant's true state.

A path ends as the daemon's does (roverd/loop/hold.py): PATH hands over to HOLD
once the follower is past the end and the rover is nearly stopped; HOLD
brakes to zero speed at the heading it entered with, then writes neutral
and no longer steps the controller. Tracking errors count the ticks before
HOLD only; what the rover does in HOLD is the standstill drift.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from roverd.config import ControllerConfig, RoverConfig
from roverd.control.adaptive import AdaptiveController
from roverd.control.allocation import Allocator
from roverd.control.factory import Controller, ControllerKind, make_controller
from roverd.control.guidance import (
    Path,
    PathFollower,
    path_profile,
    prepare_follower,
    rounded_rectangle,
)
from roverd.control.mathutil import FloatArray
from roverd.control.params import GuidanceConfig, ReferenceConfig
from roverd.control.reference import HeadingReference, SpeedReference
from roverd.control.types import NEUTRAL, Command, Diagnostics, StepResult, VehicleState
from roverd.errors import ScenarioError
from roverd.log.flightlog import FlightRecorder
from roverd.log.logformat import diagnostics_fields, state_fields
from roverd.loop.hold import HoldLatch, path_complete
from roverd.loop.motionwatch import MotionWatch
from roverd.sim.scenario import PathSpec, Scenario
from roverd.sim.sensors import NavSensor, SensorParams
from roverd.sim.simplant import FaultSchedule, make_plant

# A reversal is a swing from faster than +0.15 m/s forward to faster than
# 0.15 m/s backwards (or back): 7.5 sigma of the NAV420 speed noise and a tenth
# of the cruise speed, so a dip of a few cm/s below zero (noise, a stop) is not
# counted and a rover that really surges back and forth is.
REVERSAL_THRESHOLD_M_S = 0.15
# Recovery: the faulted run's error, in windows of RECOVERY_WINDOW_S stepped by
# RECOVERY_STEP_S, within RECOVERY_FACTOR x the unfaulted run's in the same
# window plus the channel's noise floor (0.01 m/s, 0.002 rad).
RECOVERY_WINDOW_S = 10.0
RECOVERY_STEP_S = 1.0
RECOVERY_FACTOR = 1.25
NOISE_FLOOR = {"speed": 0.01, "heading": 0.002}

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
    "judge_on_path",
    "make_controller",
    "path_metrics",
    "run_scenario",
    "scenario_follower",
    "sim_tick_record",
    "true_cross_track_m",
]


def figure_eight(radius_m: float, speed_m_s: float, laps: int, spacing_m: float = 0.25) -> Path:
    """Two tangent circles from the origin, heading north: the right one clockwise, then
    the left one anticlockwise, so the rover turns both ways at ``speed_m_s``."""
    steps = max(8, math.ceil(2.0 * math.pi * radius_m / spacing_m))
    pts: list[tuple[float, float]] = []
    for _ in range(laps):
        for i in range(steps):  # right circle, centre (0, R): turning right (clockwise)
            a = 2.0 * math.pi * i / steps
            pts.append((radius_m * math.sin(a), radius_m - radius_m * math.cos(a)))
        for i in range(steps):  # left circle, centre (0, -R): turning left
            a = 2.0 * math.pi * i / steps
            pts.append((radius_m * math.sin(a), -radius_m + radius_m * math.cos(a)))
    pts.append((0.0, 0.0))
    return Path(points=np.array(pts), speeds_m_s=np.full(len(pts) - 1, speed_m_s))


def build_path(spec: PathSpec) -> Path:
    if spec.kind == "figure-eight":
        return figure_eight(spec.radius_m, spec.straight_speed_m_s, spec.laps)
    if spec.kind == "points":
        rows = np.array(spec.points, dtype=float)
        # laps > 1 needs a closed path (validated): lap after lap, the closing vertex shared
        arr = np.vstack([rows, *[rows[1:] for _ in range(spec.laps - 1)]])
        speeds = np.concatenate([rows[:-1, 2]] * spec.laps)
        return Path(points=arr[:, :2], speeds_m_s=speeds)
    return rounded_rectangle(
        length_m=spec.length_m,
        width_m=spec.width_m,
        corner_radius_m=spec.corner_radius_m,
        straight_speed_m_s=spec.straight_speed_m_s,
        corner_speed_m_s=spec.corner_speed_m_s,
        laps=spec.laps,
    )


def scenario_follower(
    scenario: Scenario, reference: ReferenceConfig, rover: RoverConfig | None = None
) -> PathFollower:
    """The scenario's path and guidance law, as the daemon makes them from an upload.

    Pure pursuit drives the path as it is (the older law, unchanged); line of sight
    drives it with its sharp corners filleted, and refuses one the rover cannot drive.
    The ``[guidance]`` is the scenario's, else ``rover``'s (:meth:`Scenario.guidance_for`).
    """
    assert scenario.path is not None
    path = build_path(scenario.path)
    guidance = scenario.guidance_for(rover)
    follower, reason = prepare_follower(path, guidance, reference, scenario.path.lookahead_m)
    if follower is None:
        raise ScenarioError(f"{scenario.name}: [path] cannot be driven: {reason}")
    return follower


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
        self._steps = scenario.manual_steps()
        self._allocator = Allocator(cfg.actuators)
        self._limits = (cfg.actuators.throttle_limit, cfg.actuators.steer_limit_rad)
        self._t = 0.0

    def step(self, state: VehicleState, command: Command, dt_s: float) -> StepResult:
        current = [s for s in self._steps if s.at_s <= self._t + 1e-9]
        throttle, steer = (current[-1].throttle, current[-1].steer) if current else (0.0, 0.0)
        self._t += dt_s
        alloc = self._allocator.allocate(throttle * self._limits[0], steer * self._limits[1], dt_s)
        return StepResult(alloc.outputs, Diagnostics(throttle_cmd=throttle, steer_cmd_rad=steer))


# the columns of a tick's row in run_scenario ("outputs" stands for four)
TRACE_ROW = (
    "t_s", "north_m", "east_m", "speed_m_s", "heading_rad", "yaw_rate_rad_s",
    "speed_cmd_m_s", "heading_cmd_rad", "speed_ref_m_s", "heading_ref_rad",
    "yaw_rate_ref_rad_s", "outputs", "_o1", "_o2", "_o3", "saturated",
    "weight_norm_speed", "weight_norm_yaw", "cross_track_m", "progress_m", "holding",
)  # fmt: skip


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
    cross_track_m: FloatArray  # of the true position (judge_on_path); the follower's until then
    progress_m: FloatArray  # along the path (0 without one)
    holding: NDArray[np.bool_]  # in HOLD after the path's end (standstill, not tracking)
    path_points: FloatArray | None = None

    @classmethod
    def empty(cls, n: int) -> Trace:
        special = ("outputs", "path_points", "holding")
        names = [f for f in cls.__dataclass_fields__ if f not in special]
        arrays: dict[str, Any] = {name: np.zeros(n) for name in names}
        return cls(outputs=np.zeros((n, 4)), holding=np.zeros(n, dtype=bool), **arrays)

    @classmethod
    def from_rows(cls, rows: list[tuple[Any, ...]], n: int) -> Trace:
        """The trace of ``n`` ticks from one ``TRACE_ROW`` tuple a tick."""
        tr = cls.empty(n)
        if not rows:
            return tr
        cols = np.array(rows, dtype=float).T
        for i, name in enumerate(TRACE_ROW):
            if name not in ("outputs", "holding") and not name.startswith("_"):
                getattr(tr, name)[:] = cols[i]
        first = TRACE_ROW.index("outputs")
        tr.outputs[:] = cols[first : first + 4].T
        tr.throttle[:] = 0.5 * (cols[first] + cols[first + 1])
        tr.steer_rad[:] = 0.5 * (cols[first + 2] + cols[first + 3])
        tr.holding[:] = cols[TRACE_ROW.index("holding")] != 0.0
        return tr

    @property
    def tracking(self) -> NDArray[np.bool_]:
        """Ticks that count for the tracking errors: all but standstill in HOLD."""
        return ~self.holding

    def speed_error_m_s(self) -> FloatArray:
        err: FloatArray = self.speed_m_s - self.speed_ref_m_s
        return err

    def heading_error_rad(self) -> FloatArray:
        return wrap_angles(self.heading_rad - self.heading_ref_rad)


@dataclass
class RunResult:
    scenario: str
    controller: str
    trace: Trace
    metrics: dict[str, Any] = field(default_factory=dict)


def _rms(values: FloatArray) -> float:
    return float(np.sqrt(np.mean(values**2))) if len(values) else float("nan")


def rms_frequency_hz(x: FloatArray, t_s: FloatArray) -> float:
    """The RMS frequency of ``x`` (Rice's): ``rms(dx/dt) / (2 pi rms(x - mean x))``.

    Steering activity (``rms`` of the change a tick) doubles when the steering's
    amplitude doubles, as it does when one axle does both axles' work; this does
    not: it says how fast the steering moves for its size, which is what chatter
    changes.
    """
    if len(x) < 3 or len(t_s) < 2:
        return float("nan")
    dt = float(t_s[1] - t_s[0])
    spread = _rms(x - np.mean(x))
    if not spread > 0.0 or not dt > 0.0:
        return float("nan")
    return _rms(np.diff(x)) / dt / (2.0 * np.pi * spread)


def wrap_angles(angles: FloatArray) -> FloatArray:
    """:func:`wrap_angle` over an array (to [-pi, pi): the same for every rms)."""
    wrapped: FloatArray = np.remainder(angles + math.pi, math.tau) - math.pi
    return wrapped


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
        "rms_speed_error_m_s": _rms(tr.speed_error_m_s()[mask]),
        "rms_heading_error_rad": _rms(tr.heading_error_rad()[mask]),
        "rms_yaw_rate_error_rad_s": _rms((tr.yaw_rate_rad_s - tr.yaw_rate_ref_rad_s)[mask]),
    }
    if has_path:
        out["rms_cross_track_m"] = _rms(tr.cross_track_m[mask])
        out["max_cross_track_m"] = (
            float(np.max(np.abs(tr.cross_track_m[mask]))) if mask.any() else float("nan")
        )
    return out


def standstill_metrics(tr: Trace) -> dict[str, float]:
    """How far the rover moves and turns in HOLD, from where it entered HOLD (0 if never)."""
    held = np.flatnonzero(tr.holding)
    if not len(held):
        return {
            "standstill_s": 0.0,
            "standstill_drift_m": 0.0,
            "standstill_heading_change_rad": 0.0,
        }
    k0 = held[0]
    moved = np.hypot(tr.north_m[held] - tr.north_m[k0], tr.east_m[held] - tr.east_m[k0])
    turned = wrap_angles(tr.heading_rad[held] - tr.heading_rad[k0])
    dt = float(tr.t_s[1] - tr.t_s[0]) if len(tr.t_s) > 1 else 0.0
    return {
        "standstill_s": len(held) * dt,
        "standstill_drift_m": float(np.max(moved)),
        "standstill_heading_change_rad": float(np.max(np.abs(turned))),
    }


ON_LINE_M = 0.1  # "onto the line": within this of it
ON_LINE_HOLD_S = 3.0  # ... and staying there this long
OFFSET_START_M = 0.5  # a start farther off the line than this is judged for its overshoot
CORNER_CURVATURE_1_M = 0.05  # a corner: the path's mean curvature above this (20 m radius)
CORNER_AFTER_M = 2.0  # a corner's overshoot is judged to this far past its end


def path_metrics(tr: Trace, path: Path, guidance: GuidanceConfig) -> dict[str, float]:
    """How the rover drove the path: convergence onto it, overshoot, corners.

    - ``converge_s``: the first time from which the cross-track stays within 0.1 m
      for 3 s (NaN if it never does);
    - ``start_overshoot_m``: from a start more than 0.5 m off the line, the farthest
      the rover goes past it on the other side (NaN from a start on the line);
    - ``corner_overshoot_m``: the farthest outside a corner the rover goes, in the
      corner and up to 2 m past its end (0 if the path has no corner).
    """
    tracking = tr.tracking
    cross = tr.cross_track_m
    dt = float(tr.t_s[1] - tr.t_s[0]) if len(tr.t_s) > 1 else 0.0
    out: dict[str, float] = {"converge_s": _converge_s(tr.t_s, cross, tracking, dt)}
    profile = path_profile(path, guidance, math.inf)
    cum = profile.cumulative_m
    # the signed mean curvature around each tick's point of the path
    signed = np.interp(tr.progress_m, cum[:-1], profile.curvature_1_m)
    bend = np.interp(tr.progress_m, cum, profile.smoothed_curvature_1_m)
    in_corner = bend > CORNER_CURVATURE_1_M
    # and the ticks up to CORNER_AFTER_M past each corner's end keep that corner's sign
    sign = np.zeros_like(signed)
    last_sign, last_end = 0.0, -math.inf
    for k in range(len(sign)):
        if in_corner[k]:
            last_sign, last_end = math.copysign(1.0, signed[k]), float(tr.progress_m[k])
            sign[k] = last_sign
        elif tr.progress_m[k] - last_end <= CORNER_AFTER_M:
            sign[k] = last_sign
    outward = -sign * cross  # right-positive cross-track: outside a right turn is left
    judged = tracking & (sign != 0.0)
    out["corner_overshoot_m"] = float(max(0.0, np.max(outward[judged]))) if judged.any() else 0.0
    # a start off the line: how far past it the rover swings before the first corner
    start = float(cross[0]) if len(cross) else 0.0
    before_corner = tracking & (np.cumsum(sign != 0.0) == 0)
    if abs(start) > OFFSET_START_M and before_corner.any():
        past = -math.copysign(1.0, start) * cross[before_corner]
        out["start_overshoot_m"] = float(max(0.0, np.max(past)))
    else:
        out["start_overshoot_m"] = float("nan")
    return out


def judge_on_path(tr: Trace, path: Path) -> None:
    """Give the trace its path, and the cross-track of the true position (the follower
    saw the measured one's): the path metrics judge where the rover was."""
    tr.path_points = path.points
    tr.cross_track_m = true_cross_track_m(tr, path)


def true_cross_track_m(tr: Trace, path: Path, reach: int = 8) -> FloatArray:
    """The cross-track of the rover's true position (the trace's is the measured one's).

    Each tick is judged against the segments within ``reach`` of the one its
    follower was on (the measured progress), so that a path that crosses itself is
    judged where the rover is on it, as the follower does.
    """
    pts = path.points
    cum = np.concatenate([[0.0], np.cumsum(path.segment_lengths_m)])
    n_seg = len(pts) - 1
    here = np.clip(np.searchsorted(cum, tr.progress_m, side="right") - 1, 0, n_seg - 1)
    best = np.full(len(here), np.inf)
    signed = np.zeros(len(here))
    p = np.stack([tr.north_m, tr.east_m], axis=1)
    for offset in range(-reach, reach + 1):
        seg = np.clip(here + offset, 0, n_seg - 1)
        a, b = pts[seg], pts[seg + 1]
        ab = b - a
        length2 = np.einsum("ij,ij->i", ab, ab)
        ap = p - a
        frac = np.clip(np.einsum("ij,ij->i", ap, ab) / np.where(length2 > 0.0, length2, 1.0), 0, 1)
        off = ap - frac[:, None] * ab
        dist = np.hypot(off[:, 0], off[:, 1])
        closer = dist < best
        best = np.where(closer, dist, best)
        cross = ab[:, 0] * off[:, 1] - ab[:, 1] * off[:, 0]  # right of travel positive (NED)
        signed = np.where(closer, np.copysign(dist, cross), signed)
    return signed


def _converge_s(t: FloatArray, cross: FloatArray, tracking: NDArray[np.bool_], dt: float) -> float:
    near = (np.abs(cross) <= ON_LINE_M) & tracking
    need = max(1, round(ON_LINE_HOLD_S / dt)) if dt > 0.0 else 1
    run = 0
    for k in range(len(near)):
        run = run + 1 if near[k] else 0
        if run >= need:
            return float(t[k - need + 1])
    return float("nan")


def compute_metrics(tr: Trace, has_path: bool, window_s: float) -> dict[str, Any]:
    tracking = tr.tracking
    metrics: dict[str, Any] = _error_metrics(tr, tracking, has_path)
    metrics.update(standstill_metrics(tr))
    metrics["speed_sign_reversals"] = count_sign_reversals(tr.speed_m_s[tracking])
    metrics["min_speed_m_s"] = float(np.min(tr.speed_m_s[tracking])) if tracking.any() else 0.0
    metrics["saturation_fraction"] = float(np.mean(tr.saturated[tracking]))
    metrics["throttle_activity"] = _rms(np.diff(tr.throttle[tracking]))
    metrics["steering_activity"] = _rms(np.diff(tr.steer_rad[tracking]))
    metrics["steering_rms_frequency_hz"] = rms_frequency_hz(tr.steer_rad[tracking], tr.t_s)
    metrics["max_weight_norm"] = float(
        max(np.max(tr.weight_norm_speed), np.max(tr.weight_norm_yaw))
    )
    windows = []
    t_end = float(tr.t_s[-1]) + (tr.t_s[1] - tr.t_s[0] if len(tr.t_s) > 1 else 0.0)
    t0 = 0.0
    while t0 < t_end - 1e-9:
        t1 = min(t0 + window_s, t_end)
        mask = (tr.t_s >= t0) & (tr.t_s < t1) & tracking
        windows.append({"t0_s": t0, "t1_s": t1, **_error_metrics(tr, mask, has_path)})
        t0 = t1
    metrics["windows"] = windows
    return metrics


def recovery_time_s(faulted: Trace, unfaulted: Trace, onset_s: float, channel: str) -> float | None:
    """Seconds after ``onset_s`` from which the faulted error stays near the unfaulted one.

    Both runs are the same scenario, controller and seed, one without its
    faults. Windows ``[t0, t0 + RECOVERY_WINDOW_S)`` for ``t0 = onset_s,
    onset_s + RECOVERY_STEP_S, ...`` (while inside the run); a window passes
    when the faulted run's rms error on ``channel`` ("speed" or "heading")
    is at most ``RECOVERY_FACTOR`` x the unfaulted run's in the same window
    plus the channel's noise floor. The recovery time is ``t0 - onset_s`` of
    the first window from which every later window passes (0: the fault
    never showed); None when the last window fails (not recovered). Only
    ticks where both runs are tracking count (standstill in HOLD does not),
    and only windows with at least half their ticks tracking are judged: a
    run whose error stays high until its path ends has not recovered.
    """
    if len(faulted.t_s) != len(unfaulted.t_s):
        raise ValueError("faulted and unfaulted runs must have the same time grid")
    err_f, err_u = (
        (tr.speed_error_m_s() if channel == "speed" else tr.heading_error_rad())
        for tr in (faulted, unfaulted)
    )
    use = faulted.tracking & unfaulted.tracking
    sq_f = np.concatenate([[0.0], np.cumsum(np.where(use, err_f**2, 0.0))])
    sq_u = np.concatenate([[0.0], np.cumsum(np.where(use, err_u**2, 0.0))])
    count = np.concatenate([[0], np.cumsum(use)])
    dt = float(faulted.t_s[1] - faulted.t_s[0])
    width = round(RECOVERY_WINDOW_S / dt)
    stride = max(1, round(RECOVERY_STEP_S / dt))
    first = math.ceil(onset_s / dt - 1e-9)
    starts = range(first, len(faulted.t_s) - width + 1, stride)
    if not starts:
        return None
    judged: list[tuple[int, bool]] = []
    for k in starts:
        n = count[k + width] - count[k]
        if n < width / 2:
            continue
        rms_f = math.sqrt((sq_f[k + width] - sq_f[k]) / n)
        rms_u = math.sqrt((sq_u[k + width] - sq_u[k]) / n)
        judged.append((k, rms_f <= RECOVERY_FACTOR * rms_u + NOISE_FLOOR[channel]))
    if not judged or not judged[-1][1]:
        return None
    i = len(judged)
    while i > 0 and judged[i - 1][1]:
        i -= 1
    return max(0.0, judged[i][0] * dt - onset_s)


def run_scenario(
    scenario: Scenario,
    kind: ControllerKind = ControllerKind.ADAPTIVE,
    rover: RoverConfig | None = None,
    window_s: float = 100.0,
    controller: Controller | None = None,
    recorder: FlightRecorder | None = None,
) -> RunResult:
    """Run ``scenario`` in lockstep with the controller ``kind`` and measure it.

    An open-loop scenario (``[[manual]]`` or ``manoeuvres``) runs the
    daemon's MANUAL mapping whatever ``kind`` says, and is labelled
    "open-loop". With a ``recorder``, every tick goes to the flight log as
    the daemon's do (mode "SIM", or "HOLD" after a path's end), with the
    exact state the controller saw, for replay.
    """
    cfg = scenario.controller_config(rover)
    failsafe = (rover or RoverConfig()).failsafe
    ctrl = controller or (
        OpenLoop(scenario, cfg) if scenario.open_loop else make_controller(kind, cfg)
    )
    label = "open-loop" if scenario.open_loop and controller is None else str(kind)
    plant = make_plant(scenario.plant, scenario.initial)
    faults = FaultSchedule(scenario.faults)
    sensor = NavSensor(
        SensorParams(**scenario.sensor.model_dump()), np.random.default_rng(scenario.seed)
    )
    follower = scenario_follower(scenario, cfg.reference, rover) if scenario.path else None
    schedule = CommandSchedule(scenario) if scenario.commands else None
    hold = HoldLatch(failsafe.hold_stop_speed_m_s, failsafe.hold_settle_s)
    holding = False
    # the daemon's uncommanded-motion failsafe: in HOLD once stopped, a rover that moves
    # anyway is stopped (ESTOP: neutral, and no throttle pulses: the drives' loss of signal)
    watch = (
        MotionWatch(
            failsafe.uncommanded_speed_m_s,
            failsafe.uncommanded_yaw_rate_rad_s,
            failsafe.uncommanded_time_s,
            failsafe.uncommanded_coast_s,
        )
        if failsafe.uncommanded_motion
        else None
    )
    report = RunReport()
    standing = False  # last tick's outputs said stand still
    neutral = StepResult(NEUTRAL, Diagnostics(controller_active=""))
    yard_speed = SpeedReference(cfg.reference)
    yard_heading = HeadingReference(cfg.reference)
    yard_speed.reset(float(plant.state[2]))
    yard_heading.reset(float(plant.state[3]))

    dt = 1.0 / scenario.rate_hz
    n = round(scenario.duration_s * scenario.rate_hz)
    # one tuple a tick (TRACE_ROW), made into the trace's arrays once at the end: a dozen
    # numpy element writes a tick cost more than the tuple
    rows: list[tuple[Any, ...]] = []
    # the calls of every tick, looked up once (the 200 x real-time bar: 50 us a tick)
    append_row, measure = rows.append, sensor.measure
    plant_values, step_plant = plant.values, plant.step
    advance_speed, advance_heading = yard_speed.advance, yard_heading.advance
    apply_faults = faults.apply if faults.scheduled else None
    lowest_lateral = math.inf  # the lowest lateral acceleration the profile planned for
    wall0 = time.perf_counter()
    for k in range(n):
        t = k * dt
        x = plant_values()
        meas = measure(x)
        was_holding = holding
        cross_track = progress = 0.0
        if (
            watch is not None
            and not report.estop_reason
            and watch.update(standing, meas.speed_m_s, meas.yaw_rate_rad_s, t)
        ):
            report.stopped_by(watch.fault, t, x[0], x[1])
        if report.estop_reason:
            cmd = Command(0.0, meas.heading_rad)
            result = neutral
        elif holding:
            cmd = Command(0.0, hold.heading_rad)
            result = neutral if hold.update(meas.speed_m_s, t) else ctrl.step(meas, cmd, dt)
        else:
            if follower is not None:
                cmd = follower.follow(meas, dt)
                cross_track, progress = follower.cross_track_m, follower.progress_m
                planned = follower.lateral_accel_limit_m_s2
                lowest_lateral = planned if planned < lowest_lateral else lowest_lateral
                if path_complete(follower.finished, meas.speed_m_s):
                    holding = True  # as the daemon: this tick still PATH, HOLD from the next
                    hold.enter(meas.heading_rad)
            elif schedule is not None:
                cmd = schedule.at(t)
            else:
                cmd = Command(0.0, meas.heading_rad)
            result = ctrl.step(meas, cmd, dt)
        outputs = result.outputs.as_tuple()
        d = result.diagnostics
        standing = bool(report.estop_reason) or (holding and hold.stopped)
        report.observe(d.controller_active, d.fallback_reason, t)
        speed_cmd, heading_cmd = cmd.speed_m_s, cmd.heading_rad
        append_row(
            (
                t, x[0], x[1], x[2], x[3], x[4], speed_cmd, heading_cmd, yard_speed.speed_m_s,
                yard_heading.heading_rad, yard_heading.yaw_rate_rad_s,
                outputs[0], outputs[1], outputs[2], outputs[3],
                d.throttle_saturated or d.steer_saturated, d.weight_norm_speed,
                d.weight_norm_yaw, cross_track, progress, was_holding,
            )
        )  # fmt: skip
        if recorder is not None:
            mode = "ESTOP" if report.estop_reason else "HOLD" if was_holding else "SIM"
            record = sim_tick_record(k, t, dt, meas, cmd, result, mode, hold.stopped and holding)
            record["failsafes"] = report.failsafes(d.fallback_reason)
            recorder.log("/tick", round(t * 1e9), record)
        advance_speed(speed_cmd, dt)
        advance_heading(heading_cmd, dt)
        if apply_faults is None:
            step_plant(outputs, dt)
        else:
            signal = NO_THROTTLE_SIGNAL if report.estop_reason else None
            step_plant(apply_faults(t, outputs, plant, signal), dt)
    wall = time.perf_counter() - wall0
    tr = Trace.from_rows(rows, n)
    if follower is not None:
        judge_on_path(tr, follower.path)
    metrics = compute_metrics(tr, follower is not None, window_s)
    if follower is not None:
        metrics.update(path_metrics(tr, follower.path, scenario.guidance_for(rover)))
        metrics["slides"] = follower.slides
        if lowest_lateral < math.inf:  # pure pursuit plans for none
            metrics["lowest_lateral_accel_m_s2"] = lowest_lateral
    metrics.update(report.metrics(tr, n))
    if isinstance(ctrl, AdaptiveController) and ctrl.cfg.adaptation.enabled:
        metrics["steering_delay_s"] = ctrl.steering_delay_s  # the delay its estimate found
        metrics["speed_changes"] = ctrl.speed_changes  # the speed plant's changes it saw
    metrics["realtime_factor"] = scenario.duration_s / wall if wall > 0 else math.inf
    return RunResult(scenario.name, label, tr, metrics)


NO_THROTTLE_SIGNAL = (False, False, True, True)  # the failsafe's pulses: none to the drives


class RunReport:
    """What the daemon reports that a lockstep run also must: failsafes, the controller
    running, its fall-backs (counts, reasons, times) and what the uncommanded-motion
    failsafe did."""

    def __init__(self) -> None:
        self.active_ticks: dict[str, int] = {}
        self.fallbacks: list[tuple[float, str]] = []  # (time, reason) each time one began
        self._reason = ""
        self.estop_reason = ""
        self.estop_t_s: float | None = None
        self.estop_at: tuple[float, float] = (0.0, 0.0)

    def observe(self, active: str, fallback_reason: str, t_s: float) -> None:
        if active:  # "" while the controller is not stepped (HOLD stopped, ESTOP)
            self.active_ticks[active] = self.active_ticks.get(active, 0) + 1
        if fallback_reason != self._reason:
            if fallback_reason:
                self.fallbacks.append((t_s, fallback_reason))
            self._reason = fallback_reason

    def stopped_by(self, reason: str, t_s: float, north_m: float, east_m: float) -> None:
        self.estop_reason, self.estop_t_s, self.estop_at = reason, t_s, (north_m, east_m)

    def failsafes(self, fallback_reason: str) -> list[str]:
        """The tick's failsafe reasons, worded as the daemon's."""
        reasons = [f"adaptation off: {fallback_reason}"] if fallback_reason else []
        if self.estop_reason:
            reasons.append(self.estop_reason)
        return reasons

    def metrics(self, tr: Trace, n: int) -> dict[str, Any]:
        stepped = sum(self.active_ticks.values())
        drift = 0.0
        if self.estop_t_s is not None:
            after = tr.t_s >= self.estop_t_s
            n0, e0 = self.estop_at
            drift = float(np.max(np.hypot(tr.north_m[after] - n0, tr.east_m[after] - e0)))
        return {
            "controller_active": {
                name: round(ticks / stepped, 4) for name, ticks in self.active_ticks.items()
            }
            if stepped
            else {},
            "fallbacks": len(self.fallbacks),
            "fallback_reasons": sorted({reason for _t, reason in self.fallbacks}),
            "first_fallback_s": self.fallbacks[0][0] if self.fallbacks else None,
            "uncommanded_motion_s": self.estop_t_s,
            "uncommanded_motion": self.estop_reason,
            "drift_after_failsafe_m": drift,
        }


def sim_tick_record(
    k: int,
    t: float,
    dt: float,
    meas: VehicleState,
    cmd: Command,
    result: StepResult,
    mode: str = "SIM",
    hold_stopped: bool = False,
) -> dict[str, Any]:
    """A lockstep tick in the daemon's record layout, the exact state included.

    ``mode`` is "SIM" while driving and "HOLD" after a path's end;
    ``hold_stopped`` says the outputs are neutral and the controller idle.
    """
    d = result.diagnostics
    return {
        "t_s": t,
        "tick": k,
        "dt_s": dt,
        "mode": mode,
        "hold_stopped": hold_stopped,
        "failsafes": [],
        "controller_active": d.controller_active,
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
        "by_sample": False,  # lockstep: no arrival starts the tick
        "sample_age_us": 0.0,  # the measurement is the tick's own
        "nav420_raw_b64": "",
    }
