"""How fast the lockstep simulator runs: x real time, with and without a controller.

    python -m roverd.tools.bench_sim [SCENARIO] [--repeats 5]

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
"""

from __future__ import annotations

import argparse
import statistics
import time
import timeit
from collections.abc import Callable
from pathlib import Path

import numpy as np

from roverd.control.types import ActuatorOutputs, Command, Diagnostics, StepResult, VehicleState
from roverd.guidance import PathFollower
from roverd.sim.runner import Controller, ControllerKind, build_path, run_scenario
from roverd.sim.scenario import Scenario, load_scenario
from roverd.sim.sensors import NavSensor, SensorParams
from roverd.sim.simplant import make_plant

DEFAULT = Path(__file__).resolve().parent.parent / "config/scenarios/nominal.toml"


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
        follower = PathFollower(build_path(scenario.path), scenario.path.lookahead_m)
        out["path follower"] = _per_call_us(lambda: follower.update(meas.north_m, meas.east_m))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("scenario", type=Path, nargs="?", default=DEFAULT)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--parts", action="store_true", help="time the pieces alone too")
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario)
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
