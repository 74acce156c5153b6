"""Turning a closed live segment of the flight log into a compact, indexed MCAP file.

The recorder writes its live segment unchunked, each record reaching the page cache
as it is logged, so that a process killed outright loses nothing
(``roverd.log.flightlog``). Once a segment is closed (rotated, or left behind by a
kill), this rewrites it with the ``mcap`` library's writer: zstd chunks of about
``CHUNK_BYTES``, chunk and message indexes, a Statistics record and the summary
offsets, so that readers seek by time or topic without scanning the file. The
messages (channels, times, sequence numbers, bytes) are the live segment's, unchanged.

The rewrite goes to ``NAME.mcap.partial``, is flushed to the disk, then renamed over
the live segment: at every instant the segment's name holds one whole file, either
form. A segment still being written holds an exclusive ``flock`` on its file, which
this takes before it starts: a live segment is never compacted under its writer.

The daemon runs this as a child process (``python -m roverd.log.compact --idle``)
under ``SCHED_IDLE``: the work holds the GIL (in the daemon's process it would
delay ticks) and it can wait for idle CPU.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import mmap
import os
import struct
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import mcap.writer
import zstandard
from mcap.writer import CompressionType, Writer

MCAP_MAGIC = b"\x89MCAP0\r\n"
# the live segment's MCAP header names this library; a compacted file, "roverd"
LIVE_LIBRARY = "roverd (live segment)"
COMPACT_LIBRARY = "roverd"
# about 7 s of the daemon's records at 100 Hz: a seek decompresses at most this much
# more than it needs; larger chunks compress no better (zstd's level 3, measured)
CHUNK_BYTES = 1024 * 1024
PARTIAL_SUFFIX = ".partial"
# zstd's level for the chunks. On an hour of the daemon's log at 100 Hz, level 3 (the mcap
# writer's own) came to 98.9 MB and level 9 to about 15% less, for 0.1% of a core more
# in the compactor (tools/dev/bench_flightlog.py)
ZSTD_LEVEL = 9

_RECORD = struct.Struct("<BQ")
_MESSAGE = struct.Struct("<HIQQ")  # channel, sequence, log time, publish time
_OP_HEADER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_DATA_END = 0x01, 0x03, 0x04, 0x05, 0x0F


@dataclass(frozen=True)
class RawSchema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class RawChannel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass(frozen=True)
class RawMessage:
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    start: int  # the data's bytes in the file: [start, end)
    end: int


@dataclass
class RawSegment:
    """What a live segment holds, read without copying its message data."""

    library: str
    schemas: list[RawSchema]
    channels: list[RawChannel]
    messages: list[RawMessage]
    complete: bool  # it ends in DataEnd (closed); False: cut short, read to its last record


@dataclass(frozen=True)
class CompactResult:
    path: Path
    messages: int
    raw_bytes: int
    compacted_bytes: int
    complete: bool  # the live segment had been closed (False: left by a kill)
    seconds: float


class SegmentInUseError(Exception):
    """The live segment is still being written (its writer holds the lock)."""


def _string(buf: bytes | mmap.mmap, at: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, at)
    return bytes(buf[at + 4 : at + 4 + n]).decode(), at + 4 + n


def _parse_schema(buf: bytes | mmap.mmap, at: int) -> RawSchema:
    (schema_id,) = struct.unpack_from("<H", buf, at)
    name, at = _string(buf, at + 2)
    encoding, at = _string(buf, at)
    (n,) = struct.unpack_from("<I", buf, at)
    return RawSchema(schema_id, name, encoding, bytes(buf[at + 4 : at + 4 + n]))


def _parse_channel(buf: bytes | mmap.mmap, at: int) -> RawChannel:
    channel_id, schema_id = struct.unpack_from("<HH", buf, at)
    topic, at = _string(buf, at + 4)
    encoding, at = _string(buf, at)
    (map_len,) = struct.unpack_from("<I", buf, at)
    at += 4
    end = at + map_len
    metadata: dict[str, str] = {}
    while at < end:
        key, at = _string(buf, at)
        value, at = _string(buf, at)
        metadata[key] = value
    return RawChannel(channel_id, schema_id, topic, encoding, metadata)


def parse_live_segment(buf: bytes | mmap.mmap) -> RawSegment:
    """The records of an unchunked segment, up to DataEnd or to where it was cut short
    (zeros past the data, or a record that runs past the end)."""
    if bytes(buf[: len(MCAP_MAGIC)]) != MCAP_MAGIC:
        raise ValueError("not an MCAP file")
    segment = RawSegment("", [], [], [], complete=False)
    at, size = len(MCAP_MAGIC), len(buf)
    unpack_record, unpack_message = _RECORD.unpack_from, _MESSAGE.unpack_from
    while at + _RECORD.size <= size:
        opcode, length = unpack_record(buf, at)
        body = at + _RECORD.size
        if opcode == 0 or body + length > size:  # the zeros past a killed file's data
            break
        if opcode == _OP_MESSAGE:
            channel, sequence, log_time, publish_time = unpack_message(buf, body)
            segment.messages.append(
                RawMessage(
                    channel, sequence, log_time, publish_time, body + _MESSAGE.size, body + length
                )
            )
        elif opcode == _OP_SCHEMA:
            segment.schemas.append(_parse_schema(buf, body))
        elif opcode == _OP_CHANNEL:
            segment.channels.append(_parse_channel(buf, body))
        elif opcode == _OP_HEADER:
            _profile, after = _string(buf, body)
            segment.library, _ = _string(buf, after)
        elif opcode == _OP_DATA_END:
            segment.complete = True
            break
        at = body + length
    return segment


def header_library(path: Path) -> str | None:
    """The library an MCAP file's header names; None when it is not an MCAP file."""
    try:
        with path.open("rb") as fh:
            head = fh.read(4096)
    except OSError:
        return None
    if head[: len(MCAP_MAGIC)] != MCAP_MAGIC:
        return None
    try:
        opcode, _length = _RECORD.unpack_from(head, len(MCAP_MAGIC))
        if opcode != _OP_HEADER:
            return None
        _profile, at = _string(head, len(MCAP_MAGIC) + _RECORD.size)
        return _string(head, at)[0]
    except (struct.error, UnicodeDecodeError):
        return None


