"""Reading a flight log back (``roverd.log.flightlog`` writes it): records, or a run to replay.

The topics and record fields are ``roverd.log.logformat``'s; a file cut short
(roverd killed outright) reads up to its last complete record.
"""

from __future__ import annotations

import base64
import io
import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader


def read_log(
    path: Path, topics: list[str] | None = None
) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """(topic, log time ns, decoded record) for every message, in file order.

    Reads the data section as a stream, so a file cut short (roverd killed
    outright) reads up to its last complete record.
    """
    with path.open("rb") as fh:
        reader = NonSeekingReader(io.BufferedReader(_DataOnly(fh)), validate_crcs=False)
        try:
            for _schema, channel, message in reader.iter_messages(
                topics=topics, log_time_order=False
            ):
                yield channel.topic, message.log_time, json.loads(message.data)
        except (McapError, EndOfFile, ValueError, struct.error):
            return  # a truncated tail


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


def load_log(path: Path) -> LoadedLog:
    meta: dict[str, Any] = {}
    config = ""
    ticks: list[dict[str, Any]] = []
    nav: dict[int, bytes] = {}
    commands: dict[int, list[dict[str, Any]]] = {}
    presence: dict[int, list[tuple[str, bool]]] = {}
    for topic, _t, rec in read_log(path):
        if topic == "/meta":
            meta = rec
        elif topic == "/config":
            config = rec["toml"]
        elif topic == "/tick":
            ticks.append(rec)
            if rec.get("nav420_raw_b64"):
                nav[rec["tick"]] = nav.get(rec["tick"], b"") + base64.b64decode(
                    rec["nav420_raw_b64"]
                )
        elif topic == "/command":
            commands.setdefault(rec["tick"], []).append(rec)
        elif topic == "/presence":
            presence.setdefault(rec["tick"], []).append((rec["station"], rec["alive"]))
    ticks.sort(key=lambda r: r["tick"])
    return LoadedLog(meta, config, ticks, nav, commands, presence)
