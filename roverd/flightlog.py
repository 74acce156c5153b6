"""The flight recorder: every tick, the raw NAV420 bytes and every command, in MCAP.

Channels carry JSON messages with JSON Schemas, so Foxglove opens a log as
is. The loop hands records to :meth:`FlightRecorder.log`, which never blocks:
a bounded queue feeds a writer thread (which spends its time in
``json.dumps`` and in file writes that release the GIL); when the queue is
full the record is dropped and counted. Files rotate by size, each one
self-contained (schemas, config and metadata are written again).

Topics:
``/meta`` (source, schema version, rate), ``/config`` (the rover config as
TOML), ``/tick`` (one record a tick, the NAV420 bytes read in it included, as
received, base64: see ``TICK_FIELDS``), ``/command`` (payload and reply),
``/presence`` (ground stations coming and going).
"""

from __future__ import annotations

import base64
import json
import threading
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import orjson
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from roverd.control.types import Diagnostics, VehicleState
from roverd.messages import Status, Telemetry

LOG_SCHEMA_VERSION = 1
_NUMBER = {"type": "number"}
_STRING = {"type": "string"}
_BOOL = {"type": "boolean"}
_INT = {"type": "integer"}

TICK_FIELDS: dict[str, dict[str, Any]] = {
    "t_s": _NUMBER,
    "tick": _INT,
    "dt_s": _NUMBER,
    "mode": _STRING,
    "hold_stopped": _BOOL,
    "failsafes": {"type": "array", "items": _STRING},
    "state_valid": _BOOL,
    "speed_m_s": _NUMBER,
    "heading_rad": _NUMBER,
    "yaw_rate_rad_s": _NUMBER,
    "north_m": _NUMBER,
    "east_m": _NUMBER,
    "speed_cmd_m_s": _NUMBER,
    "heading_cmd_rad": _NUMBER,
    "speed_ref_m_s": _NUMBER,
    "speed_ref_accel_m_s2": _NUMBER,
    "heading_ref_rad": _NUMBER,
    "yaw_rate_ref_rad_s": _NUMBER,
    "yaw_accel_ref_rad_s2": _NUMBER,
    "speed_error_m_s": _NUMBER,
    "heading_error_rad": _NUMBER,
    "yaw_rate_error_rad_s": _NUMBER,
    "pseudo_control_speed_m_s2": _NUMBER,
    "pseudo_control_yaw_rad_s2": _NUMBER,
    "nn_speed_m_s2": _NUMBER,
    "nn_yaw_rad_s2": _NUMBER,
    "weight_norm_speed": _NUMBER,
    "weight_norm_yaw": _NUMBER,
    "adapting": _BOOL,
    "hedge_speed_m_s2": _NUMBER,
    "hedge_yaw_rad_s2": _NUMBER,
    "throttle_saturated": _BOOL,
    "steer_saturated": _BOOL,
    "outputs": {"type": "array", "items": _NUMBER, "minItems": 4, "maxItems": 4},
    "pulses_us": {"type": "array", "items": _NUMBER},
    "servo_connected": _BOOL,
    "period_error_us": _NUMBER,
    "exec_time_us": _NUMBER,
    "nav420_raw_b64": _STRING,  # the NAV420 bytes read this tick, as received
}


def _object(properties: dict[str, Any], title: str) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": properties}


SCHEMAS: dict[str, dict[str, Any]] = {
    "/meta": _object(
        {
            "source": _STRING,
            "log_schema": _INT,
            "rate_hz": _NUMBER,
            "controller": _STRING,
            "scenario": _STRING,
        },
        "roverd.Meta",
    ),
    "/config": _object({"toml": _STRING}, "roverd.Config"),
    "/tick": _object(TICK_FIELDS, "roverd.Tick"),
    "/command": _object(
        {"t_s": _NUMBER, "tick": _INT, "payload": _STRING, "reply": _STRING}, "roverd.Command"
    ),
    "/presence": _object(
        {"t_s": _NUMBER, "tick": _INT, "station": _STRING, "alive": _BOOL}, "roverd.Presence"
    ),
    # what a ground station receives (roverctl record): the wire schemas of roverd.messages
    "/telemetry": {"title": "roverd.Telemetry", **Telemetry.model_json_schema(by_alias=True)},
    "/status": {"title": "roverd.Status", **Status.model_json_schema(by_alias=True)},
}


def to_json(record: dict[str, Any]) -> bytes:
    """JSON bytes; non-finite numbers become null (JSON has none; Foxglove reads JSON).

    orjson, not the standard library: at 1.2 us a tick record instead of 10 us,
    it is what keeps the recorder inside its CPU budget at 100 Hz.
    """
    return orjson.dumps(record, option=orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS)


@dataclass
class RecorderStats:
    written: int = 0
    dropped: int = 0
    files: int = 0
    bytes_written: int = 0


