"""Tune the baseline (ArduPilot-style) controller on the nominal scenario.

Method: a grid search, channel by channel (speed gains first with the default
steering gains, then steering gains with the chosen speed gains), on
``config/scenarios/nominal.toml``. Objective: the channel's rms tracking
error against the common yardstick. Constraint: the baseline's actuator
activity (RMS per-step change of the command) at most ``--activity-ratio``
(default 1.5) x the adaptive controller's on the same scenario, so that a
high-gain loop that chatters does not win. Prints the best gains as the TOML
``[controller.baseline]`` table.

    python -m roverd.tools.tune_baseline [--scenario PATH]
"""

from __future__ import annotations

import argparse
import itertools
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from roverd.config import ControllerConfig
from roverd.sim.runner import ControllerKind, run_scenario
from roverd.sim.scenario import Scenario, load_scenario

DEFAULT_SCENARIO = Path(__file__).resolve().parent.parent / "config/scenarios/nominal.toml"

SPEED_GRID = {
    "speed_p": [0.1, 0.2, 0.3, 0.4, 0.6],
    "speed_i": [0.2, 0.4, 0.7, 1.0],
    "speed_d": [0.0, 0.02],
}
STEER_GRID = {
    "heading_p": [2.0, 3.0, 4.5, 6.0, 8.0],
    "turn_rate_p": [0.3, 0.6, 1.0, 1.6, 2.5],
    "turn_rate_i": [0.0, 0.1, 0.3],
    "turn_rate_d": [0.0, 0.05],
}


def _with_baseline(scenario: Scenario, gains: dict[str, float]) -> Scenario:
    controller = dict(scenario.controller)
    controller["baseline"] = {**controller.get("baseline", {}), **gains}
    return scenario.model_copy(update={"controller": controller})


def _evaluate(args: tuple[Scenario, dict[str, float]]) -> tuple[dict[str, float], dict[str, Any]]:
    scenario, gains = args
    return gains, run_scenario(_with_baseline(scenario, gains), ControllerKind.BASELINE).metrics


def _grid(grid: dict[str, list[float]]) -> list[dict[str, float]]:
    return [dict(zip(grid, values, strict=True)) for values in itertools.product(*grid.values())]


def _best(
    scenario: Scenario,
    candidates: list[dict[str, float]],
    error_key: str,
    activity_key: str,
    activity_cap: float,
    pool: ProcessPoolExecutor,
) -> tuple[dict[str, float], dict[str, Any]]:
    best: tuple[dict[str, float], dict[str, Any]] | None = None
    for gains, metrics in pool.map(_evaluate, [(scenario, g) for g in candidates]):
        if metrics[activity_key] > activity_cap:
            continue
        if best is None or metrics[error_key] < best[1][error_key]:
            best = (gains, metrics)
    if best is None:
        raise SystemExit(f"no candidate met the {activity_key} cap of {activity_cap:.4g}")
    return best


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO)
    parser.add_argument("--activity-ratio", type=float, default=1.5)
    args = parser.parse_args()
    scenario = load_scenario(args.scenario)
    adaptive = run_scenario(scenario, ControllerKind.ADAPTIVE).metrics
    throttle_cap = args.activity_ratio * adaptive["throttle_activity"]
    steer_cap = args.activity_ratio * adaptive["steering_activity"]
    print(
        f"adaptive on {scenario.name}: speed err {adaptive['rms_speed_error_m_s']:.4f} m/s, "
        f"heading err {adaptive['rms_heading_error_rad']:.4f} rad; activity caps "
        f"throttle {throttle_cap:.4g}, steering {steer_cap:.4g}"
    )
    defaults = ControllerConfig().baseline.model_dump()
    with ProcessPoolExecutor(max_workers=2) as pool:
        speed_gains, speed_m = _best(
            scenario,
            _grid(SPEED_GRID),
            "rms_speed_error_m_s",
            "throttle_activity",
            throttle_cap,
            pool,
        )
        scenario = _with_baseline(scenario, speed_gains)
        steer_gains, steer_m = _best(
            scenario,
            _grid(STEER_GRID),
            "rms_heading_error_rad",
            "steering_activity",
            steer_cap,
            pool,
        )
    print(
        f"best: speed err {speed_m['rms_speed_error_m_s']:.4f} m/s at throttle activity "
        f"{speed_m['throttle_activity']:.4g}; heading err {steer_m['rms_heading_error_rad']:.4f} "
        f"rad at steering activity {steer_m['steering_activity']:.4g}"
    )
    print("[controller.baseline]")
    for key, value in {**defaults, **speed_gains, **steer_gains}.items():
        print(f"{key} = {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
