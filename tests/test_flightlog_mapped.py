"""The flight recorder's mapped windows: a kicked recorder copies records into the page cache
with no system call a tick, loses none to a kill -9, cuts its files back when it closes, and
falls back to ``pwrite`` where a file cannot be mapped or a copy was slow."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from roverd.log.flightlog import MAP_WINDOW_BYTES, FlightRecorder
from roverd.log.flightlog_reader import _DataOnly, read_log

from .test_flightlog import _recorder

PAD = "x" * 1000  # about a tick record's size: a window holds about 128 of these


def _wait(predicate: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


def _mapped(rec: FlightRecorder, timeout_s: float = 10.0) -> None:
    """Log and kick until the writer thread's first window is in use."""
    # a copy preempted for 5 ms, or a write before the first window stalled for 50 ms, on a
    # loaded machine hands over (as it should in the daemon) and no window is mapped after
    # it; these tests are about the mapping, so neither does here (CI saw a 188 ms pwrite)
    rec.SLOW_COPY_S = 10.0
    rec.SLOW_WRITE_S = 10.0

    i = 0
    deadline = time.monotonic() + timeout_s
    while rec._segments[-1].file.window is None:
        assert time.monotonic() < deadline, "no window was mapped"
        rec.log("/tick", i, {"tick": -1, "pad": ""})
        rec.kick()
        time.sleep(0.01)
        i += 1


def _log_ticks(rec: FlightRecorder, ticks: range, pause_s: float = 0.0) -> None:
    """A tick-sized record for each tick, kicked as the daemon's post-tick thread does."""
    for i in ticks:
        rec.log("/tick", i, {"tick": i, "pad": PAD})
        rec.kick()
        if pause_s:
            time.sleep(pause_s)


def _ticks(path: Path) -> list[int]:
    return [r["tick"] for topic, _t, r in read_log(path) if topic == "/tick" and r["tick"] >= 0]


