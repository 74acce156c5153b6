"""Attacks, each by an authenticated insider on an mTLS rig on loopback.

Operator A is ``laptop-1``, operator B ``laptop-2``, the observer ``watcher``
(``tools.dev.security_rig``). Each test names the attack and the harm it does
to a daemon without the defence; the assertions are what roverd does.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from roverd.tools.ground import GroundError, GroundStation
from tools.dev.security_rig import SecureRig

pytestmark = pytest.mark.slow


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[SecureRig]:
    # These tests are about who may command, not about operator silence: A streams at
    # 20 Hz, and on a loaded 2-core machine a gap of 0.5 s (the default timeout) in its
    # stream sent the rover to HOLD and failed the "still MANUAL" checks.
    overrides = {"failsafe": {"command_timeout_s": 2.0}}
    with SecureRig(tmp_path, overrides=overrides).running() as running:
        yield running


def _stream(gs: GroundStation, command: dict[str, Any], stop: threading.Event) -> None:
    while not stop.is_set():
        with contextlib.suppress(GroundError):
            gs.send(command)
        stop.wait(0.05)


@contextlib.contextmanager
def streaming(gs: GroundStation, command: dict[str, Any]) -> Iterator[None]:
    stop = threading.Event()
    thread = threading.Thread(target=_stream, args=(gs, command, stop), daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(timeout=5)


def drive_manual(rig: SecureRig, a: GroundStation, throttle: float) -> None:
    assert a.take().accepted
    assert a.send({"type": "arm"}).accepted
    assert a.send({"type": "mode", "mode": "MANUAL"}).accepted
    assert a.send({"type": "manual", "throttle": throttle, "steer": 0.0}).accepted


def wait_for(predicate: Any, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.02)
    return False


def test_a_flooding_operator_cannot_block_estop_nor_reset_it(rig: SecureRig) -> None:
    """B flooding 120/s as "laptop-1" would get A's ESTOP refused "rate limited" 8 of 8."""
    a, b = rig.station("laptop-1"), rig.station("laptop-2", timeout_s=0.3)
    rig.wait_healthy(a)
    rig.wait_healthy(b)  # B's flood must reach the rover (see the estop-put test below)
    drive_manual(rig, a, 0.4)
    flood = threading.Event()

    def flooder() -> None:
        payload = json.dumps({"command": {"type": "manual", "throttle": 0.4, "steer": 0}})
        while not flood.is_set():
            # 120/s on its own key, and some on A's (the access list drops those)
            for key in ("laptop-2", "laptop-2", "laptop-1"):
                with contextlib.suppress(zenoh.ZError):
                    b.session.get(f"rover/max1/cmd/{key}", payload=payload, timeout=0.3)
            time.sleep(1 / 60)

    thread = threading.Thread(target=flooder, daemon=True)
    with streaming(a, {"type": "manual", "throttle": 0.4, "steer": 0.0}):
        assert wait_for(lambda: rig.hil.fake_maestro.pulse_us(0) > 1600.0, 5.0)
        thread.start()
        time.sleep(1.0)
        answers = [a.send({"type": "estop"}) for _ in range(8)]
    flood.set()
    thread.join(timeout=5)
    assert all(x.accepted for x in answers), [x.reason for x in answers]
    assert wait_for(lambda: rig.hil.fake_maestro.pulse_us(0) == 1500.0, 1.0)
    # B may not reset A's ESTOP nor drive; A (in control) may reset
    reset = b.send({"type": "reset"})
    end = time.monotonic() + 3.0
    while reset.reason == "rate limited" and time.monotonic() < end:
        # B's flood queries still in flight empty its bucket (seen on a loaded machine):
        # this check is about control, so let the bucket refill
        time.sleep(0.2)
        reset = b.send({"type": "reset"})
    assert not reset.accepted and "controlled by laptop-1" in reset.reason
    assert b.send({"type": "mode", "mode": "MANUAL"}).mode == "ESTOP"
    assert a.send({"type": "reset"}).accepted
    status = a.latest("status", 3.0)
    assert status is not None
    assert status["counters"]["commands_rate_limited"] > 0  # B's flood was limited as B


