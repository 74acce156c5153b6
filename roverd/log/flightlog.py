"""The flight recorder: every tick, the raw NAV420 bytes and every command, in MCAP.

What a log holds (topics, schemas, the tick record) is ``roverd.log.logformat``'s.
The post-tick thread hands records to :meth:`FlightRecorder.log`, which
never blocks: it encodes them (orjson) into the file's mapped window or into
a bounded buffer that :meth:`FlightRecorder.kick` or a writer thread writes
(the class says which when); when the buffer is full the record is dropped
and counted.

The file being written (the live segment) is unchunked, so that a kill loses
nothing of it. Segments rotate by duration and by size, each one
self-contained (schemas, config and metadata are written again); each closed
one is rewritten as a compressed, indexed MCAP file (``roverd.log.compact``),
in a child process under ``SCHED_IDLE`` in the daemon. Log times are on the
Unix epoch: the wall clock when the recorder started plus the caller's clock
since, so a step of the wall clock does not reorder a log.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import struct
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import orjson
import structlog
from mcap.writer import CompressionType, Writer

from roverd.log.compact import (
    LIVE_LIBRARY,
    CompactResult,
    SegmentInUseError,
    compact_segment,
    leftover_segments,
)
from roverd.log.logformat import LOG_SCHEMA_VERSION, SCHEMAS, to_json
from roverd.log.mapped_file import WindowedFile
from roverd.osthread import name_this_thread

log = structlog.get_logger("roverd")

MESSAGE_OPCODE = 0x05
MESSAGE_HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, times
MESSAGE_FIXED = 2 + 4 + 8 + 8  # record bytes before the data
_pack_header = MESSAGE_HEADER.pack
_pack_header_into = MESSAGE_HEADER.pack_into
_DUMPS_OPTION = orjson.OPT_SERIALIZE_NUMPY
# a mapped window of a log file: 4.6 s of ticks at 100 Hz (about 1.1 kB a tick); the file
# runs up to two windows past its data while it is written, and is cut back when finished.
# Mapping one costs about 290 us and 0.9 us a kB (measured): 128 kB windows cost
# the writer thread 3.6 us a tick, these 1.6.
MAP_WINDOW_BYTES = 512 * 1024


@dataclass
class RecorderStats:
    written: int = 0
    dropped: int = 0
    files: int = 0
    bytes_written: int = 0
    pruned: int = 0  # old log files deleted to keep the directory under its cap
    slow_writes: int = 0  # kicked writes slower than FlightRecorder.SLOW_WRITE_S
    write_errors: int = 0  # writes the disk refused (their bytes lost)
    windows_mapped: int = 0  # stretches of the files mapped for writing (see FlightRecorder)
    map_failures: int = 0  # files that could not be mapped (written with pwrite instead)
    compacted: int = 0  # closed segments rewritten as compressed, indexed files
    compact_failures: int = 0  # segments left unchunked (the reason is logged)
    bytes_before_compaction: int = 0  # the compacted segments' size unchunked
    bytes_after_compaction: int = 0


class _Pending:
    """An in-memory stream the MCAP writer writes into; the writer thread takes it.

    ``FlightRecorder.log`` appends to ``data`` under ``lock`` itself (one Python call
    fewer a record: on the post-tick thread the code runs cold, where each call costs
    several times its warm price).
    """

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.data = bytearray()
        self.offset = 0  # bytes written since the start of the file (MCAP needs it)
        self.flushed = 0  # where in the file data[0] goes (under lock)

    def write(self, data: bytes) -> int:
        with self.lock:
            self.data += data
        self.offset += len(data)
        return len(data)

    def tell(self) -> int:
        return self.offset

    def reached(self) -> int:
        """Where in the file the data taken or copied so far ends."""
        return self.flushed

    def take(self) -> tuple[bytearray, int]:
        """The waiting bytes and where in the file they go."""
        with self.lock:
            data, self.data = self.data, bytearray()
            start = self.flushed
            self.flushed += len(data)
        return data, start

    def __len__(self) -> int:
        return len(self.data)


class _Segment:
    """One output file: its MCAP writer (fed by the loop) and its pending bytes."""

    def __init__(
        self,
        path: Path,
        header: list[tuple[str, dict[str, Any]]],
        header_time_ns: int,
        wake: Callable[[], None],
    ) -> None:
        self.path = path
        self.pending = _Pending()
        # No chunks: records reach the file in the order written, flushed every
        # batch, so a process killed outright loses at most the last batch (a
        # chunked file loses the chunk being built). Files are larger this way
        # (about 1 kB a tick); rotation bounds them.
        stream: Any = self.pending  # file-like enough: write() and tell()
        # no statistics record: messages bypass the writer (see add), so it could not count them
        self.writer = Writer(
            stream, use_chunking=False, compression=CompressionType.NONE, use_statistics=False
        )
        # the compactor rewrites only files that name this library
        self.writer.start(profile="", library=LIVE_LIBRARY)
        self.data_bytes = 0
        self.finished = False
        # the caller's clock at which the segment is due to rotate (FlightRecorder sets it)
        self.rotate_at_ns = 2**63
        # the file and its mapped windows (FlightRecorder's docstring); opened by the first
        # write; the writer thread prepares the windows, woken by wake
        self.file = WindowedFile(path, MAP_WINDOW_BYTES, wake)
        self.channels: dict[str, int] = {}
        for topic, schema in SCHEMAS.items():
            schema_id = self.writer.register_schema(
                name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
            )
            self.channels[topic] = self.writer.register_channel(
                topic=topic, message_encoding="json", schema_id=schema_id
            )
        for topic, record in header:
            # through the writer: it also flushes the schema and channel records it
            # holds, which must precede any message framed directly (see add)
            data = to_json(record)
            self.writer.add_message(
                self.channels[topic],
                log_time=header_time_ns,
                data=data,
                publish_time=header_time_ns,
            )

    def finish(self) -> None:
        self.writer.finish()
        self.finished = True
        self.file.growing = False


class FlightRecorder:
    """Never blocks the caller; ``close()`` finishes the files and joins the writer thread.

    The caller's thread encodes each record (orjson and the MCAP framing: about
    20 us for a tick record in the daemon, where the code runs cold,
    ``bench_recorder --parts``) into memory (in the daemon that is the post-tick
    thread, not the loop). Who writes the bytes to the file:

    - before anyone calls :meth:`kick`: a writer thread, every ``WRITER_PERIOD_S``
      (the simulator, ``roverctl record``);
    - with ``write_at_once`` (the daemon: its post-tick thread logs), or once the
      owner calls :meth:`kick`: the logging thread itself, by copying each record
      into a window of the file mapped shared (``roverd.log.mapped_file``): the
      bytes are in the page cache when :meth:`log` returns, which a process
      killed outright does not lose, so a kill -9 loses no tick, and there is
      no system call a tick. The writer thread maps the next window
      (``MAP_WINDOW_BYTES``: allocated, mapped, faulted in writable, all of it
      with the GIL released) before the current one fills; a record that
      straddles two windows, or comes while no window is ready, is written
      there and then with ``pwrite`` (the GIL released). Before, one
      ``os.write`` a tick cost the post-tick thread 45-48 us, cold
      (``bench_recorder --parts``); the copy costs a few. While it runs the file reaches up to two
      windows past its data (zeros, which a reader of a killed log reads as no
      records: ``tests/test_flightlog_mapped.py``); closed, it is cut back. A
      file that cannot be mapped (a device, a full disk) is written with
      ``pwrite``, counted in ``map_failures``;
    - after one write took longer than ``SLOW_WRITE_S``, or one copy longer than
      ``SLOW_COPY_S`` (a disk that
      stalls writers: dirty-page throttling, a journal commit on a slow card;
      a copy faults again on a page that writeback cleaned, with the GIL held):
      the writer thread again, with ``pwrite`` and no more mapping, kicked
      every tick, for the rest of the run, so that a stalling disk holds up the
      kicking thread (in the daemon: the telemetry it builds) at most once; the
      loop is never held up by a write, and by a stalled copy at most once.

    Closed segments are compacted (``compact``): ``"process"`` (the daemon) spawns
    ``python -m roverd.log.compact`` under ``SCHED_IDLE`` for each, one at a time,
    from the writer thread, and at start-up for the live segments a kill left in the
    folder; ``"thread"`` (the simulator, ``roverctl record``) compacts them on the
    writer thread; ``"off"`` keeps them as written. :meth:`close` compacts the last
    one before it returns (in ``"process"``, waiting at most ``COMPACT_WAIT_S``; a
    segment not done by then is compacted at the next start).

    Pruning old logs is the writer thread's. When more than ``queue_size`` kB
    wait (a disk that cannot keep up), records are dropped and counted instead.
    A write the disk refuses (full, an I/O error) is counted and logged, and its
    bytes are lost; the recorder goes on.
    """

    WRITER_PERIOD_S = 0.01
    KICKED_PERIOD_S = 0.5  # once the owner kicks, the writer's timeout is only a fallback
    SLOW_WRITE_S = 0.05  # a page-cache write takes microseconds; this is a disk stalling
    # a copy takes about 10 us; one held this long (by a fault on a page that writeback
    # cleaned, or by preemption) holds the GIL, so the loop, with it: the first hands over
    # to pwrite, which releases the GIL, at the price of the pre-mapping cost if it was
    # only preemption
    SLOW_COPY_S = 0.005
    COMPACT_WAIT_S = 60.0

    def __init__(
        self,
        path: Path,
        meta: dict[str, Any],
        config_toml: str,
        *,
        max_bytes: int = 256 * 1024 * 1024,
        queue_size: int = 8192,
        max_total_bytes: int | None = None,
        write_at_once: bool = False,
        segment_s: float | None = None,
        epoch_offset_ns: int | None = None,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        compact: str = "thread",
    ) -> None:
        """``clock_ns``: the clock the caller logs its times on; ``epoch_offset_ns``:
        what turns them into Unix epoch times (default: the wall clock less
        ``clock_ns()``, now). A segment's header records are stamped when it starts,
        on that clock. ``segment_s``: rotate after this long of the caller's clock (None:
        by size only). ``compact``: ``"process"``, ``"thread"`` or ``"off"`` (the
        class)."""
        if compact not in ("process", "thread", "off"):
            raise ValueError(f"compact must be process, thread or off, not {compact!r}")
        self.base_path = path
        self.max_bytes = max_bytes
        self.max_total_bytes = max_total_bytes
        self.stats = RecorderStats()
        start_ns = clock_ns()
        if epoch_offset_ns is None:
            epoch_offset_ns = time.time_ns() - start_ns
        self.epoch_offset_ns = epoch_offset_ns
        self._segment_ns = round(segment_s * 1e9) if segment_s is not None else None
        self._compact = compact
        self._to_compact: deque[Path] = deque()
        self._compactor: _Compactor | None = None
        self.compacted: list[CompactResult] = []  # in "thread" mode (the child's, logged)
        self._header = [
            (
                "/meta",
                {"log_schema": LOG_SCHEMA_VERSION, **meta, "log_time_offset_ns": epoch_offset_ns},
            ),
            ("/config", {"toml": config_toml}),
        ]
        self._limit_bytes = queue_size * 1024
        path.parent.mkdir(parents=True, exist_ok=True)
        self._segments: deque[_Segment] = deque([self._new_segment(path, start_ns)])
        self.stats.files = 1
        self.paths = [path]
        self._stop = threading.Event()
        self._write_lock = threading.Lock()  # one thread writes at a time, in order
        # the logging thread writes (see the class): from the start, or from the first kick
        self._kicked = write_at_once
        self._handed_over = False  # a kicked write was slow: the writer thread writes
        self._prune_due = False
        self._wake_r, self._wake_w = os.pipe()  # (the segments keep the waker, never call it)
        os.set_blocking(self._wake_w, False)
        self._thread = threading.Thread(target=self._run, name="flight-recorder", daemon=True)
        self._thread.start()

    def _new_segment(self, path: Path, t_ns: int) -> _Segment:
        """A segment starting at ``t_ns`` on the caller's clock (its header's time; it is
        due to rotate ``segment_s`` later)."""
        segment = _Segment(path, self._header, t_ns + self.epoch_offset_ns, self._wake_writer)
        if self._segment_ns is not None:
            segment.rotate_at_ns = t_ns + self._segment_ns
        return segment

    def log(self, topic: str, t_ns: int, record: dict[str, Any]) -> bool:
        """Encode a record into the file's mapped window, else into memory; False (and
        counted) when too much is waiting.

        ``to_json`` written out here: this runs cold on the post-tick thread every tick,
        where each Python call saved is worth a few us.
        """
        segment = self._segments[-1]
        pending = segment.pending
        if segment.finished or len(pending.data) >= self._limit_bytes:
            self.stats.dropped += 1
            return False
        try:
            data = orjson.dumps(record, option=_DUMPS_OPTION)
        except TypeError:  # a key that is not a string, or a value orjson cannot encode
            try:
                data = to_json(record)
            except (TypeError, ValueError):
                self.stats.dropped += 1  # a record that cannot be written must not stop the log
                return False
        n = len(data)
        size = MESSAGE_HEADER.size + n
        channel = segment.channels[topic]
        file = segment.file
        log_time = t_ns + self.epoch_offset_ns
        with pending.lock:
            window = file.window
            at = pending.flushed - window.start if window is not None else 0
            if window is not None and not pending.data and at + size <= window.end - window.start:
                # into the page cache now, no system call: kick has nothing to write. Timed:
                # a page cleaned by writeback faults again, and a stalled fault holds the GIL
                t0 = time.monotonic_ns()
                mapped = window.map
                _pack_header_into(
                    mapped, at, MESSAGE_OPCODE, MESSAGE_FIXED + n, channel, 0, log_time, log_time
                )
                mapped[at + MESSAGE_HEADER.size : at + size] = data
                pending.flushed += size
                took_ns = time.monotonic_ns() - t0
                if took_ns > self.SLOW_COPY_S * 1e9:
                    self._hand_over(took_ns * 1e-9)
                copied = True
            else:
                buffer = pending.data
                buffer += _pack_header(
                    MESSAGE_OPCODE, MESSAGE_FIXED + n, channel, 0, log_time, log_time
                )
                buffer += data
                copied = False
        pending.offset += size
        segment.data_bytes += n
        stats = self.stats
        stats.written += 1
        stats.bytes_written += n
        if segment.data_bytes > self.max_bytes or t_ns >= segment.rotate_at_ns:
            self._rotate(t_ns)
        if copied:
            # ask's own checks first, written out: this runs every tick, cold
            if file.next_window is None and not file.asked:
                file.ask()
        elif self._kicked:
            self.kick()  # the rest of the kicked mode: written now, on this thread
        return True

    def _rotate(self, t_ns: int) -> None:
        self._segments[-1].finish()
        path = self.base_path.with_name(
            f"{self.base_path.stem}-{len(self.paths):04d}{self.base_path.suffix}"
        )
        self.paths.append(path)
        self.stats.files += 1
        self._segments.append(self._new_segment(path, t_ns))

    def kick(self) -> None:
        """Write what was logged so far to the file now, on this thread (see the class).

        For the thread that logs, once its records for a tick are in (the daemon's
        post-tick thread), never the loop's. Once a write has been slow, this only
        wakes the writer thread.
        """
        self._kicked = True
        if self._handed_over:
            self._wake_writer()
            return
        took_ns = -1
        with self._write_lock:  # the fd read under it: the writer thread closes it under it
            segments = self._segments
            segment = segments[0]
            if segment.file.fd is not None and len(segments) == 1:
                # the common case, written out (it runs cold every tick): one open file
                pending = segment.pending
                segment.file.ask()
                if not pending.data:  # all of it copied into the window by log (or nothing)
                    return
                data, start = pending.take()
                t0 = time.monotonic_ns()
                self._place(segment, data, start)
                took_ns = time.monotonic_ns() - t0
        if took_ns < 0:  # a file to open or to finish: the general way
            t0 = time.monotonic_ns()
            self._write_out()
            took_ns = time.monotonic_ns() - t0
        took_s = took_ns * 1e-9
        if took_s > self.SLOW_WRITE_S:
            self._hand_over(took_s)
        if self._prune_due or self._handed_over:
            self._wake_writer()

    def _place(self, segment: _Segment, data: bytearray, start: int) -> None:
        """Under ``_write_lock``: bytes to the segment's file at ``start`` (copied where
        a window is mapped, else ``pwrite``); a refusal is counted, its bytes lost."""
        try:
            segment.file.place(data, start)
        except OSError as err:
            self._write_failed(err, segment.path)

    def _hand_over(self, took_s: float) -> None:
        """A write or a copy was slow: the writer thread writes from now on, with ``pwrite``
        (a copy into a mapping would hold the GIL through a stalled page fault)."""
        self._handed_over = True
        self.stats.slow_writes += 1
        for segment in self._segments:  # (unmapped when their files close)
            segment.file.stop_mapping()
        log.warning(
            "flight log: a write took long; the recorder's own thread writes from now on",
            took_ms=round(took_s * 1000.0, 1),
            path=str(self._segments[0].path),
        )

    def _wake_writer(self) -> None:
        with contextlib.suppress(BlockingIOError, OSError):
            os.write(self._wake_w, b"k")

    def _write_out(self) -> None:
        """Every segment's waiting bytes to its file, oldest first; finished files closed."""
        with self._write_lock:
            while True:
                segment = self._segments[0]
                # read before the take: a segment finished by then gets no more bytes, so
                # the take holds all of its tail (read after, it could drop the bytes logged
                # between the take and the rotation)
                done = segment.finished and len(self._segments) > 1
                data, start = segment.pending.take()
                opened = segment.file.fd is not None or self._open(segment)
                if data and opened:
                    self._place(segment, data, start)
                if done:
                    self._close_file(segment)
                    self._segments.popleft()
                    self._prune_due = True
                    if self._compact != "off":
                        self._to_compact.append(segment.path)
                    continue
                break

    def _close_file(self, segment: _Segment) -> None:
        """Under ``_write_lock``: unmap a segment's windows, cut the file back to its data
        (blocks were allocated ahead of it), close it."""
        try:
            segment.file.close(segment.pending.flushed)
        except OSError as err:
            self._write_failed(err, segment.path)

    def _open(self, segment: _Segment) -> bool:
        try:
            segment.file.open()
        except OSError as err:
            self._write_failed(err, segment.path)
            return False
        return True

    def _write_failed(self, err: OSError, path: Path) -> None:
        self.stats.write_errors += 1
        if self.stats.write_errors == 1 or self.stats.write_errors % 100 == 0:
            log.error(
                "flight log: write failed; its bytes are lost",
                error=repr(err),
                path=str(path),
                errors=self.stats.write_errors,
            )

    def _prepare_windows(self) -> None:
        """Writer thread: unmap the windows left behind; map the window a segment's kicking
        thread asked for (all of it blocking, none of it holding the GIL long)."""
        for segment in list(self._segments):
            file = segment.file
            file.unmap_retired()
            try:
                ready = file.prepare(segment.pending.reached, self._write_lock)
            except (OSError, ValueError) as err:
                self._map_failed(segment, err)
                continue
            if ready is None:
                continue
            self.stats.windows_mapped += 1
            if not ready.populated and self.stats.windows_mapped == 1:
                log.info("flight log: pages fault in on first write (no MADV_POPULATE_WRITE)")

    def _map_failed(self, segment: _Segment, err: BaseException) -> None:
        segment.file.mappable = False  # (prepare has said so for a refusal; a dup failing too)
        self.stats.map_failures += 1
        if self.stats.map_failures == 1:
            log.info(
                "flight log: file not mapped; written with pwrite instead",
                error=repr(err),
                path=str(segment.path),
            )

    def _prune(self, open_paths: set[Path]) -> None:
        """Writer thread: delete the directory's oldest logs beyond ``max_total_bytes``."""
        if self.max_total_bytes is not None:
            self.stats.pruned += prune_logs(
                self.base_path.parent, self.max_total_bytes, keep=open_paths
            )

    def _run(self) -> None:
        name_this_thread(self._thread.name)
        self._prune({self.base_path})
        if self._compact == "process":  # what a kill or a crash left unchunked
            self._to_compact.extend(leftover_segments(self.base_path.parent, {self.base_path}))
        while True:
            # select on the wake pipe, not Event.wait(timeout), which allocates a lock and
            # does Python-level bookkeeping on each of its 100 wake-ups a second
            timeout = self.KICKED_PERIOD_S if self._kicked else self.WRITER_PERIOD_S
            if select.select([self._wake_r], [], [], timeout)[0]:
                os.read(self._wake_r, 4096)
            stopping = self._stop.is_set()
            if stopping or self._handed_over or not self._kicked:
                self._write_out()
            else:  # the logging thread writes: this maps its windows
                self._prepare_windows()
            if self._prune_due:
                self._prune_due = False
                self._prune({s.path for s in self._segments})
            if not stopping:
                self._service_compaction()
            if stopping:
                break
        with self._write_lock:
            for segment in self._segments:
                self._close_file(segment)
                if self._compact != "off" and segment.path not in self._to_compact:
                    self._to_compact.append(segment.path)

    def _service_compaction(self) -> None:
        """Writer thread: reap a finished compactor, start the next (``"process"``), or
        compact the next closed segment here (``"thread"``)."""
        if self._compactor is not None:
            if not self._compactor.done():
                return
            self._compacted_by_child(self._compactor)
            self._compactor = None
        if not self._to_compact:
            return
        if self._compact == "process":
            self._compactor = _Compactor.start([self._to_compact.popleft()])
            if self._compactor is None:
                self.stats.compact_failures += 1
        else:
            self._compact_here(self._to_compact.popleft())

    def _compact_here(self, path: Path) -> None:
        size = _size(path)
        try:
            result = compact_segment(path)
        except SegmentInUseError:
            return
        except (OSError, ValueError) as err:
            self.stats.compact_failures += 1
            log.warning("flight log: segment left unchunked", path=str(path), error=str(err))
            return
        self.compacted.append(result)
        self._count_compacted(path, size, result.compacted_bytes)

    def _compacted_by_child(self, child: _Compactor) -> None:
        for path, before in child.sizes.items():
            after = _size(path)
            if child.returncode == 0 and after is not None and after != before:
                self._count_compacted(path, before, after)
            elif child.returncode != 0:
                self.stats.compact_failures += 1
                log.warning(
                    "flight log: segment left unchunked (the compactor failed)",
                    path=str(path),
                    returncode=child.returncode,
                )

    def _count_compacted(self, path: Path, before: int | None, after: int) -> None:
        self.stats.compacted += 1
        self.stats.bytes_before_compaction += before or 0
        self.stats.bytes_after_compaction += after
        log.info("flight log: segment compacted", path=str(path), bytes=after, unchunked=before)

    def _compact_rest(self, timeout_s: float) -> None:
        """After the writer thread: every segment not yet compacted, before returning."""
        deadline = time.monotonic() + timeout_s
        if self._compactor is not None:
            if self._compactor.wait(deadline - time.monotonic()):
                self._compacted_by_child(self._compactor)
            self._compactor = None
        paths = list(self._to_compact)
        self._to_compact.clear()
        if not paths:
            return
        if self._compact == "thread":
            for path in paths:
                self._compact_here(path)
            return
        child = _Compactor.start(paths)
        if child is None:
            self.stats.compact_failures += len(paths)
        elif child.wait(deadline - time.monotonic()):
            self._compacted_by_child(child)
        else:
            log.warning(
                "flight log: compaction not done at exit; the next start compacts it",
                paths=[str(p) for p in paths],
            )

    @property
    def writer_thread_id(self) -> int | None:
        """The writer thread's native id (for its scheduling priority)."""
        return self._thread.native_id

    def close(self, timeout_s: float = 10.0) -> None:
        """Finish the files, join the writer thread, compact what is left (the class)."""
        if not self._segments[-1].finished:
            self._segments[-1].finish()
        self._stop.set()
        self._wake_writer()
        self._thread.join(timeout=timeout_s)
        if not self._thread.is_alive():
            for fd in (self._wake_r, self._wake_w):
                with contextlib.suppress(OSError):
                    os.close(fd)
            self._compact_rest(self.COMPACT_WAIT_S)


