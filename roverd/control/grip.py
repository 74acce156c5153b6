"""The grip observer: the lateral acceleration a rover has shown it can reach.

A tyre that slides gives no more sideways force than the road's grip, so a turn
that asks more is not made, whatever the steering does: the rover's heading falls
behind its reference and stays behind while the turn lasts. Nothing the inner loop
can do about that helps; going slower does, because a turn of radius ``R`` at speed
``V`` needs ``V^2 / R`` of grip and a correction of ``r`` needs ``V r``.

The observer watches for that: a heading error (the guidance's reference less the
measured heading) of at least ``slide_heading_error_rad`` held for ``slide_s``, at
:data:`MIN_SLIDE_SPEED_M_S` or faster, is a slide. The lateral acceleration the
rover reached (``|V r|``, low-passed, the most of the last seconds) is then taken
as its grip, and the guidance plans for ``grip_margin`` of it: a slower speed
profile and a bound on the turn rate it asks. The figure doubles every
``grip_recovery_s`` without a slide, so grip that comes back (a wet patch left
behind) is found again; until it reaches the configured limit, the next corner
that asks too much slides again and lowers it anew.

The observer cannot tell grip from a steering that cannot turn the rover as asked (a
jammed or weak steering channel on a corner): both show the same heading error at the
same lateral acceleration, and both ask the same of the guidance.
"""

from __future__ import annotations

import math
from typing import Final

from roverd.control.params import GuidanceConfig

LATERAL_FILTER_S: Final = 0.5  # |V r| is low-passed over this: the yaw rate's noise is cut
PEAK_HOLD_S: Final = 5.0  # the reached acceleration is the most of the filtered, decaying by this
# the grip figure is at least this (a slide that reached nothing: a jammed steering on a
# straight); the guidance plans for grip_margin of the figure, and drives the lowest of
# its profiles (paths.grip_levels, 0.0625 m/s^2) when that is below them all
MIN_GRIP_M_S2: Final = 0.05
# Below this speed a heading held off is no slide: the steering's geometry limits the
# turn (V (tan(delta_f) + tan(delta_r)) / L: the reference's 0.6 rad/s needs 0.24 m/s
# at full lock on the simulated rover, 0.44 m and 0.5 rad a wheel pair), and a rover
# that starts from rest toward a path to one side lags its reference without sliding.
MIN_SLIDE_SPEED_M_S: Final = 0.5
# a held error counts at most this a tick: one tick of a stalled loop is no slide
MAX_COUNTED_TICK_S: Final = 0.1


class GripObserver:
    """Per tick :meth:`update`; :attr:`planned_m_s2` is the lateral acceleration the guidance
    may ask (``inf``: the configured limit, no slide seen or grip recovered)."""

    def __init__(self, cfg: GuidanceConfig) -> None:
        self._threshold = cfg.slide_heading_error_rad
        self._slide_s = cfg.slide_s
        self._margin = cfg.grip_margin
        self._limit = cfg.lateral_accel_limit_m_s2
        self._recovery_rate = math.log(2.0) / cfg.grip_recovery_s
        self._dt = -1.0  # the tick period the gains below were computed for
        self._filter_gain = 0.0
        self._peak_decay = 1.0
        self._growth = 1.0
        self.reset()

    def reset(self) -> None:
        self.grip_m_s2 = math.inf  # the lateral acceleration the tyres gave in a slide
        self.planned_m_s2 = math.inf
        self.slides = 0  # slides seen since the reset
        self.sliding = False
        self._lateral = 0.0  # |V r|, low-passed
        self._peak = 0.0  # its most, decaying over PEAK_HOLD_S
        self._over_s = 0.0  # how long the heading has been held off, before a slide
        self._under_s = 0.0  # how long it has been back, in a slide
        self._before = math.inf  # the grip figure when this slide began
        self._slide_peak = 0.0  # the most of _peak in this slide
        # each slide after the first halves the rate the figure grows at again: the
        # probe that slid was too soon (a field that stays slippery is probed ever less)
        self._backoff = 1.0
        if self._dt > 0.0:
            self._set_dt(self._dt)

    def _begin_slide(self, dt_s: float) -> None:
        self.sliding = True
        self.slides += 1
        self._over_s = self._under_s = 0.0
        self._before = self.grip_m_s2
        self._slide_peak = 0.0
        if self.slides > 1:
            self._backoff *= 2.0
            self._set_dt(dt_s)

    def _set_dt(self, dt_s: float) -> None:
        self._dt = dt_s
        self._filter_gain = 1.0 - math.exp(-dt_s / LATERAL_FILTER_S)
        self._peak_decay = math.exp(-dt_s / PEAK_HOLD_S)
        self._growth = math.exp(self._recovery_rate * dt_s / self._backoff)

    def update(
        self, speed_m_s: float, yaw_rate_rad_s: float, heading_error_rad: float, dt_s: float
    ) -> float:
        """One tick: the measured speed and yaw rate and the heading error (reference less
        measured); returns :attr:`planned_m_s2`."""
        if dt_s != self._dt:
            self._set_dt(dt_s)
        lateral = abs(speed_m_s * yaw_rate_rad_s)
        if lateral < math.inf:  # false for NaN: a bad sample is not let into the filter
            self._lateral += self._filter_gain * (lateral - self._lateral)
        decayed = self._peak * self._peak_decay
        self._peak = self._lateral if self._lateral > decayed else decayed
        # a stalled tick counts as no more than MAX_COUNTED_TICK_S of a held error
        counted = dt_s if dt_s < MAX_COUNTED_TICK_S else MAX_COUNTED_TICK_S
        off = abs(heading_error_rad) >= self._threshold  # false for NaN
        if self.sliding:
            # it ends once the heading has been back within the threshold for slide_s,
            # however slow the rover has become: a dip of a tick does not end it
            self._under_s = 0.0 if off else self._under_s + counted
            self.sliding = self._under_s < self._slide_s
        else:
            # it starts only at speed: below MIN_SLIDE_SPEED_M_S the geometry limits the turn
            held = off and speed_m_s >= MIN_SLIDE_SPEED_M_S
            self._over_s = self._over_s + counted if held else 0.0
            if self._over_s >= self._slide_s:
                self._begin_slide(dt_s)
        if self.sliding:
            # the most reached in the slide (its ticks with the heading off) and the
            # seconds before: a longer slide only raises it, and never above what the
            # figure was before the slide
            if off:
                self._slide_peak = max(self._slide_peak, self._peak)
            reached = max(self._slide_peak, MIN_GRIP_M_S2)
            self.grip_m_s2 = min(reached, self._before)
        elif self.grip_m_s2 < math.inf:
            self.grip_m_s2 *= self._growth
            if self.grip_m_s2 * self._margin >= self._limit:
                self.grip_m_s2 = math.inf  # recovered: the configured limit again
        self.planned_m_s2 = self.grip_m_s2 * self._margin
        return self.planned_m_s2
