"""Deployment through a Zenoh router: the router enforces each station's keys.

A Python session in mode "router" (no zenohd here) listens for the stations
on mutual TLS with ``roverd.link.zenoh_access.router_access_control``; the rover connects
to it as a client and its own access list trusts only the router's
certificate. The same insider attacks as peer to peer fail the same way.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tools.dev.security_rig import SecureRig

from .test_attacks import wait_for

pytestmark = pytest.mark.slow


@pytest.fixture
def routed(tmp_path: Path) -> Iterator[SecureRig]:
    with SecureRig(tmp_path, router=True).running() as running:
        yield running


def test_stations_through_a_router_keep_their_identity(routed: SecureRig) -> None:
    a, b = routed.station("laptop-1"), routed.station("laptop-2", timeout_s=3.0)
    w = routed.station("watcher")
    routed.wait_healthy(a)
    assert wait_for(lambda: w.rovers() == ["max1"], 10.0)  # discovery through the router
    assert a.take().accepted
    assert a.send({"type": "arm"}).accepted
    # B on A's key: the router drops it; B as itself: controlled by laptop-1
    replies = list(
        b.session.get(
            "rover/max1/cmd/laptop-1", payload=b'{"command": {"type": "take"}}', timeout=0.5
        )
    )
    assert not [r for r in replies if r.ok is not None]
    refused = b.send({"type": "disarm"})
    assert not refused.accepted and refused.reason == "controlled by laptop-1"
    # the observer cannot speak for the rover through the router either
    seen: list[dict[str, Any]] = []
    a.subscribe("telemetry", seen.append)
    time.sleep(0.3)
    for _ in range(10):
        w.session.put("rover/max1/telemetry", b'{"mode": "FORGED"}')
        time.sleep(0.02)
    time.sleep(0.3)
    assert seen and all(t.get("mode") != "FORGED" for t in seen)
    # the observer has no ESTOP; B has, on its own key
    w.session.put("rover/max1/estop/watcher", b"")
    time.sleep(0.5)
    assert (a.latest("status", 3.0) or {}).get("mode") == "HOLD"
    b.session.put("rover/max1/estop/laptop-2", b"")
    assert wait_for(lambda: (a.latest("telemetry", 0.5) or {}).get("mode") == "ESTOP", 5.0)
    status = a.latest("status", 3.0)
    assert status is not None and "by laptop-2 (estop key)" in status["last_transition"]
