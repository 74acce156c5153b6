"""In-process stand-ins for the rover's ports, with a clock the test moves."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace

from roverd.commands import Parsed, parse_command
from roverd.drivers.maestro_link import MaestroHealth
from roverd.drivers.nav420 import Nav420Status, NavSample
from roverd.drivers.nav420_link import Nav420Health
from roverd.loop.ports import Incoming

ORIGIN = (math.radians(37.41), math.radians(-122.06))


def nav_sample(speed: float = 0.0, heading: float = 0.0, status: int = 0) -> NavSample:
    return NavSample(
        0.0,
        0.0,
        heading,
        0.0,
        0.0,
        0.0,
        speed * math.cos(heading),
        speed * math.sin(heading),
        0.0,
        ORIGIN[1],
        ORIGIN[0],
        10.0,
        0,
        Nav420Status(status),
    )


@dataclass
class FakeNav:
    sample: NavSample | None = field(default_factory=nav_sample)
    silent: bool = False
    last_raw: bytes = b""
    last_arrival_s: float = math.nan

    def poll(self, now_s: float) -> list[NavSample]:
        if self.silent or self.sample is None:
            return []
        self.last_arrival_s = now_s
        return [self.sample]

    def health(self, now_s: float) -> Nav420Health:
        return Nav420Health(True, 0.0, 100.0, 100.0, True, 0, 0, 0, 0, "")

    def set(self, **changes: object) -> None:
        assert self.sample is not None
        self.sample = replace(self.sample, **changes)  # type: ignore[arg-type]

    def close(self) -> None:
        pass


@dataclass
class FakeServo:
    connected: bool = True
    written: list[dict[int, int]] = field(default_factory=list)

    def write_targets(self, targets: Mapping[int, int], now_s: float) -> bool:
        if not self.connected:
            return False
        self.written.append(dict(targets))
        return True

    def service(self, now_s: float) -> None:
        pass

    def health(self) -> MaestroHealth:
        return MaestroHealth(self.connected, 0, 0, 0, 0, len(self.written), 0, "")

    def close(self) -> None:
        pass


@dataclass
class FakeLink:
    """``inbox`` holds (station, payload): the station is the key a command came on."""

    inbox: list[tuple[str, bytes]] = field(default_factory=list)
    replies: list[bytes] = field(default_factory=list)
    presence: list[tuple[str, bool]] = field(default_factory=list)
    estops: list[str] = field(default_factory=list)
    telemetry: list[bytes] = field(default_factory=list)
    status: list[bytes] = field(default_factory=list)

    # set: each command is parsed and prepared here, as ZenohLink's intake thread does
    prepare: Callable[[Parsed], Parsed] | None = None

    def poll_commands(self, limit: int, max_bytes: int = 1 << 30) -> list[Incoming]:
        batch, self.inbox = self.inbox[:limit], self.inbox[limit:]
        prepare = self.prepare
        return [
            Incoming(
                p,
                station,
                self.replies.append,
                None if prepare is None else prepare(parse_command(p)),
            )
            for station, p in batch
        ]

    def poll_presence(self, limit: int = 1 << 30) -> list[tuple[str, bool]]:
        events, self.presence = self.presence[:limit], self.presence[limit:]
        return events

    def poll_estops(self) -> list[str]:
        events, self.estops = self.estops, []
        return events

    def publish_telemetry(self, payload: bytes) -> None:
        self.telemetry.append(payload)

    def publish_status(self, payload: bytes) -> None:
        self.status.append(payload)

    def close(self) -> None:
        pass
