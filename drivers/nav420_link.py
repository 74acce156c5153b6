"""The NAV420 on a serial port: configure, read without blocking, report link health.

At (re)connect the unit is configured as a working driver does (quiet, poll
'N', poll 'N', packet type 'N', output rate) without waiting for an
acknowledgement, which the unit may not send: the configuration is confirmed
by the packets that then arrive at the configured rate.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from roverd.drivers.nav420 import (
    Nav420Decoder,
    NavSample,
    divider_for_rate,
    encode_poll,
    encode_set_packet_type,
    encode_set_rate,
)
from roverd.drivers.nav440 import Nav440Decoder, encode_configure440, nav_samples
from roverd.drivers.serial_link import Opener, ReconnectingSerial, open_serial

RATE_WINDOW_S = 1.0
NAV_PACKET_BYTES = 37  # an 'N' packet: header, type, 32 payload bytes, checksum
MAX_RAW_BYTES = 4096  # bytes kept between polls for the flight log (a tick reads ~40-80)


@dataclass(frozen=True, slots=True)
class Nav420Health:
    connected: bool
    age_of_last_sample_s: float  # inf before the first sample
    packet_rate_hz: float
    configured_rate_hz: float
    rate_confirmed: bool
    packets: int
    checksum_errors: int
    bytes_discarded: int
    reconnects: int
    last_error: str


class Nav420Link:
    def __init__(
        self,
        port: str,
        baud: int = 57600,
        *,
        framing: str = "nav420",
        rate_hz: float = 100.0,
        configure: bool = True,
        opener: Opener = open_serial,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        if framing not in ("nav420", "nav440"):
            raise ValueError(f"framing {framing!r}: 'nav420' or 'nav440'")
        self.serial = ReconnectingSerial(port, baud, opener=opener)
        self.framing = framing
        self.rate_hz = rate_hz
        self._divider = divider_for_rate(rate_hz)
        self._configure = configure
        self.decoder: Nav420Decoder | Nav440Decoder = (
            Nav440Decoder() if framing == "nav440" else Nav420Decoder()
        )
        self._clock_ns = clock_ns
        self._last_sample_s: float | None = None
        self._arrivals: deque[float] = deque()
        self._pending: list[NavSample] = []
        self._pending_ns: list[int] = []
        self._raw = bytearray()
        self.samples = 0
        self.last_raw = b""  # the bytes read since the poll before, for the flight log
        self.last_arrival_s = float("nan")  # when the newest sample of the last poll arrived
        self.last_arrivals_ns: list[int] = []  # arrival of each sample the last poll returned

    def fileno(self) -> int | None:
        return self.serial.fileno()

    def _configure_unit(self, now_s: float) -> None:
        if self.framing == "nav440":
            self.serial.write(encode_configure440(self._divider), now_s)
            return
        sequence = (
            encode_set_rate(0)
            + encode_poll("N")
            + encode_poll("N")
            + encode_set_packet_type("N")
            + encode_set_rate(self._divider)
        )
        self.serial.write(sequence, now_s)

    def pump(self, now_s: float) -> int | None:
        """Read and decode what has arrived (never blocks); hold the samples for ``poll``.

        A sample's arrival is the clock read right after the read that brought its
        last byte. Returns the newest held sample's arrival [ns], None when none is held.
        """
        if self.serial.ensure_open(now_s) and self._configure:
            self._configure_unit(now_s)
        data = self.serial.read_available(now_s)
        if data:
            arrived_ns = self._clock_ns()
            if len(self._raw) + len(data) <= MAX_RAW_BYTES:
                self._raw += data
            for sample in nav_samples(self.decoder.decode(data)):  # 'N1' included
                self._pending.append(sample)
                self._pending_ns.append(arrived_ns)
        return self._pending_ns[-1] if self._pending_ns else None

    def rest_of_frame_s(self) -> float:
        """The wire time of what the packet being received still lacks (0: none started).

        Bytes cannot come faster than the line's baud rate, so a waiting loop need not
        wake for each one of them (at 57600 baud an 'N' packet takes 6.4 ms).
        """
        if self.framing != "nav420":
            return 0.0
        buffered = self.decoder.buffered
        if buffered == 0 or buffered >= NAV_PACKET_BYTES:
            return 0.0
        return (NAV_PACKET_BYTES - buffered) * 10.0 / self.serial.baud

    def poll(self, now_s: float) -> list[NavSample]:
        """Every sample decoded since the last call, oldest first (never blocks)."""
        self.pump(now_s)
        samples, arrivals = self._pending, self._pending_ns
        self._pending, self._pending_ns = [], []
        self.last_raw = bytes(self._raw)
        self._raw.clear()
        self.last_arrivals_ns = arrivals
        if not samples:
            return []
        self.last_arrival_s = arrivals[-1] / 1e9
        for arrived in arrivals:
            self._arrivals.append(arrived / 1e9)
        self._last_sample_s = self.last_arrival_s
        self.samples += len(samples)
        return samples

    def _packet_rate(self, now_s: float) -> float:
        while self._arrivals and self._arrivals[0] < now_s - RATE_WINDOW_S:
            self._arrivals.popleft()
        return len(self._arrivals) / RATE_WINDOW_S

    def health(self, now_s: float) -> Nav420Health:
        rate = self._packet_rate(now_s)
        age = float("inf") if self._last_sample_s is None else max(0.0, now_s - self._last_sample_s)
        counters = self.serial.counters
        return Nav420Health(
            connected=self.serial.connected,
            age_of_last_sample_s=age,
            packet_rate_hz=rate,
            configured_rate_hz=self.rate_hz,
            rate_confirmed=abs(rate - self.rate_hz) <= 0.2 * self.rate_hz,
            packets=self.samples,
            checksum_errors=self.decoder.checksum_errors,
            bytes_discarded=self.decoder.bytes_discarded,
            reconnects=max(0, counters.opens - 1),
            last_error=counters.last_error,
        )

    def close(self) -> None:
        self.serial.close()
