"""Reports built after the tick (on the post-tick thread) are the reports built in it."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from roverd.flightlog import FlightRecorder
from roverd.flightlog_reader import read_log
from roverd.posttick import PostTick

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
        rig.rover.recorder = FlightRecorder(path, {"source": "test"}, "")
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
