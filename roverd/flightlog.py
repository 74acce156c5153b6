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
``/presence`` (ground stations coming and going); ``/tf``, ``/pose`` and
``/fix`` (Foxglove's well-known FrameTransform, PoseInFrame and LocationFix,
from ``roverd.foxglove_schemas``) for Foxglove's 3D and Map panels, at
``POSE_EVERY_TICKS`` in the daemon's log and with every telemetry message in
``roverctl record``; replay reads none of them. ``roverd.flightlog_reader``
reads the logs back.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import orjson
import structlog
from mcap.writer import CompressionType, Writer

from roverd.control.types import Diagnostics, VehicleState
from roverd.foxglove_schemas import POSE_SCHEMAS
from roverd.messages import Status, Telemetry
from roverd.osthread import name_this_thread

log = structlog.get_logger("roverd")

LOG_SCHEMA_VERSION = 1
MESSAGE_OPCODE = 0x05
MESSAGE_HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, times
MESSAGE_FIXED = 2 + 4 + 8 + 8  # record bytes before the data
_pack_header = MESSAGE_HEADER.pack
_DUMPS_OPTION = orjson.OPT_SERIALIZE_NUMPY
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
    # payload: as received, cut to 256 bytes when refused (payload_bytes: its full length);
    # station: the authenticated sender; via: "query" (cmd key) or "put" (estop key)
    "/command": _object(
        {
            "t_s": _NUMBER,
            "tick": _INT,
            "station": _STRING,
            "via": _STRING,
            "payload": _STRING,
            "payload_bytes": _INT,
            "reply": _STRING,
        },
        "roverd.Command",
    ),
    "/presence": _object(
        {"t_s": _NUMBER, "tick": _INT, "station": _STRING, "alive": _BOOL}, "roverd.Presence"
    ),
    # what a ground station receives (roverctl record): the wire schemas of roverd.messages
    "/telemetry": {"title": "roverd.Telemetry", **Telemetry.model_json_schema(by_alias=True)},
    "/status": {"title": "roverd.Status", **Status.model_json_schema(by_alias=True)},
    **POSE_SCHEMAS,  # Foxglove's well-known schemas: the same as the live bridge
}
POSE_EVERY_TICKS = 20  # 5 Hz at 100 Hz: enough for the 3D and Map panels; 10 Hz cost ~5 us a tick


def to_json(record: dict[str, Any]) -> bytes:
    """JSON bytes; non-finite numbers become null (JSON has none; Foxglove reads JSON).

    orjson, not the standard library: at 1.2 us a tick record instead of 10 us,
    it is what keeps the recorder inside its CPU budget at 100 Hz.
    """
    try:
        return orjson.dumps(record, option=orjson.OPT_SERIALIZE_NUMPY)
    except TypeError:  # a key that is not a string (the same bytes otherwise; this is dearer)
        return orjson.dumps(record, option=orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS)


@dataclass
class RecorderStats:
    written: int = 0
    dropped: int = 0
    files: int = 0
    bytes_written: int = 0
    pruned: int = 0  # old log files deleted to keep the directory under its cap
    slow_writes: int = 0  # kicked writes slower than FlightRecorder.SLOW_WRITE_S
    write_errors: int = 0  # writes the disk refused (their bytes lost)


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

    def write(self, data: bytes) -> int:
        with self.lock:
            self.data += data
        self.offset += len(data)
        return len(data)

    def tell(self) -> int:
        return self.offset

    def take(self) -> bytearray:
        with self.lock:
            data, self.data = self.data, bytearray()
        return data

    def __len__(self) -> int:
        return len(self.data)


class _Segment:
    """One output file: its MCAP writer (fed by the loop) and its pending bytes."""

    def __init__(self, path: Path, header: list[tuple[str, dict[str, Any]]]) -> None:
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
        self.writer.start(profile="", library="roverd")
        self.data_bytes = 0
        self.finished = False
        self.fd: int | None = None  # opened by the first write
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
            self.writer.add_message(self.channels[topic], log_time=0, data=data, publish_time=0)

    def add(self, topic: str, t_ns: int, data: bytes) -> None:
        # An MCAP Message record framed here rather than by mcap's add_message, whose
        # Python record builder costs several times the JSON encoding (the CPU budget
        # of the recorder at 100 Hz is tens of microseconds a tick). Same bytes.
        header = _pack_header(
            MESSAGE_OPCODE, MESSAGE_FIXED + len(data), self.channels[topic], 0, t_ns, t_ns
        )
        pending = self.pending
        with pending.lock:
            buffer = pending.data
            buffer += header
            buffer += data
        pending.offset += MESSAGE_HEADER.size + len(data)
        self.data_bytes += len(data)

    def finish(self) -> None:
        self.writer.finish()
        self.finished = True


