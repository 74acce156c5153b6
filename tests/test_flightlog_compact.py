"""Closed segments become compressed, indexed MCAP files; an independent reader (the ``mcap``
library, CRCs checked) reads every log the project writes and counts what was written."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import orjson
import pytest
import structlog
from mcap.reader import make_reader

from roverd.log import flightlog_reader
from roverd.log.compact import (
    COMPACT_LIBRARY,
    LIVE_LIBRARY,
    SegmentInUseError,
    compact_segment,
    header_library,
    main,
)
from roverd.log.flightlog import FlightRecorder
from roverd.log.flightlog_reader import load_log, read_log, run_order

ROOT = Path(__file__).resolve().parents[1]
PAD = "x" * 600


def independent_read(path: Path) -> tuple[Any, list[tuple[str, int, bytes]]]:
    """The mcap library's seeking reader, every CRC checked: the summary and the messages."""
    with path.open("rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        summary = reader.get_summary()
        messages = [
            (channel.topic, message.log_time, message.data)
            for _schema, channel, message in reader.iter_messages(log_time_order=False)
        ]
    return summary, messages


def assert_indexed(path: Path, messages: int) -> Any:
    """A compacted file: zstd chunks with message indexes, Statistics that count them."""
    assert header_library(path) == COMPACT_LIBRARY
    summary, read = independent_read(path)
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == messages == len(read)
    assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)
    assert all(c.message_index_offsets for c in summary.chunk_indexes)
    counts = summary.statistics.channel_message_counts
    assert sum(counts.values()) == messages
    return summary


def _fake_clock_recorder(path: Path, **kw: Any) -> FlightRecorder:
    return FlightRecorder(
        path, {"source": "test"}, "a = 1", epoch_offset_ns=10**18, clock_ns=lambda: 0, **kw
    )


def _log_run(rec: FlightRecorder, ticks: int, period_ns: int = 10_000_000) -> None:
    for i in range(ticks):
        rec.log("/tick", i * period_ns, {"tick": i, "t_s": i * period_ns * 1e-9, "pad": PAD})
        if i % 10 == 0:
            rec.log("/command", i * period_ns, {"tick": i, "t_s": 0.0, "command": "x"})
        rec.kick()


def test_compaction_keeps_every_message_and_indexes_them(tmp_path: Path) -> None:
    rec = _fake_clock_recorder(tmp_path / "a.mcap", compact="off")
    _log_run(rec, 3000)
    rec.close()
    live = tmp_path / "a.mcap"
    assert header_library(live) == LIVE_LIBRARY
    before = [(t, lt, r) for t, lt, r in read_log(live)]
    raw = live.read_bytes()
    result = compact_segment(live)
    assert result.complete and result.messages == 3000 + 300 + 2  # with /meta and /config
    assert result.compacted_bytes < result.raw_bytes / 4
    summary = assert_indexed(live, 3302)
    assert len(summary.chunk_indexes) >= 2  # 1 MiB chunks: the indexes have work to do
    # the same messages, the same bytes, in the same order, read by both readers
    _summary, after = independent_read(live)
    assert [(t, lt) for t, lt, _d in after] == [(t, lt) for t, lt, _r in before]
    assert [r for _t, _lt, r in read_log(live)] == [r for _t, _lt, r in before]
    assert after[5][2] in raw  # a message's data is the live segment's bytes, unchanged


def test_log_times_are_on_the_unix_epoch_and_every_record_is_stamped(tmp_path: Path) -> None:
    wall0 = time.time_ns()
    rec = FlightRecorder(tmp_path / "e.mcap", {"source": "test"}, "")
    mono0 = time.monotonic_ns()
    for i in range(20):
        rec.log("/tick", time.monotonic_ns(), {"tick": i, "t_s": time.monotonic()})
    rec.close()
    wall1 = time.time_ns()
    records = list(read_log(tmp_path / "e.mcap"))
    assert [t for t, _lt, _r in records[:2]] == ["/meta", "/config"]
    assert all(wall0 - 10**9 <= lt <= wall1 + 10**9 for _t, lt, _r in records)
    offset = records[0][2]["log_time_offset_ns"]
    for _topic, lt, r in records[2:]:  # the boot-relative time is the log time less the offset
        assert abs((lt - offset) * 1e-9 - r["t_s"]) < 1e-3
    assert (lt - offset) >= mono0 - 10**9


def test_segments_rotate_by_duration_and_compact_in_a_child_process(tmp_path: Path) -> None:
    rec = _fake_clock_recorder(tmp_path / "run.mcap", segment_s=5.0, compact="process")
    _log_run(rec, 2000)  # 20 s of log at 100 Hz: four segments
    rec.close()
    assert len(rec.paths) == 4 and rec.stats.compacted == 4 and rec.stats.compact_failures == 0
    assert not list(tmp_path.glob("*.partial"))
    for path in rec.paths:
        assert_indexed(path, len(independent_read(path)[1]))
    shuffled = rec.paths[::-1]
    ticks = [r["tick"] for p in run_order(shuffled) for t, _lt, r in read_log(p) if t == "/tick"]
    assert ticks == list(range(2000))
    assert len(load_log(*reversed(rec.paths)).ticks) == 2000
    assert rec.stats.bytes_after_compaction < rec.stats.bytes_before_compaction / 3


