"""Plausibility of navigation samples: what a 4WD rover cannot do, it did not do.

A checksum only proves the bytes arrived as sent. Each sample is compared
with physical limits and with the last sample accepted; one that breaks a
limit is refused (never reaches the state, the controller or its
adaptation) and counted by the check it failed. ``max_refused`` refusals
within ``window_s`` is a NAV420 fault: the rover's failsafe (neutral, HOLD)
with the reason of the last refusal.

Checks, with ``dt`` the time since the last accepted sample:

- speed: ``|v_NE| <= max_speed_m_s``;
- yaw rate: ``|r| <= max_yaw_rate_rad_s``;
- acceleration: ``|v_NE - v_NE_ref| <= max_accel_m_s2 * dt + velocity_tolerance_m_s``;
- yaw acceleration: ``|r - r_ref| <= max_yaw_accel_rad_s2 * dt + yaw_rate_tolerance_rad_s``;
- heading: the heading moves as the yaw rate says,
  ``|wrap(psi - psi_ref - (r + r_ref) / 2 * dt)| <= heading_tolerance_rad + a_r dt^2 / 4``
  (a heading that flips, or a yaw rate the heading does not follow, fails);
- position: the position moves as the velocity says,
  ``|p - p_ref - (v + v_ref) / 2 * dt| <= position_tolerance_m + a dt^2 / 4``.

The ``a dt^2 / 4`` terms are the trapezoid rule's worst error when the rate
between the two samples changes no faster than its limit (``a_r`` the yaw
acceleration limit, ``a`` the acceleration limit): without them a genuine gap
in the samples (a loaded host, a sensor hiccup) during a hard turn was refused
as implausible and stopped a HIL rover at a corner.

``dt`` is the sensor's own interval (its GPS time stamp, ms modulo 65536)
when that is no more than the host saw plus two periods, else the host's
interval (at least one period): samples read in one batch share a host time,
and a forged time stamp cannot buy a larger allowance than the host allows.

Recovery: the first sample, and the first after a gap of ``reanchor_after_s``
with no sample at all (an unplugged port), is taken as the new reference
after only the absolute checks. Refusal after refusal (a forged stream, or a
real jump of the solution) is different: the reference is kept, and with it
the failsafe, for as long as the rover is armed; only once it is disarmed
(``may_reanchor``) does a sample ``reanchor_after_s`` after the last accepted
one become the new reference. So a persistent jump is never accepted while
the rover could drive on it. The first sample cannot be checked against
anything: a fix that is wrong from the start is not caught.

Pure: no clock, no I/O, no logging; ``check(sample, t_s)`` is deterministic.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass

from roverd.config import Nav420Config
from roverd.drivers.nav420 import NavSample
from roverd.geodesy import to_local


@dataclass(frozen=True, slots=True)
class NavLimits:
    """Defaults from the rover's physics (20 kg, wheelbase 0.44 m, 4WS +-0.5 rad, wheels
    0.08 m, motors' free speed 37.5 rad/s, tyre friction 0.9): see docs/security-guide.md."""

    max_speed_m_s: float = 6.0
    max_accel_m_s2: float = 15.0
    max_yaw_rate_rad_s: float = 6.0
    max_yaw_accel_rad_s2: float = 80.0
    velocity_tolerance_m_s: float = 0.2
    yaw_rate_tolerance_rad_s: float = 0.2
    heading_tolerance_rad: float = 0.05
    position_tolerance_m: float = 10.0
    window_s: float = 1.0
    max_refused: int = 5
    reanchor_after_s: float = 1.0
    sample_period_s: float = 0.01


@dataclass(frozen=True, slots=True)
class Verdict:
    accepted: bool
    check: str = ""  # which check refused it
    reason: str = ""


ACCEPT = Verdict(True)


def limits_from(cfg: Nav420Config) -> NavLimits:
    return NavLimits(**cfg.plausibility.model_dump(), sample_period_s=1.0 / cfg.rate_hz)


