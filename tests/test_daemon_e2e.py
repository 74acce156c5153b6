"""The whole daemon: a real roverd process, real pseudo-terminals, Zenoh on loopback."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from roverd.log.flightlog_reader import read_log
from roverd.tools.ground import GroundStation, client_config
from roverd.tools.hil import HilRig

from .daemons import hil_daemon

pytestmark = pytest.mark.slow


@dataclass
class Running:
    rig: HilRig
    daemon: subprocess.Popen[bytes]
    gs: GroundStation
    port: int
    config: Path
    telemetry: dict[str, Any]


@pytest.fixture
def running(tmp_path: Path) -> Iterator[Running]:
    with (
        hil_daemon(tmp_path, {"zenoh": {"lease_s": 1.0}}, maestro_timeout_s=0.3) as hil,
        GroundStation(
            "max1",
            [],
            "test-station",
            config=client_config([f"tcp/127.0.0.1:{hil.port}"]),
            take_control=True,
        ) as gs,
    ):
        telemetry: dict[str, Any] = {}
        gs.subscribe("telemetry", telemetry.update)
        deadline = time.monotonic() + 20
        while not (telemetry and not any(f.startswith("nav420") for f in telemetry["failsafes"])):
            assert hil.daemon.poll() is None, hil.log()
            assert time.monotonic() < deadline, "rover did not come up"
            time.sleep(0.1)
        yield Running(hil.rig, hil.daemon, gs, hil.port, hil.config, telemetry)


def _stream(gs: GroundStation, command: dict[str, Any], seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        assert gs.send(command).accepted
        time.sleep(0.1)


def _wait(predicate: Any, timeout_s: float) -> float:
    start = time.monotonic()
    while not predicate():
        if time.monotonic() - start > timeout_s:
            raise AssertionError(f"not within {timeout_s} s")
        time.sleep(0.02)
    return time.monotonic() - start


def test_drive_in_auto_then_hold_when_the_operator_goes_quiet(running: Running) -> None:
    gs, t = running.gs, running.telemetry
    assert gs.send({"type": "arm"}).accepted
    assert gs.send({"type": "mode", "mode": "AUTO"}).accepted
    heading = math.radians(30.0)
    _stream(gs, {"type": "drive", "speed_m_s": 1.0, "heading_rad": heading}, 8.0)
    assert t["mode"] == "AUTO"
    assert abs(t["speed_m_s"] - 1.0) < 0.15
    assert abs(math.remainder(t["heading_rad"] - heading, math.tau)) < math.radians(5)
    # stop streaming: the 0.5 s command timeout puts the rover in HOLD, then it stops
    waited = _wait(lambda: t["mode"] == "HOLD", 3.0)
    assert waited < 1.5
    _wait(lambda: t["hold_stopped"], 10.0)
    assert abs(t["speed_m_s"]) < 0.15


def test_sigterm_writes_neutral_pulses_and_exits_cleanly(running: Running) -> None:
    gs = running.gs
    gs.send({"type": "arm"})
    gs.send({"type": "mode", "mode": "MANUAL"})
    _stream(gs, {"type": "manual", "throttle": 0.4, "steer": 0.2}, 1.0)
    assert running.rig.fake_maestro.pulse_us(0) > 1600
    running.daemon.send_signal(signal.SIGTERM)
    assert running.daemon.wait(timeout=10) == 0
    assert [running.rig.fake_maestro.pulse_us(c) for c in range(4)] == [1500.0] * 4
    assert not running.rig.fake_maestro.timed_out  # neutral came from roverd, not the backstop


def test_kill_9_is_caught_by_the_maestro_serial_timeout(running: Running) -> None:
    gs = running.gs
    gs.send({"type": "arm"})
    gs.send({"type": "mode", "mode": "MANUAL"})
    _stream(gs, {"type": "manual", "throttle": 0.5, "steer": 0.0}, 1.0)
    assert running.rig.fake_maestro.pulse_us(0) > 1600
    os.kill(running.daemon.pid, signal.SIGKILL)
    running.daemon.wait(timeout=5)
    waited = _wait(lambda: running.rig.fake_maestro.pulse_us(0) == 1500.0, 2.0)
    assert waited < 1.0  # the fake's timeout is 0.3 s
    assert running.rig.fake_maestro.timed_out


def test_roverctl_status_and_refusals(running: Running) -> None:
    base = [
        sys.executable,
        "-m",
        "roverd.tools.roverctl",
        "--connect",
        f"tcp/127.0.0.1:{running.port}",
        "--station",
        "cli",
    ]
    status = subprocess.run(
        [*base, "status"], capture_output=True, text=True, timeout=30, check=False
    )
    assert status.returncode == 0, status.stderr
    assert "mode DISARMED" in status.stdout and "nav420: connected True" in status.stdout
    # the test daemon asks for no real-time setting (tests/daemons.py): each reads as off
    process = next(line for line in status.stdout.splitlines() if "process:" in line)
    for name in ("SCHED_FIFO", "memory lock", "CPU pin", "wake-up latency"):
        assert f"{name} off" in process, process
    assert "refused" not in status.stdout
    published = running.gs.latest("status", timeout_s=3.0)
    assert published is not None
    assert {k: v["state"] for k, v in published["process"].items() if k != "gc_frozen"} == {
        "realtime": "off",
        "memory_locked": "off",
        "cpu_pinned": "off",
        "cpu_latency": "off",
    }
    # the fixture's station is in control: another is refused, and says by whom
    refused = subprocess.run(
        [*base, "mode", "AUTO"], capture_output=True, text=True, timeout=30, check=False
    )
    assert refused.returncode == 1 and "controlled by test-station" in refused.stderr
    assert running.gs.release().accepted
    try:
        refused = subprocess.run(
            [*base, "--take", "mode", "AUTO"],
            capture_output=True,
            text=True,
            timeout=30,
            check=False,
        )
        assert refused.returncode == 1 and "not armed" in refused.stderr
    finally:
        assert running.gs.take().accepted
    nosuch_cmd = [
        sys.executable,
        "-m",
        "roverd.tools.roverctl",
        "--rover",
        "nosuch",
        "--connect",
        f"tcp/127.0.0.1:{running.port}",
        "--timeout",
        "0.5",
        "arm",
    ]
    nosuch = subprocess.run(nosuch_cmd, capture_output=True, text=True, timeout=30, check=False)
    assert nosuch.returncode == 1 and "no such rover" in nosuch.stderr


def test_check_config_names_the_bad_key(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[controller.feedback]\nKp_speed = -1.0\n[zenoh]\nlisen = ["tcp/127.0.0.1:1"]\n')
    result = subprocess.run(
        [sys.executable, "-m", "roverd.cli", "check-config", str(bad)],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert result.returncode == 2
    assert "controller.feedback.Kp_speed" in result.stderr
    assert "zenoh.lisen" in result.stderr
    shipped = subprocess.run(
        [
            sys.executable,
            "-m",
            "roverd.cli",
            "check-config",
            str(Path(__file__).parent.parent / "config/rover.toml"),
        ],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    # the shipped config asks for mutual TLS with certificates a test host does not have
    assert shipped.returncode == 2 and "security.ca_certificate" in shipped.stderr
    demo = tmp_path / "demo.toml"
    demo.write_text('[security]\nmode = "none"\n')
    good = subprocess.run(
        [sys.executable, "-m", "roverd.cli", "check-config", str(demo)],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert good.returncode == 0 and "config OK" in good.stdout
    run_bad = subprocess.run(
        [sys.executable, "-m", "roverd.cli", "--config", str(bad)],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert run_bad.returncode == 2 and "Kp_speed" in run_bad.stderr


def test_the_daemons_flight_log_replays_bit_exact(running: Running) -> None:
    from roverd.log.flightlog_reader import load_log  # noqa: PLC0415
    from roverd.replay import replay_rover  # noqa: PLC0415

    gs = running.gs
    assert gs.send({"type": "arm"}).accepted
    assert gs.send({"type": "mode", "mode": "AUTO"}).accepted
    _stream(gs, {"type": "drive", "speed_m_s": 0.8, "heading_rad": 0.4}, 3.0)
    assert not gs.send_raw(b'{"schema": 1, "command": {"type": "warp"}}').accepted
    _stream(gs, {"type": "drive", "speed_m_s": 0.8, "heading_rad": -0.3}, 2.0)
    running.daemon.send_signal(signal.SIGTERM)
    assert running.daemon.wait(timeout=10) == 0
    (path,) = (running.rig.directory / "logs").glob("*.mcap")
    log = load_log(path)
    assert log.meta["source"] == "roverd" and len(log.ticks) > 400
    assert log.nav_raw and sum(len(c) for c in log.commands.values()) > 40
    # arm and AUTO may both be taken in between two ticks: HOLD is then only in a reply
    modes = {t["mode"] for t in log.ticks}
    modes |= {json.loads(c["reply"])["mode"] for cs in log.commands.values() for c in cs}
    assert {"DISARMED", "HOLD", "AUTO"} <= modes
    tick_times = {t["t_s"] for t in log.ticks}
    between = [c for cs in log.commands.values() for c in cs if c["t_s"] not in tick_times]
    assert between  # commands answered while the loop waited: the replay takes them in too
    result = replay_rover(log)
    assert result.ticks == len(log.ticks)
    assert result.identical, f"max difference {result.max_abs_difference}"
    # roverd-replay --json: stdout is the result alone, the replayed rover's log lines
    # (control taken, modes: this log has them) go to stderr
    replayed = subprocess.run(
        [sys.executable, "-m", "roverd.tools.replay_cli", str(path), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert replayed.returncode == 0, replayed.stderr
    assert json.loads(replayed.stdout)["identical"]
    assert "control taken" in replayed.stderr


def test_roverctl_record_writes_an_mcap_of_what_it_receives(
    running: Running, tmp_path: Path
) -> None:
    from roverd.log.flightlog_reader import read_log  # noqa: PLC0415

    out = tmp_path / "ground.mcap"
    cmd = [
        sys.executable,
        "-m",
        "roverd.tools.roverctl",
        "--connect",
        f"tcp/127.0.0.1:{running.port}",
        "--station",
        "recorder",
        "record",
        str(out),
        "--seconds",
        "2.5",
    ]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=False)
    assert result.returncode == 0, result.stderr
    topics = [topic for topic, _t, _r in read_log(out)]
    assert topics.count("/telemetry") > 50  # 50 Hz for 2.5 s, with margin
    assert topics.count("/status") >= 1
    # Foxglove's well-known pose with every telemetry message; the fix once the origin is known
    assert topics.count("/tf") == topics.count("/pose") == topics.count("/telemetry")
    assert topics.count("/fix") >= 1
    # compacted when it closed: the mcap library reads it through its index, CRCs checked
    from .test_flightlog_compact import assert_indexed  # noqa: PLC0415

    assert_indexed(out, len(topics))


def test_the_readme_demo_runs_and_leaves_nothing_behind(tmp_path: Path) -> None:
    # a temporary folder of its own: other runs on a shared machine come and go in /tmp
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    logs_dir = tmp_path / "logs"
    result = subprocess.run(
        [sys.executable, "-m", "roverd.cli", "demo", "--seconds", "12", "--log-dir", str(logs_dir)],
        capture_output=True,
        text=True,
        timeout=180,
        check=False,
        env={**os.environ, "TMPDIR": str(scratch)},
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "> arm: accepted" in result.stdout and "> mode PATH: accepted" in result.stdout
    assert "PATH " in result.stdout  # telemetry lines while following the path
    assert "roverd exited with 0" in result.stdout
    assert list(scratch.iterdir()) == []
    # the flight log is kept, and the demo says where and how to draw it
    logs = list(logs_dir.glob("*.mcap"))
    assert len(logs) == 1 and f"flight log: {logs[0]}" in result.stdout
    assert f"roverd-report {logs[0]}" in result.stdout
    assert any(topic == "/tick" for topic, _t, _r in read_log(logs[0]))