def is_live_segment(path: Path) -> bool:
    return header_library(path) == LIVE_LIBRARY


class _LeveledZstd:
    """What the mcap writer calls to compress a chunk (``zstandard.compress``), at a level."""

    def __init__(self, level: int) -> None:
        self._compressor = zstandard.ZstdCompressor(level=level)

    def compress(self, data: bytes) -> bytes:
        return self._compressor.compress(data)


_level_lock = threading.Lock()


@contextlib.contextmanager
def _zstd_at(level: int) -> Iterator[None]:
    """The mcap writer (1.6) compresses at zstd's default level and takes no other: for
    the time of one file, under a lock, its module's ``zstandard`` is one that uses
    ``level``."""
    with _level_lock:
        module: Any = mcap.writer  # (its zstandard is an import, not an export)
        saved = module.zstandard
        module.zstandard = _LeveledZstd(level)
        try:
            yield
        finally:
            module.zstandard = saved


def write_compacted(segment: RawSegment, buf: bytes | mmap.mmap, out: BinaryIO) -> None:
    """The segment as a chunked, indexed MCAP file (the ``mcap`` library's writer)."""
    with _zstd_at(ZSTD_LEVEL):
        _write_compacted(segment, buf, out)


def _write_compacted(segment: RawSegment, buf: bytes | mmap.mmap, out: BinaryIO) -> None:
    writer = Writer(
        out,
        chunk_size=CHUNK_BYTES,
        compression=CompressionType.ZSTD,
        enable_crcs=True,
        enable_data_crcs=True,
    )
    writer.start(profile="", library=COMPACT_LIBRARY)
    schema_ids = {
        s.id: writer.register_schema(name=s.name, encoding=s.encoding, data=s.data)
        for s in segment.schemas
    }
    channel_ids = {
        c.id: writer.register_channel(
            topic=c.topic,
            message_encoding=c.message_encoding,
            schema_id=schema_ids.get(c.schema_id, 0),
            metadata=c.metadata,
        )
        for c in segment.channels
    }
    add = writer.add_message
    for m in segment.messages:
        channel = channel_ids.get(m.channel_id)
        if channel is None:  # a message on a channel the file never declared: not ours
            continue
        add(channel, m.log_time, bytes(buf[m.start : m.end]), m.publish_time, m.sequence)
    writer.finish()  # type: ignore[no-untyped-call]  # unannotated in mcap


