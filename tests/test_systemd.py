"""The unit file is what the daemon expects; the notifier speaks sd_notify on a real socket."""

from __future__ import annotations

import configparser
import re
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from roverd.loop.watchdog import Notifier
from roverd.tools.ground import GroundStation, client_config
from tools.dev import sandbox

from .daemons import hil_daemon

UNIT = Path(__file__).resolve().parent.parent / "systemd/roverd.service"
EXPOSURE_BAR = 2.5


def test_unit_file_runs_the_daemon_with_notify_and_watchdog() -> None:
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.optionxform = str  # type: ignore[assignment,method-assign]
    unit.read(UNIT)
    service = unit["Service"]
    assert service["Type"] == "notify"
    assert service["ExecStart"].endswith("roverd --config /etc/roverd/rover.toml")
    assert "check-config" in service["ExecStartPre"]
    assert float(service["WatchdogSec"].rstrip("s")) >= 1.0
    assert service["KillSignal"] == "SIGTERM"
    # real time through resource limits, not capabilities (docs/deploying.md, "Real time
    # without capabilities")
    assert service["AmbientCapabilities"] == "" and service["CapabilityBoundingSet"] == ""
    assert service["LimitRTPRIO"] == "50" and service["LimitMEMLOCK"] == "infinity"
    assert "RestrictRealtime" not in service  # it would forbid SCHED_FIFO
    assert service["DevicePolicy"] == "closed"
    assert service["LoadCredential"].startswith("rover.key:")


def _exposure() -> float:
    result = subprocess.run(
        ["systemd-analyze", "security", "--offline=yes", str(UNIT)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    match = re.search(r"Overall exposure level for \S+: ([0-9.]+)", result.stdout)
    assert match, result.stdout + result.stderr
    return float(match.group(1))


@pytest.mark.skipif(
    shutil.which("systemd-analyze") is None,
    reason="systemd-analyze not installed (Debian: apt-get install systemd)",
)
def test_unit_exposure_is_at_most_2_5() -> None:
    assert _exposure() <= EXPOSURE_BAR


SANDBOX_WHY = sandbox.available()

PROBE = """
import ctypes, errno, os, socket
import numpy, zenoh, mujoco, cryptography.x509, pydantic, orjson  # the heavy native modules
libc = ctypes.CDLL(None, use_errno=True)
libc.mmap.restype = ctypes.c_void_p
libc.mmap.argtypes = (ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int, ctypes.c_int, ctypes.c_int,
                      ctypes.c_long)
wx = libc.mmap(None, 4096, 7, 0x22, -1, 0)  # PROT_READ|WRITE|EXEC, MAP_PRIVATE|ANONYMOUS
print("wx", "refused" if wx in (None, ctypes.c_void_p(-1).value) else "allowed")
try:
    socket.socket(socket.AF_PACKET, socket.SOCK_RAW)
    print("packet allowed")
except OSError as err:
    print("packet", errno.errorcode[err.errno])
os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))  # allowed back by the unit
print("sched ok")
print("munlockall", libc.munlockall())  # @memlock: mlockall's group
try:
    os.setpriority(os.PRIO_PROCESS, 0, 1)
    print("setpriority allowed")
except OSError as err:
    print("setpriority", errno.errorcode[err.errno])
"""


@pytest.mark.skipif(bool(SANDBOX_WHY), reason=SANDBOX_WHY or "-")
def test_the_units_seccomp_lines_refuse_what_they_say_and_let_numpy_mujoco_zenoh_load() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "tools.dev.sandbox", "--", sys.executable, "-c", PROBE],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    lines = result.stdout.split("\n")
    assert "wx refused" in lines  # MemoryDenyWriteExecute
    assert "packet EAFNOSUPPORT" in lines  # RestrictAddressFamilies
    assert "sched ok" in lines and "munlockall 0" in lines
    assert "setpriority EPERM" in lines  # the rest of @resources is filtered


@pytest.mark.slow
@pytest.mark.skipif(bool(SANDBOX_WHY), reason=SANDBOX_WHY or "-")
def test_the_daemon_drives_under_the_units_seccomp_lines(tmp_path: Path) -> None:
    """The real daemon on the HIL rig, inside the unit's system-call filter, W+X ban and
    address families: it comes up, talks Zenoh, and drives."""
    wrapper = [sys.executable, "-m", "tools.dev.sandbox", "--"]
    with (
        hil_daemon(tmp_path, wrapper=wrapper) as hil,
        GroundStation(
            "max1", [], "laptop", config=client_config([f"tcp/127.0.0.1:{hil.port}"])
        ) as gs,
    ):
        end = time.monotonic() + 30
        status = None
        while time.monotonic() < end:
            assert hil.daemon.poll() is None, hil.log()
            status = gs.latest("status", 1.0)
            if status and not any(f.startswith("nav420") for f in status["failsafes"]):
                break
        assert status is not None, hil.log()
        assert gs.take().accepted
        assert gs.send({"type": "arm"}).accepted
        assert gs.send({"type": "mode", "mode": "MANUAL"}).accepted
        deadline = time.monotonic() + 5
        while hil.rig.fake_maestro.pulse_us(0) <= 1500.0 and time.monotonic() < deadline:
            gs.send({"type": "manual", "throttle": 0.3, "steer": 0.0})
            time.sleep(0.1)
        assert hil.rig.fake_maestro.pulse_us(0) > 1500.0
        hil.daemon.terminate()
        assert hil.daemon.wait(timeout=10) == 0


def test_notifier_sends_ready_and_rate_limited_watchdog(tmp_path: Path) -> None:
    path = tmp_path / "notify.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as server:
        server.bind(str(path))
        server.settimeout(2.0)
        notifier = Notifier(str(path), "1000000")  # WatchdogSec=1s: ping every 0.5 s
        notifier.ready()
        assert server.recv(64) == b"READY=1"
        for k in range(100):
            notifier.healthy_tick(k * 0.01)  # 1 s of ticks at 100 Hz
        server.settimeout(0.2)
        pings = []
        try:
            while True:
                pings.append(server.recv(64))
        except TimeoutError:
            pass
        assert pings == [b"WATCHDOG=1", b"WATCHDOG=1"]
        assert notifier.errors == 0


def test_notifier_without_socket_is_silent() -> None:
    notifier = Notifier("", "")
    notifier.ready()
    notifier.healthy_tick(1.0)
    assert not notifier.enabled and notifier.errors == 0


def test_published_schemas_are_current() -> None:
    from tools.dev.export_schemas import DOCS, rendered  # noqa: PLC0415

    for filename, text in rendered().items():
        assert (DOCS / filename).read_text() == text, (
            f"run python -m tools.dev.export_schemas ({filename})"
        )