class FlightRecorder:
    """Never blocks the caller; ``close()`` finishes the files and joins the writer thread.

    The caller's thread encodes each record (orjson and the MCAP framing: about
    20 us for a tick record in the daemon, where the code runs cold,
    ``bench_recorder --parts``) into memory (in the daemon that is the post-tick
    thread, not the loop). Who writes the bytes to the file:

    - before anyone calls :meth:`kick`: a writer thread, every ``WRITER_PERIOD_S``
      (the simulator, ``roverctl record``);
    - once the owner calls :meth:`kick` after each tick's records (the daemon, on
      its post-tick thread): the kicking thread itself, there and then, with one
      ``os.write`` per tick (the GIL released; the bytes land in the page cache,
      which a process killed outright does not lose, so a kill -9 loses no
      tick). Waking a writer thread for it cost the daemon about 48 us of CPU a
      tick (``bench_recorder``); the write itself, cold, is 44-58 us of the
      post-tick thread's time a tick (``bench_recorder --parts``; an ``os.write``
      of 1.1 kB alone is 28-42 us on this project's VM);
    - after one such write took longer than ``SLOW_WRITE_S`` (a disk that
      stalls writers: dirty-page throttling, a journal commit on a slow card):
      the writer thread again, kicked every tick, for the rest of the run, so
      that a stalling disk holds up the kicking thread (in the daemon: the
      telemetry it builds) at most once; the loop is never held up either way.

    Pruning old logs is the writer thread's. When more than ``queue_size`` kB
    wait (a disk that cannot keep up), records are dropped and counted instead.
    A write the disk refuses (full, an I/O error) is counted and logged, and its
    bytes are lost; the recorder goes on.
    """

    WRITER_PERIOD_S = 0.01
    KICKED_PERIOD_S = 0.5  # once the owner kicks, the writer's timeout is only a fallback
    SLOW_WRITE_S = 0.05  # a page-cache write takes microseconds; this is a disk stalling

    def __init__(
        self,
        path: Path,
        meta: dict[str, Any],
        config_toml: str,
        *,
        max_bytes: int = 256 * 1024 * 1024,
        queue_size: int = 8192,
        max_total_bytes: int | None = None,
    ) -> None:
        self.base_path = path
        self.max_bytes = max_bytes
        self.max_total_bytes = max_total_bytes
        self.stats = RecorderStats()
        self._header = [
            ("/meta", {"log_schema": LOG_SCHEMA_VERSION, **meta}),
            ("/config", {"toml": config_toml}),
        ]
        self._limit_bytes = queue_size * 1024
        path.parent.mkdir(parents=True, exist_ok=True)
        self._segments: deque[_Segment] = deque([_Segment(path, self._header)])
        self.stats.files = 1
        self.paths = [path]
        self._stop = threading.Event()
        self._write_lock = threading.Lock()  # one thread writes at a time, in order
        self._kicked = False  # the owner kicks after each tick's records
        self._handed_over = False  # a kicked write was slow: the writer thread writes
        self._prune_due = False
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        self._thread = threading.Thread(target=self._run, name="flight-recorder", daemon=True)
        self._thread.start()

    def log(self, topic: str, t_ns: int, record: dict[str, Any]) -> bool:
        """Encode a record into memory; False (and counted) when too much is waiting.

        ``to_json`` and ``_Segment.add`` written out here: this runs cold on the
        post-tick thread every tick, where each Python call saved is worth a few us.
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
        header = _pack_header(
            MESSAGE_OPCODE, MESSAGE_FIXED + n, segment.channels[topic], 0, t_ns, t_ns
        )
        with pending.lock:
            buffer = pending.data
            buffer += header
            buffer += data
        pending.offset += MESSAGE_HEADER.size + n
        segment.data_bytes += n
        stats = self.stats
        stats.written += 1
        stats.bytes_written += n
        if segment.data_bytes > self.max_bytes:
            self._rotate()
        return True

    def _rotate(self) -> None:
        self._segments[-1].finish()
        path = self.base_path.with_name(
            f"{self.base_path.stem}-{len(self.paths):04d}{self.base_path.suffix}"
        )
        self.paths.append(path)
        self.stats.files += 1
        self._segments.append(_Segment(path, self._header))

    def kick(self) -> None:
        """Write what was logged so far to the file now, on this thread (see the class).

        For the thread that logs, once its records for a tick are in (the daemon's
        post-tick thread), never the loop's: the write is a system call into the
        page cache. Once a write has been slow, this only wakes the writer thread.
        """
        self._kicked = True
        if self._handed_over:
            self._wake_writer()
            return
        took_ns = -1
        with self._write_lock:  # the fd read under it: the writer thread closes it under it
            segments = self._segments
            segment = segments[0]
            fd = segment.fd
            if fd is not None and len(segments) == 1:
                # the common case, written out (it runs cold every tick): one open file,
                # its waiting bytes in one write
                pending = segment.pending
                with pending.lock:
                    data, pending.data = pending.data, bytearray()
                if not data:
                    return
                t0 = time.monotonic_ns()
                self._write_all(fd, data)
                took_ns = time.monotonic_ns() - t0
        if took_ns < 0:  # a file to open or to finish: the general way
            t0 = time.monotonic_ns()
            self._write_out()
            took_ns = time.monotonic_ns() - t0
        took_s = took_ns * 1e-9
        if took_s > self.SLOW_WRITE_S:
            self._handed_over = True
            self.stats.slow_writes += 1
            log.warning(
                "flight log: a write took long; the recorder's own thread writes from now on",
                took_ms=round(took_s * 1000.0, 1),
                path=str(self._segments[0].path),
            )
        if self._prune_due or self._handed_over:
            self._wake_writer()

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
                data = segment.pending.take()
                fd = segment.fd if segment.fd is not None else self._open(segment)
                if data and fd is not None:
                    self._write_all(fd, data)
                if done:
                    if fd is not None:
                        os.close(fd)
                        segment.fd = None
                    self._segments.popleft()
                    self._prune_due = True
                    continue
                break

    def _open(self, segment: _Segment) -> int | None:
        try:
            fd = os.open(segment.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
        except OSError as err:
            self._write_failed(err, segment.path)
            return None
        segment.fd = fd
        return fd

    def _write_all(self, fd: int, data: bytearray) -> None:
        try:
            written = os.write(fd, data)  # all of it, nearly always (a page-cache write)
            if written < len(data):
                view = memoryview(data)[written:]
                while view:
                    view = view[os.write(fd, view) :]
        except OSError as err:
            self._write_failed(err, self._segments[0].path)

    def _write_failed(self, err: OSError, path: Path) -> None:
        self.stats.write_errors += 1
        if self.stats.write_errors == 1 or self.stats.write_errors % 100 == 0:
            log.error(
                "flight log: write failed; its bytes are lost",
                error=repr(err),
                path=str(path),
                errors=self.stats.write_errors,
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
        while True:
            # select on the wake pipe, not Event.wait(timeout), which allocates a lock and
            # does Python-level bookkeeping on each of its 100 wake-ups a second
            timeout = self.KICKED_PERIOD_S if self._kicked else self.WRITER_PERIOD_S
            if select.select([self._wake_r], [], [], timeout)[0]:
                os.read(self._wake_r, 4096)
            stopping = self._stop.is_set()
            if stopping or self._handed_over or not self._kicked:
                self._write_out()
            if self._prune_due:
                self._prune_due = False
                self._prune({s.path for s in self._segments})
            if stopping:
                break
        with self._write_lock:
            for segment in self._segments:
                if segment.fd is not None:
                    os.close(segment.fd)
                    segment.fd = None

    @property
    def writer_thread_id(self) -> int | None:
        """The writer thread's native id (for its scheduling priority)."""
        return self._thread.native_id

    def close(self, timeout_s: float = 10.0) -> None:
        if not self._segments[-1].finished:
            self._segments[-1].finish()
        self._stop.set()
        self._wake_writer()
        self._thread.join(timeout=timeout_s)
        if not self._thread.is_alive():
            for fd in (self._wake_r, self._wake_w):
                with contextlib.suppress(OSError):
                    os.close(fd)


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
    return deleted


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
