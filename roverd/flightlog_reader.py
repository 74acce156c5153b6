"""Reading a flight log back (``roverd.flightlog`` writes it): records, or a run to replay.

The writer's topics and record fields are documented there; a file cut short
(roverd killed outright) reads up to its last complete record.
"""

from __future__ import annotations

import base64
import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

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
        reader = NonSeekingReader(fh, validate_crcs=False)
        try:
            for _schema, channel, message in reader.iter_messages(
                topics=topics, log_time_order=False
            ):
                yield channel.topic, message.log_time, json.loads(message.data)
        except (McapError, EndOfFile, ValueError, struct.error):
            return  # a truncated tail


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
