"""roverd-sim: run a scenario in lockstep and say how each controller did.

roverd-sim run config/scenarios/friction-mismatch.toml
roverd-sim run SCENARIO --controller adaptive --json
roverd-sim run SCENARIO --controller all --plot out/
roverd-sim suite config/scenarios/suite/ [--seeds 5] [--jobs N] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from roverd.config import RoverConfig, load_rover_config
from roverd.control.params import GuidanceLaw
from roverd.errors import ConfigError
from roverd.log.flightlog import FlightRecorder
from roverd.sim.runner import ControllerKind, RunResult, run_scenario
from roverd.sim.scenario import Scenario, load_scenario
from roverd.sim.suite import with_guidance_law
from roverd.tools.flightlog_fixtures import sim_recorder

SUMMARY_KEYS = (
    ("rms_speed_error_m_s", "speed err m/s"),
    ("rms_heading_error_rad", "heading err rad"),
    ("rms_yaw_rate_error_rad_s", "yaw-rate err rad/s"),
    ("rms_cross_track_m", "cross-track m"),
    ("max_cross_track_m", "max cross-track m"),
    ("converge_s", "onto the line s"),
    ("start_overshoot_m", "start overshoot m"),
    ("corner_overshoot_m", "corner overshoot m"),
    ("speed_sign_reversals", "reversals"),
    ("slides", "slides"),
    ("lowest_lateral_accel_m_s2", "lowest lateral m/s2"),
    ("steering_delay_s", "steering delay found s"),
    ("speed_changes", "speed plant changes seen"),
    ("standstill_drift_m", "standstill drift m"),
    ("standstill_heading_change_rad", "standstill turn rad"),
    ("saturation_fraction", "saturated"),
    ("throttle_activity", "thr activity"),
    ("steering_activity", "steer activity"),
    ("max_weight_norm", "max |W|"),
    ("realtime_factor", "x real time"),
)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="roverd-sim", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a scenario file in lockstep (not on the wall clock)")
    run.add_argument("scenario", type=Path, help="scenario TOML (see config/scenarios/)")
    run.add_argument(
        "--controller",
        choices=[k.value for k in ControllerKind] + ["all"],
        default="all",
        help="which controller to run (default: all three, side by side)",
    )
    run.add_argument(
        "--config", type=Path, help="rover config whose controller table to start from"
    )
    run.add_argument(
        "--json", action="store_true", help="print metrics as JSON (one object per controller)"
    )
    run.add_argument(
        "--guidance",
        choices=[law.value for law in GuidanceLaw],
        help="guidance law for the path (default: the scenario's [guidance], line-of-sight)",
    )
    run.add_argument(
        "--window", type=float, default=100.0, help="window length for per-window errors [s]"
    )
    run.add_argument("--plot", type=Path, metavar="DIR", help="write PNG figures into DIR")
    run.add_argument(
        "--log",
        type=Path,
        metavar="FILE.mcap",
        help="flight log: exactly this file when one run is made; with several "
        "controllers one file each, FILE-<controller>.mcap",
    )
    suite = sub.add_parser(
        "suite",
        help="every scenario of a folder with every controller over several seeds: "
        "one table of ratios with their spread",
    )
    suite.add_argument("folder", type=Path, help="folder of scenario TOMLs")
    suite.add_argument("--seeds", type=int, default=5, help="seeds per scenario (default 5)")
    suite.add_argument(
        "--jobs", type=int, default=None, help="parallel processes (default: os.cpu_count())"
    )
    suite.add_argument(
        "--duration", type=float, default=None, help="cut every scenario to this many seconds"
    )
    suite.add_argument(
        "--config", type=Path, help="rover config whose controller table to start from"
    )
    suite.add_argument(
        "--json", action="store_true", help="print the summary and every run as one JSON object"
    )
    suite.add_argument(
        "--guidance",
        choices=[law.value for law in GuidanceLaw],
        help="guidance law for the path (default: the scenario's [guidance], line-of-sight)",
    )
    return parser


def _suite(args: argparse.Namespace) -> int:
    from roverd.sim import suite  # noqa: PLC0415

    if args.seeds < 1:
        print("roverd-sim: --seeds must be at least 1", file=sys.stderr)
        return 2
    paths = suite.discover(args.folder)
    if not paths:
        print(f"roverd-sim: no closed-loop scenarios in {args.folder}", file=sys.stderr)
        return 2
    all_cases = suite.cases(paths, args.seeds, args.duration, args.config, args.guidance)
    wall0 = time.perf_counter()
    done = [0]

    def progress(result: dict[str, Any]) -> None:
        done[0] += 1
        print(
            f"[{done[0]}/{len(all_cases)}] {result['scenario']} {result['controller']} "
            f"seed {result['seed']}",
            file=sys.stderr,
        )

    results = suite.run_suite(all_cases, args.jobs, progress)
    summary = suite.summarise(results)
    wall = time.perf_counter() - wall0
    if args.json:
        print(json.dumps({"summary": summary, "runs": results, "wall_s": wall}, default=str))
    else:
        print(suite.table(summary))
        print(f"{len(all_cases)} runs in {wall:.0f} s", file=sys.stderr)
    return 0


def _format_value(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def summary_table(results: Sequence[RunResult]) -> str:
    """A table a person reads: one column per controller, then windows."""
    names = [r.controller for r in results]
    width = max(20, *(len(n) + 2 for n in names))
    lines = [
        f"scenario {results[0].scenario}",
        f"{'':22}" + "".join(f"{n:>{width}}" for n in names),
    ]
    for key, label in SUMMARY_KEYS:
        if key not in results[0].metrics:
            continue
        # "-": a controller without the figure (the baseline has no delay search)
        row = "".join(f"{_format_value(r.metrics.get(key, '-')):>{width}}" for r in results)
        lines.append(f"{label:22}{row}")
    lines.append("per window (speed err m/s | heading err rad):")
    for i, window in enumerate(results[0].metrics["windows"]):
        cells = []
        for r in results:
            w = r.metrics["windows"][i]
            cells.append(f"{w['rms_speed_error_m_s']:.3f} | {w['rms_heading_error_rad']:.4f}")
        span = f"  {window['t0_s']:.0f}-{window['t1_s']:.0f} s"
        lines.append(f"{span:22}" + "".join(f"{c:>{width}}" for c in cells))
    return "\n".join(lines)


def _recorder(
    path: Path | None,
    kind: ControllerKind,
    several: bool,
    scenario: Scenario,
    rover: RoverConfig | None,
) -> FlightRecorder | None:
    if path is None:
        return None
    if several:
        path = path.with_name(f"{path.stem}-{kind.value}{path.suffix}")
    return sim_recorder(path, scenario, kind.value, rover)


def controllers_to_run(choice: str, scenario: Scenario) -> list[ControllerKind]:
    """Every controller for "all", but an open-loop scenario once: no controller runs in it."""
    if choice != "all":
        return [ControllerKind(choice)]
    return [ControllerKind.ADAPTIVE] if scenario.open_loop else list(ControllerKind)


def _run(args: argparse.Namespace) -> int:
    rover: RoverConfig | None = load_rover_config(args.config) if args.config else None
    scenario = load_scenario(args.scenario)
    if args.guidance:
        scenario = with_guidance_law(scenario, args.guidance)
    kinds = controllers_to_run(args.controller, scenario)
    results = []
    for kind in kinds:
        recorder = _recorder(args.log, kind, len(kinds) > 1, scenario, rover)
        try:
            results.append(run_scenario(scenario, kind, rover, args.window, recorder=recorder))
        finally:
            if recorder is not None:
                recorder.close()
                print(f"wrote {recorder.paths[0]}", file=sys.stderr)
    if args.json:
        for result in results:
            print(
                json.dumps(
                    {"scenario": result.scenario, "controller": result.controller, **result.metrics}
                )
            )
    else:
        print(summary_table(results))
    if args.plot:
        from roverd.sim.plots import plot_runs  # noqa: PLC0415 (matplotlib is slow to import)

        for path in plot_runs(results, args.plot):
            print(f"wrote {path}", file=sys.stderr)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return _suite(args) if args.command == "suite" else _run(args)
    except ConfigError as err:
        print(f"roverd-sim: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
