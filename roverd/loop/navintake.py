"""The navigation intake: NAV420 samples in, the state the controller may trust (or why not).

Once a tick, :meth:`NavIntake.read` takes every sample the source decoded
since the tick before, passes each through the plausibility check
(``roverd/loop/navcheck.py``), keeps the newest accepted one and judges it: a
stale, non-finite, invalid or inaccurate solution, or too many refusals
lately, is the ``fault`` that stops the rover, and then there is no
``state``. The local frame's origin is the configured one, or the first
trusted fix. Nothing here writes to a device or decides a mode; the rover
asks.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Literal

import structlog

from roverd.codes import Failsafe
from roverd.config import Nav420Config
from roverd.control.types import VehicleState
from roverd.drivers.nav420 import NavSample
from roverd.geodesy import to_local
from roverd.loop.navcheck import NavPlausibility, limits_from
from roverd.loop.ports import NavSource
from roverd.messages import FailsafeCode

log = structlog.get_logger("roverd")
NO_SAMPLE_YET = Failsafe(FailsafeCode.NAV_NO_SAMPLE, "nav420: no sample yet")


def finite_sample(s: NavSample) -> bool:
    """Every field the state is made of is a finite number."""
    isfinite = math.isfinite
    return (
        isfinite(s.heading_rad)
        and isfinite(s.yaw_rate_rad_s)
        and isfinite(s.v_north_m_s)
        and isfinite(s.v_east_m_s)
        and isfinite(s.latitude_rad)
        and isfinite(s.longitude_rad)
    )


class NavIntake:
    """The NAV420's samples, checked, as the rover's state; ``fault`` says why there is none.

    ``on_refused(reason, now_s)`` is told of each sample the plausibility check refused
    (the rover counts and logs them).
    """

    def __init__(
        self,
        cfg: Nav420Config,
        source: NavSource,
        on_refused: Callable[[str, float], None] | None = None,
    ) -> None:
        self.cfg = cfg
        self.source = source
        self._on_refused = on_refused
        self.navcheck = NavPlausibility(limits_from(cfg))
        nav440 = cfg.framing == "nav440"
        self._invalid_mask = cfg.nav440_invalid_status_mask if nav440 else cfg.invalid_status_mask
        self.origin: tuple[float, float] | None = None
        self.origin_source: Literal["config", "first fix"] = "config"
        if cfg.origin_lat_deg is not None and cfg.origin_lon_deg is not None:
            self.origin = (math.radians(cfg.origin_lat_deg), math.radians(cfg.origin_lon_deg))
        self.sample: NavSample | None = None  # the newest accepted sample
        self.sample_s = -math.inf  # the tick time it was read at
        self.arrival_s = math.nan  # when its last byte was read
        self.samples_in_tick = 0  # samples the source returned this tick, refused ones included
        self.refused_newest = False  # the newest sample read was refused: hold, learn nothing
        self.state: VehicleState | None = None
        self.fault: str = NO_SAMPLE_YET

    def read(self, now_s: float, *, disarmed: bool) -> None:
        """Take this tick's samples; ``disarmed``: a refused track may be re-anchored."""
        samples = self.source.poll(now_s)
        self.samples_in_tick = len(samples)
        if samples:
            newest = self._newest_plausible(samples, now_s, disarmed)
            if newest is not None:
                # every sample read since the last tick was checked (and is in the tick's
                # flight-log bytes); the newest is the state: each is a whole state, not an
                # increment, so an older one has nothing the newest lacks
                self.sample = newest
                self.sample_s = now_s
                self.arrival_s = self.source.last_arrival_s
        self.fault = self._fault(now_s)
        if self.fault:
            self.state = None
        elif self.sample is not None:
            self.state = self._state_from(self.sample)

    def _newest_plausible(
        self, samples: list[NavSample], now_s: float, disarmed: bool
    ) -> NavSample | None:
        """The newest sample that passes the check (each is checked, in order). A
        non-finite one is let through: ``_fault`` stops the rover on it at once."""
        kept = None
        check = self.navcheck.check
        for s in samples:
            verdict = check(s, now_s, may_reanchor=disarmed) if finite_sample(s) else None
            if verdict is None or verdict.accepted:
                kept = s
                self.refused_newest = False
            else:
                self.refused_newest = True
                if self._on_refused is not None:
                    self._on_refused(verdict.reason, now_s)
        return kept

    def _fault(self, now_s: float) -> str:
        cfg = self.cfg
        if implausible := self.navcheck.fault(now_s):
            return implausible
        s = self.sample
        if s is None:
            return NO_SAMPLE_YET
        age = now_s - self.sample_s
        if age > cfg.stale_after_s:
            return Failsafe(FailsafeCode.NAV_STALE, f"nav420: stale, last sample {age:.2f} s ago")
        if not finite_sample(s):
            return Failsafe(FailsafeCode.NAV_NONFINITE, "nav420: non-finite sample")
        status = s.status
        mask = self._invalid_mask
        if status.raw & mask:
            bits = ", ".join(status.set_bits(mask))
            return Failsafe(
                FailsafeCode.NAV_INVALID_SOLUTION,
                f"nav420: invalid solution (status {status.raw:#06x}: {bits})",
            )
        if status.accuracy > cfg.max_accuracy:
            return Failsafe(
                FailsafeCode.NAV_ACCURACY,
                f"nav420: accuracy code {status.accuracy} above {cfg.max_accuracy}",
            )
        return ""

    def _state_from(self, s: NavSample) -> VehicleState:
        origin = self.origin
        if origin is None:
            origin = self.origin = (s.latitude_rad, s.longitude_rad)
            self.origin_source = "first fix"
            log.info(
                "nav origin set from first valid fix",
                lat_deg=math.degrees(s.latitude_rad),
                lon_deg=math.degrees(s.longitude_rad),
            )
        north, east = to_local(s.latitude_rad, s.longitude_rad, *origin)
        return VehicleState(
            s.speed_m_s, math.remainder(s.heading_rad, math.tau), s.yaw_rate_rad_s, north, east
        )
