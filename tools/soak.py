"""Soak: the HIL daemon for a long time with telemetry, recording and a ground station.

    python -m roverd.tools.soak --seconds 3600

The rover drives laps of the paper's path in PATH mode, re-armed and re-started
each lap, with a ground station streaming heartbeats at 10 Hz and subscribed
to telemetry, and the flight recorder on. Prints the daemon's period-error
percentiles and overruns (from its status), its RSS at the first minute and
at the end (/proc), and its counters.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from roverd.tools.demo import demo_path_points, fake_rover, wait_for_rover


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=300.0)
    parser.add_argument("--out", type=Path, help="also write the result as JSON here")
    args = parser.parse_args()
    points = demo_path_points()
    with fake_rover(None, "soak") as rover:
        gs, daemon = rover.gs, rover.daemon
        telemetry_count = [0]
        gs.subscribe("telemetry", lambda _m: telemetry_count.__setitem__(0, telemetry_count[0] + 1))
        wait_for_rover(gs, 30.0)
        start = time.monotonic()
        rss_first_minute = None
        laps = 0
        gs.send({"type": "arm"})
        while time.monotonic() - start < args.seconds:
            status = gs.latest("status", 2.0) or {}
            if status.get("mode") == "HOLD":
                gs.send({"type": "path", "points": points})
                if gs.send({"type": "mode", "mode": "PATH"}).accepted:
                    laps += 1
            for _ in range(10):
                gs.send({"type": "heartbeat"})
                time.sleep(0.1)
            if rss_first_minute is None and time.monotonic() - start >= 60.0:
                rss_first_minute = rss_mb(daemon.pid)
        rss_end = rss_mb(daemon.pid)
        final = gs.latest("status", 3.0) or {}
    loop = final.get("loop", {})
    result = {
        "seconds": args.seconds,
        "laps": laps,
        "ticks": loop.get("ticks"),
        "period_error_us_p50_p99_max": loop.get("period_error_us"),
        "exec_time_us_p50_p99_max": loop.get("exec_time_us"),
        "overruns": loop.get("overruns"),
        "missed_periods": loop.get("missed_periods"),
        "rss_mb_first_minute": rss_first_minute,
        "rss_mb_end": rss_end,
        "telemetry_received": telemetry_count[0],
        "counters": final.get("counters"),
    }
    print(json.dumps(result, indent=2))
    if args.out:
        args.out.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