def test_a_segment_being_written_is_never_compacted(tmp_path: Path) -> None:
    rec = _fake_clock_recorder(tmp_path / "w.mcap", compact="off")
    _log_run(rec, 50)
    try:
        with pytest.raises(SegmentInUseError):
            compact_segment(tmp_path / "w.mcap")
        assert main([str(tmp_path / "w.mcap")]) == 0  # said, and left alone
        assert header_library(tmp_path / "w.mcap") == LIVE_LIBRARY
    finally:
        rec.close()


def test_a_compacted_file_or_another_file_is_refused(tmp_path: Path) -> None:
    rec = _fake_clock_recorder(tmp_path / "c.mcap")  # compacted on close
    _log_run(rec, 20)
    rec.close()
    with pytest.raises(ValueError, match="already compacted"):
        compact_segment(tmp_path / "c.mcap")
    (tmp_path / "junk.mcap").write_bytes(b"not mcap at all")
    assert main([str(tmp_path / "junk.mcap")]) == 1


KILLED = textwrap.dedent(
    """
    import os, signal, sys, time
    sys.path.insert(0, {root!r})
    from pathlib import Path
    from roverd.log.flightlog import FlightRecorder
    rec = FlightRecorder(Path({path!r}), {{"source": "test"}}, "", segment_s=1.0,
                         compact="process", write_at_once=True)
    for i in range({n}):
        rec.log("/tick", time.monotonic_ns(), {{"tick": i, "pad": "x" * 600}})
        rec.kick()
        time.sleep(0.002)
    print(rec.stats.written, flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
    """
)


