"""Who may command the rover: station identity, presence, rate limits, admission.

Pure and clock-injected like the rest of the tick: :class:`Authority` decides
whether a command payload is admitted (and on whose behalf) before the rover
acts on it; the rover counts and logs what it decides.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

from roverd.commands import RateLimiter, parse_command
from roverd.config import FailsafeConfig
from roverd.messages import CommandRequest

MAX_REMEMBERED_STATIONS = 64


@dataclass
class Stations:
    """Ground stations present (liveliness) or heard from recently (commands)."""

    alive: set[str] = field(default_factory=set)
    last_heard_s: dict[str, float] = field(default_factory=dict)

    def heard(self, station: str, now_s: float) -> None:
        self.last_heard_s[station] = now_s
        if len(self.last_heard_s) > MAX_REMEMBERED_STATIONS:
            oldest = min(self.last_heard_s, key=self.last_heard_s.__getitem__)
            del self.last_heard_s[oldest]

    def any_present(self, now_s: float, timeout_s: float) -> bool:
        recent = any(now_s - t <= timeout_s for t in self.last_heard_s.values())
        return bool(self.alive) or recent

    def names(self) -> list[str]:
        return sorted(self.alive | set(self.last_heard_s))


class Refusal(Enum):
    """Why a command was not admitted (each has its own counter)."""

    INVALID = "invalid"
    RATE_LIMITED = "rate_limited"


@dataclass(frozen=True, slots=True)
class Admission:
    """A command admitted on behalf of ``station``, or the refusal and its reason."""

    request: CommandRequest | None
    station: str = ""
    refusal: Refusal | None = None
    reason: str = ""
    seq: int = 0


class Authority:
    def __init__(self, failsafe: FailsafeConfig) -> None:
        self.limiter = RateLimiter(failsafe.command_rate_limit_hz, failsafe.command_burst)
        self.stations = Stations()

    def presence(self, station: str, alive: bool) -> None:
        if alive:
            self.stations.alive.add(station)
        else:
            self.stations.alive.discard(station)

    def admit(self, payload: bytes, now_s: float) -> Admission:
        parsed = parse_command(payload)
        if parsed.request is None:
            return Admission(None, refusal=Refusal.INVALID, reason=parsed.error)
        request = parsed.request
        station = request.station
        if not self.limiter.allow(station, now_s):
            return Admission(
                None,
                station,
                refusal=Refusal.RATE_LIMITED,
                reason="rate limited",
                seq=request.seq,
            )
        self.stations.heard(station, now_s)
        return Admission(request, station, seq=request.seq)
