"""``roverd demo``: the daemon on the built-in fake rover, driven around the paper's path.

Starts ``roverd-hil`` (the simulated rover behind pseudo-terminals) and
``roverd`` (pointed at it, Zenoh on a free loopback port) as child processes,
then acts as a ground station: arm, upload the rounded rectangle of the
paper's Fig. 3, follow it in PATH mode while printing telemetry once a
second, then HOLD and disarm, print the rover's status, and stop both
children. Everything stays on 127.0.0.1 and nothing is left behind.
"""

from __future__ import annotations

import argparse
import json
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

from roverd.config import deep_merge, parse_rover_config
from roverd.guidance import rounded_rectangle
from roverd.tomlwrite import dumps
from roverd.tools.ground import GroundStation, client_config
from roverd.tools.roverctl import format_status, format_telemetry


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def start_hil(
    directory: Path, scenario: Path | None
) -> tuple[subprocess.Popen[str], dict[str, str]]:
    cmd = [sys.executable, "-m", "roverd.tools.hil", "--dir", str(directory)]
    if scenario:
        cmd += ["--scenario", str(scenario)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if not line:
        raise RuntimeError("roverd-hil did not start")
    return proc, json.loads(line)


def write_daemon_config(hil_config: Path, port: int, out: Path, overrides: dict[str, Any]) -> Path:
    data = tomllib.loads(hil_config.read_text())
    data = deep_merge(data, {"zenoh": {"listen": [f"tcp/127.0.0.1:{port}"], "connect": []}})
    data = deep_merge(data, overrides)
    parse_rover_config(data, str(out))  # refuse to start on a bad config
    out.write_text(dumps(data))
    return out


def stop(proc: subprocess.Popen[Any], timeout_s: float = 10.0) -> int | None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            return proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            return proc.wait()
    return proc.returncode


def wait_for_rover(gs: GroundStation, timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if gs.rover_alive(0.5):
            status = gs.latest("status", 2.0)
            if status and not any(f.startswith("nav420") for f in status["failsafes"]):
                return
        time.sleep(0.2)
    raise RuntimeError("the rover did not come up healthy in time")


def drive_mission(gs: GroundStation, seconds: float) -> None:
    path = rounded_rectangle(
        length_m=20.0,
        width_m=10.0,
        corner_radius_m=3.0,
        straight_speed_m_s=1.2,
        corner_speed_m_s=0.7,
    )
    points = [
        [float(n), float(e), float(v)]
        for (n, e), v in zip(path.points, [*path.speeds_m_s, 0.0], strict=True)
    ]
    for step, command in (
        ("arm", {"type": "arm"}),
        ("path upload", {"type": "path", "points": points}),
        ("mode PATH", {"type": "mode", "mode": "PATH"}),
    ):
        answer = gs.send(command)
        print(
            f"> {step}: {'accepted' if answer.accepted else 'refused: ' + answer.reason}",
            flush=True,
        )
        if not answer.accepted:
            return
    latest: dict[str, Any] = {}
    gs.subscribe("telemetry", latest.update)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        time.sleep(1.0)
        gs.send({"type": "heartbeat"})
        if latest:
            print(format_telemetry(latest), flush=True)
            if latest["mode"] == "HOLD" and latest["hold_stopped"]:
                print("> path complete: the rover stopped in HOLD", flush=True)
                break
    for step, command in (
        ("mode HOLD", {"type": "mode", "mode": "HOLD"}),
        ("disarm", {"type": "disarm"}),
    ):
        answer = gs.send(command)
        print(f"> {step}: {'accepted' if answer.accepted else 'refused: ' + answer.reason}")
        time.sleep(1.0 if step == "mode HOLD" else 0.0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="roverd demo", description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=90.0, help="how long to drive at most")
    parser.add_argument("--scenario", type=Path, help="plant and faults for the fake rover")
    args = parser.parse_args(argv)
    directory = Path(tempfile.mkdtemp(prefix="roverd-demo-"))
    procs: list[subprocess.Popen[Any]] = []
    try:
        hil, info = start_hil(directory, args.scenario)
        procs.append(hil)
        port = free_port()
        config = write_daemon_config(
            Path(info["config"]),
            port,
            directory / "daemon.toml",
            {"loop": {"realtime_priority": 0, "lock_memory": False}},
        )
        print(f"fake rover: NAV420 at {info['nav420']}, Maestro at {info['maestro']}")
        print(f"roverd: --config {config}, Zenoh on tcp/127.0.0.1:{port}", flush=True)
        log_file = (directory / "roverd.log").open("w")
        daemon = subprocess.Popen(
            [sys.executable, "-m", "roverd.cli", "--config", str(config)],
            stderr=log_file,
            stdout=log_file,
        )
        procs.append(daemon)
        gs = GroundStation("max1", [], "demo", config=client_config([f"tcp/127.0.0.1:{port}"]))
        try:
            wait_for_rover(gs, 20.0)
            drive_mission(gs, args.seconds)
            status = gs.latest("status", 3.0)
            if status:
                print(format_status(status))
        finally:
            gs.close()
        code = stop(daemon)
        print(f"roverd exited with {code}; its log: last lines")
        log_file.close()
        for line in (directory / "roverd.log").read_text().splitlines()[-5:]:
            print("  " + line)
        return 0 if code == 0 else 1
    finally:
        for proc in reversed(procs):
            stop(proc)
        shutil.rmtree(directory, ignore_errors=True)
