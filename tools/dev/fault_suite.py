"""Fault injection, end to end: real roverd, real pseudo-terminals, Zenoh on loopback.

Each case starts the HIL rig and a roverd process, drives the rover in AUTO
from a ground station, injects one fault, and measures the time until the
expected safe state is reached (the Maestro's pulses as the fake receives
them, and the rover's mode from its telemetry). Then the daemon is stopped
and its flight log read back: the ticks before the fault must all be there.

    python -m tools.dev.fault_suite [--only CASE ...]

prints one table: case, expected state, time taken (and its bar), data lost.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from roverd.config import deep_merge
from roverd.log.flightlog_reader import read_log
from roverd.tomlwrite import dumps
from roverd.tools.demo import free_port
from roverd.tools.ground import GroundError, GroundStation, client_config
from roverd.tools.hil import HilRig

NEUTRAL_US = 1500.0


@dataclass
class Row:
    case: str
    expected: str
    taken_s: float | None
    limit_s: float
    data_lost_ticks: int
    passed: bool
    detail: str = ""


class Harness:
    def __init__(self, directory: Path, maestro_timeout_s: float = 0.5) -> None:
        self.directory = directory
        self.rig = HilRig(directory, maestro_timeout_s=maestro_timeout_s)
        self._stop = [False]
        self._rig_thread = threading.Thread(
            target=self.rig.run, args=(None, self._stop), daemon=True
        )
        self._rig_thread.start()
        self.port = free_port()
        data = deep_merge(
            tomllib.loads(self.rig.config_path.read_text()),
            {
                "zenoh": {"listen": [f"tcp/127.0.0.1:{self.port}"], "connect": [], "lease_s": 1.0},
                "loop": {"realtime_priority": 0, "lock_memory": False},
            },
        )
        self.config = directory / "daemon.toml"
        self.config.write_text(dumps(data))
        self.daemon = self.start_daemon()
        self.gs = GroundStation("max1", [], "suite", config=self.client(), take_control=True)
        self.telemetry: dict[str, Any] = {}
        self.gs.subscribe("telemetry", self.telemetry.update)
        self._driving = threading.Event()
        self._driver: threading.Thread | None = None

    def client(self) -> Any:
        return client_config([f"tcp/127.0.0.1:{self.port}"])

    def start_daemon(self) -> subprocess.Popen[bytes]:
        log = (self.directory / "roverd.log").open("ab")
        return subprocess.Popen(
            [sys.executable, "-m", "roverd.cli", "--config", str(self.config)],
            stdout=log,
            stderr=log,
        )

    def wait(self, predicate: Callable[[], bool], timeout_s: float) -> float | None:
        start = time.monotonic()
        while not predicate():
            if time.monotonic() - start > timeout_s:
                return None
            time.sleep(0.005)
        return time.monotonic() - start

    def healthy(self) -> bool:
        t = self.telemetry
        return bool(t) and not any(f.startswith(("nav420", "maestro")) for f in t["failsafes"])

    def drive(self, speed: float = 1.0, heading: float = 0.3) -> None:
        assert self.wait(self.healthy, 20.0) is not None, "rover did not come up"
        assert self.gs.send({"type": "arm"}).accepted
        assert self.gs.send({"type": "mode", "mode": "AUTO"}).accepted
        self._driving.set()

        def loop() -> None:
            while self._driving.is_set():
                with contextlib.suppress(GroundError):
                    self.gs.send({"type": "drive", "speed_m_s": speed, "heading_rad": heading})
                time.sleep(0.1)

        self._driver = threading.Thread(target=loop, daemon=True)
        self._driver.start()
        assert self.wait(lambda: self.rig.fake_maestro.pulse_us(0) > 1550.0, 5.0) is not None

    def stop_driving(self) -> None:
        self._driving.clear()
        if self._driver is not None:
            self._driver.join(timeout=3)

    def neutral(self) -> bool:
        return all(self.rig.fake_maestro.pulse_us(c) == NEUTRAL_US for c in range(4))

    def in_mode(self, mode: str) -> Callable[[], bool]:
        return lambda: self.telemetry.get("mode") == mode

    def stop_daemon(self) -> int | None:
        if self.daemon.poll() is None:
            self.daemon.send_signal(signal.SIGTERM)
            try:
                return self.daemon.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.daemon.kill()
        return self.daemon.wait()

    def close(self) -> None:
        self.stop_driving()
        self.gs.close()
        self.stop_daemon()
        self._stop[0] = True
        self._rig_thread.join(timeout=5)
        self.rig.close()

    def ticks_lost_before(self, fault_mono_s: float, rate_hz: float = 100.0) -> int:
        """Ticks missing from the flight log between its first tick and the fault.

        Gaps inside the log count by tick number; a missing tail counts by the
        time from the last logged tick to the fault (one period of slack).
        """
        ticks = []
        for path in sorted((self.directory / "logs").glob("*.mcap")):
            ticks += read_ticks(path)
        before = sorted((t, mono) for t, mono in ticks if mono < fault_mono_s)
        if not before:
            return -1
        numbers = {t for t, _ in before}
        interior = (before[-1][0] - before[0][0] + 1) - len(numbers)
        tail = max(0, round((fault_mono_s - before[-1][1]) * rate_hz) - 1)
        return interior + tail


def read_ticks(path: Path) -> list[tuple[int, float]]:
    """(tick, t_s) of every tick record; a file cut short by kill -9 reads to its last one."""
    return [(rec["tick"], rec["t_s"]) for _topic, _t, rec in read_log(path, topics=["/tick"])]


# -- the cases ------------------------------------------------------------------------------


def case(name: str, expected: str, limit_s: float) -> Callable[..., Any]:
    def wrap(fn: Callable[[Harness], tuple[float | None, str]]) -> Callable[[Path], Row]:
        def run(directory: Path) -> Row:
            h = Harness(directory)
            lost = -1
            try:
                h.drive()
                fault_mono = time.monotonic()
                taken, detail = fn(h)
                h.stop_driving()
                h.stop_daemon()
                lost = h.ticks_lost_before(fault_mono)
            except AssertionError as err:
                taken, detail = None, f"setup failed: {err}"
            finally:
                h.close()
            ok = taken is not None and taken <= limit_s and lost == 0
            return Row(name, expected, taken, limit_s, lost, ok, detail)

        run.__name__ = name
        CASES[name] = run
        return run

    return wrap


CASES: dict[str, Callable[[Path], Row]] = {}


@case("nav420 silent", "neutral pulses, HOLD", 0.5)
def _silent(h: Harness) -> tuple[float | None, str]:
    h.rig.fake_nav.faults.silent = True
    return h.wait(h.neutral, 2.0), ""


@case("nav420 garbage burst (300 B)", "keeps driving, bytes counted", 1.0)
def _garbage(h: Harness) -> tuple[float | None, str]:
    h.rig.fake_nav.inject_garbage(300)
    time.sleep(1.0)
    ok = h.telemetry.get("mode") == "AUTO" and not h.neutral()
    return (1.0 if ok else None), f"mode {h.telemetry.get('mode')}"


@case("nav420 checksum errors at 10%", "keeps driving, errors counted", 2.0)
def _checksums(h: Harness) -> tuple[float | None, str]:
    h.rig.fake_nav.faults.corrupt_checksum_fraction = 0.1
    time.sleep(2.0)
    status = h.gs.latest("status", 2.0) or {}
    errors = status.get("nav420", {}).get("checksum_errors", 0)
    ok = h.telemetry.get("mode") == "AUTO" and errors > 5
    return (2.0 if ok else None), f"{errors} checksum errors counted"


@case("nav420 status: invalid solution", "neutral pulses, HOLD", 0.5)
def _invalid(h: Harness) -> tuple[float | None, str]:
    h.rig.fake_nav.faults.status_bits = 1 << 8
    return h.wait(h.neutral, 2.0), ""


@case("nav420 unplugged and replugged", "neutral, HOLD; link back, stays HOLD", 0.5)
def _nav_replug(h: Harness) -> tuple[float | None, str]:
    h.rig.nav_device.unplug()
    taken = h.wait(h.neutral, 2.0)
    time.sleep(0.5)
    h.rig.nav_device.replug()
    back = h.wait(h.healthy, 8.0)
    stays = h.telemetry.get("mode") == "HOLD"
    return (taken if back is not None and stays else None), f"link back after {back} s"


@case("maestro unplugged and replugged", "HOLD; link back", 0.5)
def _servo_replug(h: Harness) -> tuple[float | None, str]:
    h.rig.maestro_device.unplug()
    taken = h.wait(h.in_mode("HOLD"), 2.0)
    h.rig.maestro_device.replug()
    back = h.wait(h.healthy, 8.0)
    return (taken if back is not None else None), f"link back after {back} s"


@case("command flood (1,000/s)", "flood refused, operator still obeyed", 3.0)
def _flood(h: Harness) -> tuple[float | None, str]:
    flooder = GroundStation("max1", [], "flooder", timeout_s=0.2, config=h.client())
    end = time.monotonic() + 2.0
    sent = 0
    payload = b'{"schema": 1, "command": {"type": "arm"}}'
    while time.monotonic() < end:
        for _ in range(10):
            flooder.session.get("rover/max1/cmd/flooder", payload=payload, timeout=0.2)
            sent += 1
        time.sleep(0.01)
    flooder.close()
    answer = h.gs.send({"type": "mode", "mode": "HOLD"})
    taken = h.wait(h.in_mode("HOLD"), 1.0)
    status = h.gs.latest("status", 2.0) or {}
    limited = status.get("counters", {}).get("commands_rate_limited", 0)
    ok = answer.accepted and taken is not None and limited > 0.5 * sent
    return (2.0 + (taken or 0.0) if ok else None), f"{sent} sent, {limited} rate limited"


def _operator_process(h: Harness) -> subprocess.Popen[bytes]:
    h.stop_driving()
    h.gs.release()  # the suite's station hands control to the operator's roverctl
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "roverd.tools.roverctl",
            "--connect",
            f"tcp/127.0.0.1:{h.port}",
            "--station",
            "laptop",
            "--take",
            "drive",
            "--speed",
            "1.0",
            "--heading",
            "20",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


@case("ground station killed", "HOLD", 1.0)
def _station_killed(h: Harness) -> tuple[float | None, str]:
    proc = _operator_process(h)
    try:
        if h.wait(lambda: h.telemetry.get("speed_cmd_m_s", 0) > 0.9, 8.0) is None:
            return None, "roverctl never drove"
        os.kill(proc.pid, signal.SIGKILL)
        return h.wait(h.in_mode("HOLD"), 3.0), ""
    finally:
        proc.kill()
        proc.wait()


@case("ground station partitioned (SIGSTOP)", "HOLD", 1.0)
def _station_stopped(h: Harness) -> tuple[float | None, str]:
    proc = _operator_process(h)
    try:
        if h.wait(lambda: h.telemetry.get("speed_cmd_m_s", 0) > 0.9, 8.0) is None:
            return None, "roverctl never drove"
        os.kill(proc.pid, signal.SIGSTOP)  # its socket stays open; its traffic stops
        return h.wait(h.in_mode("HOLD"), 3.0), ""
    finally:
        os.kill(proc.pid, signal.SIGCONT)
        proc.kill()
        proc.wait()


@case("kill -9 roverd", "Maestro timeout: channels home", 1.0)
def _kill9(h: Harness) -> tuple[float | None, str]:
    os.kill(h.daemon.pid, signal.SIGKILL)
    h.daemon.wait()
    taken = h.wait(h.neutral, 3.0)
    return taken, f"fake Maestro timed out: {h.rig.fake_maestro.timed_out}"


@case("SIGTERM roverd", "neutral pulses, exit 0", 2.0)
def _sigterm(h: Harness) -> tuple[float | None, str]:
    h.stop_driving()
    t0 = time.monotonic()
    h.daemon.send_signal(signal.SIGTERM)
    code = h.daemon.wait(timeout=10)
    taken = time.monotonic() - t0
    ok = code == 0 and h.neutral() and not h.rig.fake_maestro.timed_out
    return (taken if ok else None), f"exit code {code}"


CONFIG_ERRORS = {
    "unknown key": ("[controller.feedback]\nKp_sped = 1.0\n", "controller.feedback.Kp_sped"),
    "out of range": (
        "[controller.actuators]\nsteer_limit_rad = 3.0\n",
        "controller.actuators.steer_limit_rad",
    ),
    "wrong type": ('rate_hz = "fast"\n', "rate_hz"),
    "not TOML": ("rate_hz = = 3\n", "not valid TOML"),
    "missing certificate": (
        '[security]\nmode = "mtls"\noperators = ["a"]\n',
        "security.ca_certificate",
    ),
    "bad channel map": ("[maestro.rear_throttle]\nchannel = 0\n", "share a channel"),
}


def config_cases(directory: Path) -> list[Row]:
    rows = []
    for name, (text, needle) in CONFIG_ERRORS.items():
        path = directory / f"{name.replace(' ', '-')}.toml"
        path.write_text(text)
        t0 = time.monotonic()
        result = subprocess.run(
            [sys.executable, "-m", "roverd.cli", "--config", str(path)],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        taken = time.monotonic() - t0
        ok = result.returncode == 2 and needle in result.stderr
        rows.append(
            Row(
                f"config: {name}",
                f"exit 2 naming {needle}",
                taken,
                10.0,
                0,
                ok,
                result.stderr.strip().splitlines()[0] if result.stderr else "",
            )
        )
    return rows


def run_suite(only: list[str] | None = None) -> list[Row]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="roverd-faults-") as tmp:
        for i, (name, run) in enumerate(CASES.items()):
            if only and not any(o in name for o in only):
                continue
            directory = Path(tmp) / f"case-{i}"
            directory.mkdir()
            rows.append(run(directory))
        if not only or any("config" in o for o in only):
            rows += config_cases(Path(tmp))
    return rows


def table(rows: list[Row]) -> str:
    lines = [f"{'case':40} {'expected state':42} {'taken':>8} {'bar':>6} {'lost':>5}  result"]
    for r in rows:
        taken = "-" if r.taken_s is None else f"{r.taken_s:.3f}s"
        lost = "?" if r.data_lost_ticks < 0 else str(r.data_lost_ticks)
        verdict = "ok" if r.passed else "FAIL"
        lines.append(
            f"{r.case:40} {r.expected:42} {taken:>8} {r.limit_s:>5.1f}s {lost:>5}  "
            f"{verdict} {r.detail}"
        )
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--only", nargs="*", help="run only the cases whose names contain these")
    args = parser.parse_args()
    rows = run_suite(args.only)
    print(table(rows))
    return 0 if all(r.passed for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