class NavPlausibility:
    """Feed every sample in arrival order to :meth:`check`; ask :meth:`fault` once a tick."""

    def __init__(self, limits: NavLimits) -> None:
        self.limits = limits
        self._ref: NavSample | None = None
        self._ref_t_s = -math.inf
        self._last_seen_t_s = -math.inf
        self._refusals: deque[float] = deque()
        self.refused = 0
        self.refused_by: Counter[str] = Counter()
        self.reanchors = 0
        self.last_reason = ""

    def check(self, sample: NavSample, t_s: float, *, may_reanchor: bool = True) -> Verdict:
        """Accept or refuse ``sample`` (arrived at ``t_s``); ``may_reanchor``: the rover is
        disarmed, so a track refused for ``reanchor_after_s`` may become the reference."""
        verdict = self._absolute(sample)
        lim = self.limits
        if verdict.accepted and self._ref is not None:
            gap = t_s - self._last_seen_t_s > lim.reanchor_after_s
            refused_long = t_s - self._ref_t_s > lim.reanchor_after_s
            if gap or (refused_long and may_reanchor):
                self.reanchors += 1  # start over from this sample
            else:
                verdict = self._relative(self._ref, sample, self._elapsed(sample, t_s))
        self._last_seen_t_s = t_s
        if verdict.accepted:
            self._ref, self._ref_t_s = sample, t_s
        else:
            self.refused += 1
            self.refused_by[verdict.check] += 1
            self.last_reason = verdict.reason
            self._refusals.append(t_s)
        return verdict

    def fault(self, now_s: float) -> str:
        """The NAV420 failsafe's reason while too many samples were refused lately, or ''."""
        lim = self.limits
        while self._refusals and self._refusals[0] <= now_s - lim.window_s:
            self._refusals.popleft()
        n = len(self._refusals)
        if n < lim.max_refused:
            return ""
        within = f"{n} samples refused in {lim.window_s:g} s"
        return f"nav420: implausible data, {within} ({self.last_reason})"

    # -- the checks -------------------------------------------------------------------

    def _elapsed(self, sample: NavSample, t_s: float) -> float:
        assert self._ref is not None
        period = self.limits.sample_period_s
        host = max(t_s - self._ref_t_s, 0.0)
        sensor = ((sample.gps_time_ms - self._ref.gps_time_ms) % 65536) / 1000.0
        if 0.0 < sensor <= host + 2.0 * period:
            return sensor
        return max(host, period)

    def _absolute(self, s: NavSample) -> Verdict:
        lim = self.limits
        speed = math.hypot(s.v_north_m_s, s.v_east_m_s)
        if not speed <= lim.max_speed_m_s:
            return Verdict(False, "speed", f"speed {speed:.3g} m/s beyond {lim.max_speed_m_s:g}")
        if not abs(s.yaw_rate_rad_s) <= lim.max_yaw_rate_rad_s:
            return Verdict(
                False,
                "yaw_rate",
                f"yaw rate {s.yaw_rate_rad_s:.3g} rad/s beyond {lim.max_yaw_rate_rad_s:g}",
            )
        return ACCEPT

    def _relative(self, ref: NavSample, s: NavSample, dt: float) -> Verdict:
        lim = self.limits
        dv = math.hypot(s.v_north_m_s - ref.v_north_m_s, s.v_east_m_s - ref.v_east_m_s)
        if not dv <= lim.max_accel_m_s2 * dt + lim.velocity_tolerance_m_s:
            return Verdict(False, "accel", f"velocity jumped {dv:.3g} m/s in {dt * 1000:.0f} ms")
        dr = abs(s.yaw_rate_rad_s - ref.yaw_rate_rad_s)
        if not dr <= lim.max_yaw_accel_rad_s2 * dt + lim.yaw_rate_tolerance_rad_s:
            return Verdict(
                False, "yaw_accel", f"yaw rate jumped {dr:.3g} rad/s in {dt * 1000:.0f} ms"
            )
        turned = 0.5 * (s.yaw_rate_rad_s + ref.yaw_rate_rad_s) * dt
        dpsi = math.remainder(s.heading_rad - ref.heading_rad - turned, math.tau)
        if not abs(dpsi) <= lim.heading_tolerance_rad + lim.max_yaw_accel_rad_s2 * dt * dt / 4:
            return Verdict(
                False,
                "heading",
                f"heading moved {dpsi:.3g} rad beyond what the yaw rate explains",
            )
        north, east = to_local(s.latitude_rad, s.longitude_rad, ref.latitude_rad, ref.longitude_rad)
        north -= 0.5 * (s.v_north_m_s + ref.v_north_m_s) * dt
        east -= 0.5 * (s.v_east_m_s + ref.v_east_m_s) * dt
        jump = math.hypot(north, east)
        if not jump <= lim.position_tolerance_m + lim.max_accel_m_s2 * dt * dt / 4:
            return Verdict(
                False, "position", f"position jumped {jump:.4g} m beyond what the velocity explains"
            )
        return ACCEPT
