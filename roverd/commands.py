"""Command intake: parse, validate, rate-limit per ground station (pure, clock injected).

Parsing matches the published JSON Schemas exactly: duplicate keys are refused
(a JSON parser would take the last one, so ``{"command": heartbeat, "command":
arm}`` armed the rover), types are not coerced (pydantic strict mode), and
sizes are bounded per command type before any model is built.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import ValidationError

from roverd.codes import Refused
from roverd.control.guidance import Path, PathFollower, prepare_follower
from roverd.control.mission import MissionClock, mission_clock
from roverd.control.params import GuidanceConfig, ReferenceConfig
from roverd.messages import SCHEMA_VERSION, CommandRequest, PathUpload, RefusalCode


@dataclass(frozen=True, slots=True)
class PreparedPath:
    """A path upload made ready to drive, its follower and the clock its progress is read
    against, or why it cannot be driven. Made where the command is parsed, off the loop's
    thread: a long path's fillets, checks and speed profile took 0.35 s, its follower
    1.2 s and its clock 0.17 s (2,000 waypoints), ticks the loop cannot give."""

    follower: PathFollower | None
    clock: MissionClock | None  # the progress telemetry reads against
    refusal: str = ""  # a Refused, "" when the path is ready

    @property
    def path(self) -> Path | None:
        """The path as driven (line of sight's filleted); None when refused."""
        return self.follower.source if self.follower is not None else None


@dataclass(frozen=True, slots=True)
class Parsed:
    request: CommandRequest | None
    error: str = ""
    rate_limited: bool = False  # refused unparsed for its station's rate (counted so)
    seq: int = 0  # a refused request's seq, when it is JSON with an integer seq (else 0)
    path: PreparedPath | None = None  # a path upload's, when its parser prepared it


# A path of 2,000 waypoints in full double precision is about 130 kB; every
# other command fits in a few dozen bytes. Both bounds sit far below what one
# tick can parse (about 1.5 ms for 160 kB here) and below the session's
# ``max_message_size`` (roverd.link.zenoh_session), which drops anything bigger unread.
MAX_PATH_BYTES = 160_000
MAX_COMMAND_BYTES = 1024


class DuplicateKeyError(ValueError):
    pass


def _refuse_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    seen: dict[str, Any] = {}
    for key, value in pairs:
        if key in seen:
            raise DuplicateKeyError(key)
        seen[key] = value
    return seen


def _constant(name: str) -> Any:
    raise ValueError(f"{name} is not JSON")


def _command_type(document: Any) -> str:
    if isinstance(document, dict):
        body = document.get("command")
        if isinstance(body, dict) and isinstance(body.get("type"), str):
            return str(body["type"])
    return ""


def refused_by_length(size: int) -> str:
    """Why a payload of ``size`` bytes is refused unread ("" if it is not): no command is
    bigger than a path. The link asks this of a query's length before it copies a byte."""
    if size > MAX_PATH_BYTES:
        return Refused(
            RefusalCode.TOO_LARGE, f"command too large: {size} bytes (at most {MAX_PATH_BYTES})"
        )
    return ""


def refused_unparsed(payload: bytes) -> str:
    """Why ``payload`` is refused before it is parsed ("" if it is not): beyond its length,
    a payload over ``MAX_COMMAND_BYTES`` can only be a path, and a path's JSON names its
    type, so one without ``"path"`` anywhere in it is refused by a byte search (156 kB of
    junk took 1.5 ms to parse, and the search 10 us). A path whose type is spelt with JSON
    escapes is refused too: the published schemas spell it plainly."""
    size = len(payload)
    if reason := refused_by_length(size):
        return reason
    if size > MAX_COMMAND_BYTES and b'"path"' not in payload:
        return Refused(
            RefusalCode.TOO_LARGE,
            f"command too large: {size} bytes for a command other than a path "
            f"(at most {MAX_COMMAND_BYTES})",
        )
    return ""


def parse_command(payload: bytes) -> Parsed:
    """A request, or the reason it is not one (never raises)."""
    if reason := refused_unparsed(payload):
        return Parsed(None, reason)
    try:
        document = json.loads(
            payload, object_pairs_hook=_refuse_duplicates, parse_constant=_constant
        )
    except DuplicateKeyError as err:
        return Parsed(None, _invalid(f"invalid command: duplicate key {str(err)!r}"))
    except (ValueError, RecursionError) as err:
        return Parsed(None, _invalid(f"invalid command: not JSON: {err}"))
    version = document.get("schema", SCHEMA_VERSION) if isinstance(document, dict) else 1
    # type() and not ==: True == 1 == 1.0 in Python, and none of those is the integer 1
    if type(version) is not int or version != SCHEMA_VERSION:
        return Parsed(
            None,
            Refused(
                RefusalCode.SCHEMA_UNSUPPORTED,
                _short(
                    f"schema {document['schema']!r} not spoken here (rover speaks {SCHEMA_VERSION})"
                ),
            ),
        )
    kind = _command_type(document)
    if kind != "path" and len(payload) > MAX_COMMAND_BYTES:
        return Parsed(
            None,
            Refused(
                RefusalCode.TOO_LARGE,
                _short(
                    f"command too large: {len(payload)} bytes for {kind or 'a command'} "
                    f"(at most {MAX_COMMAND_BYTES})"
                ),
            ),
        )
    try:
        request = CommandRequest.model_validate_json(payload, strict=True)
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "<payload>"
        seq = document.get("seq") if isinstance(document, dict) else None
        echoed = seq if type(seq) is int and seq >= 0 else 0
        return Parsed(None, _invalid(f"invalid command: {where}: {first['msg']}"), seq=echoed)
    return Parsed(request)


MIN_PATH_LENGTH_M = 0.5


def prepare_path(
    upload: PathUpload, guidance: GuidanceConfig, reference: ReferenceConfig
) -> PreparedPath:
    """``upload`` as the rover will drive it, or why it will not (never raises)."""
    points = np.array(upload.points, dtype=float)
    try:
        path = Path(points=points[:, :2], speeds_m_s=points[:-1, 2])
    except ValueError as err:
        return _refused_path(RefusalCode.INVALID_PATH, f"invalid path: {err}")
    if path.length_m < MIN_PATH_LENGTH_M:
        return _refused_path(
            RefusalCode.INVALID_PATH, f"invalid path: shorter than {MIN_PATH_LENGTH_M:g} m"
        )
    try:
        follower, reason = prepare_follower(path, guidance, reference, upload.lookahead_m)
        if follower is None:
            return _refused_path(RefusalCode.PATH_NOT_DRIVABLE, f"path cannot be driven: {reason}")
        clock = mission_clock(follower, upload.points)
    except (ValueError, ArithmeticError, IndexError) as err:
        # a geometry no check foresaw is refused, not raised into the link or the loop
        return _refused_path(RefusalCode.INVALID_PATH, _short(f"invalid path: {err}"))
    return PreparedPath(follower, clock)


def _refused_path(code: RefusalCode, text: str) -> PreparedPath:
    return PreparedPath(None, None, Refused(code, text))


def with_prepared_path(
    parsed: Parsed, guidance: GuidanceConfig, reference: ReferenceConfig
) -> Parsed:
    """``parsed``, with its path prepared when it is a path upload."""
    request = parsed.request
    if request is None or not isinstance(request.command, PathUpload):
        return parsed
    return dataclasses.replace(parsed, path=prepare_path(request.command, guidance, reference))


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


def _invalid(text: str) -> Refused:
    return Refused(RefusalCode.INVALID, _short(text))
