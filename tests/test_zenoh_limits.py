"""The transport's limits go from ``[zenoh]`` into the rover's Zenoh session config."""

from __future__ import annotations

import json

from roverd.config import ZenohConfig
from roverd.link.zenoh_session import PRIORITIES, session_config


def _get(cfg: ZenohConfig, path: str) -> object:
    return json.loads(session_config(cfg).get_json(path))


def test_every_limit_reaches_zenoh_and_shared_memory_is_off() -> None:
    cfg = ZenohConfig(
        listen=["tcp/127.0.0.1:7447"],
        max_message_bytes=100_000,
        batch_bytes=8192,
        queue_batches=3,
        max_sessions=7,
        accept_pending=11,
        accept_timeout_s=1.5,
    )
    assert _get(cfg, "transport/link/rx/max_message_size") == 100_000
    assert _get(cfg, "transport/link/rx/buffer_size") == 8192
    assert _get(cfg, "transport/link/tx/batch_size") == 8192
    assert _get(cfg, "transport/link/tx/queue/size") == {p: 3 for p in PRIORITIES}
    unicast = _get(cfg, "transport/unicast")
    assert isinstance(unicast, dict)
    assert (unicast["max_sessions"], unicast["accept_pending"]) == (7, 11)
    assert unicast["accept_timeout"] == 1500
    assert _get(cfg, "transport/shared_memory/enabled") is False


def test_tls_listeners_get_the_handshake_timeout_others_stay_as_they_are() -> None:
    cfg = ZenohConfig(
        listen=["tls/0.0.0.0:7447", "tcp/127.0.0.1:7448", "tls/[::]:7449#so_rcvbuf=65536"],
        tls_handshake_timeout_s=0.75,
    )
    assert _get(cfg, "listen/endpoints") == [
        "tls/0.0.0.0:7447#tls_handshake_timeout_ms=750",
        "tcp/127.0.0.1:7448",
        "tls/[::]:7449#so_rcvbuf=65536;tls_handshake_timeout_ms=750",
    ]


def test_json5_settings_still_win() -> None:
    """The expert's override comes last (it may turn shared memory back on, knowingly)."""
    cfg = ZenohConfig(json5={"transport/unicast/max_sessions": 5})
    unicast = _get(cfg, "transport/unicast")
    assert isinstance(unicast, dict) and unicast["max_sessions"] == 5
