"""Fixed-rate scheduling on absolute deadlines, and per-tick statistics.

Deadlines are ``t0 + k * period`` on the monotonic clock, so the loop does
not drift. A tick (or a stall) that ends more than a whole period after the
next deadline is an overrun: the periods it covered are skipped (counted as
missed), not run back to back in a burst. One that ends less than a period
late only starts the next tick late, which the period error (its rolling
percentiles, the run's maximum and the histogram) shows, not the overrun count.
"""

from __future__ import annotations

import bisect
import math
import select
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from roverd.messages import Histogram as HistogramMsg

WINDOW = 2000  # ticks kept for percentiles (20 s at 100 Hz)


class RollingStats:
    """The last ``WINDOW`` values of one figure; percentiles on demand (not per tick).

    A plain list, not a numpy array: ``add`` runs in the tick, whose code starts cold
    after each wait, and a list's store touches none of numpy's machinery.
    """

    def __init__(self, window: int = WINDOW) -> None:
        self._values = [0.0] * window
        self._n = 0
        self.max_ever = 0.0

    def add(self, value: float) -> None:
        self._values[self._n % len(self._values)] = value
        self._n += 1
        self.max_ever = max(self.max_ever, value)

    def copy(self) -> RollingStats:
        """The same figures, apart from this one (for a reader on another thread)."""
        out = RollingStats.__new__(RollingStats)
        out._values = self._values.copy()
        out._n = self._n
        out.max_ever = self.max_ever
        return out

    def summary(self) -> tuple[float, float, float]:
        """(p50, p99, max) over the window; zeros before the first value."""
        if self._n == 0:
            return (0.0, 0.0, 0.0)
        values = np.array(self._values[: min(self._n, len(self._values))])
        # np.percentile's linear interpolation from one partition: ~10 us instead of ~50 us
        # for each of the three figures a status carries (its tick must stay in budget)
        last = len(values) - 1
        positions = (0.5 * last, 0.99 * last)
        ranks = sorted({math.floor(p) for p in positions} | {math.ceil(p) for p in positions})
        part = np.partition(values, ranks)
        out = []
        for p in positions:
            lo, hi = math.floor(p), math.ceil(p)
            out.append(float(part[lo] + (part[hi] - part[lo]) * (p - lo)))
        return (out[0], out[1], float(part[last]) if last in ranks else float(values.max()))


class TickSource(Protocol):
    """A sensor whose samples start ticks (the NAV420 link)."""

    def fileno(self) -> int | None:
        """The descriptor to wait on; None while the port is closed."""
        ...

    def pump(self, now_s: float) -> int | None:
        """Read and decode what has arrived; the newest undelivered sample's arrival [ns]."""
        ...

    def rest_of_frame_s(self) -> float:
        """How long the rest of a packet already begun needs on the wire (0: none begun)."""
        ...


def wait_readable(fd: int | None, timeout_s: float) -> bool:
    """Block until ``fd`` is readable or ``timeout_s`` has passed (microsecond timeout);
    True when it may be read (readable, or broken: the read is what tells).

    ``select`` rather than ``poll``: poll's timeout is whole milliseconds, which would
    make a deadline up to 1 ms late; one descriptor, so select's limits do not matter.
    """
    if fd is None:
        if timeout_s > 0:
            time.sleep(timeout_s)
        return False
    try:
        readable, _, _ = select.select([fd], [], [], max(0.0, timeout_s))
    except (OSError, ValueError):
        # the port went away under us: the next pump notices and schedules a reopen
        if timeout_s > 0:
            time.sleep(timeout_s)
        return True  # "read it": the read is what finds the port gone
    return bool(readable)


class Histogram:
    """Counts of a figure over the whole run, in fixed bins (constant cost per value)."""

    def __init__(self, edges: tuple[float, ...]) -> None:
        self.edges = edges
        self.counts = [0] * (len(edges) + 1)

    def add(self, value: float) -> None:
        self.counts[bisect.bisect_right(self.edges, value)] += 1

    def message(self) -> HistogramMsg:
        return HistogramMsg(edges=self.edges, counts=tuple(self.counts))


