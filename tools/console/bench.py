"""The console's figures and its picture (docs/console.png), from the code the browser tests run.

    python -m roverd.tools.console.bench [--png docs/console.png] [--clicks 60] [--seconds 30]
        [--realtime N]

(Playwright and Chromium needed: the ``dev`` extras, ``apt-get install chromium``.)

Method. One HIL rover (roverd and roverd-hil as child processes, Zenoh on
loopback), ``roverctl console`` and ``roverctl foxglove`` as their own
processes, headless Chromium on the console (``roverd/tools/console/browser.py``), all on this
machine:

1. *Driving the paper's path*: the Fig. 3 rounded rectangle (30 x 15 m,
   corners 4 m, 1.5 / 0.8 m/s) written as a GeoJSON file in latitude and
   longitude, loaded through the page's file input (converted to the local
   frame by the console with the rover's geodesy), uploaded, PATH. While it
   drives for ``--seconds``, a Foxglove protocol client subscribes to every
   bridge topic. Measured over that window: the frames the page drew with new
   telemetry per second and the telemetry it received per second (the page
   draws on requestAnimationFrame whatever arrived since the last frame), the
   receive-to-drawn delay of the newest sample (p50/p99), frames that found
   more than 5 new samples waiting ("behind"); the CPU of the bridge and of
   the console server processes (user + system time from /proc over the
   window, in % of one core). The screenshot is taken at the end of it.
2. *ESTOP*: ``--clicks`` times: ``reset`` (to DISARMED), then a real mouse
   click on the ESTOP button; the page stamps the click (performance.now()
   in the click handler) and the arrival of the first telemetry message whose
   mode is ESTOP. That delay (p50, p99, max) includes the page -> console
   server WebSocket, the ESTOP put over Zenoh, the rover's next tick and the
   next 50 Hz telemetry message back to the page.

The NAV420 staleness limit is relaxed to 2 s as in the tests: on this shared
machine a late sample otherwise stops the drive (this measures the console).
``--realtime N`` gives the daemon's loop SCHED_FIFO priority N, as the rover's
unit does (``loop.realtime_priority``); by default it runs without, as the
browser tests do.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from roverd.control.guidance import rounded_rectangle
from roverd.geodesy import from_local
from roverd.tools.console.browser import (
    browser_missing,
    browser_page,
    click_button,
    click_confirmed,
    console_process,
    last_reply,
    wait_for,
)
from roverd.tools.demo import (
    LOADED_MACHINE,
    fake_rover,
    free_port,
    start_roverctl,
    stop,
    wait_for_rover,
)
from roverd.tools.foxglove_client import collect_sync
from roverd.tools.hil import DEFAULT_ORIGIN_DEG

CLK_TCK = os.sysconf("SC_CLK_TCK")


def paper_path_geojson() -> dict[str, Any]:
    """Fig. 3's rounded rectangle as a GeoJSON LineString about the HIL's origin."""
    path = rounded_rectangle(spacing_m=1.0)
    lat0, lon0 = (math.radians(v) for v in DEFAULT_ORIGIN_DEG)
    coords = []
    for north, east in path.points:
        lat, lon = from_local(float(north), float(east), lat0, lon0)
        coords.append([math.degrees(lon), math.degrees(lat)])
    speeds = [float(v) for v in path.speeds_m_s] + [0.0]
    return {
        "type": "Feature",
        "properties": {"name": "paper Fig. 3", "speed_m_s": speeds},
        "geometry": {"type": "LineString", "coordinates": coords},
    }


def load_average() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime + stime


def percentiles(values: list[float]) -> str:
    a = np.array(values)
    return (
        f"p50 {np.percentile(a, 50):.1f} ms, p99 {np.percentile(a, 99):.1f} ms, "
        f"max {a.max():.1f} ms (n = {len(a)})"
    )


def start_bridge(zenoh_port: int, port: int) -> subprocess.Popen[str]:
    return start_roverctl(zenoh_port, "foxglove", ["foxglove", "--port", str(port)])


def drive_the_paper_path(page: Any, tmp: Path) -> None:
    route = tmp / "paper-fig3.geojson"
    route.write_text(json.dumps(paper_path_geojson()))
    click_button(page, "arm")
    if "accepted" not in last_reply(page, "arm"):
        raise RuntimeError(f"arm refused: {last_reply(page, 'arm')}")
    page.set_input_files("#wp-file", str(route))
    wait_for(page, "window.consoleApp.draft.length > 50", 10.0)
    page.fill("#wp-lookahead", "2.0")
    page.click("#wp-upload")
    if "accepted" not in last_reply(page, "path"):
        raise RuntimeError(f"path refused: {last_reply(page, 'path')}")
    page.evaluate("window.consoleApp.draft = []")  # the uploaded path is drawn from here on
    page.click("#wp-clear")
    click_button(page, "PATH")
    wait_for(page, "window.consoleApp.telemetry.mode === 'PATH'", 5.0)


def page_stats(page: Any) -> dict[str, Any]:
    result: dict[str, Any] = page.evaluate(
        "(() => { const s = window.consoleApp.stats; return {frames: s.frames, "
        "received: s.received, behind: s.behind, lag: s.lagMs.slice(-1500), "
        "draw: s.drawMs.slice(-1500)}; })()"
    )
    return result


def measure_while_driving(
    page: Any, console_pid: int, bridge: subprocess.Popen[str], fox_port: int, seconds: float
) -> dict[str, Any]:
    got: dict[str, Any] = {}

    def subscribe() -> None:
        topics = ["/telemetry", "/status", "/tf", "/pose", "/fix"]
        r = collect_sync(f"ws://127.0.0.1:{fox_port}", topics, seconds)
        got.update({t: r.count(t) for t in topics})

    client = threading.Thread(target=subscribe)
    before = page_stats(page)
    cpu0 = (cpu_seconds(bridge.pid), cpu_seconds(console_pid))
    t0 = time.monotonic()
    client.start()
    client.join()
    elapsed = time.monotonic() - t0
    cpu1 = (cpu_seconds(bridge.pid), cpu_seconds(console_pid))
    after = page_stats(page)
    return {
        "seconds": elapsed,
        "frames_per_s": (after["frames"] - before["frames"]) / elapsed,
        "telemetry_per_s": (after["received"] - before["received"]) / elapsed,
        "behind_frames": after["behind"] - before["behind"],
        "lag_ms": after["lag"],
        "draw_ms": after["draw"],
        "bridge_cpu_pct": 100.0 * (cpu1[0] - cpu0[0]) / elapsed,
        "console_cpu_pct": 100.0 * (cpu1[1] - cpu0[1]) / elapsed,
        "foxglove_received": got,
    }


def estop_clicks(page: Any, clicks: int) -> list[float]:
    latencies: list[float] = []
    for _ in range(clicks):
        click_confirmed(page, "reset")
        wait_for(page, "window.consoleApp.telemetry.mode === 'DISARMED'", 5.0)
        n = len(page.evaluate("window.consoleApp.stats.estopLatencyMs"))
        page.click("#estop")
        wait_for(page, f"window.consoleApp.stats.estopLatencyMs.length > {n}", 5.0)
        latencies.append(float(page.evaluate("window.consoleApp.stats.estopLatencyMs").pop()))
        time.sleep(0.05)
    return latencies


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--png", type=Path, help="write the screenshot here (docs/console.png)")
    parser.add_argument("--clicks", type=int, default=60)
    parser.add_argument("--seconds", type=float, default=30.0, help="measuring while driving")
    parser.add_argument(
        "--realtime", type=int, default=0, help="the daemon's loop SCHED_FIFO priority (0: off)"
    )
    args = parser.parse_args(argv)
    if why := browser_missing():
        print(f"bench: {why}", file=sys.stderr)
        return 2
    with (
        tempfile.TemporaryDirectory(prefix="roverd-console-bench-") as tmp,
        fake_rover(
            LOADED_MACHINE | {"loop": {"realtime_priority": args.realtime}},
            station="bench",
            take_control=False,
        ) as rover,
    ):
        wait_for_rover(rover.gs, 30.0)
        port, fox_port = free_port(), free_port()
        bridge = start_bridge(rover.port, fox_port)
        try:
            with (
                console_process(f"tcp/127.0.0.1:{rover.port}", "max1", port) as console,
                browser_page(f"http://127.0.0.1:{port}/") as page,
            ):
                wait_for(page, "window.consoleApp.telemetry && window.consoleApp.status", 15.0)
                drive_the_paper_path(page, Path(tmp))
                time.sleep(5.0)  # under way
                driving = measure_while_driving(page, console.pid, bridge, fox_port, args.seconds)
                if args.png:
                    args.png.parent.mkdir(parents=True, exist_ok=True)
                    page.screenshot(path=str(args.png), full_page=True)
                page.click("#estop")  # while driving: the first figure
                wait_for(page, "window.consoleApp.stats.estopLatencyMs.length > 0", 5.0)
                driving_estop = float(page.evaluate("window.consoleApp.stats.estopLatencyMs[0]"))
                latencies = estop_clicks(page, args.clicks)
        finally:
            stop(bridge)
    print(f"daemon loop realtime priority {args.realtime or 'off'}; load average {load_average()}")
    print(f"while driving the paper's path for {driving['seconds']:.1f} s:")
    print(
        f"  page: {driving['frames_per_s']:.1f} frames drawn/s with new telemetry, "
        f"{driving['telemetry_per_s']:.1f} telemetry/s received, "
        f"{driving['behind_frames']} frames behind (> 5 samples waiting)"
    )
    print(f"  receive -> drawn: {percentiles(driving['lag_ms'])}")
    print(f"  one frame's drawing (map and six plots): {percentiles(driving['draw_ms'])}")
    print(
        f"  CPU: roverctl foxglove {driving['bridge_cpu_pct']:.1f}% of a core, "
        f"roverctl console {driving['console_cpu_pct']:.1f}%"
    )
    print(f"  Foxglove client received: {driving['foxglove_received']}")
    print(f"ESTOP click -> ESTOP in telemetry on the page, while driving: {driving_estop:.1f} ms")
    print(f"ESTOP click -> ESTOP in telemetry on the page, from DISARMED: {percentiles(latencies)}")
    if args.png:
        print(f"screenshot: {args.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