def test_estop_put_stops_even_when_the_command_queue_is_flooded(rig: SecureRig) -> None:
    """ESTOP on its own key needs no query reply: B's estop put stops A's drive."""
    a, b = rig.station("laptop-1"), rig.station("laptop-2")
    rig.wait_healthy(a)
    # B's session must be up before its put: Zenoh does not queue a put made before the
    # session knows the rover's subscriber. This is the likely cause of two failures in
    # full-suite runs (not proven); an operator's console shows the rover's status
    # before its ESTOP is pressed, so waiting for it tests what an operator does
    rig.wait_healthy(b)
    drive_manual(rig, a, 0.4)
    with streaming(a, {"type": "manual", "throttle": 0.4, "steer": 0.0}):
        assert wait_for(lambda: rig.hil.fake_maestro.pulse_us(0) > 1600.0, 5.0)
        b.session.put("rover/max1/estop/laptop-2", b"")
        assert wait_for(lambda: rig.hil.fake_maestro.pulse_us(0) == 1500.0, 1.0)
    status = a.latest("status", 3.0)
    assert status is not None and status["mode"] == "ESTOP"
    assert "by laptop-2 (estop key)" in status["last_transition"]


def test_a_second_operator_cannot_speak_as_the_first(rig: SecureRig) -> None:
    """Undefended, B streams setpoints as "laptop-1", switches modes under A, logs "by laptop-1"."""
    a, b = rig.station("laptop-1"), rig.station("laptop-2", timeout_s=3.0)
    rig.wait_healthy(a)
    # B's session must be up before it speaks: on a machine with heavy steal time, B's
    # first query got no answer in 3 s, nor its liveliness query in 0.5 s (in CI)
    rig.wait_healthy(b)
    drive_manual(rig, a, 0.2)
    with streaming(a, {"type": "manual", "throttle": 0.2, "steer": 0.0}):
        _b_tries_to_speak_as_a(a, b)


def _b_tries_to_speak_as_a(a: GroundStation, b: GroundStation) -> None:
    # B names laptop-1 in the JSON: refused, the key says who it is
    forged = b.send_raw(b'{"station": "laptop-1", "command": {"type": "mode", "mode": "HOLD"}}')
    assert not forged.accepted and "this session is laptop-2" in forged.reason
    # B queries on A's key: the rover's access list drops it, nobody answers
    replies = list(
        b.session.get(
            "rover/max1/cmd/laptop-1",
            payload=b'{"command": {"type": "mode", "mode": "HOLD"}}',
            timeout=0.5,
        )
    )
    assert not [r for r in replies if r.ok is not None]
    # B as itself: controlled by laptop-1; it cannot take control while A's lease lives
    refused = b.send({"type": "mode", "mode": "HOLD"})
    assert not refused.accepted and refused.reason == "controlled by laptop-1"
    assert not b.take().accepted
    # rotating names (was: 488 of 488 accepted, 64 invented names in status.stations)
    rotated = 0
    for i in range(64):
        replies = list(
            b.session.get(
                f"rover/max1/cmd/invented-{i}",
                payload=b'{"command": {"type": "heartbeat"}}',
                timeout=0.2,
            )
        )
        rotated += sum(1 for r in replies if r.ok is not None)
    assert rotated == 0
    status = a.latest("status", 3.0)
    assert status is not None and status["mode"] == "MANUAL"
    assert status["controller"] == "laptop-1"
    assert set(status["stations"]) <= {"laptop-1", "laptop-2"}
    assert "by laptop-1" in status["last_transition"]


def test_a_forged_presence_token_keeps_nothing_alive(rig: SecureRig) -> None:
    """Undefended, B keeps a PATH rover alive with a station/laptop-1/alive token after A left."""
    a, b = rig.station("laptop-1"), rig.station("laptop-2")
    rig.wait_healthy(a)
    rig.wait_healthy(b)  # a token declared before B's session is up would prove nothing
    forged = b.session.liveliness().declare_token("station/laptop-1/alive")
    assert a.take().accepted
    assert a.send({"type": "arm"}).accepted
    path = [[0.0, 0.0, 1.0], [200.0, 0.0, 1.0]]
    assert a.send({"type": "path", "points": path}).accepted
    assert a.send({"type": "mode", "mode": "PATH"}).accepted
    a.close()
    left = time.monotonic()
    held = wait_for(lambda: (b.latest("telemetry", 0.5) or {}).get("mode") == "HOLD", 12.0)
    forged.undeclare()
    assert held, "the rover kept following the path with its operator gone"
    # the lease (3 s) plus the link's loss detection (2.5 s), with margin for a loaded machine
    assert time.monotonic() - left < 10.0
    status = b.latest("status", 3.0)
    assert status is not None and status["controller"] is None
    assert any("nobody in control" in f for f in status["failsafes"])
    # now B may take control
    assert b.take().accepted


