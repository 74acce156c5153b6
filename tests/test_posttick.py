"""Reports built after the tick (on the post-tick thread) are the reports built in it."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from roverd.log.flightlog import FlightRecorder
from roverd.log.flightlog_reader import read_log
from roverd.loop import logfeed
from roverd.loop.posttick import PostTick

from .test_rover import Rig


def _drive(rig: Rig) -> None:
    rig.nav.set(v_north_m_s=0.5)
    rig.run(2.0)
    rig.send({"type": "arm"})
    rig.send({"type": "path", "points": [[0.0, 0.0, 1.0], [50.0, 0.0, 1.0]]})
    rig.send({"type": "mode", "mode": "PATH"})
    for k in range(150):  # moving, and the state changes every tick
        rig.nav.set(latitude_rad=rig.nav.sample.latitude_rad + 0.005 / 6.378e6)  # type: ignore[union-attr]
        rig.run(0.01)
        if k == 80:
            rig.send({"type": "mode", "mode": "HOLD"})


def _collect_into(
    jobs: list[tuple[Callable[[Any], None], Any]],
) -> Callable[[Callable[[Any], None], Any], None]:
    def collect(job: Callable[[Any], None], arg: Any) -> None:
        jobs.append((job, arg))

    return collect


def _records(path: Path) -> list[tuple[str, int, dict[str, Any]]]:
    return list(read_log(path))


def test_reports_built_late_equal_reports_built_in_the_tick(tmp_path: Path) -> None:
    """The strictest deferral: every job runs only after the last tick, so any value a later
    tick changed in place would show as a difference."""
    results = []
    for deferred in (False, True):
        rig = Rig()
        path = tmp_path / f"log-{deferred}.mcap"
        rig.rover.recorder = FlightRecorder(
            path, {"source": "test"}, "", epoch_offset_ns=0, clock_ns=lambda: 0
        )
        jobs: list[tuple[Callable[[Any], None], Any]] = []
        if deferred:
            rig.rover.reporter.defer_to(_collect_into(jobs))
        _drive(rig)
        assert bool(jobs) == deferred
        for job, arg in jobs:
            job(arg)
        rig.rover.recorder.close()
        results.append((list(rig.link.telemetry), list(rig.link.status), _records(path)))
    (tel_a, status_a, log_a), (tel_b, status_b, log_b) = results
    assert len(tel_a) > 100 and tel_a == tel_b
    assert len(status_a) >= 2 and status_a == status_b
    topics = {topic for topic, _, _ in log_a}
    assert {"/tick", "/command", "/pose"} <= topics
    assert log_a == log_b
    modes = {json.loads(m)["mode"] for m in tel_b}
    assert {"PATH", "HOLD"} <= modes


def test_the_worker_runs_jobs_in_order_and_survives_a_failing_one() -> None:
    post = PostTick()
    seen: list[int] = []
    done = threading.Event()

    def fail(_: object) -> None:
        raise RuntimeError("a bad job")

    try:
        post.submit(seen.append, 1)
        post.submit(fail, None)
        post.submit(seen.append, 2)
        post.submit(lambda _: done.set(), None)
        post.kick()
        assert done.wait(5.0)
        assert seen == [1, 2] and post.errors == 1
    finally:
        post.close()


def test_submit_never_blocks_and_drops_beyond_its_bound() -> None:
    post = PostTick(max_pending=8)
    gate = threading.Event()

    def hold(_: object) -> None:
        gate.wait(5.0)

    try:
        post.submit(hold, None)
        post.kick()
        time.sleep(0.05)  # the worker is inside the first job now (or soon)
        for k in range(20):
            post.submit(lambda _: None, k)
        assert post.dropped >= 20 - 8
    finally:
        gate.set()
        post.close()


def test_close_runs_what_was_queued() -> None:
    post = PostTick()
    seen: list[int] = []
    for k in range(5):
        post.submit(seen.append, k)
    post.close()
    assert seen == [0, 1, 2, 3, 4]


def _drain_jobs(rig: Rig, jobs: list[tuple[Callable[[Any], None], Any]]) -> int:
    drain = rig.rover.reporter.log._drain
    return sum(1 for job, _ in jobs if job == drain)


def test_batched_log_equals_the_log_written_each_tick(tmp_path: Path) -> None:
    """Tick records encoded ten at a time (with the commands and poses between them, in
    order) make the same log as one at a time. Each hand-over runs at once, between the
    ticks, so the batches interleave with the queueing; the last, unfinished batch is
    written only by the flush at the stop."""
    logs = []
    for batch in (1, 10):
        rig = Rig()
        path = tmp_path / f"log-{batch}.mcap"
        rig.rover.recorder = FlightRecorder(
            path, {"source": "test"}, "", epoch_offset_ns=0, clock_ns=lambda: 0
        )
        drains = [0]
        drain = rig.rover.reporter.log._drain

        def run_counting(
            job: Callable[[Any], None],
            arg: Any,
            drains: list[int] = drains,
            drain: Callable[[Any], None] = drain,
        ) -> None:
            drains[0] += job == drain
            job(arg)

        rig.rover.reporter.defer_to(run_counting, batch_ticks=batch)
        ticks0 = rig.rover.ticks
        _drive(rig)
        ticks = rig.rover.ticks - ticks0
        assert ticks % batch or batch == 1  # a batch is left unfinished at the stop
        if batch == 1:
            assert drains[0] >= ticks
        else:  # one a batch, none for the commands between them
            assert drains[0] == ticks // batch
        rig.rover.reporter.log.flush()
        rig.rover.recorder.close()
        logs.append(_records(path))
    assert {"/tick", "/command", "/pose"} <= {topic for topic, _, _ in logs[0]}
    times = [t_ns for _, t_ns, _ in logs[1]]
    assert times == sorted(times)  # each command and pose in its tick's place
    assert logs[0] == logs[1]


def test_a_batch_is_handed_over_when_full_and_not_before(tmp_path: Path) -> None:
    rig = Rig()
    path = tmp_path / "log.mcap"
    rig.rover.recorder = FlightRecorder(
        path, {"source": "test"}, "", epoch_offset_ns=0, clock_ns=lambda: 0
    )
    jobs: list[tuple[Callable[[Any], None], Any]] = []
    rig.rover.reporter.defer_to(_collect_into(jobs), batch_ticks=5)
    rig.run(0.04)
    assert _drain_jobs(rig, jobs) == 0
    rig.run(0.01)
    assert _drain_jobs(rig, jobs) == 1
    for job, arg in jobs:
        job(arg)
    rig.rover.recorder.close()
    assert [topic for topic, _, _ in _records(path)].count("/tick") == 5


def test_the_idle_call_writes_the_records_of_a_loop_that_stopped(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A loop that stalls (or stops) mid-batch: the post-tick thread's idle call encodes its
    queued ticks, so a process killed then (the watchdog's kill) has them in its log."""
    monkeypatch.setattr(PostTick, "IDLE_TIMEOUT_S", 0.05)
    rig = Rig()
    path = tmp_path / "log.mcap"
    recorder = FlightRecorder(path, {"source": "test"}, "", epoch_offset_ns=0, clock_ns=lambda: 0)
    rig.rover.recorder = recorder
    post = PostTick()
    try:
        rig.rover.reporter.defer_to(post.submit, batch_ticks=50)
        post.on_idle(rig.rover.reporter.log.drain)
        rig.run(0.03)  # three ticks, no kick: the batch is not full
        deadline = time.monotonic() + 10.0
        while recorder.stats.written < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert recorder.stats.written >= 3
    finally:
        post.close()
        recorder.close()
    assert [topic for topic, _, _ in _records(path)].count("/tick") == 3


