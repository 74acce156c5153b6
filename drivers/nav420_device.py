"""The device side of the NAV420 protocol: what the unit makes of the host's commands.

Sans-I/O like the host side (``roverd.drivers.nav420``); the fake NAV420 uses it.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

from roverd.drivers.nav420 import HEADER, checksum16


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


class Nav420CommandParser:
    """Host-to-unit commands: ping, poll, set/write fields; garbage is skipped and counted."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.rejected_bytes = 0

    def feed(self, data: bytes) -> Iterator[Nav420Command]:
        self._buf += data
        while (command := self._next()) is not None:
            yield command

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
            if len(buf) < 4:
                return None
            kind = bytes(buf[2:4])
            if kind == b"PK":
                del buf[:4]
                return PingCommand()
            if kind == b"GP":
                size = 4 + 1 + 2
            elif kind in (b"SF", b"WF"):
                if len(buf) < 5:
                    return None
                size = 4 + 1 + 4 * buf[4] + 2
            else:
                self._drop(1)
                continue
            if len(buf) < size:
                return None
            if checksum16(buf[2 : size - 2]) != int.from_bytes(buf[size - 2 : size], "big"):
                self._drop(1)
                continue
            body = bytes(buf[4 : size - 2])
            del buf[:size]
            if kind == b"GP":
                return PollCommand(chr(body[0]))
            pairs = tuple(
                (
                    int.from_bytes(body[1 + 4 * i : 3 + 4 * i], "big"),
                    int.from_bytes(body[3 + 4 * i : 5 + 4 * i], "big"),
                )
                for i in range(body[0])
            )
            return SetFieldsCommand(pairs, permanent=kind == b"WF")
