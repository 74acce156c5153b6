"""The device side of the NAV420 and NAV440 protocols: what a unit makes of the host's commands.

Sans-I/O like the host side (``roverd.drivers.nav420``, ``roverd.drivers.nav440``);
the fake NAV420 uses it. Each parser understands only its own framing, as a real
unit does: a NAV440 ignores 400-series bytes, so a host that configures it in the
wrong framing is seen to get nothing.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass

from roverd.drivers.nav420 import HEADER, checksum16
from roverd.drivers.nav440 import crc16_ccitt


@dataclass(frozen=True, slots=True)
class PingCommand:
    pass


@dataclass(frozen=True, slots=True)
class PollCommand:
    packet_type: str


@dataclass(frozen=True, slots=True)
class SetFieldsCommand:
    fields: tuple[tuple[int, int], ...]
    permanent: bool


Nav420Command = PingCommand | PollCommand | SetFieldsCommand


def _field_pairs(body: bytes) -> tuple[tuple[int, int], ...]:
    """``count U1, (id U2, value U2) x count``, the set/write-fields payload of both framings."""
    return tuple(
        (
            int.from_bytes(body[1 + 4 * i : 3 + 4 * i], "big"),
            int.from_bytes(body[3 + 4 * i : 5 + 4 * i], "big"),
        )
        for i in range(body[0])
    )


NEED_MORE = None  # _frame_at_header: the frame is not complete yet
FALSE_HEADER = (0, None)  # _frame_at_header: not a command here; skip one byte


class _CommandParser(ABC):
    """Host-to-unit commands from a byte stream: garbage is skipped and counted.

    The framing's subclass says, for a buffer that starts with the header, how
    long the command there is and what it means (:meth:`_frame_at_header`).
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.rejected_bytes = 0

    def feed(self, data: bytes) -> Iterator[Nav420Command]:
        self._buf += data
        while (command := self._next()) is not None:
            yield command

    @abstractmethod
    def _frame_at_header(self, buf: bytearray) -> tuple[int, Nav420Command | None] | None:
        """The command at the header: its size and meaning, NEED_MORE or FALSE_HEADER."""

    def _drop(self, n: int) -> None:
        del self._buf[:n]
        self.rejected_bytes += n

    def _next(self) -> Nav420Command | None:
        buf = self._buf
        while True:
            start = buf.find(HEADER)
            if start < 0:
                self._drop(len(buf) - (1 if buf.endswith(b"\x55") else 0))
                return None
            self._drop(start)
            found = self._frame_at_header(buf)
            if found is None:
                return None
            size, command = found
            if command is None:
                self._drop(1)
                continue
            del buf[:size]
            return command


class Nav420CommandParser(_CommandParser):
    """400-series commands: ping, poll, set/write fields (sum checksum, no length byte)."""

    def _frame_at_header(self, buf: bytearray) -> tuple[int, Nav420Command | None] | None:
        if len(buf) < 4:
            return NEED_MORE
        kind = bytes(buf[2:4])
        if kind == b"PK":
            return 4, PingCommand()
        if kind == b"GP":
            size = 4 + 1 + 2
        elif kind in (b"SF", b"WF"):
            if len(buf) < 5:
                return NEED_MORE
            size = 4 + 1 + 4 * buf[4] + 2
        else:
            return FALSE_HEADER
        if len(buf) < size:
            return NEED_MORE
        if checksum16(buf[2 : size - 2]) != int.from_bytes(buf[size - 2 : size], "big"):
            return FALSE_HEADER
        body = bytes(buf[4 : size - 2])
        if kind == b"GP":
            return size, PollCommand(chr(body[0]))
        return size, SetFieldsCommand(_field_pairs(body), permanent=kind == b"WF")


class Nav440CommandParser(_CommandParser):
    """Host-to-unit commands in the 440 framing (type U2, length U1, payload, CRC-16):
    ``PK``, ``GP`` (a two-byte packet type), ``SF``/``WF``; anything else, or a frame
    whose CRC or length is wrong, is skipped and counted."""

    def _frame_at_header(self, buf: bytearray) -> tuple[int, Nav420Command | None] | None:
        if len(buf) < 5:
            return NEED_MORE
        kind, length = bytes(buf[2:4]), buf[4]
        if not _plausible_440_command(kind, length):
            return FALSE_HEADER
        size = 5 + length + 2
        if len(buf) < size:
            return NEED_MORE
        if crc16_ccitt(buf[2 : size - 2]) != int.from_bytes(buf[size - 2 : size], "big"):
            return FALSE_HEADER
        body = bytes(buf[5 : size - 2])
        if kind == b"PK":
            return size, PingCommand()
        if kind == b"GP":
            return size, PollCommand(body.decode("latin-1"))
        return size, SetFieldsCommand(_field_pairs(body), permanent=kind == b"WF")


def _plausible_440_command(kind: bytes, length: int) -> bool:
    if kind == b"PK":
        return length == 0
    if kind == b"GP":
        return length == 2
    if kind in (b"SF", b"WF"):
        return length >= 5 and (length - 1) % 4 == 0
    return False
