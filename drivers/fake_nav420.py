"""A fake NAV420: a real backend that speaks the unit's bytes, not a mock.

It is given the vehicle state to report (:meth:`FakeNav420.set_sample`) and
the time (:meth:`FakeNav420.output`, called often by its owner), emits packets
at its configured rate, paced to the line's baud rate (10 bit times per byte),
and answers ping, poll and set/write-field like the unit. Faults it can be
told to inject: a garbage burst, dropped bytes, corrupt checksums (a
fraction of packets), silence, and status bits raised.

No I/O and no clock of its own: the owner moves the bytes and says what time
it is, so the same fake serves a pseudo-terminal and a test's byte buffer.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, replace

from roverd.drivers.nav420 import (
    FIELD_PACKET_TYPE,
    FIELD_RATE_DIVIDER,
    RATE_DIVIDERS,
    Nav420Status,
    NavSample,
    encode_nav_packet,
)
from roverd.drivers.nav420_device import (
    Nav420CommandParser,
    Nav440CommandParser,
    PingCommand,
    PollCommand,
    SetFieldsCommand,
)
from roverd.drivers.nav440 import encode_n0_packet, encode_ping440

MAX_QUEUE_BYTES = 4096  # a real unit would overrun its transmit buffer; so does this one


@dataclass
class FakeNav420Faults:
    silent: bool = False
    drop_byte_probability: float = 0.0
    corrupt_checksum_fraction: float = 0.0
    status_bits: int = 0
    garbage_pending: int = 0  # bytes of garbage to send before the next packet


class FakeNav420:
    def __init__(
        self,
        baud: int = 57600,
        rate_hz: float = 100.0,
        framing: str = "nav420",
        seed: int = 0,
    ) -> None:
        self.baud = baud
        self.rate_hz = rate_hz
        self.framing = framing
        # the continuous packet, as its framing names it: 'N' (0x4E) or 'N0' (0x4E30)
        self.nav_packet_type = "N0" if framing == "nav440" else "N"
        self.packet_type = self.nav_packet_type
        self.faults = FakeNav420Faults()
        self._rng = random.Random(seed)
        self._parser = Nav440CommandParser() if framing == "nav440" else Nav420CommandParser()
        self._sample: NavSample | None = None
        self._queue = bytearray()
        self._wire_s = 0.0  # when the first queued byte has finished on the wire, less one byte
        self._next_packet_s: float | None = None
        self.packets_sent = 0
        self.bytes_sent = 0
        self.commands_received: list[object] = []

    # -- what the owner tells it ---------------------------------------------------------

    def set_sample(self, sample: NavSample) -> None:
        self._sample = sample

    def inject_garbage(self, n_bytes: int) -> None:
        self.faults.garbage_pending += n_bytes

    def receive(self, data: bytes, now_s: float) -> None:
        """Bytes from the host: commands are acted on at once."""
        for command in self._parser.feed(data):
            self.commands_received.append(command)
            if isinstance(command, PingCommand):
                reply = encode_ping440() if self.framing == "nav440" else b"\x55\x55PK"
                self._enqueue(reply, now_s)
            elif isinstance(command, PollCommand):
                if command.packet_type == self.nav_packet_type:
                    self._enqueue_packet(now_s, polled=True)
            elif isinstance(command, SetFieldsCommand):
                self._apply_fields(command)

    def _apply_fields(self, command: SetFieldsCommand) -> None:
        for field_id, value in command.fields:
            if field_id == FIELD_RATE_DIVIDER and value in RATE_DIVIDERS:
                self.rate_hz = RATE_DIVIDERS[value]
                self._next_packet_s = None
            elif field_id == FIELD_PACKET_TYPE:
                self.packet_type = _packet_type_name(value, two_bytes=self.framing == "nav440")

    # -- what it sends -------------------------------------------------------------------

    @property
    def byte_time_s(self) -> float:
        return 10.0 / self.baud

    def output(self, now_s: float) -> bytes:
        """The bytes whose time on the wire has come by ``now_s``."""
        self._schedule_packets(now_s)
        if not self._queue:
            return b""
        n = min(len(self._queue), int((now_s - self._wire_s) / self.byte_time_s))
        if n <= 0:
            return b""
        self._wire_s += n * self.byte_time_s
        out = bytes(self._queue[:n])
        del self._queue[:n]
        self.bytes_sent += n
        return out

    def _schedule_packets(self, now_s: float) -> None:
        if self.rate_hz <= 0.0:
            self._next_packet_s = None
            return
        period = 1.0 / self.rate_hz
        if self._next_packet_s is None:
            self._next_packet_s = now_s
        while self._next_packet_s <= now_s:
            self._enqueue_packet(self._next_packet_s)
            self._next_packet_s += period
            if self._next_packet_s < now_s - period:
                self._next_packet_s = now_s  # the owner stalled: do not burst

    def _enqueue_packet(self, now_s: float, polled: bool = False) -> None:
        if self._sample is None or self.faults.silent:
            return
        if self.packet_type != self.nav_packet_type and not polled:
            return
        if self.faults.garbage_pending:
            garbage = bytes(self._rng.getrandbits(8) for _ in range(self.faults.garbage_pending))
            self.faults.garbage_pending = 0
            self._enqueue(garbage, now_s)
        sample = self._sample
        if self.faults.status_bits:
            sample = replace(
                sample, status=Nav420Status(sample.status.raw | self.faults.status_bits)
            )
        packet = bytearray(
            encode_n0_packet(sample) if self.framing == "nav440" else encode_nav_packet(sample)
        )
        if self._rng.random() < self.faults.corrupt_checksum_fraction:
            packet[-1] ^= 0x5A
        if self.faults.drop_byte_probability:
            packet = bytearray(
                b for b in packet if self._rng.random() >= self.faults.drop_byte_probability
            )
        self._enqueue(bytes(packet), now_s)
        self.packets_sent += 1

    def _enqueue(self, data: bytes, now_s: float) -> None:
        if len(self._queue) + len(data) > MAX_QUEUE_BYTES:
            return
        if not self._queue:
            self._wire_s = max(self._wire_s, now_s)  # an idle line starts sending now
        self._queue += data


def _packet_type_name(value: int, *, two_bytes: bool) -> str:
    """A packet-type field's value as its ASCII name: ``00 'N'`` or ``'N' '0'``."""
    return value.to_bytes(2, "big").decode("latin-1") if two_bytes else chr(value & 0xFF)
