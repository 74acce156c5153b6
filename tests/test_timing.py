"""The scheduler keeps absolute deadlines, counts overruns and skips missed periods."""

from __future__ import annotations

from roverd.timing import RollingStats, Scheduler


class FakeClock:
    def __init__(self) -> None:
        self.now_ns = 1_000_000_000

    def clock(self) -> int:
        return self.now_ns

    def sleep(self, seconds: float) -> None:
        self.now_ns += round(seconds * 1e9)


def test_deadlines_do_not_drift_with_work_time() -> None:
    clk = FakeClock()
    sched = Scheduler(10_000_000, clk.clock, clk.sleep)
    starts = []
    for _ in range(100):
        t = sched.wait()
        starts.append(t.started_ns)
        clk.now_ns += 3_000_000  # 3 ms of work each tick
        sched.finished(t)
    assert starts[-1] - starts[0] == 99 * 10_000_000
    assert sched.overruns == 0 and sched.missed_periods == 0


def test_overrun_skips_missed_periods_instead_of_bursting() -> None:
    clk = FakeClock()
    sched = Scheduler(10_000_000, clk.clock, clk.sleep)
    t = sched.wait()
    t0 = t.scheduled_ns
    clk.now_ns += 35_000_000  # one tick took 3.5 periods
    sched.finished(t)
    t2 = sched.wait()
    assert sched.overruns == 1
    assert sched.missed_periods == 2
    assert t2.scheduled_ns == t0 + 3 * 10_000_000  # the phase is kept
    t3 = sched.wait()
    assert t3.scheduled_ns - t2.scheduled_ns == 10_000_000  # no burst
    assert t3.started_ns >= t3.scheduled_ns


def test_rolling_stats() -> None:
    stats = RollingStats(window=100)
    assert stats.summary() == (0.0, 0.0, 0.0)
    for v in range(1000):
        stats.add(float(v))
    p50, p99, mx = stats.summary()
    assert mx == 999.0 and 940 <= p50 <= 960 and p99 > 990
    assert stats.max_ever == 999.0
