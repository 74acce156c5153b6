"""How fast the lockstep simulator runs: x real time, with and without a controller.

    python -m tools.dev.bench_sim [SCENARIO] [--repeats 5]

Method: the scenario (default config/scenarios/nominal.toml, the nonlinear
plant on the paper's path) runs ``--repeats`` times with each controller and
once more per repeat with a *null* controller (constant outputs: the plant,
sensor model, guidance, yardstick and metrics alone, which is what the
simulator itself costs). Each figure is simulated seconds over the process's
CPU seconds (``time.process_time``: on a shared, loaded machine wall time
also counts other processes' turns), median over the repeats; the wall-clock
figure is printed beside it. ``--parts`` also times the simulator's pieces
alone (plant step, sensor model, path follower), each over 5,000 calls, best
of 5, by CPU time, on the scenario's plant after 3 s of driving.

``--loop`` times the pieces where the run has them, in the loop itself: a copy of
``run_scenario``'s loop (path scenarios, no recorder) with ``time.perf_counter_ns``
around each piece, median over ``--repeats`` runs, us a tick (the timer's own cost,
some 0.1 us a reading, is in the figures; the copy's trace is the runner's, tested);
and the adaptive controller alone, stepped back to back on the states, commands and
``dt`` the run gave it (CPU time, median of 5), which is what ``bench_controller``
measures but on the simulator's inputs instead of the plant's true states.
"""

from __future__ import annotations

import argparse
import statistics
import time
import timeit
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from roverd import native
from roverd.config import RoverConfig
from roverd.control.reference import HeadingReference, SpeedReference
from roverd.control.types import (
    NEUTRAL,
    ActuatorOutputs,
    Command,
    Diagnostics,
    StepResult,
    VehicleState,
)
from roverd.loop.hold import HoldLatch, path_complete
from roverd.sim.runner import (
    Controller,
    ControllerKind,
    Trace,
    judge_on_path,
    make_controller,
    run_scenario,
    scenario_follower,
)
from roverd.sim.scenario import Scenario, load_scenario
from roverd.sim.sensors import NavSensor, SensorParams
from roverd.sim.simplant import FaultSchedule, make_plant

LOOP_PIECES = ("plant state and sensor", "path follower and HOLD", "controller step",
               "trace row", "yardstick", "faults and plant step")  # fmt: skip

DEFAULT = Path(__file__).resolve().parents[2] / "config/scenarios/nominal.toml"


class NullController:
    """Constant outputs, no work: the simulator's own cost."""

    def __init__(self) -> None:
        self._result = StepResult(ActuatorOutputs(0.3, 0.3, 0.02, 0.02), Diagnostics())

    def step(self, state: VehicleState, command: Command, dt_s: float) -> StepResult:
        return self._result


def _measure(
    scenario: Scenario, kind: ControllerKind, controller: Controller | None
) -> tuple[float, float]:
    cpu0, wall0 = time.process_time(), time.perf_counter()
    run_scenario(scenario, kind, controller=controller)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    return scenario.duration_s / cpu, scenario.duration_s / wall


def _per_call_us(fn: Callable[[], object], calls: int = 5000) -> float:
    timer = timeit.Timer(fn, timer=time.process_time)
    return min(timer.repeat(number=calls, repeat=5)) / calls * 1e6


def time_parts(scenario: Scenario) -> dict[str, float]:
    """CPU microseconds per call of the plant step, the sensor model and the follower."""
    plant = make_plant(scenario.plant, scenario.initial)
    u = np.array([0.3, 0.3, 0.05, 0.05])
    for _ in range(300):
        plant.step(u, 0.01)
    sensor = NavSensor(SensorParams(**scenario.sensor.model_dump()), np.random.default_rng(0))
    meas = sensor.measure(plant.state)
    out = {
        "plant step": _per_call_us(lambda: plant.step(u, 0.01)),
        "sensor model": _per_call_us(lambda: sensor.measure(plant.state)),
    }
    if scenario.path is not None:
        follower = scenario_follower(scenario, scenario.controller_config(None).reference)
        out["path follower"] = _per_call_us(lambda: follower.follow(meas, 0.01))
    return out


