"""The stall witness beside the soak: its lateness log and how stalls are matched to it."""

from __future__ import annotations

from roverd.tools.stall_witness import coincident, run_witness


def test_a_stall_overlapping_a_late_wakeup_is_the_machines() -> None:
    # the witness woke at 10.020 s, 15 ms late: it was stalled over [10.005, 10.020]
    events = [(10.020, 15.0)]
    stalls = [(10.010, 10.030), (10.100, 10.120), (9.990, 10.004)]
    assert coincident(stalls, events, slack_s=0.002) == [True, False, True]
    assert coincident(stalls, [], slack_s=0.002) == [False, False, False]


def test_the_witness_counts_its_wakeups_and_logs_each_late_one() -> None:
    every = run_witness(0.3, 100.0, threshold_ms=0.0, realtime=0, stop=[False])
    assert 15 <= every.wakeups <= 31
    # every wake-up is some nanoseconds late: at a zero threshold each is logged
    assert every.late == every.wakeups == len(every.events)
    assert all(late > 0.0 for _t, late in every.events)
    times = [t for t, _late in every.events]
    assert times == sorted(times)
    none = run_witness(0.2, 100.0, threshold_ms=1000.0, realtime=0, stop=[False])
    assert none.late == 0 and none.events == []