def test_records_beyond_the_queue_are_dropped_and_counted(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A runner that never runs (a starved post-tick thread) does not grow the queue without
    bound: beyond its limit a record is dropped and counted."""
    monkeypatch.setattr(logfeed, "QUEUE_LIMIT", 8)
    rig = Rig()
    rig.rover.recorder = FlightRecorder(tmp_path / "log.mcap", {"source": "test"}, "")
    rig.rover.reporter.defer_to(lambda job, arg: None, batch_ticks=5)
    try:
        rig.run(0.2)  # 20 ticks, each a record (and a pose every 20th)
        # a tick's pose goes in with its tick: one over the limit at most
        assert 8 <= len(rig.rover.reporter.log._queue) <= 9
        assert rig.rover.reporter.log.dropped >= 20 - 9
    finally:
        rig.rover.recorder.close()


def test_a_record_that_raises_is_counted_and_the_rest_of_its_batch_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    rig = Rig()
    path = tmp_path / "log.mcap"
    rig.rover.recorder = FlightRecorder(
        path, {"source": "test"}, "", epoch_offset_ns=0, clock_ns=lambda: 0
    )
    feed = rig.rover.reporter.log
    built = feed.tick_record
    calls = [0]

    def third_one_raises(snap: Any) -> dict[str, Any]:
        calls[0] += 1
        if calls[0] == 3:
            raise ValueError("a record that cannot be built")
        return built(snap)

    monkeypatch.setattr(feed, "tick_record", third_one_raises)
    rig.rover.reporter.defer_to(lambda job, arg: job(arg), batch_ticks=5)
    rig.run(0.05)  # one batch of five, encoded in one drain
    rig.rover.recorder.close()
    assert feed.errors == 1
    assert [topic for topic, _, _ in _records(path)].count("/tick") == 4