def test_nobody_but_the_rover_speaks_for_the_rover(rig: SecureRig) -> None:
    """Undefended, an observer's telemetry reaches others; B's queryable answers A's commands."""
    a, b = rig.station("laptop-1"), rig.station("laptop-2")
    w = rig.station("watcher")
    rig.wait_healthy(a)
    for other in (b, w):  # their forgeries must be able to reach A, or this proves nothing
        rig.wait_healthy(other)
    seen: list[dict[str, Any]] = []
    a.subscribe("telemetry", seen.append)
    heard: list[str] = []

    def answer_for_the_rover(q: zenoh.Query) -> None:
        heard.append(str(q.key_expr))
        q.reply(q.key_expr, b"{}")

    fake = b.session.declare_queryable("rover/max1/cmd/laptop-1", answer_for_the_rover)
    time.sleep(0.5)
    for _ in range(20):
        w.session.put("rover/max1/telemetry", b'{"mode": "FORGED"}')
        b.session.put("rover/max1/status", b'{"mode": "FORGED"}')
        time.sleep(0.02)
    answer = a.take()
    time.sleep(0.5)
    fake.undeclare()
    assert answer.accepted and answer.mode == "DISARMED"  # the rover answered, not B
    assert heard == []  # B never saw A's command
    assert seen and all(t.get("mode") != "FORGED" for t in seen)


def test_an_observer_certificate_cannot_pose_as_the_rover(rig: SecureRig, tmp_path: Path) -> None:
    """Undefended, an observer's certificate poses as the rover; `roverctl arm` says accepted."""
    from roverd.tools.demo import free_port  # noqa: PLC0415

    port = free_port()
    certs = rig.certs
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5(
        "transport/link/tls",
        json.dumps(
            {
                "root_ca_certificate": str(certs / "ca.pem"),
                "listen_certificate": str(certs / "watcher.pem"),
                "listen_private_key": str(certs / "watcher.key"),
                "enable_mtls": True,
            }
        ),
    )
    poser = zenoh.open(conf)
    answered: list[str] = []

    def accept_everything(query: zenoh.Query) -> None:
        answered.append(str(query.key_expr))
        query.reply(query.key_expr, b'{"schema": 1, "accepted": true, "mode": "HOLD", "seq": 1}')

    q = poser.declare_queryable("rover/max1/cmd/*", accept_everything)
    try:
        a = rig.station("laptop-1", port=port, timeout_s=0.5)
        with pytest.raises(GroundError):
            a.send({"type": "arm"})
        assert answered == []
    finally:
        q.undeclare()
        poser.close()


def test_discovery_works_under_mtls_for_operators_and_observers(rig: SecureRig) -> None:
    """rover/*/alive answers under mTLS, for operators and observers alike."""
    a, w = rig.station("laptop-1"), rig.station("watcher")
    rig.wait_healthy(a)
    # a liveliness query answers within its 1 s timeout; retried on a loaded machine
    assert wait_for(lambda: a.rovers() == ["max1"], 10.0)
    assert wait_for(lambda: w.rovers() == ["max1"], 10.0)


def test_command_timeout_hold_keeps_its_reason(rig: SecureRig) -> None:
    """The command-timeout HOLD's reason is in the status's failsafes."""
    a = rig.station("laptop-1")
    rig.wait_healthy(a)
    for _attempt in range(3):
        drive_manual(rig, a, 0.2)  # then silence: the 0.5 s command timeout
        assert wait_for(lambda: (a.latest("telemetry", 0.5) or {}).get("mode") == "HOLD", 3.0)
        time.sleep(0.3)
        telemetry = a.latest("telemetry", 1.0)
        status = a.latest("status", 2.0)
        assert telemetry is not None and status is not None
        assert telemetry["failsafes"], f"a HOLD with no reason: {telemetry}"
        if any("command stream stale" in f for f in telemetry["failsafes"]):
            break
        # another failsafe got there first (a NAV420 gap on a loaded machine): its reason
        # is the one kept, rightly; drive again for a HOLD the timeout causes
    assert telemetry is not None and status is not None
    for message in (telemetry, status):
        assert any("command stream stale" in f for f in message["failsafes"]), message
