"""The Maestro on a serial port: stream targets, poll the error register, reconnect.

Targets go out as one set-multiple-targets command when the channels are
consecutive and the device is a Mini Maestro, as set-target commands
otherwise. The error register is polled at a low rate (one request
outstanding at a time) so that a latched serial timeout, which means the
Maestro's own dead-man's switch fired, is seen and counted.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from roverd.drivers.maestro import MaestroEncoder, MaestroErrors, decode_u16_reply
from roverd.drivers.serial_link import Opener, ReconnectingSerial, open_serial


@dataclass(frozen=True, slots=True)
class MaestroHealth:
    connected: bool
    last_errors: int
    errors_seen: int
    serial_timeouts_seen: int
    error_polls_unanswered: int
    writes: int
    reconnects: int
    last_error: str


class MaestroLink:
    def __init__(
        self,
        port: str,
        baud: int = 115200,
        *,
        encoder: MaestroEncoder | None = None,
        use_set_multiple: bool = True,
        error_poll_period_s: float = 0.5,
        opener: Opener = open_serial,
    ) -> None:
        self.serial = ReconnectingSerial(port, baud, opener=opener)
        self.encoder = encoder or MaestroEncoder()
        self._use_multiple = use_set_multiple
        self._poll_period_s = error_poll_period_s
        self._next_poll_s = 0.0
        self._awaiting_reply = False
        self._reply = bytearray()
        self.last_errors = MaestroErrors(0)
        self.errors_seen = MaestroErrors(0)  # every bit any poll has returned
        self.serial_timeouts_seen = 0
        self.unanswered_polls = 0
        self.writes = 0

    def encode_targets(self, targets: Mapping[int, int]) -> bytes:
        channels = sorted(targets)
        consecutive = channels == list(range(channels[0], channels[0] + len(channels)))
        if self._use_multiple and consecutive and len(channels) > 1:
            return self.encoder.set_multiple_targets(channels[0], [targets[c] for c in channels])
        return b"".join(self.encoder.set_target(c, targets[c]) for c in channels)

    def write_targets(self, targets: Mapping[int, int], now_s: float) -> bool:
        """Send quarter-microsecond targets; False when the port is down."""
        if self.serial.ensure_open(now_s):
            self._awaiting_reply = False
            self._reply.clear()
        if not self.serial.connected or not targets:
            return False
        data = self.encode_targets(targets)
        ok = self.serial.write(data, now_s) == len(data)
        self.writes += ok
        return ok

    def service(self, now_s: float) -> None:
        """Read replies and keep the error register polled (call once per tick)."""
        self.serial.ensure_open(now_s)
        self._reply += self.serial.read_available(now_s)
        if self._awaiting_reply and len(self._reply) >= 2:
            self.last_errors = MaestroErrors(decode_u16_reply(bytes(self._reply[:2])))
            del self._reply[:2]
            self._awaiting_reply = False
            self.errors_seen |= self.last_errors
            if self.last_errors & MaestroErrors.SERIAL_TIMEOUT:
                self.serial_timeouts_seen += 1
        if now_s >= self._next_poll_s and self.serial.connected:
            if self._awaiting_reply:
                self.unanswered_polls += 1
                self._reply.clear()
            self._awaiting_reply = self.serial.write(self.encoder.get_errors(), now_s) > 0
            self._next_poll_s = now_s + self._poll_period_s

    def go_home(self, now_s: float) -> None:
        self.serial.write(self.encoder.go_home(), now_s)

    @property
    def connected(self) -> bool:
        return self.serial.connected

    def health(self) -> MaestroHealth:
        counters = self.serial.counters
        return MaestroHealth(
            connected=self.serial.connected,
            last_errors=int(self.last_errors),
            errors_seen=int(self.errors_seen),
            serial_timeouts_seen=self.serial_timeouts_seen,
            error_polls_unanswered=self.unanswered_polls,
            writes=self.writes,
            reconnects=max(0, counters.opens - 1),
            last_error=counters.last_error,
        )

    def close(self) -> None:
        self.serial.close()
