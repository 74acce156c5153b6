"""What the rover's loop needs of its devices and of the ground link (for fakes in tests)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Protocol

from roverd.commands import Parsed
from roverd.drivers.maestro_link import MaestroHealth
from roverd.drivers.nav420 import NavSample
from roverd.drivers.nav420_link import Nav420Health


class NavSource(Protocol):
    last_raw: bytes  # what the last poll read (for the flight log)
    last_arrival_s: float  # when the newest sample the last poll returned arrived

    def poll(self, now_s: float) -> list[NavSample]: ...

    def health(self, now_s: float) -> Nav420Health: ...

    def close(self) -> None: ...


class ServoSink(Protocol):
    @property
    def connected(self) -> bool:
        """The link is up (read every tick; ``health`` builds the whole report)."""
        ...

    def write_targets(self, targets: Mapping[int, int], now_s: float) -> bool: ...

    def service(self, now_s: float) -> None: ...

    def health(self) -> MaestroHealth: ...

    def close(self) -> None: ...


@dataclass(frozen=True, slots=True)
class Incoming:
    """A command from a ground station: its payload, who sent it, how to answer it (once).

    ``station`` is the name the sender's session authenticated with, as the key
    the command arrived on tells (``rover/<name>/cmd/<station>``), never a field
    of the payload. ``reply`` never blocks: it hands the answer to another thread.

    ``parsed``: the command as the link already decoded and validated it on a thread of
    its own (None: the loop parses ``payload``). ``length``: the payload's length as it
    came, when the link refused it by its length alone and kept none of it.
    """

    payload: bytes
    station: str
    reply: Callable[[bytes], None]
    parsed: Parsed | None = None
    length: int | None = None

    @property
    def size(self) -> int:
        """The payload's length as it came [bytes]."""
        return len(self.payload) if self.length is None else self.length


class GroundLink(Protocol):
    """Inputs drained once per tick from bounded mailboxes; outputs that never block."""

    def poll_commands(self, limit: int, max_bytes: int) -> list[Incoming]:
        """At most ``limit`` commands and about ``max_bytes`` of payload, fairly per station."""
        ...

    def poll_presence(self, limit: int) -> list[tuple[str, bool]]:
        """At most ``limit`` (station, alive) changes, the latest state of each."""
        ...

    def poll_estops(self) -> list[str]:
        """Stations that put on their ESTOP key since the last poll (bounded)."""
        ...

    def publish_telemetry(self, payload: bytes) -> None: ...

    def publish_status(self, payload: bytes) -> None: ...

    def close(self) -> None: ...
