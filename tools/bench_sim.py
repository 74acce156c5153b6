"""How fast the lockstep simulator runs: x real time, with and without a controller.

    python -m roverd.tools.bench_sim [SCENARIO] [--repeats 5]

Method: the scenario (default config/scenarios/nominal.toml, the nonlinear
plant on the paper's path) runs ``--repeats`` times with each controller and
once more per repeat with a *null* controller (constant outputs: the plant,
sensor model, guidance, yardstick and metrics alone, which is what the
simulator itself costs). Each figure is simulated seconds over the process's
CPU seconds (``time.process_time``: on a shared, loaded machine wall time
also counts other processes' turns), median over the repeats; the wall-clock
figure is printed beside it.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from roverd.control.types import ActuatorOutputs, Command, Diagnostics, StepResult, VehicleState
from roverd.sim.runner import Controller, ControllerKind, run_scenario
from roverd.sim.scenario import Scenario, load_scenario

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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("scenario", type=Path, nargs="?", default=DEFAULT)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario)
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
