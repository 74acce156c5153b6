"""systemd notification (READY, WATCHDOG, STOPPING) written to $NOTIFY_SOCKET directly.

About 25 lines instead of a dependency; errors are counted, never raised
into the loop (a lost notification must not stop the rover).
"""

from __future__ import annotations

import os
import socket


class Notifier:
    def __init__(self, address: str | None = None, watchdog_usec: str | None = None) -> None:
        self._address = address if address is not None else os.environ.get("NOTIFY_SOCKET", "")
        usec = watchdog_usec if watchdog_usec is not None else os.environ.get("WATCHDOG_USEC", "")
        # ping at half the watchdog period, as sd_watchdog_enabled(3) advises
        self.ping_interval_s = int(usec) / 2e6 if usec.isdigit() and int(usec) > 0 else None
        self._next_ping_s = 0.0
        self.errors = 0

    @property
    def enabled(self) -> bool:
        return bool(self._address)

    def notify(self, message: str) -> None:
        if not self._address:
            return
        address = "\0" + self._address[1:] if self._address.startswith("@") else self._address
        try:
            with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
                sock.connect(address)
                sock.sendall(message.encode())
        except OSError:
            self.errors += 1

    def ready(self) -> None:
        self.notify("READY=1")

    def stopping(self) -> None:
        self.notify("STOPPING=1")

    def healthy_tick(self, now_s: float) -> None:
        """Call after a tick that completed: pings the watchdog when due."""
        if self.ping_interval_s is None or now_s < self._next_ping_s:
            return
        self._next_ping_s = now_s + self.ping_interval_s
        self.notify("WATCHDOG=1")
