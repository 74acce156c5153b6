"""bench_tick's gap sweep: each gap, slept and busy-waited, gets its share of the ticks in
turn, and every tick is timed under the gap it followed."""

from __future__ import annotations

import time

import pytest

from tools.dev import bench_tick


def test_each_gap_gets_its_blocks_of_ticks_in_turn(monkeypatch: pytest.MonkeyPatch) -> None:
    waited: list[tuple[str, float]] = []
    monkeypatch.setattr(time, "sleep", lambda s: waited.append(("sleep", s)))
    monkeypatch.setattr(bench_tick, "busy_wait", lambda s: waited.append(("spin", s)))
    by_gap = bench_tick.run_gaps(50, [0.0, 2.0], block=5)
    assert list(by_gap) == ["back to back", "sleep 2 ms", "spin 2 ms"]
    # 50 ticks in blocks of 5 over three kinds: 4, 3 and 3 blocks
    assert [len(t) for t in by_gap.values()] == [20, 15, 15]
    assert all(t == sorted(t) and t[0] > 0 for t in by_gap.values())
    # the pauses, in the order the blocks came: none, then five sleeps, then five spins
    assert waited[:10] == [("sleep", 0.002)] * 5 + [("spin", 0.002)] * 5
    assert len(waited) == 30


def test_the_gaps_are_really_waited() -> None:
    start = time.perf_counter()
    by_gap = bench_tick.run_gaps(10, [20.0], block=5)
    assert time.perf_counter() - start >= 10 * 0.020 * 0.9  # ten 20 ms pauses were waited
    assert [len(t) for t in by_gap.values()] == [5, 5]


def test_the_sweep_runs_with_the_reports_in_the_tick() -> None:
    by_gap = bench_tick.run_gaps(10, [0.0], inline=True)
    assert [len(t) for t in by_gap.values()] == [10]