class _McapFile:
    def __init__(self, path: Path, header: list[tuple[str, dict[str, Any]]]) -> None:
        self.path = path
        self._fh: IO[bytes] = path.open("wb")
        # No chunks: each record goes to the file as it is written and the file is
        # flushed after every batch, so a process killed outright (kill -9, a
        # crash) loses at most the last batch. Chunked, compressed MCAP would lose
        # the whole chunk being built; the files are larger this way (about
        # 1 kB a tick), which rotation bounds.
        self._writer = Writer(self._fh, use_chunking=False, compression=CompressionType.NONE)
        self.data_bytes = 0
        self._writer.start(profile="", library="roverd")
        self._channels: dict[str, int] = {}
        for topic, schema in SCHEMAS.items():
            schema_id = self._writer.register_schema(
                name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
            )
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=schema_id
            )
        for topic, record in header:
            self.write(topic, 0, record)

    def write(self, topic: str, t_ns: int, record: dict[str, Any]) -> int:
        data = to_json(record)
        self._writer.add_message(self._channels[topic], log_time=t_ns, data=data, publish_time=t_ns)
        self.data_bytes += len(data)
        return len(data)

    def flush(self) -> None:
        self._fh.flush()

    def close(self) -> None:
        self._writer.finish()
        self._fh.close()


class FlightRecorder:
    """Non-blocking for the caller; ``close()`` flushes and joins the writer thread.

    Records wait in a bounded deque that the writer drains in batches every
    ``WRITER_PERIOD_S``: waking a thread per record would cost the loop more
    than writing it (a context switch and the GIL hand-over, 100 times a second).
    """

    WRITER_PERIOD_S = 0.05

    def __init__(
        self,
        path: Path,
        meta: dict[str, Any],
        config_toml: str,
        *,
        max_bytes: int = 256 * 1024 * 1024,
        queue_size: int = 8192,
    ) -> None:
        self.base_path = path
        self.max_bytes = max_bytes
        self.stats = RecorderStats()
        self._header = [
            ("/meta", {"log_schema": LOG_SCHEMA_VERSION, **meta}),
            ("/config", {"toml": config_toml}),
        ]
        self._queue: deque[tuple[str, int, dict[str, Any]]] = deque()
        self._queue_size = queue_size
        self._stop = threading.Event()
        self._file = self._open(path)
        self.paths = [path]
        self._thread = threading.Thread(target=self._run, name="flight-recorder", daemon=True)
        self._thread.start()

    def _open(self, path: Path) -> _McapFile:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.stats.files += 1
        return _McapFile(path, self._header)

    def log(self, topic: str, t_ns: int, record: dict[str, Any]) -> bool:
        """Queue a record; False (and counted) when the queue is full."""
        if len(self._queue) >= self._queue_size:
            self.stats.dropped += 1
            return False
        self._queue.append((topic, t_ns, record))
        return True

    def _run(self) -> None:
        while not self._stop.wait(self.WRITER_PERIOD_S):
            self._drain()
        self._drain()
        self._file.close()

    def _drain(self) -> None:
        queue_ = self._queue
        if not queue_:
            return
        while queue_:
            topic, t_ns, record = queue_.popleft()
            try:
                self.stats.bytes_written += self._file.write(topic, t_ns, record)
            except (TypeError, ValueError, KeyError, orjson.JSONEncodeError):
                self.stats.dropped += 1  # a record that cannot be written must not stop the log
                continue
            self.stats.written += 1
            if self._file.data_bytes > self.max_bytes:
                self._rotate()
        self._file.flush()

    def _rotate(self) -> None:
        self._file.close()
        path = self.base_path.with_name(
            f"{self.base_path.stem}-{len(self.paths):04d}{self.base_path.suffix}"
        )
        self.paths.append(path)
        self._file = self._open(path)

    def close(self, timeout_s: float = 10.0) -> None:
        self._stop.set()
        self._thread.join(timeout=timeout_s)


def state_fields(state: VehicleState | None) -> dict[str, Any]:
    """The state part of a tick record (nulls when there was no trusted state)."""
    return {
        "state_valid": state is not None,
        "speed_m_s": state.speed_m_s if state else None,
        "heading_rad": state.heading_rad if state else None,
        "yaw_rate_rad_s": state.yaw_rate_rad_s if state else None,
        "north_m": state.north_m if state else None,
        "east_m": state.east_m if state else None,
    }


def diagnostics_fields(d: Diagnostics) -> dict[str, Any]:
    """The controller part of a tick record: references, errors, network, hedge."""
    return {
        "speed_ref_m_s": d.speed_ref_m_s,
        "speed_ref_accel_m_s2": d.speed_ref_accel_m_s2,
        "heading_ref_rad": d.heading_ref_rad,
        "yaw_rate_ref_rad_s": d.yaw_rate_ref_rad_s,
        "yaw_accel_ref_rad_s2": d.yaw_accel_ref_rad_s2,
        "speed_error_m_s": d.speed_error_m_s,
        "heading_error_rad": d.heading_error_rad,
        "yaw_rate_error_rad_s": d.yaw_rate_error_rad_s,
        "pseudo_control_speed_m_s2": d.pseudo_control_speed_m_s2,
        "pseudo_control_yaw_rad_s2": d.pseudo_control_yaw_rad_s2,
        "nn_speed_m_s2": d.nn_speed_m_s2,
        "nn_yaw_rad_s2": d.nn_yaw_rad_s2,
        "weight_norm_speed": d.weight_norm_speed,
        "weight_norm_yaw": d.weight_norm_yaw,
        "hedge_speed_m_s2": d.hedge_speed_m_s2,
        "hedge_yaw_rad_s2": d.hedge_yaw_rad_s2,
        "throttle_saturated": d.throttle_saturated,
        "steer_saturated": d.steer_saturated,
    }


def read_log(
    path: Path, topics: list[str] | None = None
) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """(topic, log time ns, decoded record) for every message, in log-time order."""
    with path.open("rb") as fh:
        reader = make_reader(fh)
        for _schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
            yield channel.topic, message.log_time, json.loads(message.data)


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
