"""A minimal Foxglove WebSocket protocol client (subprotocol ``foxglove.sdk.v1``).

Enough to check a bridge without the Foxglove app, and to load one in a
benchmark: read ``serverInfo`` and ``advertise``, subscribe to the topics
asked for, and decode the binary message frames (opcode 0x01, subscription id
u32 LE, log time u64 LE in ns, then the payload, here JSON).
"""

from __future__ import annotations

import asyncio
import json
import struct
import time
from dataclasses import dataclass, field
from typing import Any

import aiohttp

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01
FRAME_HEADER = struct.Struct("<BIQ")


@dataclass
class Received:
    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[str, dict[str, Any]] = field(default_factory=dict)  # topic -> advertisement
    messages: dict[str, list[tuple[int, dict[str, Any]]]] = field(default_factory=dict)

    def count(self, topic: str) -> int:
        return len(self.messages.get(topic, []))


async def collect(
    url: str,
    topics: list[str],
    seconds: float,
    want: dict[str, int] | None = None,
) -> Received:
    """Subscribe to ``topics`` for up to ``seconds`` (sooner once ``want`` counts are met)."""
    out = Received()
    subscribed: dict[int, str] = {}
    end = time.monotonic() + seconds
    async with (
        aiohttp.ClientSession() as session,
        session.ws_connect(url, protocols=(SUBPROTOCOL,)) as ws,
    ):
        while (left := end - time.monotonic()) > 0:
            try:
                msg = await ws.receive(timeout=left)
            except TimeoutError:
                break
            if msg.type == aiohttp.WSMsgType.TEXT:
                body = json.loads(msg.data)
                if body.get("op") == "serverInfo":
                    out.server_info = body
                elif body.get("op") == "advertise":
                    subs = []
                    for channel in body["channels"]:
                        out.channels[channel["topic"]] = channel
                        if channel["topic"] in topics:
                            sub_id = len(subscribed) + 1
                            subscribed[sub_id] = channel["topic"]
                            subs.append({"id": sub_id, "channelId": channel["id"]})
                    if subs:
                        await ws.send_str(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif msg.type == aiohttp.WSMsgType.BINARY and msg.data[0] == MESSAGE_DATA:
                _op, sub_id, log_ns = FRAME_HEADER.unpack_from(msg.data)
                topic = subscribed.get(sub_id)
                if topic is not None:
                    payload = json.loads(msg.data[FRAME_HEADER.size :])
                    out.messages.setdefault(topic, []).append((log_ns, payload))
            elif msg.type in (aiohttp.WSMsgType.CLOSED, aiohttp.WSMsgType.ERROR):
                break
            if want and all(out.count(t) >= n for t, n in want.items()):
                break
    return out


def collect_sync(
    url: str, topics: list[str], seconds: float, want: dict[str, int] | None = None
) -> Received:
    return asyncio.run(collect(url, topics, seconds, want))