def timed_loop(scenario: Scenario, controller: Controller) -> tuple[dict[str, float], Trace]:
    """``run_scenario``'s loop (a path, no recorder) with each piece timed: us a tick, the trace.

    A copy of the runner's loop, the pieces in its order; the trace must be the
    runner's (tests/test_sim_runner.py), so the copy cannot drift from what it times.
    """
    if scenario.path is None or scenario.open_loop:
        raise ValueError("--loop times path scenarios with a controller")
    failsafe = RoverConfig().failsafe
    cfg = scenario.controller_config(None)
    plant = make_plant(scenario.plant, scenario.initial)
    faults = FaultSchedule(scenario.faults)
    params = SensorParams(**scenario.sensor.model_dump())
    sensor = NavSensor(params, np.random.default_rng(scenario.seed))
    follower = scenario_follower(scenario, cfg.reference)
    hold = HoldLatch(failsafe.hold_stop_speed_m_s, failsafe.hold_settle_s)
    neutral = StepResult(NEUTRAL, Diagnostics())
    yard_speed, yard_heading = SpeedReference(cfg.reference), HeadingReference(cfg.reference)
    yard_speed.reset(float(plant.state[2]))
    yard_heading.reset(float(plant.state[3]))
    dt = 1.0 / scenario.rate_hz
    n = round(scenario.duration_s * scenario.rate_hz)
    clock = time.perf_counter_ns
    spent = [0] * len(LOOP_PIECES)
    rows: list[tuple[Any, ...]] = []
    holding = False
    for k in range(n):
        t0 = clock()
        t = k * dt
        x = plant.values()
        meas = sensor.measure(x)
        t1 = clock()
        was_holding, cross_track, progress, stepping = holding, 0.0, 0.0, True
        if holding:
            cmd = Command(0.0, hold.heading_rad)
            stepping = not hold.update(meas.speed_m_s, t)
        else:
            cmd = follower.follow(meas, dt)
            cross_track, progress = follower.cross_track_m, follower.progress_m
            if path_complete(follower.finished, meas.speed_m_s):
                holding = True
                hold.enter(meas.heading_rad)
        t2 = clock()
        result = controller.step(meas, cmd, dt) if stepping else neutral
        t3 = clock()
        out = result.outputs.as_tuple()
        d = result.diagnostics
        rows.append(
            (
                t, x[0], x[1], x[2], x[3], x[4], cmd.speed_m_s, cmd.heading_rad,
                yard_speed.speed_m_s, yard_heading.heading_rad, yard_heading.yaw_rate_rad_s,
                out[0], out[1], out[2], out[3], d.throttle_saturated or d.steer_saturated,
                d.weight_norm_speed, d.weight_norm_yaw, cross_track, progress, was_holding,
            )
        )  # fmt: skip
        t4 = clock()
        yard_speed.advance(cmd.speed_m_s, dt)
        yard_heading.advance(cmd.heading_rad, dt)
        t5 = clock()
        plant.step(faults.apply(t, out, plant), dt)
        t6 = clock()
        for i, (a, b) in enumerate(((t0, t1), (t1, t2), (t2, t3), (t3, t4), (t4, t5), (t5, t6))):
            spent[i] += b - a
    pieces = {name: ns / n / 1000.0 for name, ns in zip(LOOP_PIECES, spent, strict=True)}
    trace = Trace.from_rows(rows, n)
    judge_on_path(trace, follower.path)
    return pieces, trace


class _Recording:
    """A controller that keeps what it was given (to step another on it later)."""

    def __init__(self, inner: Controller) -> None:
        self.inner = inner
        self.inputs: list[tuple[VehicleState, Command, float]] = []

    def step(self, state: VehicleState, command: Command, dt_s: float) -> StepResult:
        self.inputs.append((state, command, dt_s))
        return self.inner.step(state, command, dt_s)


def controller_alone_us(scenario: Scenario, kind: ControllerKind) -> float:
    """CPU us a step of a fresh controller stepped back to back on a run's own inputs."""
    cfg = scenario.controller_config(None)
    recording = _Recording(make_controller(kind, cfg))
    run_scenario(scenario, kind, controller=recording)
    costs = []
    for _ in range(5):
        ctrl = make_controller(kind, cfg)
        cpu0 = time.process_time()
        for state, command, dt_s in recording.inputs:
            ctrl.step(state, command, dt_s)
        costs.append((time.process_time() - cpu0) / len(recording.inputs) * 1e6)
    return statistics.median(costs)


def print_loop(scenario: Scenario, repeats: int) -> None:
    runs = [
        timed_loop(
            scenario, make_controller(ControllerKind.ADAPTIVE, scenario.controller_config())
        )[0]
        for _ in range(max(1, repeats))
    ]
    print(f"the runner's loop, adaptive controller, us a tick, median of {len(runs)}")
    for name in LOOP_PIECES:
        print(f"  {name:36} {statistics.median(r[name] for r in runs):7.2f}")
    print(f"  {'all of them':36} {statistics.median(sum(r.values()) for r in runs):7.2f}")
    alone = controller_alone_us(scenario, ControllerKind.ADAPTIVE)
    print(f"  adaptive step alone, on the run's inputs {alone:7.2f} us (CPU, median of 5)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("scenario", type=Path, nargs="?", default=DEFAULT)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--parts", action="store_true", help="time the pieces alone too")
    parser.add_argument("--loop", action="store_true", help="time the pieces in the loop too")
    args = parser.parse_args(argv)
    print(f"roverd's controller and simulator modules: {native.mode()}")
    scenario = load_scenario(args.scenario)
    if args.loop:
        print_loop(scenario, args.repeats)
    if args.parts:
        for name, us in time_parts(scenario).items():
            print(f"  {name:36} {us:7.1f} us a call (CPU)")
    rows: dict[str, list[tuple[float, float]]] = {}
    for _ in range(args.repeats):
        rows.setdefault("simulator alone (null controller)", []).append(
            _measure(scenario, ControllerKind.FIXED, NullController())
        )
        for kind in ControllerKind:
            rows.setdefault(kind.value, []).append(_measure(scenario, kind, None))
    print(f"{scenario.name}: {scenario.duration_s:.0f} s simulated, median of {args.repeats}")
    for name, values in rows.items():
        cpu = statistics.median(v[0] for v in values)
        wall = statistics.median(v[1] for v in values)
        print(f"  {name:36} {cpu:7.0f} x real time (CPU)  {wall:7.0f} x (wall)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
