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

Over a window, as an INS's innovation check: a drift too slow for any one
packet's tolerance adds up. Every accepted sample extends a running integral
of the yaw rate and of the velocity (the same trapezoids); a sample is compared
with the oldest accepted one at most ``consistency_window_s`` before it, over
the span ``T`` between them:

- heading drift: ``|wrap(psi - psi_0 - integral r dt)| <= heading_consistency_rad
  + heading_drift_rad_s * T``;
- position drift: ``|p - p_0 - integral v dt| <= position_consistency_m
  + velocity_drift_m_s * T``.

The fixed parts take the noise and a GPS update's step, the parts that grow
with ``T`` the yaw-rate bias and the velocity error. A drift slower than its
fixed part over the window plus its growing part (0.1 rad/s of heading,
3 m/s of position with the defaults) is within what the sensor may do and
is not caught: the limits are the sensor's, not a model of the rover.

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

from roverd.codes import Failsafe
from roverd.config import Nav420Config
from roverd.drivers.nav420 import NavSample
from roverd.geodesy import to_local
from roverd.messages import FailsafeCode


@dataclass(frozen=True, slots=True)
class NavLimits:
    """Defaults from the rover's physics (20 kg, wheelbase 0.44 m, 4WS +-0.5 rad, wheels
    0.08 m, motors' free speed 37.5 rad/s, tyre friction 0.9): see docs/security-guide.md."""

    max_speed_m_s: float = 6.0
    max_accel_m_s2: float = 15.0
    max_yaw_rate_rad_s: float = 6.0
    max_yaw_accel_rad_s2: float = 80.0
    velocity_tolerance_m_s: float = 0.3
    yaw_rate_tolerance_rad_s: float = 0.2
    heading_tolerance_rad: float = 0.05
    position_tolerance_m: float = 10.0
    window_s: float = 1.0
    max_refused: int = 5
    reanchor_after_s: float = 1.0
    consistency_window_s: float = 2.0
    heading_consistency_rad: float = 0.1
    heading_drift_rad_s: float = 0.05
    position_consistency_m: float = 5.0
    velocity_drift_m_s: float = 0.5
    sample_period_s: float = 0.01


@dataclass(slots=True)  # not frozen: a frozen one's __init__ cost 1 us a sample more
class _Track:
    """An accepted sample's place on the track, every field summed from the window's start:
    time, heading (unwrapped), the integral of the yaw rate, the position (north, east), the
    integral of the velocity, and the trapezoids' worst error over gaps in the samples."""

    t_s: float
    heading_rad: float
    turned_rad: float
    north_m: float
    east_m: float
    run_north_m: float
    run_east_m: float
    gap_heading_rad: float
    gap_position_m: float


