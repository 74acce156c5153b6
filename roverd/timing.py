"""Fixed-rate scheduling on absolute deadlines, and per-tick statistics.

Deadlines are ``t0 + k * period`` on the monotonic clock, so the loop does
not drift; a tick that ends after the next deadline is an overrun, and the
periods it overran are skipped (counted), not run back to back in a burst.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from roverd.messages import LoopStats

WINDOW = 2000  # ticks kept for percentiles (20 s at 100 Hz)


class RollingStats:
    """The last ``WINDOW`` values of one figure; percentiles on demand (not per tick)."""

    def __init__(self, window: int = WINDOW) -> None:
        self._values = np.zeros(window)
        self._n = 0
        self.max_ever = 0.0

    def add(self, value: float) -> None:
        self._values[self._n % len(self._values)] = value
        self._n += 1
        self.max_ever = max(self.max_ever, value)

    def summary(self) -> tuple[float, float, float]:
        """(p50, p99, max) over the window; zeros before the first value."""
        if self._n == 0:
            return (0.0, 0.0, 0.0)
        values = self._values[: min(self._n, len(self._values))]
        p50, p99 = np.percentile(values, [50, 99])
        return (float(p50), float(p99), float(values.max()))


@dataclass
class TickTiming:
    scheduled_ns: int
    started_ns: int


class Scheduler:
    """Sleeps to absolute deadlines; ``clock_ns`` and ``sleep_s`` are injected for tests."""

    def __init__(
        self,
        period_ns: int,
        clock_ns: Callable[[], int],
        sleep_s: Callable[[float], None],
    ) -> None:
        self.period_ns = period_ns
        self._clock_ns = clock_ns
        self._sleep_s = sleep_s
        self._next_ns: int | None = None
        self.overruns = 0
        self.missed_periods = 0
        self.ticks = 0
        self.period_error_us = RollingStats()
        self.exec_time_us = RollingStats()
        self.last_period_error_us = 0.0
        self.last_exec_time_us = 0.0

    def wait(self) -> TickTiming:
        """Block until the next deadline; return when it was due and when we woke."""
        now = self._clock_ns()
        if self._next_ns is None:
            self._next_ns = now
        elif now > self._next_ns + self.period_ns:
            # the last tick overran by whole periods: skip them, keep the phase
            missed = (now - self._next_ns) // self.period_ns
            self.missed_periods += missed
            self.overruns += 1
            self._next_ns += missed * self.period_ns
        delay_ns = self._next_ns - now
        if delay_ns > 0:
            self._sleep_s(delay_ns / 1e9)
        started = self._clock_ns()
        scheduled = self._next_ns
        self.last_period_error_us = abs(started - scheduled) / 1000.0
        self.period_error_us.add(self.last_period_error_us)
        self._next_ns += self.period_ns
        self.ticks += 1
        return TickTiming(scheduled, started)

    def finished(self, timing: TickTiming) -> None:
        end = self._clock_ns()
        self.last_exec_time_us = (end - timing.started_ns) / 1000.0
        self.exec_time_us.add(self.last_exec_time_us)

    def stats(self, sample_age_ms: RollingStats) -> LoopStats:
        return LoopStats(
            period_error_us=self.period_error_us.summary(),
            exec_time_us=self.exec_time_us.summary(),
            sample_age_ms=sample_age_ms.summary(),
            overruns=self.overruns,
            missed_periods=self.missed_periods,
            ticks=self.ticks,
        )
