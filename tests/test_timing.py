"""The scheduler keeps absolute deadlines, counts overruns and skips missed periods."""

from __future__ import annotations

import itertools

from roverd.loop.timing import RollingStats, Scheduler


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


class ScriptedSensor:
    """A sensor whose samples arrive at scripted times on the fake clock (a TickSource)."""

    def __init__(self, clk: FakeClock, arrivals_ns: list[int]) -> None:
        self.clk = clk
        self.arrivals = arrivals_ns
        self.next_index = 0
        self.pending: list[int] = []
        self.delivered: list[int] = []

    def fileno(self) -> int | None:
        return 3

    def rest_of_frame_s(self) -> float:
        return 0.0

    def pump(self, now_s: float) -> int | None:
        while (
            self.next_index < len(self.arrivals)
            and self.arrivals[self.next_index] <= self.clk.now_ns
        ):
            self.pending.append(self.arrivals[self.next_index])
            self.next_index += 1
        return self.pending[-1] if self.pending else None

    def readable(self, fd: int | None, timeout_s: float) -> bool:
        """Sleep until the next arrival or the timeout, whichever is first."""
        wake = self.clk.now_ns + max(0, round(timeout_s * 1e9))
        upcoming = self.arrivals[self.next_index] if self.next_index < len(self.arrivals) else None
        if upcoming is not None and upcoming <= wake:
            self.clk.now_ns = max(self.clk.now_ns, upcoming)
            return True
        self.clk.now_ns = wake
        return False

    def poll(self) -> list[int]:
        self.pump(0.0)
        out, self.pending = self.pending, []
        self.delivered += out
        return out


PERIOD = 10_000_000


def _sensor_loop(
    sensor_period_ns: float, seconds: float, *, drop: set[int] | None = None, exec_ns: int = 300_000
) -> tuple[Scheduler, ScriptedSensor, list[tuple[int, bool, list[int]]]]:
    """Run the scheduler against a sensor; each tick drains it and works ``exec_ns``."""
    clk = FakeClock()
    t0 = clk.now_ns + 3_300_000  # the sensor's phase is its own
    n = int(seconds * 1e9 / sensor_period_ns)
    arrivals = [t0 + round(k * sensor_period_ns) for k in range(n) if k not in (drop or set())]
    sensor = ScriptedSensor(clk, arrivals)
    sched = Scheduler(
        PERIOD,
        clk.clock,
        clk.sleep,
        sensor_period_ns=round(sensor_period_ns),
        readable=sensor.readable,
    )
    ticks = []
    while clk.now_ns < arrivals[-1]:  # to the sensor's last sample
        timing = sched.wait(sensor)
        assert sched.last_by_sample is timing.by_sample  # what the tick's record says
        ticks.append((timing.started_ns, timing.by_sample, sensor.poll()))
        clk.now_ns += exec_ns
        sched.finished(timing)
    return sched, sensor, ticks


def test_a_sample_starts_its_tick_at_once_and_the_loop_follows_the_sensor_clock() -> None:
    # a sensor 250 ppm slow: over 60 s a loop on its own clock would slip 15 ms (1.5 periods)
    sched, sensor, ticks = _sensor_loop(PERIOD * 1.00025, 60.0)
    by_sample = [(start, got) for start, by, got in ticks if by]
    assert len(by_sample) >= len(sensor.arrivals) - 2
    # each sample tick starts when its sample arrives, not up to a period later
    assert all(start - got[-1] == 0 for start, got in by_sample)
    assert sorted(sensor.delivered) == sensor.arrivals  # every sample delivered, once
    assert sched.overruns == 0 and sched.deadline_ticks <= 2  # while locking on


def test_a_late_packet_runs_the_tick_on_the_deadline() -> None:
    sched, _sensor, ticks = _sensor_loop(PERIOD, 2.0, drop={50})
    starts = [start for start, _, _ in ticks]
    k = next(i for i, (_, by, _) in enumerate(ticks) if not by and i > 5)
    interval = starts[k] - starts[k - 1]
    # on the deadline: the grid time plus the grace, not later, and no burst after it
    assert interval == PERIOD + sched.grace_ns
    assert ticks[k][2] == []
    assert starts[k + 1] - starts[k] == PERIOD - sched.grace_ns  # back on the sensor's phase
    assert ticks[k + 1][1]