FRAME_MARGIN_NS = 300_000  # wake this much before a packet's last byte is due on the wire
IDLE_GUARD_NS = 1_500_000  # no command intake this close before an expected sample

# bin edges: period error [us], sample age at actuation [ms]
PERIOD_ERROR_EDGES_US = (50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0, 5000.0, 10000.0)
SAMPLE_AGE_EDGES_MS = (0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0)


@dataclass(slots=True)
class TickTiming:
    scheduled_ns: int  # the deadline (or, for a sample tick, the grid time it replaced)
    started_ns: int
    by_sample: bool = False  # a sample's arrival started this tick (not the deadline)
    sample_ns: int | None = None  # arrival of the newest sample waiting for this tick


class Scheduler:
    """Absolute deadlines; optionally started early by a sensor's samples.

    Without a :class:`TickSource`, ``wait`` sleeps to ``t0 + k * period``. With
    one, it waits on the sensor's descriptor with the deadline as the timeout:

    - a sample that arrives inside the tick's window (from half a period, or
      half a sensor period when the sensor is faster, before the grid time up
      to the deadline) starts the tick at once, and the grid is re-anchored to
      its arrival, so the loop follows the sensor's clock instead of slipping
      against it;
    - when a sample is expected near this grid time (from the last arrival and
      ``sensor_period_ns``), the deadline is the grid time plus ``grace_ns``, so
      ordinary jitter does not split a packet from its tick; otherwise (a sensor
      slower than the loop, between its samples) the deadline is the grid time;
    - a sample that arrives before the window (a sensor faster than the loop,
      or, while locking on, one whose phase is early) is read and decoded at
      once and held for the next tick, which re-anchors the grid to it too;
    - no sample by the deadline: the tick runs on the deadline, and the grid
      goes on from there (absolute, no drift), the stale-sensor failsafe
      judging the sample's age as before.

    ``clock_ns``, ``sleep_s`` and ``wait_readable`` are injected for tests.
    """

    def __init__(
        self,
        period_ns: int,
        clock_ns: Callable[[], int],
        sleep_s: Callable[[float], None],
        *,
        sensor_period_ns: int | None = None,
        grace_ns: int | None = None,
        idle_every_ns: int | None = None,
        readable: Callable[[int | None, float], bool] = wait_readable,
    ) -> None:
        self.period_ns = period_ns
        self._clock_ns = clock_ns
        self._sleep_s = sleep_s
        self._readable = readable
        self.sensor_period_ns = sensor_period_ns or period_ns
        self.window_ns = min(period_ns, self.sensor_period_ns) // 2
        self.grace_ns = grace_ns if grace_ns is not None else period_ns // 4
        self.idle_every_ns = idle_every_ns
        self._next_ns: int | None = None
        self._last_sample_ns: int | None = None  # arrival of the last sample that started a tick
        self.overruns = 0
        self.missed_periods = 0
        self.ticks = 0
        self.sample_ticks = 0
        self.deadline_ticks = 0
        self.period_error_us = RollingStats()
        self.period_error_hist = Histogram(PERIOD_ERROR_EDGES_US)
        self.exec_time_us = RollingStats()
        self.last_period_error_us = 0.0
        self.last_exec_time_us = 0.0
        self.last_by_sample = False

    def _skip_missed(self, now: int) -> None:
        assert self._next_ns is not None
        if now > self._next_ns + self.period_ns:
            # the last tick overran by whole periods: skip them, keep the phase
            missed = (now - self._next_ns) // self.period_ns
            self.missed_periods += missed
            self.overruns += 1
            self._next_ns += missed * self.period_ns

    def _sample_expected(self, grid_ns: int) -> bool:
        """Is one of the sensor's samples due near ``grid_ns`` (judged from the last one)?"""
        last = self._last_sample_ns
        if last is None:
            return False
        n = round((grid_ns - last) / self.sensor_period_ns)
        return abs(last + n * self.sensor_period_ns - grid_ns) <= self.window_ns

    def wait(
        self, source: TickSource | None = None, idle: Callable[[float], None] | None = None
    ) -> TickTiming:
        """Block until a sample or the deadline starts the next tick; say which and when.

        ``idle(now_s)`` is called every ``idle_every_ns`` while waiting (command intake).
        """
        now = self._clock_ns()
        if self._next_ns is None:
            self._next_ns = now
        else:
            self._skip_missed(now)
        grid = self._next_ns
        if source is None:
            timing = self._sleep_until(grid, now)
        else:
            timing = self._wait_for_sample(source, grid, now, idle)
        error_ns = timing.started_ns - timing.scheduled_ns
        self.last_period_error_us = abs(error_ns) / 1000.0
        self.period_error_us.add(self.last_period_error_us)
        self.period_error_hist.add(self.last_period_error_us)
        self.last_by_sample = timing.by_sample
        if timing.by_sample:
            self.sample_ticks += 1
        else:
            self.deadline_ticks += 1
        if timing.sample_ns is not None:
            # the grid follows the newest sample the tick takes: the next grid time is the
            # first whole period after its arrival still ahead (for a sample tick, one period)
            self._last_sample_ns = timing.sample_ns
            periods = (timing.started_ns - timing.sample_ns) // self.period_ns + 1
            self._next_ns = timing.sample_ns + max(1, periods) * self.period_ns
        else:
            self._next_ns = grid + self.period_ns
        self.ticks += 1
        return timing

    def _sleep_until(self, deadline: int, now: int) -> TickTiming:
        delay_ns = deadline - now
        if delay_ns > 0:
            self._sleep_s(delay_ns / 1e9)
        return TickTiming(deadline, self._clock_ns())

    def _wait_for_sample(
        self, source: TickSource, grid: int, now: int, idle: Callable[[float], None] | None
    ) -> TickTiming:
        opens = grid - self.window_ns
        expected = self._sample_expected(grid)
        deadline = grid + self.grace_ns if expected else grid
        # no command intake just before a sample is due: the sample would wait for it
        quiet_from = grid - IDLE_GUARD_NS if expected else deadline
        next_idle = now + self.idle_every_ns if self.idle_every_ns else None
        slept_for = 0
        arrival: int | None = None
        # Read only when bytes may have come: a wait that timed out (command intake's
        # wake-ups) brought none. Each read is two system calls and the decoder's code,
        # cold: 13 us median a read in the daemon here, 12 reads a tick before this.
        bytes_may_have_come = True
        while True:
            if bytes_may_have_come:
                arrival = source.pump(now / 1e9)
            if arrival is not None and arrival >= opens:
                return TickTiming(grid, self._clock_ns(), True, arrival)
            if now >= deadline:
                return TickTiming(deadline, now, False, arrival)
            wake = deadline if next_idle is None else min(deadline, next_idle)
            rest_ns = round(source.rest_of_frame_s() * 1e9) - FRAME_MARGIN_NS
            if rest_ns > 0 and rest_ns != slept_for and wake > now:
                # a packet has begun: its last byte cannot come before the wire time of the
                # rest, so sleep through the bytes in between instead of waking for each
                # (once per partial packet: if no byte came meanwhile, wait on the port)
                slept_for = rest_ns
                self._sleep_s(min(rest_ns, wake - now) / 1e9)
                now = self._clock_ns()
                bytes_may_have_come = True
                continue
            fd = source.fileno()
            # no descriptor (a closed port, a simulated source): read every time, as the
            # read is also what reopens the port
            bytes_may_have_come = self._readable(fd, (wake - now) / 1e9) or fd is None
            now = self._clock_ns()
            if next_idle is not None and idle is not None and now >= next_idle:
                if now < quiet_from:
                    idle(now / 1e9)
                    now = self._clock_ns()
                next_idle = now + (self.idle_every_ns or 0)

    def finished(self, timing: TickTiming) -> None:
        end = self._clock_ns()
        self.last_exec_time_us = (end - timing.started_ns) / 1000.0
        self.exec_time_us.add(self.last_exec_time_us)