def test_a_kill_loses_no_record_and_the_next_start_compacts_what_it_left(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    code = KILLED.format(root=str(ROOT), path=str(logs / "k.mcap"), n=1500)
    child = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    assert child.returncode == -signal.SIGKILL, child.stderr
    written = int(child.stdout.split()[-1])
    assert written == 1500
    # the child's compactors may have finished some segments; the live one is left unchunked
    left = sorted(logs.glob("*.mcap"))
    assert any(header_library(p) == LIVE_LIBRARY for p in left)
    (logs / "k-0099.mcap.partial").write_bytes(b"an interrupted compaction")
    rec = FlightRecorder(logs / "next.mcap", {"source": "test"}, "", compact="process")
    deadline = time.monotonic() + 60
    while any(header_library(p) == LIVE_LIBRARY for p in left) and time.monotonic() < deadline:
        time.sleep(0.05)
    rec.close()
    assert not list(logs.glob("*.partial"))
    ticks = []
    for path in run_order(left):
        _summary, messages = independent_read(path)
        assert_indexed(path, len(messages))
        ticks += [m for m in messages if m[0] == "/tick"]
    assert len(ticks) == written  # every record logged before the kill, none twice


def test_a_seek_reads_only_the_chunks_that_hold_the_window(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    rec = _fake_clock_recorder(tmp_path / "s.mcap")
    _log_run(rec, 12000)  # 120 s at 100 Hz
    rec.close()
    summary = assert_indexed(tmp_path / "s.mcap", 12000 + 1200 + 2)
    decompressed: list[int] = []
    real = flightlog_reader._chunk_records

    def counted(chunk: bytes, offset: int) -> bytes:
        decompressed.append(offset)
        return real(chunk, offset)

    monkeypatch.setattr(flightlog_reader, "_chunk_records", counted)
    start = 10**18 + 60 * 10**9
    window = list(read_log(tmp_path / "s.mcap", ["/tick"], start, start + 2 * 10**9))
    assert [r["tick"] for _t, _lt, r in window] == list(range(6000, 6200))
    assert 1 <= len(decompressed) <= 2 and len(summary.chunk_indexes) >= 8
    decompressed.clear()
    assert len(list(read_log(tmp_path / "s.mcap", ["/nothing"]))) == 0
    assert decompressed == []  # no chunk holds the topic: none is read


def test_a_corrupt_chunk_is_an_error_not_silence(tmp_path: Path) -> None:
    rec = _fake_clock_recorder(tmp_path / "x.mcap")
    _log_run(rec, 500)
    rec.close()
    path = tmp_path / "x.mcap"
    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    chunk = summary.chunk_indexes[0]
    data = bytearray(path.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length - 100] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(Exception, match=r"CRC|corrupt|zstd|Unknown frame|data"):
        list(read_log(path))


def test_the_oldest_logs_go_first_across_segments_and_each_removal_is_logged(
    tmp_path: Path,
) -> None:
    for i in range(4):  # older runs, 2 MB each
        old = tmp_path / f"old-{i}.mcap"
        old.write_bytes(b"\0" * 2_000_000)
        os.utime(old, (1_000_000 + i, 1_000_000 + i))
    with structlog.testing.capture_logs() as logs:
        rec = _fake_clock_recorder(tmp_path / "new.mcap", max_total_bytes=5_000_000, segment_s=2.0)
        _log_run(rec, 1000)
        rec.close()
    assert not (tmp_path / "old-0.mcap").exists() and not (tmp_path / "old-1.mcap").exists()
    assert (tmp_path / "old-3.mcap").exists()
    assert all(p.exists() for p in rec.paths)
    removed = [e for e in logs if "oldest log removed" in e["event"]]
    assert {e["path"] for e in removed} >= {str(tmp_path / "old-0.mcap")}
    assert all(e["max_total_bytes"] == 5_000_000 for e in removed)
    assert sum(p.stat().st_size for p in tmp_path.glob("*.mcap")) <= 5_000_000 + 2_000_000


def test_the_simulators_log_reads_with_the_mcap_library(tmp_path: Path) -> None:
    from roverd.sim.runner import ControllerKind, run_scenario  # noqa: PLC0415
    from roverd.sim.scenario import load_scenario  # noqa: PLC0415
    from roverd.tools.flightlog_fixtures import sim_recorder  # noqa: PLC0415

    scenario = load_scenario(ROOT / "config/scenarios/nominal.toml")
    scenario = scenario.model_copy(update={"duration_s": 20.0})
    rec = sim_recorder(tmp_path / "sim.mcap", scenario)
    wall0 = time.time_ns()
    run_scenario(scenario, ControllerKind.ADAPTIVE, recorder=rec)
    rec.close()
    _summary, messages = independent_read(tmp_path / "sim.mcap")
    assert_indexed(tmp_path / "sim.mcap", rec.stats.written + 2)
    ticks = [m for m in messages if m[0] == "/tick"]
    assert len(ticks) == round(20.0 * scenario.rate_hz)
    assert wall0 - 10**9 <= ticks[0][1] <= time.time_ns()  # simulated time from the wall clock


def test_the_daemons_log_reads_with_the_mcap_library(tmp_path: Path) -> None:
    """Segments of a second: rotated and compacted in child processes while it runs, the
    last on its way out."""
    from .daemons import hil_daemon  # noqa: PLC0415

    with hil_daemon(tmp_path, {"log": {"segment_s": 1.0}}) as run:
        time.sleep(4.0)
        run.daemon.send_signal(signal.SIGTERM)
        assert run.daemon.wait(timeout=30) == 0, run.log()
    paths = sorted((tmp_path / "logs").glob("*.mcap"))
    assert len(paths) >= 3, run.log()
    assert not list((tmp_path / "logs").glob("*.partial"))
    ticks = []
    for path in run_order(paths):
        _summary, messages = independent_read(path)
        assert_indexed(path, len(messages))
        ticks += [orjson.loads(m[2])["tick"] for m in messages if m[0] == "/tick"]
    assert len(ticks) > 200 and ticks == list(range(ticks[0], ticks[0] + len(ticks)))
    assert "segment compacted" in run.log()
    # the run's segments, shuffled, replay as one
    replayed = subprocess.run(
        [sys.executable, "-m", "roverd.tools.replay_cli", *map(str, paths[::-1]), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert replayed.returncode == 0, replayed.stderr
    result = json.loads(replayed.stdout)
    assert result["identical"] and result["ticks"] == len(ticks)


def test_a_daemon_killed_outright_loses_no_tick_before_the_kill(tmp_path: Path) -> None:
    """SIGKILL mid-run, segments rotating every second: every tick up to the kill is in the
    log, and the next start turns what the kill left into indexed files."""
    from .daemons import hil_daemon  # noqa: PLC0415

    with hil_daemon(tmp_path, {"log": {"segment_s": 1.0}}) as run:
        time.sleep(3.5)
        killed_at = time.monotonic()
        os.kill(run.daemon.pid, signal.SIGKILL)
        run.daemon.wait(timeout=10)
    logs = tmp_path / "logs"
    recorder = FlightRecorder(logs / "next.mcap", {"source": "test"}, "", compact="process")
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and any(
        header_library(p) == LIVE_LIBRARY for p in logs.glob("*.mcap") if p.name != "next.mcap"
    ):
        time.sleep(0.05)
    recorder.close()
    ticks: list[dict[str, Any]] = []
    for path in run_order(p for p in logs.glob("*.mcap") if p.name != "next.mcap"):
        _summary, messages = independent_read(path)
        assert_indexed(path, len(messages))
        ticks += [orjson.loads(m[2]) for m in messages if m[0] == "/tick"]
    numbers = [t["tick"] for t in ticks]
    assert len(numbers) > 150 and numbers == list(range(numbers[0], numbers[0] + len(numbers)))
    # the last tick logged came at most a few periods before the kill (the loop's clock is
    # the monotonic one, shared with this process)
    assert killed_at - 0.1 < ticks[-1]["t_s"] <= killed_at
