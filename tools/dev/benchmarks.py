"""The benchmarks behind the handbook's performance page, in one run, written as one JSON file.

    .venv/bin/python -m tools.dev.benchmarks [--out docs/performance.json] [--quick]
    .venv/bin/python -m tools.dev.performance_page      # docs/performance.md from the JSON

Run it on a quiet machine, with nothing else running: the figures are timings. As root
it runs the daemon as shipped (``loop.realtime_priority = 20``, the CPU wake-up request
``loop.cpu_dma_latency_us = 0``); otherwise at normal priority, and the environment
header says which. In order:

- the machine's floor: ``bench_cold`` (a fixed piece of plain Python, no roverd code,
  back to back and after a 10 ms sleep) and, where ``cyclictest`` (rt-tests) is
  installed, its p99 beside the loop's period error;
- the controller's step on a recorded trajectory (``bench_controller``) and the lockstep
  simulator's speed on the nominal scenario (``bench_sim``), in process;
- the daemon on the fake rover, each a run of its own: the tick's execution time
  driving PATH with the recorder on (``bench_loop``), the sensor-to-actuator latency and
  the command round trip (``latency_rig``), and the flight recorder's share of a core
  (``bench_recorder``: pairs of runs with the recorder off and on, alternated).

Every figure is stored with its target, unit and the command that measures it alone;
``tools/dev/performance_page.py`` turns the file into the page and judges each target.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from roverd import native

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_OUT = ROOT / "docs/performance.json"
SHIPPED = {"realtime_priority": 20, "cpu_dma_latency_us": 0}
NORMAL = {"realtime_priority": 0, "cpu_dma_latency_us": -1}
SCHEMA = 1
PYTHON = ".venv/bin/python"  # as the commands run from a checkout


def figure(
    name: str,
    value: float,
    unit: str,
    *,
    command: str,
    target: float | None = None,
    better: str = "lower",
    note: str = "",
) -> dict[str, Any]:
    """One measured figure; ``target`` None: reported beside the others, not judged."""
    return {
        "name": name,
        "value": value,
        "unit": unit,
        "target": target,
        "better": better,
        "command": command,
        "note": note,
    }


def _read(path: str) -> str:
    try:
        return Path(path).read_text().strip()
    except OSError:
        return ""


def _cpu_model() -> str:
    for line in _read("/proc/cpuinfo").splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown"


def _git(*args: str) -> str:
    try:
        out = subprocess.run(
            ["git", *args], cwd=ROOT, capture_output=True, text=True, check=True, timeout=10
        )
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.strip()


def _virtualisation() -> str:
    if shutil.which("systemd-detect-virt") is None:
        return "unknown"
    out = subprocess.run(
        ["systemd-detect-virt"], capture_output=True, text=True, check=False, timeout=10
    )
    return out.stdout.strip() or "none"


def environment(loop: dict[str, int]) -> dict[str, Any]:
    """What the figures ran on and with: the machine, the software, the settings."""
    commit = _git("rev-parse", "HEAD")
    dirty = bool(_git("status", "--porcelain", "--untracked-files=no"))
    return {
        "cpu_model": _cpu_model(),
        "cores": os.cpu_count(),
        "kernel": platform.release(),
        "virtualisation": _virtualisation(),
        "cpuidle_driver": _read("/sys/devices/system/cpu/cpuidle/current_driver") or "none",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "roverd_modules": native.mode(),
        "daemon_realtime_priority": loop["realtime_priority"],
        "daemon_cpu_dma_latency_us": loop["cpu_dma_latency_us"],
        "load_average_at_start": list(os.getloadavg()),
        "commit": commit + ("+uncommitted changes" if dirty else ""),
    }


def cold_figures(samples: int) -> list[dict[str, Any]]:
    from tools.dev import bench_cold  # noqa: PLC0415

    for _ in range(50):
        bench_cold.workload()
    back_to_back = statistics.median(bench_cold.timings_us(samples, None))
    after_sleep = statistics.median(bench_cold.timings_us(samples, lambda: time.sleep(0.01)))
    command = f"{PYTHON} -m tools.dev.bench_cold"
    return [
        figure("cold code, back to back, p50", back_to_back, "us", command=command),
        figure("cold code, after a 10 ms sleep, p50", after_sleep, "us", command=command),
        figure(
            "cold code, after a 10 ms sleep / back to back",
            after_sleep / back_to_back,
            "x",
            command=command,
            note="the machine's own price for code that starts cold; near 1 on a machine "
            "that keeps a sleeping thread's code warm, above 2 on a slow one",
        ),
    ]


def controller_figures(steps: int) -> list[dict[str, Any]]:
    from roverd.control.factory import ControllerKind, make_controller  # noqa: PLC0415
    from roverd.sim.scenario import load_scenario  # noqa: PLC0415
    from tools.dev import bench_controller  # noqa: PLC0415

    warmup = 2000
    samples = bench_controller._trajectory(steps + warmup)
    scenario = load_scenario(bench_controller.SCENARIOS / "rear-steer-stuck.toml")
    medians = {}
    for kind in ControllerKind:
        costs, _ = bench_controller.time_steps(
            make_controller(kind, scenario.controller_config()), samples, warmup
        )
        medians[kind.value] = statistics.median(costs) / 1000.0
    command = f"{PYTHON} -m tools.dev.bench_controller --steps {steps} --repeats 0"
    return [
        figure(
            f"controller step, {kind}, median",
            us,
            "us",
            command=command,
            target=25.0 if kind == "adaptive" else None,
        )
        for kind, us in medians.items()
    ]


def simulator_figures(repeats: int) -> list[dict[str, Any]]:
    from roverd.control.factory import ControllerKind  # noqa: PLC0415
    from roverd.sim.scenario import load_scenario  # noqa: PLC0415
    from tools.dev import bench_sim  # noqa: PLC0415

    scenario = load_scenario(bench_sim.DEFAULT)
    factors = [
        bench_sim._measure(scenario, ControllerKind.ADAPTIVE, None)[0] for _ in range(repeats)
    ]
    return [
        figure(
            f"lockstep simulator, {scenario.name}, adaptive controller",
            statistics.median(factors),
            "x real time",
            command=f"{PYTHON} -m tools.dev.bench_sim --repeats {repeats}",
            target=200.0,
            better="higher",
            note="CPU time; median of the repeats",
        )
    ]


def loop_figures(seconds: float, loop: dict[str, int]) -> list[dict[str, Any]]:
    from tools.dev import bench_loop  # noqa: PLC0415

    stats = bench_loop.loop_figures(
        seconds,
        log_enabled=True,
        realtime=loop["realtime_priority"],
        cpu_dma_latency_us=loop["cpu_dma_latency_us"],
    )
    command = (
        f"{PYTHON} -m tools.dev.bench_loop --seconds {seconds:g} --realtime "
        f"{loop['realtime_priority']} --cpu-dma-latency-us {loop['cpu_dma_latency_us']}"
    )
    ex, pe = stats["exec_time_us"], stats["period_error_us"]
    note = f"{stats['ticks']} ticks driving PATH on the fake rover, recorder on"
    return [
        figure("tick execution, p50", ex[0], "us", command=command, target=250.0, note=note),
        figure("tick execution, p99", ex[1], "us", command=command, target=600.0, note=note),
        figure("loop period error, p99", pe[1], "us", command=command, note=note),
        figure("overruns", float(stats["overruns"]), "", command=command, target=0.0, note=note),
        figure(
            "daemon CPU", stats["cpu_fraction"] * 100.0, "% of a core", command=command, note=note
        ),
    ]


def latency_figures(pulses: int, loop: dict[str, int]) -> list[dict[str, Any]]:
    from tools.dev.latency_rig import latency_rig  # noqa: PLC0415

    sys.setswitchinterval(0.0005)
    with latency_rig(
        realtime_priority=loop["realtime_priority"],
        cpu_dma_latency_us=loop["cpu_dma_latency_us"],
    ) as rig:
        rig.run(pulses=pulses)
        result = rig.result()
    rtt = sorted(result.round_trips_ms)
    command = (
        f"{PYTHON} -m tools.dev.latency_rig --pulses {pulses} --realtime "
        f"{loop['realtime_priority']} --cpu-dma-latency-us {loop['cpu_dma_latency_us']}"
    )
    reacted = len(result.latencies_ms)
    note = f"{reacted} of {len(result.pulses)} pulses reacted to"
    return [
        figure(
            "sensor-to-actuator latency, p50",
            result.percentile(50),
            "ms",
            command=command,
            note=note,
        ),
        figure(
            "sensor-to-actuator latency, p99",
            result.percentile(99),
            "ms",
            command=command,
            target=2.0,
            note=note,
        ),
        figure(
            "pulses without a reaction",
            float(len(result.pulses) - reacted),
            "",
            command=command,
            target=0.0,
        ),
        figure("command round trip, p50", _quantile(rtt, 0.5), "ms", command=command),
        figure(
            "command round trip, p99",
            _quantile(rtt, 0.99),
            "ms",
            command=command,
            target=12.0,
            note=f"{len(rtt)} drive commands, query to reply",
        ),
    ]


def _quantile(values: list[float], q: float) -> float:
    return values[min(len(values) - 1, int(len(values) * q))] if values else float("nan")


def recorder_figures(seconds: float, pairs: int, loop: dict[str, int]) -> list[dict[str, Any]]:
    from tools.dev import bench_recorder  # noqa: PLC0415

    summary = bench_recorder.summarise(bench_recorder.measure(seconds, pairs, loop=dict(loop)))
    command = (
        f"{PYTHON} -m tools.dev.bench_recorder --seconds {seconds:g} --repeats {pairs} "
        f"--no-replay --realtime {loop['realtime_priority']} "
        f"--cpu-dma-latency-us {loop['cpu_dma_latency_us']}"
    )
    added = (summary.core_on - summary.core_off) * 100.0
    threads = summary.added_us["post-tick"] + summary.added_us["flight-recorder"]
    # each pair's own difference, as a share of a core: whether the sign holds run to run
    pairs_core = [s * summary.core_off * 100.0 for s in summary.pair_added_share]
    return [
        figure(
            "flight recorder, added CPU",
            added,
            "% of a core",
            command=command,
            target=0.5,
            note=f"median of {pairs} runs each, off and on alternated; the daemon "
            f"{summary.core_off * 100:.1f}% of a core without it; the pairs' own differences "
            f"{min(pairs_core):+.2f} to {max(pairs_core):+.2f} points",
        ),
        figure(
            "flight recorder, its threads' CPU a tick",
            threads,
            "us",
            command=command,
            note="post-tick and flight-recorder threads, on - off",
        ),
    ]


def cyclictest_figures(seconds: float, loop: dict[str, int]) -> list[dict[str, Any]]:
    if shutil.which("cyclictest") is None:
        return []
    from tools.dev.bench_cyclictest import one_run  # noqa: PLC0415

    run = one_run(seconds, loop["realtime_priority"], sensor_driven=True)
    command = f"{PYTHON} -m tools.dev.bench_cyclictest --seconds {seconds:g}"
    return [
        figure("cyclictest p99 (the machine's floor)", run["cyclic_p99_us"], "us", command=command),
        figure(
            "loop period error p99 / cyclictest p99",
            run["loop_p99_us"] / run["cyclic_p99_us"],
            "x",
            command=command,
            note="sensor-driven loop beside cyclictest, same priority",
        ),
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--quick", action="store_true", help="short runs, to try the command")
    args = parser.parse_args(argv)
    loop = SHIPPED if os.geteuid() == 0 else NORMAL
    quick = args.quick
    env = environment(loop)
    sections: list[tuple[str, Callable[[], list[dict[str, Any]]]]] = [
        ("floor", lambda: cold_figures(100 if quick else 600)),
        ("floor", lambda: cyclictest_figures(5.0 if quick else 30.0, loop)),
        ("controller", lambda: controller_figures(2000 if quick else 10000)),
        ("simulator", lambda: simulator_figures(1 if quick else 3)),
        ("loop", lambda: loop_figures(5.0 if quick else 30.0, loop)),
        ("latency", lambda: latency_figures(40 if quick else 337, loop)),
        # five pairs, as bench_recorder's own default: the daemon's CPU moves by a few
        # tenths of a point of a core from run to run, the size of the target itself
        ("recorder", lambda: recorder_figures(5.0 if quick else 20.0, 1 if quick else 5, loop)),
    ]
    results: list[dict[str, Any]] = []
    run_started = time.monotonic()
    for section, run in sections:
        started = time.monotonic()
        for item in run():
            results.append({"section": section, **item})
            print(f"{section:10} {item['name']:52} {item['value']:10.2f} {item['unit']}")
        print(f"{section:10} ({time.monotonic() - started:.0f} s)", flush=True)
    env["load_average_at_end"] = list(os.getloadavg())
    env["wall_s"] = round(time.monotonic() - run_started, 1)
    env["quick"] = quick
    args.out.write_text(
        json.dumps({"schema": SCHEMA, "environment": env, "results": results}, indent=1) + "\n"
    )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
