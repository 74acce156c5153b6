"""Whole-run statistics in the status: maxima, histograms, failsafes counted by reason."""

from __future__ import annotations

import json

from roverd.loop.reporting import failsafe_kind
from roverd.loop.timing import Histogram, Scheduler
from roverd.messages import Mode, Status

from .test_rover import Rig
from .test_timing import FakeClock


def test_failsafe_reasons_are_counted_by_kind_without_their_figures() -> None:
    assert failsafe_kind("nav420: stale, last sample 0.12 s ago") == "nav420: stale"
    assert failsafe_kind("nav420: invalid solution (status 0x0100)") == "nav420: invalid solution"
    assert failsafe_kind("command stream stale: nothing from an operator for 1.20 s") == (
        "command stream stale"
    )
    assert failsafe_kind("ground station lost") == "ground station lost"
    assert failsafe_kind("nav420: accuracy code 3 above 2") == "nav420: accuracy code"


def test_status_counts_each_failsafe_by_reason_over_the_run() -> None:
    rig = Rig(failsafe={"command_timeout_s": 0.5})
    for _ in range(2):
        rig.send({"type": "arm"})
        rig.send({"type": "mode", "mode": "AUTO"})
        rig.time_to(lambda: rig.rover.mode is Mode.HOLD, 1.0)  # no heartbeats: stale commands
        rig.send({"type": "disarm"})
    rig.send({"type": "arm"})
    rig.send({"type": "mode", "mode": "AUTO"})
    rig.nav.silent = True
    rig.time_to(lambda: rig.rover.mode is Mode.HOLD, 1.0)
    loop = rig.rover.status(rig.t).loop
    assert loop.failsafes_by_reason == {"command stream stale": 2, "nav420: stale": 1}
    assert rig.rover.counters.failsafes == 3


def test_status_carries_histograms_and_run_maxima_and_parses_back() -> None:
    clk = FakeClock()
    sched = Scheduler(10_000_000, clk.clock, clk.sleep)
    rig = Rig()
    rig.rover.scheduler = sched
    for late_us in (0, 30, 150, 3000, 20_000):
        t = sched.wait()
        clk.now_ns += late_us * 1000  # the next wake-up will be this late
        sched.finished(t)
    loop = rig.rover.status(rig.t).loop
    assert loop.period_error_hist_us is not None and loop.sample_age_hist_ms is not None
    assert sum(loop.period_error_hist_us.counts) == sched.ticks
    assert loop.run_max["exec_time_us"] >= 20_000
    assert sum(loop.sample_age_hist_ms.counts) >= 10  # one per tick that acted on a sample
    wire = rig.rover.status(rig.t).model_dump_json(by_alias=True)
    assert Status.model_validate(json.loads(wire)).loop == rig.rover.status(rig.t).loop


def test_histogram_bins_are_below_each_edge_and_overflow_last() -> None:
    hist = Histogram((1.0, 10.0))
    for value in (0.5, 1.0, 9.9, 10.0, 1e9):
        hist.add(value)
    assert hist.counts == [1, 2, 2]
