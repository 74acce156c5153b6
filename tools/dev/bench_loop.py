"""Benchmark: the daemon's loop timing on the HIL rig, and what gc.freeze buys.

Method:
- loop: ``roverd-hil`` and ``roverd`` as separate processes (as in
  ``roverd demo``; real-time priority off unless ``--realtime N``: CI has no
  CAP_SYS_NICE; the flight recorder on unless ``--no-log``), the rover
  following the paper's path in PATH mode for ``--seconds``; the figures are
  the daemon's own, from its last status message: period error (wake-up time
  minus deadline) and tick execution time as p50/p99/max over the last 2,000
  ticks, overruns and missed periods over the whole run;
- gc: in this process, a Rover with fake devices ticked 2,000 times; then the
  time of a full ``gc.collect()``, median of 20, without and with
  ``gc.freeze()`` after start-up (what the daemon does).

``--command-poll-s S`` sets how often the waiting loop takes commands
(``loop.command_poll_s``, 2 ms unless given; 0: at the tick only): each of those
wake-ups costs the loop thread CPU, which the printed daemon CPU shows.

    python -m tools.dev.bench_loop [--seconds 30] [--realtime 20] [--cpu-dma-latency-us 0]
        [--command-poll-s 0.002]
"""

from __future__ import annotations

import argparse
import gc
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from roverd import native
from roverd.tools.demo import (
    add_command_poll_argument,
    add_cpu_dma_latency_argument,
    fake_rover,
    wait_for_rover,
)


def process_cpu_s(pid: int) -> float:
    """User plus system CPU time of a process so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def loop_figures(
    seconds: float,
    log_enabled: bool = False,
    realtime: int = 0,
    cpu_dma_latency_us: int = -1,
    command_poll_s: float | None = None,
) -> dict[str, Any]:
    """Drive PATH on the HIL for ``seconds``; the daemon's loop stats and CPU use."""
    loop: dict[str, Any] = {"realtime_priority": realtime, "cpu_dma_latency_us": cpu_dma_latency_us}
    if command_poll_s is not None:
        loop["command_poll_s"] = command_poll_s
    overrides = {"log": {"enabled": log_enabled}, "loop": loop}
    with fake_rover(overrides, "bench") as rover:
        gs = rover.gs
        wait_for_rover(gs, 20.0)
        pts = [[0.0, 0.0, 1.0], [200.0, 0.0, 1.0]]
        for cmd in (
            {"type": "arm"},
            {"type": "path", "points": pts},
            {"type": "mode", "mode": "PATH"},
        ):
            for _ in range(20):  # a loaded machine can stall the HIL past the stale limit
                answer = gs.send(cmd)
                if answer.accepted:
                    break
                time.sleep(0.3)
            assert answer.accepted, f"{cmd['type']}: {answer.reason}"
        time.sleep(2.0)  # past start-up
        cpu0, wall0 = process_cpu_s(rover.daemon.pid), time.monotonic()
        end = wall0 + seconds
        while time.monotonic() < end:
            gs.send({"type": "heartbeat"})
            time.sleep(0.5)
        cpu = process_cpu_s(rover.daemon.pid) - cpu0
        wall = time.monotonic() - wall0
        status = gs.latest("status", 3.0)
        logs = list((rover.directory / "logs").glob("*.mcap"))
    assert status is not None
    assert bool(logs) == log_enabled, "the recorder setting did not take"
    return {**status["loop"], "cpu_fraction": cpu / wall}


def gc_figures() -> tuple[float, float]:
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    from roverd.config import RoverConfig  # noqa: PLC0415
    from roverd.loop.rover import Rover  # noqa: PLC0415
    from tests.fakes import FakeLink, FakeNav, FakeServo  # noqa: PLC0415

    rover = Rover(RoverConfig(), FakeNav(), FakeServo(), FakeLink())
    for k in range(2000):
        rover.tick(100.0 + k * 0.01)

    def full_collect_ms() -> float:
        times = []
        for _ in range(20):
            t0 = time.perf_counter()
            gc.collect()
            times.append((time.perf_counter() - t0) * 1000.0)
        return statistics.median(times)

    before = full_collect_ms()
    gc.freeze()
    after = full_collect_ms()
    gc.unfreeze()
    return before, after


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--realtime", type=int, default=0, help="the daemon's SCHED_FIFO priority")
    parser.add_argument("--no-log", action="store_true", help="flight recorder off")
    add_cpu_dma_latency_argument(parser)
    add_command_poll_argument(parser)
    args = parser.parse_args()
    print(f"roverd's controller and simulator modules: {native.mode()}")
    loop = loop_figures(
        args.seconds,
        log_enabled=not args.no_log,
        realtime=args.realtime,
        cpu_dma_latency_us=args.cpu_dma_latency_us,
        command_poll_s=args.command_poll_s,
    )
    pe, ex, age = loop["period_error_us"], loop["exec_time_us"], loop["sample_age_ms"]
    print(
        f"loop at 100 Hz over {loop['ticks']} ticks: period error p50 {pe[0]:.0f} us, "
        f"p99 {pe[1]:.0f} us, max {pe[2]:.0f} us"
    )
    print(
        f"  tick execution p50 {ex[0]:.0f} us, p99 {ex[1]:.0f} us, max {ex[2]:.0f} us; "
        f"sample age p50 {age[0]:.1f} ms, p99 {age[1]:.1f} ms"
    )
    print(f"  overruns {loop['overruns']}, missed periods {loop['missed_periods']}")
    print(
        f"  recorder {'off' if args.no_log else 'on'}, realtime priority {args.realtime}, "
        f"cpu_dma_latency_us {args.cpu_dma_latency_us}, "
        f"command_poll_s {'default' if args.command_poll_s is None else args.command_poll_s}, "
        f"daemon CPU {loop['cpu_fraction'] * 100:.1f}% of a core, "
        f"sample ticks {loop.get('sample_ticks')} of {loop['ticks']}"
    )
    before, after = gc_figures()
    print(f"full gc.collect(): {before:.2f} ms without gc.freeze, {after:.2f} ms with")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
