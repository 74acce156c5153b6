"""The grip observer on grip, onsets, speeds, paths and seeds the suite does not hold.

Method: the suite's grip-loss-nonlinear scenario with its fault's grip (``grip_mu``),
onset and seed changed, its straights faster, or a figure-eight in place of its
rounded rectangle; each run with ``[guidance] grip_aware`` on and off. Printed per
controller: the slides seen, the lowest lateral acceleration planned for, and the
heading error and true cross-track from 20 s after the fault to the end (rms / max).

    python -m tools.dev.grip_trial [adaptive|fixed|baseline ...]

``--follow-cost`` prints instead what the observer adds to the guidance's tick: a
line-of-sight follower on a straight 5 km line, 20,000 ``follow()`` calls back to
back with the observer on and off, five rounds; the median of the rounds, per call.
"""

from __future__ import annotations

import copy
import math
import statistics
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from roverd import native
from roverd.control.factory import ControllerKind
from roverd.control.guidance import LineOfSightFollower
from roverd.control.guidance import Path as Line
from roverd.control.params import GuidanceConfig, ReferenceConfig
from roverd.control.types import VehicleState
from roverd.sim.runner import run_scenario
from roverd.sim.scenario import parse_scenario

SCENARIO = Path(__file__).resolve().parents[2] / "config/scenarios/suite/grip-loss-nonlinear.toml"
FIGURE_EIGHT = {
    "kind": "figure-eight",
    "radius_m": 8.0,
    "straight_speed_m_s": 1.2,
    "laps": 3,
    "lookahead_m": 2.0,
}
# (label, seed, grip in g, onset s, path changes: None, a [path] update, or FIGURE_EIGHT)
VARIANTS: tuple[tuple[str, int, float, float, dict[str, Any] | None], ...] = (
    ("rounded rectangle, 0.02 g at 60 s, seed 101", 101, 0.02, 60.0, None),
    ("the same, 0.04 g", 101, 0.04, 60.0, None),
    ("the same, 0.006 g", 101, 0.006, 60.0, None),
    ("0.012 g at 45 s, seed 7", 7, 0.012, 45.0, None),
    ("0.012 g, straights at 2.2 m/s, seed 9", 9, 0.012, 60.0, {"straight_speed_m_s": 2.2}),
    ("figure-eight, 0.012 g at 40 s, seed 5", 5, 0.012, 40.0, FIGURE_EIGHT),
    ("the same, 0.03 g at 40 s, seed 6", 6, 0.03, 40.0, FIGURE_EIGHT),
)


def variant(
    base: dict[str, Any],
    seed: int,
    grip_g: float,
    onset_s: float,
    path: dict[str, Any] | None,
    aware: bool,
) -> dict[str, Any]:
    data = copy.deepcopy(base)
    data.update(seed=seed, name="grip-trial")
    data["faults"][0].update(value=grip_g, at_s=onset_s)
    if path is FIGURE_EIGHT:
        data["path"] = dict(FIGURE_EIGHT)
    elif path:
        data["path"].update(path)
    data["guidance"] = {"grip_aware": aware}
    return data


def measure(data: dict[str, Any], kind: ControllerKind, onset_s: float) -> str:
    run = run_scenario(parse_scenario(data, "grip-trial"), kind)
    tr = run.trace
    late = (tr.t_s >= onset_s + 20.0) & tr.tracking
    heading, cross = tr.heading_error_rad()[late], tr.cross_track_m[late]
    lowest = run.metrics.get("lowest_lateral_accel_m_s2", math.nan)
    return (
        f"slides {run.metrics['slides']}, lowest {lowest:.4f} m/s^2; heading "
        f"{math.sqrt(np.mean(heading**2)):.4f} / {np.abs(heading).max():.3f} rad, "
        f"cross-track {math.sqrt(np.mean(cross**2)):.3f} / {np.abs(cross).max():.2f} m"
    )


def follow_cost() -> None:
    print(f"roverd's controller and simulator modules: {native.mode()}")
    line = Line(np.array([[0.0, 0.0], [5000.0, 0.0]]), np.array([1.5]))
    states = [VehicleState(1.5, 0.001 * (i % 7), 0.0, 0.015 * i, 0.01) for i in range(20000)]
    rounds: dict[bool, list[float]] = {True: [], False: []}
    for _ in range(5):
        for aware in (True, False):
            follower = LineOfSightFollower(
                line, GuidanceConfig(grip_aware=aware), ReferenceConfig()
            )
            start = time.perf_counter_ns()
            for state in states:
                follower.follow(state, 0.01)
            rounds[aware].append((time.perf_counter_ns() - start) / len(states))
    for aware, per_call in rounds.items():
        label = "on " if aware else "off"
        print(f"observer {label}: follow() {statistics.median(per_call):.0f} ns, median of 5")


def main() -> None:
    if "--follow-cost" in sys.argv[1:]:
        follow_cost()
        return
    kinds = [ControllerKind(k) for k in sys.argv[1:]] or [ControllerKind.ADAPTIVE]
    base = tomllib.loads(SCENARIO.read_text())
    for label, seed, grip_g, onset_s, path in VARIANTS:
        for kind in kinds:
            print(f"{label} ({kind})")
            for aware in (True, False):
                data = variant(base, seed, grip_g, onset_s, path, aware)
                print(f"  observer {'on ' if aware else 'off'}: {measure(data, kind, onset_s)}")


if __name__ == "__main__":
    main()
