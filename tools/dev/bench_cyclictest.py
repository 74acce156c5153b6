"""Benchmark: the loop's period error beside the machine's floor (``cyclictest``).

Method: the daemon on the latency rig (``tools.dev.latency_rig``: real ptys,
the rig's own NAV420 on a clock 250 ppm slow, the flight recorder on, AUTO at
1 m/s) for ``--seconds``, and at the same time ``cyclictest`` (rt-tests) with
one thread at the loop's rate (10 ms interval) and the loop's priority:
``-p 20`` (SCHED_FIFO) beside a daemon with ``realtime_priority = 20``, or
``--policy=other`` beside a daemon with real-time priority off. Two loops:

- ``own clock`` (``loop.sensor_driven = false``): the loop sleeps to absolute
  deadlines, as cyclictest does; its period error is wake-up minus deadline,
  the same figure as cyclictest's latency;
- ``sensor-driven`` (the default): a tick starts when a packet arrives; its
  period error is the start minus the grid time predicted from the last
  sample, so it holds the rig's own send jitter as well as the loop's wake-up.

The loop's p99 is its own (last 2,000 ticks, from its status); cyclictest's
p99 from its histogram. The rig's device thread runs at SCHED_FIFO 30 when it
may (root), in every case. Needs ``cyclictest`` on PATH (Debian: rt-tests).

    python -m tools.dev.bench_cyclictest [--seconds 30]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from typing import Any

from tools.dev.latency_rig import latency_rig


def cyclictest_command(seconds: float, priority: int) -> list[str]:
    policy = ["-p", str(priority), "-m"] if priority > 0 else ["--policy=other"]
    duration = str(round(seconds))
    return ["cyclictest", "-t1", "-i", "10000", "-D", duration, "-h", "50000", "-q", *policy]


def histogram_p99(output: str) -> tuple[float, float, int]:
    """(p99, max, samples) in us from cyclictest's histogram (overflows count as above max)."""
    counts: list[tuple[int, int]] = []
    overflows = 0
    maximum = 0.0
    for line in output.splitlines():
        if line.startswith("# Histogram Overflows:"):
            overflows = int(line.split(":")[1].split()[0])
        elif line.startswith("# Max Latencies:"):
            maximum = float(line.split(":")[1].split()[0])
        elif line and line[0].isdigit():
            bucket, count = line.split()[:2]
            counts.append((int(bucket), int(count)))
    total = sum(n for _, n in counts) + overflows
    if total == 0:
        return (float("nan"), maximum, 0)
    seen = 0
    for us, n in counts:
        seen += n
        if seen >= 0.99 * total:
            return (float(us), maximum, total)
    return (maximum, maximum, total)


def one_run(seconds: float, priority: int, sensor_driven: bool) -> dict[str, Any]:
    with latency_rig(realtime_priority=priority, sensor_driven=sensor_driven) as rig:
        rig.run(seconds=2.0)  # driving, before the measurement
        proc = subprocess.Popen(
            cyclictest_command(seconds, priority),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        rig.run(seconds=2.0 + seconds)
        out, _ = proc.communicate(timeout=seconds + 30)
        result = rig.result()
    loop = result.status.get("loop", {})
    p99, mx, n = histogram_p99(out)
    return {
        "loop_p99_us": loop.get("period_error_us", [0, float("nan"), 0])[1],
        "loop_max_us": loop.get("period_error_us", [0, 0, float("nan")])[2],
        "cyclic_p99_us": p99,
        "cyclic_max_us": mx,
        "cyclic_samples": n,
        "overruns": loop.get("overruns"),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=30.0)
    args = parser.parse_args()
    if shutil.which("cyclictest") is None:
        print("cyclictest not found: apt-get install rt-tests", file=sys.stderr)
        return 2
    for priority in (20, 0):
        for sensor_driven in (False, True):
            r = one_run(args.seconds, priority, sensor_driven)
            print(
                f"{'SCHED_FIFO 20' if priority else 'SCHED_OTHER  '} "
                f"{'sensor-driven' if sensor_driven else 'own clock    '}: loop period error "
                f"p99 {r['loop_p99_us']:.0f} us (max {r['loop_max_us']:.0f}), cyclictest p99 "
                f"{r['cyclic_p99_us']:.0f} us (max {r['cyclic_max_us']:.0f}, {r['cyclic_samples']} "
                f"samples): ratio {r['loop_p99_us'] / r['cyclic_p99_us']:.1f}; "
                f"overruns {r['overruns']}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