@dataclass(slots=True)
class _Step:
    """What :meth:`NavPlausibility._relative` measured between the reference and a sample."""

    dt_s: float
    dpsi_rad: float  # heading change (wrapped)
    turned_rad: float  # the yaw rate's trapezoid
    north_m: float  # position change
    east_m: float
    run_north_m: float  # the velocity's trapezoid
    run_east_m: float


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
        self._track: deque[_Track] = deque()  # accepted samples within the window, oldest first
        self._step: _Step | None = None  # the last _relative's measurements
        # the last windowed check's drifts as shares of their thresholds (1.0: refused)
        self._heading_share = 0.0
        self._position_share = 0.0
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
                self._track.clear()
            else:
                verdict = self._relative(self._ref, sample, self._elapsed(sample, t_s))
                if verdict.accepted:
                    verdict = self._windowed()
        self._last_seen_t_s = t_s
        if verdict.accepted:
            self._ref, self._ref_t_s = sample, t_s
            if not self._track:
                self._track.append(
                    _Track(0.0, sample.heading_rad, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                )
        else:
            self.refused += 1
            self.refused_by[verdict.check] += 1
            self.last_reason = verdict.reason
            self._refusals.append(t_s)
        return verdict

    def _windowed(self) -> Verdict:
        """The sample ``_relative`` just passed, against the oldest accepted one within the
        window; accepted, it extends the track."""
        step, track, lim = self._step, self._track, self.limits
        if step is None or not track:
            return ACCEPT
        last, first = track[-1], track[0]
        # a gap in the samples (a loaded host, a sensor hiccup) in a hard turn: the trapezoid
        # over it may miss by a dt^2 / 4, as the per-packet check allows; at the sensor's own
        # rate the term is left out (over a window of steps it would swamp the fixed parts)
        late = max(step.dt_s - lim.sample_period_s, 0.0)
        new = _Track(
            last.t_s + step.dt_s,
            last.heading_rad + step.dpsi_rad,
            last.turned_rad + step.turned_rad,
            last.north_m + step.north_m,
            last.east_m + step.east_m,
            last.run_north_m + step.run_north_m,
            last.run_east_m + step.run_east_m,
            last.gap_heading_rad + lim.max_yaw_accel_rad_s2 * late * late / 4,
            last.gap_position_m + lim.max_accel_m_s2 * late * late / 4,
        )
        span = new.t_s - first.t_s
        drift = (new.heading_rad - first.heading_rad) - (new.turned_rad - first.turned_rad)
        gaps = new.gap_heading_rad - first.gap_heading_rad
        allowed = lim.heading_consistency_rad + lim.heading_drift_rad_s * span + gaps
        self._heading_share = abs(drift) / allowed
        if not abs(drift) <= allowed:
            return Verdict(
                False,
                "heading_drift",
                f"heading drifted {drift:.3g} rad from the integrated yaw rate in {span:.2f} s",
            )
        off_north = (new.north_m - first.north_m) - (new.run_north_m - first.run_north_m)
        off_east = (new.east_m - first.east_m) - (new.run_east_m - first.run_east_m)
        off = math.hypot(off_north, off_east)
        gaps = new.gap_position_m - first.gap_position_m
        allowed = lim.position_consistency_m + lim.velocity_drift_m_s * span + gaps
        self._position_share = off / allowed
        if not off <= allowed:
            return Verdict(
                False,
                "position_drift",
                f"position drifted {off:.4g} m from the integrated velocity in {span:.2f} s",
            )
        track.append(new)
        while new.t_s - track[0].t_s > lim.consistency_window_s:
            track.popleft()
        return ACCEPT

    def window_shares(self) -> tuple[float, float]:
        """The last windowed check's heading and position drift, each as a share of its
        threshold (above 1: refused); what ``tools/dev/nav_consistency`` reports."""
        return self._heading_share, self._position_share

    def fault(self, now_s: float) -> str:
        """The NAV420 failsafe's reason while too many samples were refused lately, or ''."""
        lim = self.limits
        while self._refusals and self._refusals[0] <= now_s - lim.window_s:
            self._refusals.popleft()
        n = len(self._refusals)
        if n < lim.max_refused:
            return ""
        within = f"{n} samples refused in {lim.window_s:g} s"
        return Failsafe(
            FailsafeCode.NAV_IMPLAUSIBLE, f"nav420: implausible data, {within} ({self.last_reason})"
        )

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
        change = math.remainder(s.heading_rad - ref.heading_rad, math.tau)
        dpsi = math.remainder(change - turned, math.tau)
        if not abs(dpsi) <= lim.heading_tolerance_rad + lim.max_yaw_accel_rad_s2 * dt * dt / 4:
            return Verdict(
                False,
                "heading",
                f"heading moved {dpsi:.3g} rad beyond what the yaw rate explains",
            )
        north, east = to_local(s.latitude_rad, s.longitude_rad, ref.latitude_rad, ref.longitude_rad)
        run_north = 0.5 * (s.v_north_m_s + ref.v_north_m_s) * dt
        run_east = 0.5 * (s.v_east_m_s + ref.v_east_m_s) * dt
        jump = math.hypot(north - run_north, east - run_east)
        if not jump <= lim.position_tolerance_m + lim.max_accel_m_s2 * dt * dt / 4:
            return Verdict(
                False, "position", f"position jumped {jump:.4g} m beyond what the velocity explains"
            )
        self._step = _Step(dt, change, turned, north, east, run_north, run_east)
        return ACCEPT