def _size(path: Path) -> int | None:
    try:
        return path.stat().st_size
    except OSError:
        return None


class _Compactor:
    """``python -m roverd.log.compact`` for some closed segments, started under
    ``SCHED_IDLE`` (``posix_spawn``: no copy of the daemon's memory; the child takes
    none of its locked pages or real-time priority)."""

    def __init__(self, pid: int, sizes: dict[Path, int | None]) -> None:
        self.pid = pid
        self.sizes = sizes
        self.returncode: int | None = None

    @classmethod
    def start(cls, paths: list[Path]) -> _Compactor | None:
        argv = [sys.executable, "-m", "roverd.log.compact", "--idle", *map(str, paths)]
        sizes = {p: _size(p) for p in paths}
        idle = (os.SCHED_IDLE, os.sched_param(0))
        # its summary lines to nowhere (the recorder logs its own); its errors, to ours
        quiet = [(os.POSIX_SPAWN_OPEN, 1, os.devnull, os.O_WRONLY, 0)]
        try:
            pid = os.posix_spawn(
                sys.executable, argv, os.environ, file_actions=quiet, scheduler=idle
            )
        except OSError:  # a policy the system refuses: the child makes itself idle (--idle)
            try:
                pid = os.posix_spawn(sys.executable, argv, os.environ, file_actions=quiet)
            except OSError as err:
                log.warning("flight log: the compactor could not start", error=repr(err))
                return None
        return cls(pid, sizes)

    def done(self) -> bool:
        if self.returncode is not None:
            return True
        try:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
        except ChildProcessError:  # reaped elsewhere (SIGCHLD ignored): its files say
            self.returncode = 0
            return True
        if pid == 0:
            return False
        self.returncode = os.waitstatus_to_exitcode(status)
        return True

    def wait(self, timeout_s: float) -> bool:
        """Wait until it exits (True) or ``timeout_s`` passes (False: killed, which leaves
        its segments unchunked, as a kill of the daemon would: the next start compacts
        them)."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        while not self.done():
            if time.monotonic() >= deadline:
                with contextlib.suppress(OSError):
                    os.kill(self.pid, signal.SIGKILL)
                with contextlib.suppress(ChildProcessError):
                    os.waitpid(self.pid, 0)
                return False
            time.sleep(0.01)
        return True


def prune_logs(directory: Path, max_total_bytes: int, keep: set[Path]) -> int:
    """Delete the oldest ``*.mcap`` files until the directory holds at most
    ``max_total_bytes`` of them (never one in ``keep``); how many were deleted."""
    try:
        logs = sorted(
            (p for p in directory.glob("*.mcap") if p.is_file()), key=lambda p: p.stat().st_mtime
        )
        sizes = {p: p.stat().st_size for p in logs}
    except OSError:
        return 0
    total = sum(sizes.values())
    deleted = 0
    for path in logs:
        if total <= max_total_bytes:
            break
        if path in keep:
            continue
        try:
            path.unlink()
        except OSError:
            continue
        total -= sizes[path]
        deleted += 1
        log.info(
            "flight log: oldest log removed to keep the folder under max_total_mb",
            path=str(path),
            bytes=sizes[path],
            folder_bytes=total,
            max_total_bytes=max_total_bytes,
        )
    return deleted
