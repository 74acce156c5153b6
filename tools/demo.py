"""roverd demo: the daemon on the built-in fake rover, driven around the paper's path.

Starts ``roverd-hil`` (the simulated rover behind pseudo-terminals) and
``roverd`` (pointed at it, Zenoh on a free loopback port) as child processes,
then acts as a ground station: arm, upload the rounded rectangle of the
paper's Fig. 3, follow it in PATH mode while printing telemetry once a
second, then HOLD and disarm, print the rover's status, and stop both
children. Everything stays on 127.0.0.1; the fake rover's files go, the
flight log and the daemon's log stay (``--log-dir``) and the demo prints
where, with the ``roverd-report`` command for them. ``--console`` opens the
operator's console on the demo rover (``roverctl console``) and keeps it, and
the rover, up after the mission until Ctrl-C; ``--stay`` does that without
the console, ``--seconds 0`` skips the mission.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from roverd.config import deep_merge, parse_rover_config
from roverd.control.guidance import rounded_rectangle
from roverd.tomlwrite import dumps
from roverd.tools.ground import GroundStation, client_config
from roverd.tools.launch import install_hint
from roverd.tools.roverctl import format_status, format_telemetry


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def start_hil(
    directory: Path, scenario: Path | None, extra_args: Sequence[str] = ()
) -> tuple[subprocess.Popen[str], dict[str, str]]:
    cmd = [sys.executable, "-m", "roverd.tools.hil", "--dir", str(directory), "--quiet"]
    cmd += extra_args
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


def send_until_accepted(gs: GroundStation, command: dict[str, Any], tries: int = 20) -> None:
    """``command`` until the rover accepts it: a loaded machine can stall the HIL past the
    navigation's stale limit, and the rover refuses to drive until it is back."""
    for _ in range(tries):
        answer = gs.send(command)
        if answer.accepted:
            return
        time.sleep(0.3)
    raise AssertionError(f"{command['type']}: {answer.reason}")


def demo_path_points() -> list[list[float]]:
    """A small rounded rectangle as ``path`` command rows ``[north_m, east_m, speed_m_s]``."""
    path = rounded_rectangle(
        length_m=20.0,
        width_m=10.0,
        corner_radius_m=3.0,
        straight_speed_m_s=1.2,
        corner_speed_m_s=0.7,
    )
    return [
        [float(n), float(e), float(v)]
        for (n, e), v in zip(path.points, [*path.speeds_m_s, 0.0], strict=True)
    ]


def drive_mission(gs: GroundStation, seconds: float) -> None:
    points = demo_path_points()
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


@dataclass
class FakeRover:
    """A roverd process on the HIL rig, and a ground station connected to it."""

    directory: Path
    info: dict[str, str]
    port: int
    daemon: subprocess.Popen[Any]
    gs: GroundStation


NO_PRIVILEGES = {"loop": {"realtime_priority": 0, "lock_memory": False, "cpu_dma_latency_us": -1}}


def add_cpu_dma_latency_argument(parser: argparse.ArgumentParser) -> None:
    """``--cpu-dma-latency-us N`` of the benchmarks and the soak (-1, the default: off)."""
    parser.add_argument(
        "--cpu-dma-latency-us",
        type=int,
        default=-1,
        help="the daemon holds /dev/cpu_dma_latency at this (loop.cpu_dma_latency_us)",
    )


def add_command_poll_argument(parser: argparse.ArgumentParser) -> None:
    """``--command-poll-s S`` of the loop benchmarks (default: the config's own, 2 ms)."""
    parser.add_argument(
        "--command-poll-s",
        type=float,
        default=None,
        help="how often the waiting loop takes commands (loop.command_poll_s; 0: at the tick only)",
    )


# A fake rover sharing two loaded cores with a browser, a bridge or a benchmark: a NAV420
# sample can arrive late (0.5 s seen at a load average of 14), so the staleness limit is
# relaxed from 0.1 s to 2 s for rigs that test something else than the NAV420 failsafe.
LOADED_MACHINE: dict[str, Any] = {"nav420": {"stale_after_s": 2.0}}


@contextmanager
def fake_rover(
    overrides: dict[str, Any] | None = None,
    station: str = "demo",
    scenario: Path | None = None,
    daemon_output: Any = subprocess.DEVNULL,
    port: int | None = None,
    take_control: bool = True,
    hil_args: Sequence[str] = (),
) -> Iterator[FakeRover]:
    """roverd-hil and roverd as child processes, Zenoh on a loopback port; all cleaned up.

    ``hil_args`` go to ``roverd-hil`` (``--realtime N``, ``--cpu N``).

    ``overrides`` may name the rover (``{"name": "max2"}``) or keep its flight log
    (``{"log": {"directory": ...}}``: outside the folder removed at the end).
    """
    directory = Path(tempfile.mkdtemp(prefix="roverd-fake-"))
    procs: list[subprocess.Popen[Any]] = []
    name = str((overrides or {}).get("name", "max1"))
    try:
        hil, info = start_hil(directory, scenario, hil_args)
        procs.append(hil)
        port = port or free_port()
        config = write_daemon_config(
            Path(info["config"]),
            port,
            directory / "daemon.toml",
            deep_merge(NO_PRIVILEGES, overrides or {}),
        )
        daemon = subprocess.Popen(
            [sys.executable, "-m", "roverd.cli", "--config", str(config)],
            stdout=daemon_output,
            stderr=daemon_output,
        )
        procs.append(daemon)
        gs = GroundStation(
            name,
            [],
            station,
            config=client_config([f"tcp/127.0.0.1:{port}"]),
            take_control=take_control,
        )
        try:
            yield FakeRover(directory, info, port, daemon, gs)
        finally:
            gs.close()
    finally:
        for proc in reversed(procs):
            stop(proc)
        shutil.rmtree(directory, ignore_errors=True)


