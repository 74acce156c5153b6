"""The rover's Zenoh session: key space ``rover/<name>/...``; callbacks never touch state.

- ``rover/<name>/cmd``: queryable; queries wait in a bounded FIFO that the loop
  drains once per tick and answers from there, on the rover's own key;
- ``rover/<name>/telemetry`` and ``.../status``: publishers with congestion
  control DROP (a frozen receiver never blocks the loop);
- ``rover/<name>/alive``: the rover's liveliness token;
- ``station/*/alive``: ground stations' tokens, watched with history.
"""

from __future__ import annotations

import contextlib
import json
from typing import Any

import zenoh

from roverd.config import ZenohConfig
from roverd.ports import Incoming

QUERY_QUEUE = 256
PRESENCE_QUEUE = 64


def session_config(cfg: ZenohConfig) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(cfg.mode))
    conf.insert_json5("listen/endpoints", json.dumps(cfg.listen))
    conf.insert_json5("connect/endpoints", json.dumps(cfg.connect))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    conf.insert_json5("transport/link/tx/lease", json.dumps(round(cfg.lease_s * 1000)))
    for path, value in cfg.json5.items():
        conf.insert_json5(path, json.dumps(value))
    return conf


def station_from_key(key: str) -> str:
    parts = key.split("/")
    return parts[1] if len(parts) >= 3 else key


class ZenohLink:
    """Implements :class:`roverd.ports.GroundLink` on a Zenoh session."""

    def __init__(self, rover_name: str, cfg: ZenohConfig) -> None:
        self.prefix = f"rover/{rover_name}"
        self.session = zenoh.open(session_config(cfg))
        try:
            self._cmd_key = f"{self.prefix}/cmd"
            self._queryable = self.session.declare_queryable(
                self._cmd_key, zenoh.handlers.FifoChannel(QUERY_QUEUE)
            )
            drop = zenoh.CongestionControl.DROP
            self._telemetry = self.session.declare_publisher(
                f"{self.prefix}/telemetry", congestion_control=drop, express=True
            )
            self._status = self.session.declare_publisher(
                f"{self.prefix}/status", congestion_control=drop
            )
            self._token = self.session.liveliness().declare_token(f"{self.prefix}/alive")
            self._presence = self.session.liveliness().declare_subscriber(
                "station/*/alive", zenoh.handlers.FifoChannel(PRESENCE_QUEUE), history=True
            )
        except Exception:
            self.session.close()
            raise
        self.publish_errors = 0

    def poll_commands(self, limit: int) -> list[Incoming]:
        out: list[Incoming] = []
        while len(out) < limit:
            query = self._queryable.try_recv()
            if query is None:
                break
            payload = query.payload.to_bytes() if query.payload is not None else b""
            out.append(Incoming(payload, self._replier(query)))
        return out

    def _replier(self, query: Any) -> Any:
        key = self._cmd_key

        def reply(data: bytes) -> None:
            try:
                query.reply(key, data)
            except zenoh.ZError:
                self.publish_errors += 1
            finally:
                with contextlib.suppress(zenoh.ZError):
                    query.drop()

        return reply

    def poll_presence(self) -> list[tuple[str, bool]]:
        events = []
        while (sample := self._presence.try_recv()) is not None:
            alive = sample.kind == zenoh.SampleKind.PUT
            events.append((station_from_key(str(sample.key_expr)), alive))
        return events

    def publish_telemetry(self, payload: bytes) -> None:
        self._put(self._telemetry, payload)

    def publish_status(self, payload: bytes) -> None:
        self._put(self._status, payload)

    def _put(self, publisher: Any, payload: bytes) -> None:
        try:
            publisher.put(payload)
        except zenoh.ZError:
            self.publish_errors += 1

    def close(self) -> None:
        for entity in (self._presence, self._queryable, self._telemetry, self._status, self._token):
            with contextlib.suppress(Exception):
                entity.undeclare()
        self.session.close()
