"""Who may command the rover: station identity, control, presence, rate limits, admission.

A station's name is the one its session authenticated with: the link tells
the rover which ``rover/<name>/cmd/<station>`` key a command came on, and the
access list (``roverd.link.zenoh_access``) lets each certificate (or user) use only its
own key. The JSON never names the sender (an optional ``station`` field must
agree with the key).

One operator is in control at a time: ``take`` gives it (refused "controlled
by X" while another station's lease is alive), ``release`` or the loss of the
lease (no liveliness token and nothing heard for ``control_lease_s``) ends it.
Every command that moves or configures the rover needs control. ``estop`` is
the exception: any operator, always, before the rate limiter. ``reset`` needs
control or a supervisor.

Pure and clock-injected like the rest of the tick; the rover counts and logs
what is decided here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from roverd.codes import Refused
from roverd.commands import Parsed, RateLimiter, parse_command
from roverd.config import FailsafeConfig, SecurityConfig
from roverd.messages import (
    CommandRequest,
    EStop,
    RefusalCode,
    Reset,
    Take,
)

MAX_REMEMBERED_STATIONS = 64
MAX_PRESENT_STATIONS = 256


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

    def present(self, station: str, now_s: float, timeout_s: float) -> bool:
        heard = self.last_heard_s.get(station, -math.inf)
        return station in self.alive or now_s - heard <= timeout_s

    def names(self, now_s: float, timeout_s: float) -> list[str]:
        """Present (liveliness) or heard within ``timeout_s``: one gone longer ages out."""
        recent = {s for s, t in self.last_heard_s.items() if now_s - t <= timeout_s}
        return sorted(self.alive | recent)

    def links(self, now_s: float, timeout_s: float) -> list[dict[str, object]]:
        """``names``, each with its presence and the time since it was last heard."""
        out: list[dict[str, object]] = []
        for name in self.names(now_s, timeout_s):
            heard = self.last_heard_s.get(name)
            ago = None if heard is None else round(max(0.0, now_s - heard), 3)
            out.append({"name": name, "alive": name in self.alive, "heard_s_ago": ago})
        return out


class Refusal(Enum):
    """Why a command was not admitted (each has its own counter)."""

    INVALID = "invalid"
    RATE_LIMITED = "rate_limited"
    NOT_IN_CONTROL = "not_in_control"


@dataclass(frozen=True, slots=True)
class Admission:
    """A command admitted on behalf of ``station``, or the refusal and its reason."""

    request: CommandRequest | None
    station: str = ""
    refusal: Refusal | None = None
    reason: str = ""
    seq: int = 0


# commands any operator may send whoever is in control
_UNCONTROLLED = (EStop, Take)


class Authority:
    def __init__(self, failsafe: FailsafeConfig, security: SecurityConfig | None = None) -> None:
        self.limiter = RateLimiter(failsafe.command_rate_limit_hz, failsafe.command_burst)
        self.stations = Stations()
        self.lease_s = failsafe.control_lease_s
        secured = security is not None and security.mode != "none"
        # defence in depth behind the access list: in a secured session only operators command
        self.operators = frozenset(security.active_operators) if secured and security else None
        self.supervisors = frozenset(security.supervisors) if security else frozenset()
        self.controller: str | None = None
        self._controller_heard_s = -math.inf

    # -- presence --------------------------------------------------------------------

    def presence(self, station: str, alive: bool) -> None:
        if alive:
            if len(self.stations.alive) < MAX_PRESENT_STATIONS:
                self.stations.alive.add(station)
        else:
            self.stations.alive.discard(station)

    # -- control ---------------------------------------------------------------------

    def lease_alive(self, now_s: float) -> bool:
        c = self.controller
        if c is None:
            return False
        return c in self.stations.alive or now_s - self._controller_heard_s <= self.lease_s

    def expire_lease(self, now_s: float) -> str:
        """Forget a controller whose lease ran out; the reason, or "" if nothing changed."""
        if self.controller is None or self.lease_alive(now_s):
            return ""
        gone, self.controller = self.controller, None
        return f"control lost: {gone} gone for more than {self.lease_s:g} s"

    def take(self, station: str, now_s: float) -> tuple[bool, str]:
        if self.controller not in (None, station) and self.lease_alive(now_s):
            return False, Refused(
                RefusalCode.CONTROLLED_BY_OTHER, f"controlled by {self.controller}"
            )
        self.controller, self._controller_heard_s = station, now_s
        return True, ""

    def release(self, station: str) -> tuple[bool, str]:
        if self.controller != station:
            return False, self._not_in_control(station)
        self.controller = None
        return True, ""

    def _not_in_control(self, station: str) -> str:
        if self.controller is None:
            return Refused(RefusalCode.NOT_IN_CONTROL, "nobody is in control: send take first")
        return Refused(RefusalCode.CONTROLLED_BY_OTHER, f"controlled by {self.controller}")

    def _authorise(self, request: CommandRequest, station: str) -> str:
        cmd = request.command
        if isinstance(cmd, _UNCONTROLLED):
            return ""
        if isinstance(cmd, Reset) and station in self.supervisors:
            return ""
        if self.controller != station:
            return self._not_in_control(station)
        return ""

    # -- admission -------------------------------------------------------------------

    def admit(
        self, station: str, payload: bytes, now_s: float, parsed: Parsed | None = None
    ) -> Admission:
        """Whether the command that came on ``station``'s key is carried out, and why not;
        ``parsed``: ``payload`` as the link already parsed it (else it is parsed here)."""
        if self.operators is not None and station not in self.operators:
            return Admission(
                None,
                station,
                Refusal.NOT_IN_CONTROL,
                Refused(RefusalCode.NOT_OPERATOR, f"{station} is not an operator"),
            )
        if parsed is None:
            parsed = parse_command(payload)
        if parsed.request is None:
            refusal = Refusal.RATE_LIMITED if parsed.rate_limited else Refusal.INVALID
            return Admission(None, station, refusal, parsed.error, parsed.seq)
        request = parsed.request
        if request.station is not None and request.station != station:
            return Admission(
                None,
                station,
                Refusal.INVALID,
                Refused(
                    RefusalCode.STATION_MISMATCH,
                    f"station field says {request.station}; this session is {station}",
                ),
                request.seq,
            )
        # ESTOP first: never rate-limited, never refused for want of control
        if not isinstance(request.command, EStop) and not self.limiter.allow(station, now_s):
            return Admission(
                None,
                station,
                Refusal.RATE_LIMITED,
                Refused(RefusalCode.RATE_LIMITED, "rate limited"),
                request.seq,
            )
        self.stations.heard(station, now_s)
        self.expire_lease(now_s)
        refused = self._authorise(request, station)
        if refused:
            return Admission(None, station, Refusal.NOT_IN_CONTROL, refused, request.seq)
        if self.controller == station:
            self._controller_heard_s = now_s
        return Admission(request, station, seq=request.seq)
