"""Benchmark: the MuJoCo 5-body plant's speed against real time, alone and in closed loop.

Method: the default plant (2 ms physics step, the Python actuator models
around it) driven with a constant throttle and a slow steering sine for 60
simulated seconds, ``step(u, 0.01)`` as the runners call it; the realtime
factor is simulated seconds over wall seconds, median of ``--repeats``
runs. Then one whole lockstep scenario on it (controller, sensor and
metrics included).

    python -m tools.dev.bench_mujoco [--repeats 3]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path

import numpy as np

from roverd.sim.mujoco_plant import MujocoParams, MujocoPlant
from roverd.sim.runner import ControllerKind, run_scenario
from roverd.sim.scenario import InitialState, load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "config/scenarios"


def plant_factor(seconds: float = 60.0) -> float:
    plant = MujocoPlant(MujocoParams(), InitialState())
    t0 = time.perf_counter()
    for k in range(round(seconds / 0.01)):
        steer = 0.15 * math.sin(0.5 * k * 0.01)
        plant.step(np.array([0.4, 0.4, steer, steer]), 0.01)
    return seconds / (time.perf_counter() - t0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    factors = [plant_factor() for _ in range(args.repeats)]
    print(
        f"MuJoCo plant alone, 2 ms physics step: {statistics.median(factors):.1f} x real time "
        f"(median of {args.repeats}; runs {', '.join(f'{f:.1f}' for f in factors)})"
    )
    scenario = load_scenario(SCENARIOS / "rear-steer-stuck-mujoco.toml")
    metrics = run_scenario(scenario, ControllerKind.ADAPTIVE).metrics
    print(
        f"rear-steer-stuck-mujoco, {scenario.duration_s:.0f} s closed loop: "
        f"{metrics['realtime_factor']:.1f} x real time"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
