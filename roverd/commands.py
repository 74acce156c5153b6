"""Command intake: parse, validate, rate-limit per ground station (pure, clock injected)."""

from __future__ import annotations

from dataclasses import dataclass

from pydantic import ValidationError

from roverd.messages import SCHEMA_VERSION, CommandRequest


@dataclass(frozen=True, slots=True)
class Parsed:
    request: CommandRequest | None
    error: str = ""


def parse_command(payload: bytes) -> Parsed:
    """A request, or the reason it is not one (never raises)."""
    if len(payload) > 256_000:
        return Parsed(None, f"command too large: {len(payload)} bytes")
    try:
        request = CommandRequest.model_validate_json(payload)
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "<payload>"
        return Parsed(None, _short(f"invalid command: {where}: {first['msg']}"))
    if request.schema_ != SCHEMA_VERSION:
        return Parsed(
            None, f"schema {request.schema_} not spoken here (rover speaks {SCHEMA_VERSION})"
        )
    return Parsed(request)


MAX_REASON = 200


def _short(text: str) -> str:
    """Reasons can quote the input back: keep them short in replies and logs."""
    return text if len(text) <= MAX_REASON else text[: MAX_REASON - 3] + "..."


class TokenBucket:
    def __init__(self, rate_hz: float, burst: int) -> None:
        self.rate_hz = rate_hz
        self.burst = float(burst)
        self._tokens = float(burst)
        self._last_s: float | None = None

    def take(self, now_s: float) -> bool:
        if self._last_s is not None:
            self._tokens = min(self.burst, self._tokens + (now_s - self._last_s) * self.rate_hz)
        self._last_s = now_s
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False


class RateLimiter:
    """One bucket per ground station (bounded: the oldest station is forgotten first)."""

    MAX_STATIONS = 64

    def __init__(self, rate_hz: float, burst: int) -> None:
        self._rate_hz = rate_hz
        self._burst = burst
        self._buckets: dict[str, TokenBucket] = {}

    def allow(self, station: str, now_s: float) -> bool:
        bucket = self._buckets.get(station)
        if bucket is None:
            if len(self._buckets) >= self.MAX_STATIONS:
                self._buckets.pop(next(iter(self._buckets)))
            bucket = self._buckets[station] = TokenBucket(self._rate_hz, self._burst)
        return bucket.take(now_s)
