"""``roverctl foxglove``: a rover's telemetry and status, live, on a Foxglove WebSocket server.

foxglove-sdk runs the server in this process (its sending happens in Rust,
outside the GIL). Channels, all JSON with JSON Schemas, the same topics and
schemas as the flight log and ``roverctl record``:

- ``/telemetry`` and ``/status``: the wire messages as received (``roverd.Telemetry``,
  ``roverd.Status``);
- ``/tf`` (``foxglove.FrameTransform``, ``map`` -> ``base_link``) and ``/pose``
  (``foxglove.PoseInFrame``) for the 3D panel;
- ``/fix`` (``foxglove.LocationFix``) for the Map panel, once the rover's status
  has given the origin of its local frame.

Zenoh callbacks only put the message in a queue; one thread encodes and logs.
Open Foxglove on ``ws://HOST:PORT`` (subprotocol ``foxglove.sdk.v1``).
"""

from __future__ import annotations

import json
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

import foxglove
import orjson

from roverd.log.foxglove_schemas import POSE_SCHEMAS, pose_messages
from roverd.log.logformat import SCHEMAS
from roverd.tools.ground import GroundStation

QUEUE_MAX = 1024


def make_channels(context: foxglove.Context | None = None) -> dict[str, foxglove.Channel]:
    schemas = {"/telemetry": SCHEMAS["/telemetry"], "/status": SCHEMAS["/status"], **POSE_SCHEMAS}
    return {
        topic: foxglove.Channel(
            topic,
            message_encoding="json",
            schema=foxglove.Schema(
                name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
            ),
            context=context,
        )
        for topic, schema in schemas.items()
    }


@dataclass
class BridgeStats:
    telemetry: int = 0
    status: int = 0
    dropped: int = 0


class Bridge:
    """Zenoh messages in (any thread), Foxglove channels out (its own thread)."""

    def __init__(self, channels: dict[str, foxglove.Channel]) -> None:
        self.channels = channels
        self.origin: dict[str, Any] | None = None
        self.stats = BridgeStats()
        self._queue: queue.Queue[tuple[str, dict[str, Any]] | None] = queue.Queue(QUEUE_MAX)
        self._thread = threading.Thread(target=self._run, name="foxglove-bridge", daemon=True)
        self._thread.start()

    def offer(self, kind: str) -> Any:
        def put(message: dict[str, Any]) -> None:
            try:
                self._queue.put_nowait((kind, message))
            except queue.Full:
                self.stats.dropped += 1  # never hold up Zenoh's thread

        return put

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            kind, message = item
            t_ns = time.time_ns()
            self.channels[f"/{kind}"].log(orjson.dumps(message), log_time=t_ns)
            if kind == "status":
                self.stats.status += 1
                self.origin = message.get("origin") or self.origin
                continue
            self.stats.telemetry += 1
            poses = pose_messages(
                t_ns,
                float(message["north_m"]),
                float(message["east_m"]),
                float(message["heading_rad"]),
                self.origin,
            )
            for topic, record in poses.items():
                self.channels[topic].log(orjson.dumps(record), log_time=t_ns)

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join(timeout=5.0)


def bridge(gs: GroundStation, host: str, port: int, seconds: float | None = None) -> int:
    server = foxglove.start_server(name=f"roverd {gs.rover}", host=host, port=port)
    relay = Bridge(make_channels())
    gs.subscribe("telemetry", relay.offer("telemetry"))
    gs.subscribe("status", relay.offer("status"))
    print(
        f"foxglove: ws://{host}:{server.port} (rover {gs.rover}); topics "
        f"{', '.join(relay.channels)}; Ctrl-C ends it",
        flush=True,
    )
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    stop.wait(seconds)
    relay.close()
    server.stop()
    s = relay.stats
    print(
        f"foxglove: relayed {s.telemetry} telemetry and {s.status} status messages "
        f"({s.dropped} dropped)",
        file=sys.stderr,
    )
    return 0
