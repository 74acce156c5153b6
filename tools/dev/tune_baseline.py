"""Tune the baseline (ArduPilot-style) controller on a scenario, with no grid edge binding.

Method: a grid search, channel by channel (speed gains first with the
designed steering gains, then steering gains with the chosen speed gains), on
``config/scenarios/nominal.toml`` by default. The grids start around the gains
:func:`roverd.control.tuning.design_controller` derives for the paper rover.
Objective: the channel's rms tracking error against the common yardstick.
Constraint: the baseline's actuator activity (RMS per-step change of the
command) at most ``--activity-ratio`` (default 1.5) x the adaptive
controller's on the same scenario, so that a loop that chatters does not win.

After each pass, any gain whose best value lies on the edge of its grid has
the grid extended past that edge (x1.6 above the largest, /1.6 below the
smallest; a zero lower edge is the gain's own bound and stays) and the search
runs again, until the optimum is interior in every gain or ``--passes`` runs
out. Each result is cached, so a pass only runs the new points. Prints, per
gain, the grid and where the optimum lies, then the ``[controller.baseline]``
table.

    python -m tools.dev.tune_baseline [--scenario PATH] [--passes 4]
"""

from __future__ import annotations

import argparse
import itertools
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from roverd.control.factory import ControllerKind
from roverd.control.params import ControllerConfig
from roverd.sim.runner import run_scenario
from roverd.sim.scenario import Scenario, load_scenario

DEFAULT_SCENARIO = Path(__file__).resolve().parents[2] / "config/scenarios/nominal.toml"
EXTEND = 1.6

Grid = dict[str, list[float]]
Gains = dict[str, float]

# D terms stay 0 (ArduPilot Rover's defaults; a derivative of a noisy INS speed is noise)
# the grids a full search ends on (docs/tuning.md, "Baseline tuning"), so that a rerun starts
# where every optimum is interior
SPEED_GRID: Grid = {
    "speed_p": [0.3, 0.6, 1.2, 2.0],
    "speed_i": [0.8, 1.6, 3.0, 4.8, 7.68, 12.288],
}
STEER_GRID: Grid = {
    "heading_p": [1.5, 2.0, 3.0, 4.5, 6.0],
    "turn_rate_p": [0.8, 1.6, 2.56, 4.1],
    "turn_rate_i": [0.4, 1.64, 4.16, 6.656, 10.65],
}


def _with_baseline(scenario: Scenario, gains: Gains) -> Scenario:
    controller = dict(scenario.controller)
    controller["baseline"] = {**controller.get("baseline", {}), **gains}
    return scenario.model_copy(update={"controller": controller})


def _evaluate(args: tuple[Scenario, Gains]) -> tuple[Gains, dict[str, Any]]:
    scenario, gains = args
    return gains, run_scenario(_with_baseline(scenario, gains), ControllerKind.BASELINE).metrics


def _points(grid: Grid) -> list[Gains]:
    return [dict(zip(grid, values, strict=True)) for values in itertools.product(*grid.values())]


def _edges(grid: Grid, best: Gains) -> list[tuple[str, str]]:
    """(gain, "low" | "high") for every gain whose optimum is on an extendable edge."""
    out = []
    for name, values in grid.items():
        if best[name] == max(values):
            out.append((name, "high"))
        elif best[name] == min(values) and min(values) > 0.0:
            out.append((name, "low"))
    return out


def _extend(grid: Grid, edges: list[tuple[str, str]]) -> Grid:
    new = {k: list(v) for k, v in grid.items()}
    for name, side in edges:
        values = new[name]
        values.append(
            round(max(values) * EXTEND, 4) if side == "high" else round(min(values) / EXTEND, 4)
        )
        values.sort()
    return new


def _where(values: list[float], best: float) -> str:
    if best == max(values):
        return "upper edge"
    if best == min(values):
        return "lower edge (the gain's own bound)" if best == 0.0 else "lower edge"
    return "interior"


class Search:
    def __init__(self, scenario: Scenario, pool: ProcessPoolExecutor) -> None:
        self.scenario = scenario
        self.pool = pool
        self.cache: dict[tuple[tuple[str, float], ...], dict[str, Any]] = {}

    def best(
        self, grid: Grid, error_key: str, activity_key: str, cap: float
    ) -> tuple[Gains, dict[str, Any]]:
        todo = [g for g in _points(grid) if tuple(sorted(g.items())) not in self.cache]
        for gains, metrics in self.pool.map(_evaluate, [(self.scenario, g) for g in todo]):
            self.cache[tuple(sorted(gains.items()))] = metrics
        feasible = [
            (g, self.cache[tuple(sorted(g.items()))])
            for g in _points(grid)
            if self.cache[tuple(sorted(g.items()))][activity_key] <= cap
        ]
        if not feasible:
            raise SystemExit(f"no candidate met the {activity_key} cap of {cap:.4g}")
        return min(feasible, key=lambda gm: float(gm[1][error_key]))


def _tune_channel(
    search: Search, grid: Grid, error_key: str, activity_key: str, cap: float, passes: int
) -> tuple[Gains, dict[str, Any], Grid]:
    for _ in range(passes):
        gains, metrics = search.best(grid, error_key, activity_key, cap)
        edges = _edges(grid, gains)
        if not edges:
            break
        grid = _extend(grid, edges)
    gains, metrics = search.best(grid, error_key, activity_key, cap)
    return gains, metrics, grid


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO)
    parser.add_argument("--activity-ratio", type=float, default=1.5)
    parser.add_argument("--passes", type=int, default=4)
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
        search = Search(scenario, pool)
        speed_gains, speed_m, speed_grid = _tune_channel(
            search,
            SPEED_GRID,
            "rms_speed_error_m_s",
            "throttle_activity",
            throttle_cap,
            args.passes,
        )
        search = Search(_with_baseline(scenario, speed_gains), pool)
        steer_gains, steer_m, steer_grid = _tune_channel(
            search, STEER_GRID, "rms_heading_error_rad", "steering_activity", steer_cap, args.passes
        )
    print("grid and where the optimum lies:")
    for grid, gains in ((speed_grid, speed_gains), (steer_grid, steer_gains)):
        for name, values in grid.items():
            print(f"  {name:14} {values}  best {gains[name]} ({_where(values, gains[name])})")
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
