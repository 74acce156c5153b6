"""What the rover's loop needs of its devices and of the ground link (for fakes in tests)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Protocol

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
    def write_targets(self, targets: Mapping[int, int], now_s: float) -> bool: ...

    def service(self, now_s: float) -> None: ...

    def health(self) -> MaestroHealth: ...

    def close(self) -> None: ...


@dataclass(frozen=True, slots=True)
class Incoming:
    """A command from a ground station: its payload and how to answer it (once)."""

    payload: bytes
    reply: Callable[[bytes], None]


class GroundLink(Protocol):
    """Inputs drained once per tick from bounded mailboxes; outputs that never block."""

    def poll_commands(self, limit: int) -> list[Incoming]: ...

    def poll_presence(self) -> list[tuple[str, bool]]: ...

    def publish_telemetry(self, payload: bytes) -> None: ...

    def publish_status(self, payload: bytes) -> None: ...

    def close(self) -> None: ...
