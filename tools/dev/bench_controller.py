"""Benchmark: controller step cost and lockstep scenario speed.

Method:
- step cost: each controller is fed a recorded closed-loop trajectory (states
  and commands from a run of ``rear-steer-stuck`` on the nonlinear plant, so
  the network sees realistic inputs and adapts), after 2,000 warm-up steps;
  every step is timed alone with ``time.perf_counter_ns``; the median, p90 and
  p99 over ``--steps`` steps are printed. Garbage collection is left on, as
  in the daemon. The adaptive controller adapts on both channels during the
  timed steps (the trajectory keeps it above the yaw adaptation's minimum
  speed); ``adapting`` is the fraction of timed steps in which a weight moved.
- ``--dt-jitter-us S``: each step's ``dt`` is 10 ms plus a normal draw of
  standard deviation S us (seeded), as the daemon's measured ``dt`` is: every
  step then has a ``dt`` it has not seen (what is worked out once per ``dt``
  is worked out every step). 0, the default: 10 ms exactly.
- scenario speed: each 300 s+ scenario is run ``--repeats`` times with the
  adaptive controller; the realtime factor (simulated seconds per wall
  second, whole run including plant, sensor and guidance) is the median.
Figures vary on these shared machines: compare medians and ratios.

    python -m tools.dev.bench_controller [--steps 20000] [--repeats 3] [--dt-jitter-us 50]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from roverd import native
from roverd.control.types import Command, VehicleState
from roverd.sim.runner import Controller, ControllerKind, make_controller, run_scenario
from roverd.sim.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "config/scenarios"


def _trajectory(n: int) -> list[tuple[VehicleState, Command]]:
    scenario = load_scenario(SCENARIOS / "rear-steer-stuck.toml")
    scenario = scenario.model_copy(update={"duration_s": n / scenario.rate_hz})
    tr = run_scenario(scenario, ControllerKind.ADAPTIVE).trace
    return [
        (
            VehicleState(
                float(tr.speed_m_s[k]), float(tr.heading_rad[k]), float(tr.yaw_rate_rad_s[k])
            ),
            Command(float(tr.speed_cmd_m_s[k]), float(tr.heading_cmd_rad[k])),
        )
        for k in range(n)
    ]


def time_steps(
    ctrl: Controller,
    samples: list[tuple[VehicleState, Command]],
    warmup: int,
    dt_jitter_s: float = 0.0,
) -> tuple[list[int], float]:
    """Per-step cost [ns] of the timed steps, and the fraction in which a weight moved."""
    rng = np.random.default_rng(0)
    dts = (0.01 + dt_jitter_s * rng.standard_normal(len(samples))).tolist()
    for (state, cmd), dt in zip(samples[:warmup], dts, strict=False):
        ctrl.step(state, cmd, dt)
    clock = time.perf_counter_ns
    costs = []
    adapting = 0
    for (state, cmd), dt in zip(samples[warmup:], dts[warmup:], strict=True):
        t0 = clock()
        d = ctrl.step(state, cmd, dt).diagnostics
        costs.append(clock() - t0)
        adapting += d.adapting_speed or d.adapting_yaw
    return costs, adapting / max(1, len(costs))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=3, help="0: skip the scenario speeds")
    parser.add_argument(
        "--dt-jitter-us", type=float, default=0.0, help="dt's standard deviation (daemon-like)"
    )
    args = parser.parse_args()
    print(f"roverd's controller and simulator modules: {native.mode()}")
    print(f"python {platform.python_version()} on {platform.machine()}, numpy {np.__version__}")
    warmup = 2000
    samples = _trajectory(args.steps + warmup)
    cfg = load_scenario(SCENARIOS / "rear-steer-stuck.toml").controller_config()
    print("controller step cost [us]      median      p90      p99   adapting")
    for kind in ControllerKind:
        ctrl = make_controller(kind, cfg)
        raw, adapting = time_steps(ctrl, samples, warmup, args.dt_jitter_us * 1e-6)
        costs = np.array(raw) / 1000.0
        p50, p90, p99 = np.percentile(costs, [50, 90, 99])
        print(f"  {kind.value:28} {p50:8.1f} {p90:8.1f} {p99:8.1f}   {adapting:8.2f}")
    if args.repeats < 1:
        return 0
    print("scenario realtime factor (adaptive, median of repeats)")
    for name in ("friction-mismatch", "rear-steer-stuck"):
        scenario = load_scenario(SCENARIOS / f"{name}.toml")
        factors = [
            run_scenario(scenario, ControllerKind.ADAPTIVE).metrics["realtime_factor"]
            for _ in range(args.repeats)
        ]
        factor = statistics.median(factors)
        print(f"  {name:24} {scenario.duration_s:5.0f} s  {factor:6.1f} x real time")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
