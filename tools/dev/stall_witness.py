"""A witness of the machine's stalls: a tiny periodic process beside the daemon.

    python -m tools.dev.stall_witness --seconds 3600 [--realtime 20] [--cpu 1] [--out F]

It sleeps to absolute deadlines at ``--rate-hz`` (100: the loop's rate), at
``SCHED_FIFO`` ``--realtime`` (the soak gives it the loop's priority plus one,
so a long tick cannot hold it off its CPU), memory locked, with no other thread,
no GIL to share and next to no work; every wake-up later than
``--threshold-ms`` is written down with its ``CLOCK_MONOTONIC`` time (the
clock the daemon's flight log uses). When the daemon and the witness are late
at the same moment, the machine stalled them both (the hypervisor took the
vCPU, the kernel ran something above them); when the daemon alone is late,
the cause is in the daemon. A hypervisor stalls one vCPU at a time, so the
witness must share the loop's CPU to see what the loop saw: pin both
(``--cpu`` here, ``loop.cpu`` there); unpinned, a "daemon's own" stall may be
the machine's on the other vCPU. The machine's steal time over the run (``/proc/stat``)
is reported beside it. Ends on ``--seconds`` or SIGTERM, and writes its
result (JSON) to ``--out`` or standard output.
"""

from __future__ import annotations

import argparse
import errno
import json
import os
import signal
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import FrameType

from roverd.loop.realtime import mlockall, sched_fifo, sched_normal, sched_pin

MAX_EVENTS = 100_000


def steal_s() -> float:
    """The machine's steal time so far, all CPUs (``/proc/stat``; 0 where not kept)."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
    except OSError:
        return 0.0
    steal = int(fields[8]) if len(fields) > 8 else 0
    return steal / os.sysconf("SC_CLK_TCK")


@dataclass
class WitnessResult:
    rate_hz: float
    threshold_ms: float
    realtime: bool
    cpu: int | None = None
    wakeups: int = 0
    late: int = 0  # wake-ups later than the threshold
    max_late_ms: float = 0.0
    steal_s: float = 0.0
    started_s: float = 0.0  # CLOCK_MONOTONIC span watched
    ended_s: float = 0.0
    # (monotonic time of the wake-up [s], how late [ms]), oldest first
    events: list[tuple[float, float]] = field(default_factory=list)


def run_witness(
    seconds: float,
    rate_hz: float,
    threshold_ms: float,
    realtime: int,
    stop: list[bool],
    cpu: int | None = None,
) -> WitnessResult:
    # a witness on another CPU than asked would judge the wrong CPU's stalls: fatal
    if cpu is not None and (reason := sched_pin(cpu)) is not None:
        raise OSError(errno.EINVAL, reason)
    is_rt = False
    if realtime > 0:
        is_rt = sched_fifo(realtime) is None  # refused: it runs on, and says so (realtime)
        mlockall()  # not logged: without --out, stdout is the witness's JSON alone
    result = WitnessResult(rate_hz, threshold_ms, is_rt, cpu)
    period_ns = round(1e9 / rate_hz)
    threshold_ns = threshold_ms * 1e6
    steal0 = steal_s()
    start = time.monotonic_ns()
    result.started_s = start / 1e9
    deadline = start + period_ns
    end = start + round(seconds * 1e9)
    while not stop[0] and deadline < end:
        delay = deadline - time.monotonic_ns()
        if delay > 0:
            time.sleep(delay / 1e9)
        woke = time.monotonic_ns()
        late = woke - deadline
        result.wakeups += 1
        if late > threshold_ns:
            result.late += 1
            result.max_late_ms = max(result.max_late_ms, late / 1e6)
            if len(result.events) < MAX_EVENTS:
                result.events.append((woke / 1e9, round(late / 1e6, 3)))
        # absolute deadlines; a wake-up late by whole periods skips them, as the loop does
        deadline += period_ns * max(1, (woke - deadline) // period_ns + 1)
    result.ended_s = time.monotonic_ns() / 1e9
    result.steal_s = round(steal_s() - steal0, 3)
    if is_rt:
        # back to normal before the exit's own work (the JSON, the interpreter's teardown,
        # the locked memory's unmapping): above the loop's priority that work held a
        # SCHED_FIFO 20 thread on this CPU off it for 128-142 ms (3 trials), and
        # ended a soak with a NAV420 failsafe
        sched_normal()
    return result


def coincident(
    stalls: list[tuple[float, float]], events: list[tuple[float, float]], slack_s: float = 0.005
) -> list[bool]:
    """For each stall (start, end) [s], whether a witness wake-up late by enough to
    overlap it happened within ``slack_s`` of it (the witness's own lateness spans
    ``[woke - late, woke]``)."""
    spans = sorted((t - late_ms / 1000.0, t) for t, late_ms in events)
    out = []
    for start, end in stalls:
        out.append(any(a <= end + slack_s and b >= start - slack_s for a, b in spans))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--rate-hz", type=float, default=100.0)
    parser.add_argument("--threshold-ms", type=float, default=2.0)
    parser.add_argument("--realtime", type=int, default=0, help="SCHED_FIFO priority (0: off)")
    parser.add_argument("--cpu", type=int, help="run on this CPU only")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    stop = [False]

    def request_stop(signum: int, frame: FrameType | None) -> None:
        stop[0] = True

    signal.signal(signal.SIGTERM, request_stop)
    signal.signal(signal.SIGINT, request_stop)
    result = run_witness(
        args.seconds, args.rate_hz, args.threshold_ms, args.realtime, stop, args.cpu
    )
    text = json.dumps({**asdict(result), "cpu": args.cpu})
    if args.out:
        args.out.write_text(text)
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
