"""Benchmark: what a path upload and PATH entry cost the daemon's loop, by path size.

Method: ``roverd-hil`` and ``roverd`` as separate processes (as in ``roverd demo``,
recorder off), the rover armed in HOLD. First a quiet window: 21 s with nothing
sent but heartbeats. Then, for each path (the paper's two laps, 166 m; ten laps
sampled at 1 m, 831 m; a lawnmower of 2,000 waypoints, 53 km): upload it, enter
PATH 2 s later, HOLD 2 s after that, and read the daemon's own loop figures from
its status 17 s on. Those figures are over the last 2,000 ticks (20 s at 100 Hz),
so each window holds one upload and one entry and nothing of the last path's.
The figure that matters is the window's worst tick (execution time, and period
error: wake-up time minus deadline) against the quiet window's.

    python -m tools.dev.bench_path_upload
"""

from __future__ import annotations

import json
import time
from typing import Any

from roverd import native
from roverd.control.guidance import rounded_rectangle
from roverd.tools.demo import fake_rover, send_until_accepted, wait_for_rover
from roverd.tools.ground import GroundStation

WINDOW_S = 21.0  # the status's loop figures cover the last 2,000 ticks


def paper_laps(laps: int, spacing_m: float) -> list[list[float]]:
    path = rounded_rectangle(laps=laps, spacing_m=spacing_m)
    speeds = [*path.speeds_m_s.tolist(), 0.0]
    return [[float(n), float(e), float(v)] for (n, e), v in zip(path.points, speeds, strict=True)]


def lawnmower(waypoints: int, leg_m: float = 50.0, spacing_m: float = 6.0) -> list[list[float]]:
    """Back and forth along north, stepping east between legs: 90 deg corners."""
    points: list[list[float]] = []
    for i in range(waypoints // 2):
        north = (0.0, leg_m) if i % 2 == 0 else (leg_m, 0.0)
        points += [[north[0], i * spacing_m, 1.0], [north[1], i * spacing_m, 1.0]]
    return points


def heartbeats_for(gs: GroundStation, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        gs.send({"type": "heartbeat"})
        time.sleep(0.4)


def loop_window(gs: GroundStation) -> dict[str, Any]:
    status = gs.latest("status", 3.0)
    assert status is not None, "no status"
    return dict(status["loop"])


def report(name: str, loop: dict[str, Any]) -> None:
    ex, pe = loop["exec_time_us"], loop["period_error_us"]
    print(
        f"{name:<34} tick p50 {ex[0]:6.0f} us  p99 {ex[1]:6.0f} us  max {ex[2]:8.0f} us   "
        f"period error max {pe[2]:8.0f} us  overruns {loop['overruns']}"
    )


def main() -> int:
    print(f"roverd's controller and simulator modules: {native.mode()}")
    paths = {
        "paper's two laps (166 m)": paper_laps(2, 0.25),
        "ten laps at 1 m (831 m)": paper_laps(10, 1.0),
        "lawnmower, 2,000 waypoints": lawnmower(2000),
    }
    with fake_rover({"log": {"enabled": False}}, "bench") as rover:
        gs = rover.gs
        wait_for_rover(gs, 20.0)
        send_until_accepted(gs, {"type": "arm"})
        heartbeats_for(gs, WINDOW_S)
        report("quiet (heartbeats only)", loop_window(gs))
        for name, points in paths.items():
            size = len(json.dumps(points))
            send_until_accepted(gs, {"type": "path", "points": points})
            heartbeats_for(gs, 2.0)
            send_until_accepted(gs, {"type": "mode", "mode": "PATH"})
            heartbeats_for(gs, 2.0)
            send_until_accepted(gs, {"type": "mode", "mode": "HOLD"})
            heartbeats_for(gs, WINDOW_S - 4.0)
            report(f"{name}, {len(points)} points, {size // 1000} kB", loop_window(gs))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
