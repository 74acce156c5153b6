"""Benchmark: the machine's own price for code that starts cold, with no roverd code in it.

Method: one fixed piece of plain Python (300 dictionary reads and additions, and
a numpy expression on 64 floats: about 41 us warm on a 2-vCPU VM)
timed with ``perf_counter_ns`` ``--samples`` times in each of four settings:
back to back; after a 1 ms and after a 10 ms ``time.sleep`` (as the daemon's
loop waits for its sensor); and after a 10 ms busy wait (the thread never
leaves its CPU). Prints p50/p99 of each and the p50's ratio to back to back.
The daemon's tick is such a piece of code run every 10 ms: read its
``bench_tick --sleep-ms 10`` figure beside this one. A ratio near 1 is a
machine that keeps a sleeping thread's code and data warm; on a 2-vCPU VM it
was 3.5 after a 10 ms sleep.

    python -m tools.dev.bench_cold [--samples 600] [--cpu N]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable

import numpy as np

from tools.dev.bench_tick import busy_wait

_TABLE = {i: str(i) for i in range(2000)}
_VECTOR = np.arange(64.0)


def workload() -> float:
    """The piece of code timed: dictionary reads, integer arithmetic, one numpy expression."""
    total = 0
    for i in range(300):
        total += len(_TABLE[i]) + i * 3
    return total + float((_VECTOR * 2.0 + 1.0).sum())


SETTINGS: tuple[tuple[str, Callable[[], None] | None], ...] = (
    ("back to back", None),
    ("after a 1 ms sleep", lambda: time.sleep(0.001)),
    ("after a 10 ms sleep", lambda: time.sleep(0.01)),
    ("after a 10 ms busy wait", lambda: busy_wait(0.01)),
)


def timings_us(samples: int, pause: Callable[[], None] | None) -> list[float]:
    """``samples`` timings of :func:`workload` [us], each after ``pause()``, sorted."""
    out = []
    for _ in range(samples):
        if pause is not None:
            pause()
        t0 = time.perf_counter_ns()
        workload()
        out.append((time.perf_counter_ns() - t0) / 1000.0)
    out.sort()
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--samples", type=int, default=600)
    parser.add_argument("--cpu", type=int, help="pin this process to one CPU")
    args = parser.parse_args()
    if args.cpu is not None:
        os.sched_setaffinity(0, {args.cpu})
    for _ in range(50):  # warm up: the interpreter's specialisation, numpy's first calls
        workload()
    warm = None
    for name, pause in SETTINGS:
        times = timings_us(args.samples, pause)
        p50 = statistics.median(times)
        warm = warm or p50
        print(
            f"{name:24s} p50 {p50:7.1f} us  p99 {times[int(len(times) * 0.99)]:7.1f} us  "
            f"{p50 / warm:4.1f} x back to back"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
