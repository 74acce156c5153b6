"""The steering's transport delay, searched online (:class:`DelaySearch`).

The yaw estimator (:mod:`roverd.control.estimator`) regresses the filtered yaw
acceleration on the filtered control term of one tick back; a servo that
answers late, or a CAN or serial hop, puts the response further back. This
module weighs a few candidate delays against each other and tells the
estimator which regressor to use.
"""

from __future__ import annotations

import math
from typing import Final

__all__ = ["DELAY_CANDIDATES_S", "DelaySearch"]

# the transport delays (beyond the regressor's one tick) the delay search weighs, up to
# the configured longest: dense where servos and serial or CAN hops put them [s]
DELAY_CANDIDATES_S: Final = (0.02, 0.04, 0.07, 0.10, 0.13, 0.16, 0.19, 0.24, 0.29)
# a candidate is taken when its residual is at most this share of the one in use ...
DELAY_SWITCH_RATIO: Final = 0.7
# ... for this long of learning (a corner's worth: one manoeuvre's fit is not evidence)
DELAY_SWITCH_S: Final = 2.0
# the fits' memory (exponential forgetting), several corners long
DELAY_MEMORY_S: Final = 20.0
# the fits are weighed every this many learning ticks (their memory is 500 weighings long)
DELAY_WEIGH_EVERY: Final = 4
# the candidates are counted in the mean of this many first periods, within these bounds
# (a daemon's first dt may be a stall or a burst; 0.002 s keeps the ring at most 150 long)
DELAY_PERIOD_TICKS: Final = 50
MIN_DELAY_PERIOD_S: Final = 0.002
MAX_DELAY_PERIOD_S: Final = 0.05


class DelaySearch:
    """Which transport delay of the applied control term explains the filtered response best.

    A delay the model does not know (a servo that answers late, a CAN or serial hop)
    leaves the regression ``F(dx/dt) = b F(g) - k F(c) + d F(1)`` with a regressor that
    leads the response: the closed loop's own ringing then fits best with a smaller
    ``b``, the inversion divides by it, and a loop that the delay had only weakened
    goes unstable (steer-delay at 0.2 s, docs/controller.md). The search keeps, for
    each candidate delay, a least-squares fit of ``b`` alone to what the other terms
    leave, with ``F(g)`` that many ticks back as its regressor; the estimator uses the
    candidate whose residual is clearly and lastingly the smallest, with a ``b`` inside
    its bounds (an anti-phase fit of a ringing loop is not a delay).

    ``F`` commutes with a delay, so the candidates' regressors are the model's own
    filtered regressor, kept in a ring: while the search keeps the model's one tick the
    estimator's arithmetic is what it is without it. The candidates are counted in ticks
    of the loop's period, the mean of the first ``DELAY_PERIOD_TICKS`` periods (a
    daemon's measured ``dt`` jitters, and its first may be anything).
    """

    def __init__(self, max_delay_s: float, b_bounds: tuple[float, float]) -> None:
        self._max_delay_s = max_delay_s
        self._b_lo, self._b_hi = b_bounds
        self.reset()

    def reset(self) -> None:
        """Back to the model's one tick, nothing weighed."""
        self._offsets: list[int] = []  # ticks back in the ring, 0 = the model's
        self._dt = -1.0  # the loop's period the candidates are counted in (-1: not yet)
        self._period_sum = 0.0
        self._periods = 0
        self._ring: list[float] = []  # the model's filtered regressor, the last ticks
        self._head = 0
        self._syg: list[float] = []
        self._sgg: list[float] = []
        self._syy = 0.0
        self._better_s = 0.0
        self._forget = 1.0
        self._count = 0
        self.index = 0
        self.delay_s = 0.0  # the delay in use, beyond the model's one tick

    def _start(self, period_s: float) -> None:
        offsets = {0}
        for delay in DELAY_CANDIDATES_S:
            if delay <= self._max_delay_s + 1e-9:
                offsets.add(round(delay / period_s))
        self._offsets = sorted(offsets)
        n = len(self._offsets)
        self._ring = [0.0] * (self._offsets[-1] + 1)
        self._syg = [0.0] * n
        self._sgg = [0.0] * n
        self._dt = period_s
        self._forget = math.exp(-DELAY_WEIGH_EVERY * period_s / DELAY_MEMORY_S)

    def regressor(self, model_filtered: float, dt_s: float) -> float:
        """Keep this tick's ``F(g)`` of the model's tick; ``F(g)`` of the delay in use."""
        ring = self._ring
        if not ring:
            self._period_sum += dt_s
            self._periods += 1
            if self._periods >= DELAY_PERIOD_TICKS:
                mean = round(self._period_sum / self._periods, 6)  # no summing noise
                self._start(min(max(mean, MIN_DELAY_PERIOD_S), MAX_DELAY_PERIOD_S))
            return model_filtered
        if not math.isfinite(model_filtered):
            self.reset()  # a poisoned ring would hold the search for good
            return model_filtered
        head = self._head + 1
        head = 0 if head == len(ring) else head
        ring[head] = model_filtered
        self._head = head
        if self.index == 0:
            return model_filtered
        return self._back(self._offsets[self.index])

    def _back(self, ticks: int) -> float:
        j = self._head - ticks
        return self._ring[j + len(self._ring) if j < 0 else j]

    def weigh(self, left: float, dt_s: float) -> bool:
        """Fit ``left`` (the response less the damping and disturbance terms) with each
        candidate, every few learning ticks; True when the delay in use changed."""
        if not self._ring or not math.isfinite(left):
            return False
        self._count += 1
        if self._count < DELAY_WEIGH_EVERY:
            return False
        self._count = 0
        lam = self._forget
        self._syy = syy = lam * self._syy + left * left
        offsets, syg, sgg = self._offsets, self._syg, self._sgg
        b_lo, b_hi = self._b_lo, self._b_hi
        best, best_residual, current = 0, math.inf, math.inf
        for i in range(len(offsets)):
            f = self._back(offsets[i])
            syg[i] = sy = lam * syg[i] + left * f
            sgg[i] = sf = lam * sgg[i] + f * f
            residual = syy - sy * sy / sf if sf > 0.0 else syy
            if i == self.index:
                current = residual
            # a fit whose b is outside its bounds (anti-phase, or absurd) cannot win
            plausible = sf > 0.0 and b_lo * sf <= sy <= b_hi * sf
            if plausible and residual < best_residual:
                best, best_residual = i, residual
        if best == self.index or not best_residual < DELAY_SWITCH_RATIO * current:
            self._better_s = 0.0
            return False
        self._better_s += DELAY_WEIGH_EVERY * self._dt
        if self._better_s < DELAY_SWITCH_S:
            return False
        self._better_s = 0.0
        self.index = best
        self.delay_s = offsets[best] * self._dt
        return True

    @property
    def in_use(self) -> float:
        """``F(g)`` of the candidate in use."""
        return self._back(self._offsets[self.index]) if self._ring else 0.0
