"""Reading a flight log back (``roverd.log.flightlog`` writes it): records, or a run to replay.

The topics and record fields are ``roverd.log.logformat``'s; a file cut short
(roverd killed outright) reads up to its last complete record.
"""

from __future__ import annotations

import base64
import io
import re
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import lz4.frame
import orjson
import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.summary import Summary


def read_log(
    path: Path,
    topics: list[str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """(topic, log time ns, decoded record) for every message, in file order; with
    ``start_ns`` / ``end_ns``, only those logged in ``[start_ns, end_ns)``.

    A compacted segment (``roverd.log.compact``) is read through its index: only the
    chunks that hold the topics and the times asked for are read and decompressed. A
    live segment is read as a stream, so one cut short (roverd killed outright) reads
    up to its last complete record.
    """
    with path.open("rb") as fh:
        summary = _index(fh)
        if summary is not None:
            yield from _read_indexed(fh, summary, topics, start_ns, end_ns)
            return
        fh.seek(0)
        reader = NonSeekingReader(io.BufferedReader(_DataOnly(fh)), validate_crcs=False)
        lo = start_ns if start_ns is not None else -1
        hi = end_ns if end_ns is not None else 2**64
        try:
            for _schema, channel, message in reader.iter_messages(
                topics=topics, log_time_order=False
            ):
                if lo <= message.log_time < hi:
                    yield channel.topic, message.log_time, orjson.loads(message.data)
        except (McapError, EndOfFile, ValueError, struct.error):
            return  # a truncated tail


def _index(fh: BinaryIO) -> Summary | None:
    """The summary of a chunked file; None for an unchunked one or one cut short."""
    try:
        summary = SeekingReader(fh, validate_crcs=True).get_summary()
    except (McapError, EndOfFile, ValueError, struct.error, OSError):
        return None
    if summary is None or not summary.chunk_indexes:
        return None
    return summary


_CHUNK_HEAD = struct.Struct("<BQQQQI")  # opcode, length, start and end times, size, crc
_RECORD = struct.Struct("<BQ")
_MESSAGE = struct.Struct("<HIQQ")


def _read_indexed(
    fh: BinaryIO,
    summary: Summary,
    topics: list[str] | None,
    start_ns: int | None,
    end_ns: int | None,
) -> Iterator[tuple[str, int, dict[str, Any]]]:
    names = {cid: ch.topic for cid, ch in summary.channels.items()}
    wanted = {cid for cid, topic in names.items() if topics is None or topic in topics}
    lo = start_ns if start_ns is not None else -1
    hi = end_ns if end_ns is not None else 2**64
    for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        if index.message_end_time < lo or index.message_start_time >= hi:
            continue
        if not wanted.intersection(index.message_index_offsets):
            continue
        fh.seek(index.chunk_start_offset)
        records = _chunk_records(fh.read(index.chunk_length), index.chunk_start_offset)
        at, end = 0, len(records)
        while at + _RECORD.size <= end:
            opcode, length = _RECORD.unpack_from(records, at)
            body = at + _RECORD.size
            at = body + length
            if opcode != 0x05:
                continue
            channel, _seq, log_time, _pub = _MESSAGE.unpack_from(records, body)
            if channel in wanted and lo <= log_time < hi:
                data = records[body + _MESSAGE.size : at]
                yield names[channel], log_time, orjson.loads(data)


def _chunk_records(chunk: bytes, offset: int) -> bytes:
    """A Chunk record's records, decompressed and checked against its CRC."""
    _op, _length, _start, _end, size, crc = _CHUNK_HEAD.unpack_from(chunk)
    at = _CHUNK_HEAD.size
    (n,) = struct.unpack_from("<I", chunk, at)
    compression = chunk[at + 4 : at + 4 + n].decode()
    at += 4 + n
    (n_records,) = struct.unpack_from("<Q", chunk, at)
    data = chunk[at + 8 : at + 8 + n_records]
    if compression == "zstd":
        records = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    elif compression == "lz4":
        records = lz4.frame.decompress(data)
    elif compression == "":
        records = data
    else:
        raise ValueError(f"chunk at byte {offset}: compression {compression!r} unknown")
    if crc and zlib.crc32(records) != crc:
        raise ValueError(f"chunk at byte {offset}: its records fail their CRC")
    return records


MCAP_MAGIC = b"\x89MCAP0\r\n"


class _DataOnly(io.RawIOBase):
    """A log file read up to its last non-zero byte when it was cut short.

    The recorder allocates its files ahead of the data (``roverd.log.mapped_file.WindowedFile``'s
    mapped windows) and cuts them back when it closes them: a file it did not close (roverd
    killed outright) ends in up to two windows of zeros. The MCAP reader would walk them
    as empty records, 9 bytes at a time (0.7 s a megabyte); none of them is data (every
    record roverd writes after its header ends in JSON), so reading stops before them.
    """

    BLOCK = 64 * 1024

    def __init__(self, fh: BinaryIO) -> None:
        super().__init__()
        self._fh = fh
        self.data_end = self._data_end(fh)

    def readable(self) -> bool:
        return True

    @classmethod
    def _data_end(cls, fh: BinaryIO) -> int:
        end = fh.seek(0, io.SEEK_END)
        if end >= len(MCAP_MAGIC):
            fh.seek(end - len(MCAP_MAGIC))
            if fh.read(len(MCAP_MAGIC)) == MCAP_MAGIC:  # closed: whole
                fh.seek(0)
                return end
        while end > 0:
            start = max(0, end - cls.BLOCK)
            fh.seek(start)
            block = fh.read(end - start).rstrip(b"\0")
            if block:
                end = start + len(block)
                break
            end = start
        fh.seek(0)
        return end

    def readinto(self, buffer: Any) -> int:
        left = self.data_end - self._fh.tell()
        if left <= 0:
            return 0
        data = self._fh.read(min(len(buffer), left))
        buffer[: len(data)] = data
        return len(data)


@dataclass
class LoadedLog:
    meta: dict[str, Any]
    config_toml: str
    ticks: list[dict[str, Any]]
    nav_raw: dict[int, bytes]
    commands: dict[int, list[dict[str, Any]]]
    presence: dict[int, list[tuple[str, bool]]]


_SEGMENT = re.compile(r"^(?P<run>.*?)(?:-(?P<n>\d{4}))?$")


def run_order(paths: Iterable[Path]) -> list[Path]:
    """A run's segments in the order written: ``NAME.mcap``, ``NAME-0001.mcap``, ...
    (a shell's glob sorts ``-0001`` before ``.mcap``); runs by name."""

    def key(path: Path) -> tuple[str, int]:
        match = _SEGMENT.match(path.stem)
        assert match is not None  # (the pattern matches any name)
        return match["run"], int(match["n"] or 0)

    return sorted(paths, key=key)


LOADED_TOPICS = ["/meta", "/config", "/tick", "/command", "/presence"]  # not the Foxglove ones


def load_log(*paths: Path) -> LoadedLog:
    """One run from one file or from its segments (in any order: ``run_order``)."""
    meta: dict[str, Any] = {}
    config = ""
    ticks: list[dict[str, Any]] = []
    nav: dict[int, bytes] = {}
    commands: dict[int, list[dict[str, Any]]] = {}
    presence: dict[int, list[tuple[str, bool]]] = {}
    for path in run_order(paths):
        for topic, _t, rec in read_log(path, LOADED_TOPICS):
            if topic == "/tick":
                ticks.append(rec)
                if rec.get("nav420_raw_b64"):
                    nav[rec["tick"]] = nav.get(rec["tick"], b"") + base64.b64decode(
                        rec["nav420_raw_b64"]
                    )
            elif topic == "/command":
                commands.setdefault(rec["tick"], []).append(rec)
            elif topic == "/presence":
                presence.setdefault(rec["tick"], []).append((rec["station"], rec["alive"]))
            elif topic == "/meta" and not meta:  # every segment repeats it: the first's
                meta = rec
            elif topic == "/config" and not config:
                config = rec["toml"]
    ticks.sort(key=lambda r: r["tick"])
    return LoadedLog(meta, config, ticks, nav, commands, presence)
