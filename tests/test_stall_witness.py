"""The stall witness beside the soak: its lateness log and how stalls are matched to it."""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from roverd.log.flightlog_reader import read_log
from roverd.loop.realtime import cpu_pinning
from roverd.tools.hil import _place
from tools.dev.stall_witness import coincident, run_witness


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


def test_the_loop_thread_is_pinned_only_to_a_cpu_this_machine_has() -> None:
    cpu = min(os.sched_getaffinity(0))
    seen: dict[str, object] = {}

    def in_a_thread() -> None:  # affinity is per thread: keep the test process's own
        seen["absent"] = cpu_pinning(100_000).state == "applied"
        seen["after_absent"] = os.sched_getaffinity(0)
        seen["present"] = cpu_pinning(cpu).state == "applied"
        seen["after_present"] = os.sched_getaffinity(0)

    before = os.sched_getaffinity(0)
    thread = threading.Thread(target=in_a_thread)
    thread.start()
    thread.join()
    assert seen["absent"] is False and seen["after_absent"] == before
    assert seen["present"] is True and seen["after_present"] == {cpu}
    assert os.sched_getaffinity(0) == before


def test_the_fake_rover_reports_a_placement_it_cannot_have_and_runs_on(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    before = os.sched_getaffinity(0)
    done: list[bool] = []

    def no_permission(*_args: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    def in_a_thread() -> None:
        _place(0, 100_000)  # no such CPU; priority 0 asks for none
        # the tests run as root here: the scheduler call is refused by a stand-in
        with monkeypatch.context() as refused:
            refused.setattr(os, "sched_setscheduler", no_permission)
            _place(30, None)
        done.append(os.sched_getaffinity(0) == before)

    thread = threading.Thread(target=in_a_thread)
    thread.start()
    thread.join()
    assert done == [True]
    out, err = capsys.readouterr()
    assert out == ""  # the rig's stdout is its caller's: one JSON line, then nothing
    assert err.splitlines() == [
        f"roverd-hil: --cpu 100000 not applied: no CPU 100000 here (allowed: {sorted(before)})",
        "roverd-hil: --realtime 30 not applied: [Errno 1] Operation not permitted",
    ]


def test_the_witness_will_not_watch_another_cpu_and_runs_on_at_normal_priority(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from tools.dev import stall_witness  # noqa: PLC0415

    with pytest.raises(OSError, match="no CPU 100000 here"):
        run_witness(0.1, 100.0, threshold_ms=1000.0, realtime=0, stop=[False], cpu=100_000)

    def no_permission(*_args: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    locked: list[bool] = []

    def mlockall() -> None:  # not the test process's own memory
        locked.append(True)

    monkeypatch.setattr(os, "sched_setscheduler", no_permission)
    monkeypatch.setattr(stall_witness, "mlockall", mlockall)
    result = run_witness(0.1, 100.0, threshold_ms=1000.0, realtime=30, stop=[False])
    assert result.realtime is False and result.wakeups > 0 and locked == [True]
    assert capsys.readouterr().out == ""


def test_a_stale_failsafe_while_the_witness_was_late_is_the_machines() -> None:
    from tools.dev.soak import failsafe_verdicts  # noqa: PLC0415

    stale = ["nav420: stale, last sample 0.11 s ago"]
    onsets = [
        (100.0, 99.89, stale),  # the witness woke 40 ms late at 99.95: the machine stalled
        (200.0, 199.89, stale),  # the witness was on time: nothing explains it
        (300.0, 299.89, ["maestro: link down"]),  # not the sensor's silence
    ]
    events = [(99.95, 40.0), (199.5, 30.0), (300.0, 50.0)]
    verdicts = failsafe_verdicts(onsets, events)
    assert [v["verdict"] for v in verdicts] == ["the machine's", "unexplained", "unexplained"]
    assert verdicts[0]["witness_late_ms"] == 40.0
    assert verdicts[0]["nav420_silent_ms"] == 110.0
    assert verdicts[1]["witness_late_ms"] == 0.0


def tick_log(path: Path, ticks: list[dict[str, Any]]) -> None:
    """A flight log of ``/tick`` records (each ``ticks`` entry: the fields the soak reads)."""
    from roverd.config import RoverConfig  # noqa: PLC0415
    from roverd.log.flightlog import FlightRecorder  # noqa: PLC0415
    from roverd.tomlwrite import dumps  # noqa: PLC0415

    recorder = FlightRecorder(
        path, {"source": "test", "rate_hz": 100.0}, dumps(RoverConfig().model_dump(mode="json"))
    )
    for k, tick in enumerate(ticks):
        record = {"tick": k, "dt_s": 0.01, "exec_time_us": 2000.0, "nav420_raw_b64": "", **tick}
        assert recorder.log("/tick", int(tick["t_s"] * 1e9), record)
    recorder.close()


def test_failsafe_onsets_are_read_from_the_flight_log(tmp_path: Path) -> None:
    from tools.dev.soak import FailsafeOnsets, read_ticks  # noqa: PLC0415

    directory = tmp_path / "logs"
    directory.mkdir()
    stale = "nav420: stale, last sample 0.11 s ago"
    ticks = [
        (1.00, "PATH", [], "AAAA"),
        (1.01, "PATH", [], ""),  # no NAV420 bytes from here on
        (1.11, "HOLD", [stale], ""),  # the onset: a driving rover sent to HOLD
        (1.12, "HOLD", ["in HOLD after: " + stale], "AAAA"),  # held, not a new one
        (2.00, "HOLD", ["ground station lost"], ""),  # already in HOLD: no onset
    ]
    tick_log(
        directory / "a.mcap",
        [
            {"t_s": t, "mode": mode, "failsafes": failsafes, "nav420_raw_b64": raw}
            for t, mode, failsafes, raw in ticks
        ],
    )
    onsets = FailsafeOnsets()
    read_ticks(directory, onsets)
    assert onsets.found == [(1.11, 1.00, [stale])]


def test_one_pass_over_the_flight_log_finds_the_stalls_and_the_failsafe_onsets(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Both findings of the soak's analysis from one read of each file, the same as the
    two passes before them gave (``log_stalls``, ``failsafe_onsets``), across a rotation."""
    from tools.dev import soak  # noqa: PLC0415

    stale = "nav420: stale, last sample 0.05 s ago"
    lost = "ground station lost"
    first = [  # 100 Hz: a period of 10 ms
        {"t_s": 1.00, "mode": "PATH", "nav420_raw_b64": "AAAA"},
        {"t_s": 1.01, "mode": "PATH", "dt_s": 0.015, "exec_time_us": 10000.0},  # at the bars
        {
            "t_s": 1.04,
            "mode": "PATH",
            "dt_s": 0.03,
            "nav420_raw_b64": "AAAA",  # 20 ms late
            "sample_age_us": 20500.0,
        },  # its sample had waited for it
        {"t_s": 1.05, "mode": "PATH", "exec_time_us": 12500.0},  # ran 12.5 ms
        {"t_s": 1.09, "mode": "HOLD", "failsafes": [stale], "dt_s": 0.04},  # late, and an onset
        {"t_s": 1.10, "mode": "HOLD", "failsafes": ["in HOLD after: " + stale]},
        {"t_s": 1.20, "mode": "PATH", "nav420_raw_b64": "AAAA"},  # re-armed, driving
    ]
    second = [  # the next file: its first tick is an onset whose last bytes are in the first
        {"t_s": 1.21, "mode": "HOLD", "failsafes": [lost]},
        {"t_s": 1.22, "mode": "HOLD", "failsafes": [lost], "exec_time_us": 11000.0},
    ]
    tick_log(tmp_path / "max1-T.mcap", first)
    tick_log(tmp_path / "max1-T-0001.mcap", second)
    reads: list[tuple[str, list[str] | None]] = []

    def counted(path: Path, topics: list[str] | None = None) -> Iterator[Any]:
        reads.append((path.name, topics))
        return read_log(path, topics)

    monkeypatch.setattr(soak, "read_log", counted)
    stalls, onsets = soak.LogStalls(100.0), soak.FailsafeOnsets()
    soak.read_ticks(tmp_path, stalls, onsets)
    assert reads == [("max1-T.mcap", ["/tick"]), ("max1-T-0001.mcap", ["/tick"])]
    # a late tick's stall runs from its deadline (t - dt + period) to its end
    assert [(round(a, 6), round(b, 6)) for a, b in stalls.found] == [
        (1.02, 1.042),
        (1.05, 1.0625),
        (1.06, 1.092),
        (1.22, 1.231),
    ]
    ages = [stalls.samples[start] for start, _end in stalls.found]
    assert ages == [20.5, None, None, None]  # the others: records without an age
    assert onsets.found == [(1.09, 1.04, [stale]), (1.21, 1.20, [lost])]


def test_a_failsafe_after_the_witness_stopped_is_not_watched_and_files_go_in_rotation_order(
    tmp_path: Path,
) -> None:
    from tools.dev.soak import failsafe_verdicts, log_files_in_order  # noqa: PLC0415

    stale = ["nav420: stale, last sample 0.11 s ago"]
    verdicts = failsafe_verdicts([(50.0, 49.9, stale), (500.0, 499.9, stale)], [], (10.0, 400.0))
    assert [v["verdict"] for v in verdicts] == ["unexplained", "not watched"]
    for name in ("max1-T-0002.mcap", "max1-T.mcap", "max1-T-0001.mcap"):
        (tmp_path / name).write_bytes(b"")
    order = [p.name for p in log_files_in_order(tmp_path)]
    assert order == ["max1-T.mcap", "max1-T-0001.mcap", "max1-T-0002.mcap"]


def test_witnesses_on_two_cpus_judge_together(tmp_path: Path) -> None:
    """One witness per CPU (the loop's, the fake rover's): a failsafe is the machine's
    when either was late; the span watched is the one all of them watched."""
    import json  # noqa: PLC0415

    from tools.dev.soak import failsafe_verdicts, witness_verdict, witnesses_seen  # noqa: PLC0415

    loop_cpu, rig_cpu = tmp_path / "w1.json", tmp_path / "w0.json"
    loop_cpu.write_text(
        json.dumps({"cpu": 1, "started_s": 10.0, "ended_s": 400.0, "late": 1, "events": []})
    )
    rig_cpu.write_text(
        json.dumps(
            {"cpu": 0, "started_s": 12.0, "ended_s": 390.0, "late": 1, "events": [[99.95, 60.0]]}
        )
    )
    infos, events, watched = witnesses_seen([loop_cpu, rig_cpu])
    assert [i["cpu"] for i in infos] == [1, 0]
    assert events == [(99.95, 60.0)] and watched == (12.0, 390.0)
    stale = ["nav420: stale, last sample 0.11 s ago"]
    onsets = [(100.0, 99.89, stale), (395.0, 394.89, stale)]
    verdicts = failsafe_verdicts(onsets, events, watched)
    assert [v["verdict"] for v in verdicts] == ["the machine's", "not watched"]
    # a daemon stall at the rig witness's late moment is the machine's; one elsewhere its own
    judged = witness_verdict(witnesses_seen([loop_cpu, rig_cpu]), [(99.90, 99.93), (200.0, 200.02)])
    assert judged["stalls_with_a_witness_late"] == 1
    assert judged["stalls_the_daemons_own"] == [[200.0, 20.0, None]]
    assert judged["stalls_the_daemons_own_count"] == 1
    aged = witness_verdict(witnesses_seen([loop_cpu, rig_cpu]), [(200.0, 200.02)], {200.0: 19.5})
    assert aged["stalls_the_daemons_own"] == [[200.0, 20.0, 19.5]]  # the sample waited
    assert [w["cpu"] for w in judged["witnesses"]] == [1, 0]


def test_the_fake_rover_freezes_its_start_up_objects() -> None:
    import gc  # noqa: PLC0415

    from roverd.tools.hil import steady_as_a_device  # noqa: PLC0415

    before = gc.get_freeze_count()
    try:
        steady_as_a_device(lock=False)
        assert gc.get_freeze_count() > before
    finally:
        gc.unfreeze()


def test_the_witness_leaves_realtime_before_its_exit_work() -> None:
    """Above the loop's priority, the witness's exit (its JSON, the interpreter's teardown,
    unmapping its locked memory) held a SCHED_FIFO 20 thread off its CPU for 128-142 ms and
    ended a soak with a NAV420 failsafe: it drops to normal scheduling first."""
    import subprocess  # noqa: PLC0415
    import sys  # noqa: PLC0415

    probe = (
        "import os; from tools.dev.stall_witness import run_witness; "
        "r = run_witness(0.05, 100.0, 2.0, 1, [False]); "
        "print(int(r.realtime), os.sched_getscheduler(0))"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=30, check=True
    )
    granted, policy = (int(x) for x in out.stdout.split())
    if not granted:
        pytest.skip("SCHED_FIFO refused here: nothing to leave")
    assert policy == os.SCHED_OTHER