@contextlib.contextmanager
def _locked_for_compaction(path: Path) -> Iterator[int]:
    fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise SegmentInUseError(str(path)) from None
        yield fd
    finally:
        os.close(fd)


def compact_segment(path: Path) -> CompactResult:
    """Rewrite one closed live segment in place as a compacted file (see the module).

    Raises ``SegmentInUseError`` while its writer holds it, ``ValueError`` for a file that
    is not a live segment, ``OSError`` from the disk (the live segment left as it was).
    """
    t0 = time.monotonic()
    partial = path.with_name(path.name + PARTIAL_SUFFIX)
    with _locked_for_compaction(path) as fd:
        stat = os.fstat(fd)
        raw_bytes = stat.st_size
        if raw_bytes < len(MCAP_MAGIC):
            raise ValueError(f"{path}: empty")
        with mmap.mmap(fd, 0, prot=mmap.PROT_READ) as buf:
            segment = parse_live_segment(buf)
            if segment.library == COMPACT_LIBRARY:
                raise ValueError(f"{path}: already compacted")
            if segment.library != LIVE_LIBRARY:
                raise ValueError(f"{path}: not a live segment (library {segment.library!r})")
            try:
                with partial.open("wb") as out:
                    write_compacted(segment, buf, out)
                    out.flush()
                    os.fsync(out.fileno())
                # the segment keeps its time: pruning goes by it, oldest first
                os.utime(partial, ns=(stat.st_atime_ns, stat.st_mtime_ns))
                os.replace(partial, path)
            except BaseException:
                with contextlib.suppress(OSError):
                    partial.unlink()
                raise
    _sync_directory(path.parent)
    return CompactResult(
        path,
        len(segment.messages),
        raw_bytes,
        path.stat().st_size,
        segment.complete,
        time.monotonic() - t0,
    )


def _sync_directory(directory: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def leftover_segments(directory: Path, keep: set[Path]) -> list[Path]:
    """Live segments in a log folder that nobody writes any more (left by a kill or a
    crash), oldest first; removes the ``.partial`` files an interrupted compaction left."""
    try:
        for partial in directory.glob("*.mcap" + PARTIAL_SUFFIX):
            with contextlib.suppress(OSError):
                partial.unlink()
        found = [p for p in directory.glob("*.mcap") if p not in keep and is_live_segment(p)]
        return sorted(found, key=lambda p: p.stat().st_mtime)
    except OSError:
        return []


def _go_idle() -> None:
    """SCHED_IDLE for this process (the daemon spawns it so already; run by hand, too)."""
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m roverd.log.compact",
        description="Compact closed live segments of a flight log into indexed MCAP files.",
    )
    parser.add_argument("paths", nargs="+", type=Path)
    parser.add_argument("--idle", action="store_true", help="run under SCHED_IDLE")
    args = parser.parse_args(argv)
    if args.idle:
        _go_idle()
    failed = 0
    for path in args.paths:
        try:
            result = compact_segment(path)
        except SegmentInUseError:
            print(f"{path}: still being written, left as it is", file=sys.stderr)
        except (OSError, ValueError) as err:
            failed += 1
            print(f"not compacted: {err}", file=sys.stderr)
        else:
            print(
                f"{path}: {result.messages} messages, {result.raw_bytes} -> "
                f"{result.compacted_bytes} bytes in {result.seconds:.2f} s"
            )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