def test_records_go_into_the_mapping_with_no_write_a_tick(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "m.mcap"
    rec = _recorder(path)
    _mapped(rec)
    calls: list[int] = []
    pwrite = os.pwrite

    def counted(fd: int, data: Any, at: int) -> int:
        calls.append(len(data))
        return pwrite(fd, data, at)

    monkeypatch.setattr(os, "pwrite", counted)
    n = 3 * MAP_WINDOW_BYTES // len(PAD)  # across several windows
    for i in range(n):
        rec.log("/tick", i, {"tick": i, "pad": PAD})
        rec.kick()
        # in the page cache once logged: another reader of the file sees it
        if i % 97 == 0:
            assert _ticks(path)[-1] == i
        time.sleep(0.001)  # the writer thread maps the next window meanwhile
    # only records that straddle two windows, or arrive before the next is ready, are
    # written; the rest are copies
    assert len(calls) <= n // 20, f"{len(calls)} pwrites for {n} records"
    assert rec.stats.windows_mapped >= 3 and rec.stats.write_errors == 0
    monkeypatch.undo()
    rec.close()
    assert _ticks(path) == list(range(n))


def test_a_closed_file_is_cut_back_to_its_data_and_has_its_summary(tmp_path: Path) -> None:
    path = tmp_path / "c.mcap"
    rec = _recorder(path)
    _mapped(rec)
    _log_ticks(rec, range(200))
    assert path.stat().st_size % MAP_WINDOW_BYTES == 0  # allocated ahead while it runs
    rec.close()
    with path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None  # the footer points at it: the file ends where it should
        tail = [
            json.loads(m.data)["tick"]
            for _s, _c, m in reader.iter_messages(["/tick"], log_time_order=False)
        ]
    assert tail[-200:] == list(range(200))
    assert path.read_bytes()[-8:] == b"\x89MCAP0\r\n"  # the magic ends the file: no zeros


def test_a_rotation_closes_the_mapped_file_and_maps_the_next(tmp_path: Path) -> None:
    rec = _recorder(tmp_path / "r.mcap", max_bytes=200_000)
    _mapped(rec)
    _log_ticks(rec, range(700), pause_s=0.0005)
    rec.close()
    assert len(rec.paths) >= 3
    ticks = [t for p in rec.paths for t in _ticks(p)]
    assert ticks == list(range(700))
    for p in rec.paths:
        assert p.read_bytes()[-8:] == b"\x89MCAP0\r\n"
    assert rec.stats.windows_mapped >= 4


def test_a_slow_copy_hands_the_writing_to_the_writer_thread(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    rec = _recorder(path)
    _mapped(rec)
    _log_ticks(rec, range(50))
    rec.SLOW_COPY_S = -1.0  # the next copy is "slow" (a stalled page fault)
    _log_ticks(rec, range(50, 400))
    assert rec.stats.slow_writes == 1
    assert rec._segments[-1].file.window is None  # no more copies into a mapping
    rec.close()
    assert _ticks(path) == list(range(400))


def test_a_file_that_cannot_be_mapped_is_written_with_pwrite(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    path.symlink_to("/dev/full")  # no blocks to allocate: mapping fails, every write too
    rec = _recorder(path)
    for i in range(30):
        assert rec.log("/tick", i, {"tick": i})
        rec.kick()
        time.sleep(0.01)
    rec.close()
    assert rec.stats.map_failures == 1 and rec.stats.windows_mapped == 0
    assert rec.stats.write_errors >= 10


CHILD = textwrap.dedent(
    """
    import os, signal, sys, time
    sys.path.insert(0, {root!r})
    from pathlib import Path
    from tests.test_flightlog import _recorder
    from tests.test_flightlog_mapped import _mapped
    rec = _recorder(Path({path!r}))
    _mapped(rec)
    for i in range({n}):
        rec.log("/tick", i, {{"tick": i, "pad": "x" * 1000}})
        rec.kick()
        time.sleep(0.001)
    print(rec.stats.windows_mapped, flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
    """
)


def test_a_kill_9_loses_no_record_copied_into_the_mapping(tmp_path: Path) -> None:
    path = tmp_path / "k.mcap"
    root = str(Path(__file__).resolve().parent.parent)
    n = 3 * MAP_WINDOW_BYTES // len(PAD)  # across several windows
    child = subprocess.run(
        [sys.executable, "-c", CHILD.format(root=root, path=str(path), n=n)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert child.returncode == -9, child.stderr
    assert int(child.stdout) >= 3  # the records went through mapped windows
    # no footer, and zeros after the last record (allocated ahead): read to the end of the data
    assert _ticks(path) == list(range(n))
    assert path.stat().st_size % MAP_WINDOW_BYTES == 0


def test_a_record_larger_than_the_windows_is_written_and_mapping_resumes(tmp_path: Path) -> None:
    path = tmp_path / "big.mcap"
    rec = _recorder(path)
    _mapped(rec)
    rec.log("/tick", 0, {"tick": 0, "pad": "y" * (3 * MAP_WINDOW_BYTES)})  # past two windows
    rec.kick()
    before = rec.stats.windows_mapped
    _log_ticks(rec, range(1, 400), pause_s=0.001)
    segment = rec._segments[-1]
    assert _wait(lambda: rec.stats.windows_mapped >= before + 1, 5.0)
    rec.log("/tick", 400, {"tick": 400, "pad": PAD})  # takes the mapped window into use
    assert segment.file.window is not None and segment.file.window.start >= 3 * MAP_WINDOW_BYTES
    rec.close()
    assert _ticks(path) == list(range(401))


def test_a_killed_logs_zero_tail_is_not_walked(tmp_path: Path) -> None:
    """A log as a kill -9 leaves it (its data, then the allocated zeros) reads to its last
    record, and the reader stops at the data's end rather than walking the zeros as empty
    records, 9 bytes at a time (0.7 s a megabyte: the reader's docstring)."""
    rec = _recorder(tmp_path / "a.mcap")
    _mapped(rec)
    for i in range(50):
        rec.log("/tick", i, {"tick": i})
        rec.kick()
    killed = tmp_path / "killed.mcap"
    killed.write_bytes((tmp_path / "a.mcap").read_bytes())  # as it stands, open
    data_end = rec._segments[-1].pending.flushed
    rec.close()
    assert killed.stat().st_size >= data_end + MAP_WINDOW_BYTES // 2  # zeros after the data
    with killed.open("rb") as fh:
        assert _DataOnly(fh).data_end == data_end  # the last record's last byte
    closed = (tmp_path / "a.mcap").stat().st_size
    with (tmp_path / "a.mcap").open("rb") as fh:
        assert _DataOnly(fh).data_end == closed  # closed (the magic ends it): all of it
    assert _ticks(killed) == list(range(50))
