"""The unit file is what the daemon expects; the notifier speaks sd_notify on a real socket."""

from __future__ import annotations

import configparser
import socket
from pathlib import Path

from roverd.watchdog import Notifier

UNIT = Path(__file__).resolve().parent.parent / "systemd/roverd.service"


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
    assert "CAP_SYS_NICE" in service["AmbientCapabilities"]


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
    from roverd.tools.export_schemas import DOCS, rendered  # noqa: PLC0415

    for filename, text in rendered().items():
        assert (DOCS / filename).read_text() == text, (
            f"run python -m roverd.tools.export_schemas ({filename})"
        )