def test_samples_held_for_a_tick_are_all_delivered() -> None:
    # the sensor at twice the loop rate: every tick gets two samples, the newest on time
    sched, sensor, ticks = _sensor_loop(PERIOD / 2, 5.0)
    steady = ticks[3:-1]
    assert all(len(got) == 2 for _, _, got in steady)
    assert all(by and start == got[-1] for start, by, got in steady)
    assert sorted(sensor.delivered) == sensor.arrivals
    intervals = {b[0] - a[0] for a, b in itertools.pairwise(steady)}
    assert intervals == {PERIOD}
    assert sched.overruns == 0


def test_a_sensor_at_half_the_loop_rate_alternates_sample_and_deadline_ticks() -> None:
    sched, sensor, ticks = _sensor_loop(PERIOD * 2 * 1.00025, 10.0)
    steady = ticks[3:-1]
    kinds = [by for _, by, _ in steady]
    assert all(a != b for a, b in itertools.pairwise(kinds))
    # the loop keeps its rate: every interval one period (the sensor's drift shows as us)
    intervals = [b[0] - a[0] for a, b in itertools.pairwise(steady)]
    assert all(abs(i - PERIOD) < 10_000 for i in intervals)
    # in-between ticks do not wait a grace for a sample that is not due
    assert sched.deadline_ticks >= len(steady) // 2 - 1
    assert sorted(sensor.delivered) == sensor.arrivals


def test_without_a_sensor_the_loop_sleeps_to_its_deadlines() -> None:
    clk = FakeClock()
    sched = Scheduler(PERIOD, clk.clock, clk.sleep, sensor_period_ns=PERIOD)
    starts = [sched.wait().started_ns for _ in range(5)]
    assert [b - a for a, b in itertools.pairwise(starts)] == [PERIOD] * 4


class CountingSensor(ScriptedSensor):
    """A scripted sensor that counts its reads."""

    def __init__(self, clk: FakeClock, arrivals_ns: list[int]) -> None:
        super().__init__(clk, arrivals_ns)
        self.pumps = 0

    def pump(self, now_s: float) -> int | None:
        self.pumps += 1
        return super().pump(now_s)


def test_command_intake_wake_ups_do_not_read_the_port_and_miss_no_sample() -> None:
    """The loop wakes every 2 ms for commands; a wake-up whose wait timed out brought no
    bytes, so it must not read (each read is cold system calls), and yet every sample is
    still taken at its arrival."""
    clk = FakeClock()
    t0 = clk.now_ns + 3_300_000
    arrivals = [t0 + k * PERIOD for k in range(200)]
    sensor = CountingSensor(clk, arrivals)
    idle_calls = [0]

    def idle(now_s: float) -> None:
        idle_calls[0] += 1

    sched = Scheduler(
        PERIOD, clk.clock, clk.sleep, idle_every_ns=2_000_000, readable=sensor.readable
    )
    starts = []
    while clk.now_ns < arrivals[-1]:
        timing = sched.wait(sensor, idle)
        sensor.poll()
        starts.append((timing.started_ns, timing.by_sample, timing.sample_ns))
        clk.now_ns += 300_000
        sched.finished(timing)
    ticks = len(starts)
    assert idle_calls[0] >= 2 * ticks  # the intake did run between the ticks
    # a tick: the wait's first read (nothing yet), the one its sample's arrival wakes,
    # and the test's own poll: 3, against 7 when every wake-up read (measured both ways)
    assert sensor.pumps <= 3.2 * ticks
    sample_ticks = [(s, a) for s, by, a in starts if by]
    assert len(sample_ticks) >= len(arrivals) - 2
    assert all(s == a for s, a in sample_ticks[2:])  # started at the arrival itself
