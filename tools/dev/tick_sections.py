"""Benchmark: where the HIL daemon's tick spends its time, part by part.

    python -m tools.dev.tick_sections [--seconds 30] [--realtime 20]

Method: the run of ``tools.dev.bench_loop`` (``roverd-hil`` and ``roverd``
as separate processes, PATH driving at 100 Hz, telemetry at 50 Hz, the
flight recorder on), with the daemon's ``Rover.tick`` and the calls it makes
(the NAV420 intake, the ground link's intake, the failsafes, the controller
with the path follower, the servo write, the reporter's snapshot; and inside
them the path follower, the adaptive step, the Maestro link's write and its
service of replies, printed indented and left out of the shares) each timed
with ``perf_counter_ns`` by wrappers that a ``sitecustomize`` on the daemon's
``PYTHONPATH`` puts around them (``tools.dev.timed_calls``): the daemon's code
is not changed. The ground
link's intake between ticks is not counted. Prints p50/p90/p99 of each part
over the ticks after the first 500, and each part's share of the summed
medians. The wrappers add about a microsecond a part. A wrapped method of a
compiled class (``roverd.native``) is timed when Python code calls it, as the
tick does; a call from other compiled code goes past the wrapper.
"""

from __future__ import annotations

import argparse
import statistics
import sys

from roverd.tools.demo import add_cpu_dma_latency_argument
from tools.dev.timed_calls import Timed, daemon_rows, timed_calls

PARTS = (
    Timed("nav420 intake", "roverd.loop.navintake", "NavIntake", "read"),
    Timed("ground link intake", "roverd.loop.intake", "GroundIntake", "drain"),
    Timed("failsafes", "roverd.loop.rover", "Rover", "_apply_failsafes"),
    Timed("controller and path follower", "roverd.loop.rover", "Rover", "_control"),
    Timed("servo write", "roverd.loop.rover", "Rover", "_write_servos"),
    Timed("reporter snapshot", "roverd.loop.reporting", "Reporter", "after_tick"),
)
# parts of the parts above (printed indented, left out of the shares)
SUBPARTS = (
    Timed("  path follower", "roverd.control.guidance", "PathFollower", "update"),
    Timed("  adaptive controller step", "roverd.control.adaptive", "AdaptiveController", "step"),
    Timed("  Maestro targets write", "roverd.drivers.maestro_link", "MaestroLink", "write_targets"),
    Timed("  Maestro replies, error poll", "roverd.drivers.maestro_link", "MaestroLink", "service"),
)
# the parts are timed only inside it (the ground link's intake between ticks is not counted)
WHOLE_TICK = Timed("whole tick", "roverd.loop.rover", "Rover", "tick")


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--realtime", type=int, default=0, help="the daemon's SCHED_FIFO priority")
    add_cpu_dma_latency_argument(parser)
    args = parser.parse_args()
    with timed_calls(PARTS + SUBPARTS, gate=WHOLE_TICK) as out:
        from tools.dev.bench_loop import loop_figures  # noqa: PLC0415

        loop = loop_figures(
            args.seconds,
            log_enabled=True,
            realtime=args.realtime,
            cpu_dma_latency_us=args.cpu_dma_latency_us,
        )
        rows = daemon_rows(out)
    if rows is None:
        print("no tick was timed (the wrappers did not reach the daemon)")
        return 1
    print(
        f"daemon's own figures: tick execution p50 {loop['exec_time_us'][0]:.0f} us, "
        f"p99 {loop['exec_time_us'][1]:.0f} us; realtime priority {args.realtime}"
    )
    medians = {}
    print(f"{'part of the tick':32s} {'p50 us':>8s} {'p90 us':>8s} {'p99 us':>8s}  share")
    names = [p.name for p in PARTS + SUBPARTS] + [WHOLE_TICK.name]
    for name in names:
        values = [v / 1000.0 for v in rows[name][500:]]
        if not values:
            continue
        medians[name] = statistics.median(values)
    top = {p.name for p in PARTS}
    parts_total = sum(v for k, v in medians.items() if k in top)
    for name in names:
        values = [v / 1000.0 for v in rows[name][500:]]
        if not values:
            continue
        share = f"{100.0 * medians[name] / parts_total:5.1f}%" if name in top else ""
        print(
            f"{name:32s} {medians[name]:8.1f} {percentile(values, 0.9):8.1f} "
            f"{percentile(values, 0.99):8.1f}  {share}"
        )
    print(f"ticks timed: {len(rows[WHOLE_TICK.name])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