DEFAULT_LOG_DIR = Path(tempfile.gettempdir()) / "roverd-demo"


def start_roverctl(
    zenoh_port: int, station: str, subcommand: list[str], stderr: Any = subprocess.DEVNULL
) -> subprocess.Popen[str]:
    """``roverctl --station STATION SUBCOMMAND...`` on the loopback rover; returns once it serves.

    The serving subcommands (``console``, ``foxglove``) print ``<name>: <address>``
    on their first line when they listen; anything else there means they did not start.
    """
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "roverd.tools.roverctl",
            "--connect",
            f"tcp/127.0.0.1:{zenoh_port}",
            "--station",
            station,
            *subcommand,
        ],
        stdout=subprocess.PIPE,
        stderr=stderr,
        text=True,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if not line.startswith(f"{subcommand[0]}:"):
        stop(proc)
        raise RuntimeError(f"roverctl {subcommand[0]} did not start: {line!r}")
    return proc


def start_console(zenoh_port: int, port: int, log: Any) -> subprocess.Popen[str]:
    """``roverctl console`` on the demo rover, opened in the user's browser."""
    return start_roverctl(zenoh_port, "console", ["console", "--port", str(port), "--open"], log)


def wait_for_ctrl_c() -> None:
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    done.wait()


def flight_logs(directory: Path, since: float) -> list[Path]:
    return sorted(p for p in directory.glob("*.mcap") if p.stat().st_mtime >= since)


# what the fake rover (roverd-hil: plants, scenarios, identification) imports beyond the daemon
SIM_PACKAGES = ("mujoco", "scipy")


def missing_sim_packages() -> list[str]:
    return [name for name in SIM_PACKAGES if importlib.util.find_spec(name) is None]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="roverd demo", description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=90.0, help="how long to drive at most")
    parser.add_argument("--scenario", type=Path, help="plant and faults for the fake rover")
    parser.add_argument(
        "--log-dir", type=Path, default=DEFAULT_LOG_DIR, help="where the flight log is kept"
    )
    parser.add_argument("--port", type=int, help="the rover's Zenoh port (default: a free one)")
    parser.add_argument("--console", action="store_true", help="open the operator's console")
    parser.add_argument(
        "--stay", action="store_true", help="keep the rover up after the mission, until Ctrl-C"
    )
    parser.add_argument("--console-port", type=int, default=8080)
    args = parser.parse_args(argv)
    missing = missing_sim_packages()
    if missing:
        print(
            f"roverd demo: the fake rover needs the simulator's packages ({', '.join(missing)} "
            f"missing): {install_hint('sim')}",
            file=sys.stderr,
        )
        return 2
    log_dir = args.log_dir.resolve()
    log_dir.mkdir(parents=True, exist_ok=True)
    started = time.time() - 1.0
    stamp = time.strftime("%Y%m%dT%H%M%S")
    log_path = log_dir / f"roverd-{stamp}.log"
    keep = {"log": {"directory": str(log_dir)}}
    console: subprocess.Popen[str] | None = None
    with (
        log_path.open("w") as log_file,
        fake_rover(keep, "demo", args.scenario, log_file, args.port) as rover,
    ):
        print(f"fake rover: NAV420 at {rover.info['nav420']}, Maestro at {rover.info['maestro']}")
        print(f"roverd: Zenoh on tcp/127.0.0.1:{rover.port}", flush=True)
        try:
            if args.console:
                console = start_console(rover.port, args.console_port, log_file)
                print(f"console: http://127.0.0.1:{args.console_port}/", flush=True)
            wait_for_rover(rover.gs, 20.0)
            if args.seconds > 0:
                drive_mission(rover.gs, args.seconds)
            status = rover.gs.latest("status", 3.0)
            if status:
                print(format_status(status))
            if console is not None or args.stay:
                rover.gs.release()  # so that the console's operator can take control
                print("the rover stays up; Ctrl-C ends the demo", flush=True)
                wait_for_ctrl_c()
        finally:
            if console is not None:
                stop(console)
        code = stop(rover.daemon)
    print(f"roverd exited with {code}; the last lines of its log ({log_path}):")
    for line in log_path.read_text().splitlines()[-5:]:
        print("  " + line)
    # the full path: it runs as printed from a shell where the venv is not activated
    report = Path(sys.executable).parent / "roverd-report"
    for path in flight_logs(log_dir, started):
        print(f"flight log: {path}")
        print(f"  figures:  {report} {path} --out {path.with_suffix('')}-report/")
    return 0 if code == 0 else 1
