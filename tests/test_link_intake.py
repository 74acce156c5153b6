"""Size before parse, off the loop's thread: the link's intake threads judge each query.

With a real :class:`roverd.link.bridge.ZenohLink` on loopback under mutual TLS, an
operator's queries of every size: one of 1 MB is dropped by Zenoh unread
(``max_message_bytes``); with that limit raised (as a deployment may), it reaches
the link and is refused by its length alone, never copied nor parsed; 150 kB of
junk is refused by a byte search, unparsed; a good command reaches the loop
already parsed. With fakes, the intake thread on its
own: the rate it parses at, the large commands it parses, ESTOP exempt, a path made
ready to drive there.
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

from roverd.commands import MAX_PATH_BYTES, Parsed, parse_command, with_prepared_path
from roverd.config import RoverConfig, SecurityConfig, ZenohConfig
from roverd.link import bridge
from roverd.link.bridge import INTAKE_BURST, LARGE_BURST, ZenohLink, _Intake
from roverd.loop.ports import Incoming
from roverd.tools.demo import free_port
from roverd.tools.ground import client_config
from tools.dev.security_rig import make_certificates, mtls_security, tls_credentials


@pytest.fixture(params=[262_144])
def link(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[tuple[ZenohLink, Any]]:
    """The rover's link (its ``max_message_bytes`` the parameter) and an operator's session."""
    certs = make_certificates(tmp_path / "certs")
    port = free_port()
    limit = int(request.param)
    cfg = ZenohConfig(listen=[f"tls/127.0.0.1:{port}"], connect=[], max_message_bytes=limit)
    security = SecurityConfig.model_validate(mtls_security(certs, ["laptop-2"]))
    rover = ZenohLink("max1", cfg, security)
    credentials = tls_credentials(certs, "laptop-2")
    station: Any = zenoh.open(client_config([f"tls/127.0.0.1:{port}"], credentials=credentials))
    try:
        _ready(rover, station)
        yield rover, station
    finally:
        station.close()
        rover.close()


def _ready(rover: ZenohLink, station: Any) -> None:
    """Until a small query gets through: the sessions are up and know each other."""
    end = time.monotonic() + 10.0
    while time.monotonic() < end:
        _ask(station, b"{}").join(timeout=3)
        for incoming in rover.poll_commands(16, 200_000):
            incoming.reply(b"{}")
            return
    raise AssertionError("the station never reached the rover")


def _ask(station: Any, payload: bytes) -> threading.Thread:
    """A query in the background (its answer is not what is tested)."""

    def run() -> None:
        with contextlib.suppress(zenoh.ZError):
            list(station.get("rover/max1/cmd/laptop-2", payload=payload, timeout=0.5))

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


def _poll(rover: ZenohLink, timeout_s: float = 5.0) -> Incoming:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        got = rover.poll_commands(16, 200_000)
        if got:
            return got[0]
        time.sleep(0.01)
    raise AssertionError("no command reached the loop")


def test_zenoh_drops_a_1_mb_query_unread_and_the_link_goes_on(
    link: tuple[ZenohLink, Any],
) -> None:
    rover, station = link
    for _ in range(3):  # with shared memory on, the second and third got through
        _ask(station, b"x" * 1_000_000).join(timeout=3)
        with pytest.raises(AssertionError, match="no command"):
            _poll(rover, timeout_s=0.5)
    _ask(station, b"{}")
    assert _poll(rover).size == 2


@pytest.mark.parametrize("link", [4_194_304], indirect=True)
def test_a_1_mb_payload_is_refused_by_its_length_unread(
    link: tuple[ZenohLink, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Zenoh's limit raised to 4 MiB: the 1 MB query reaches the link, which refuses it."""
    rover, station = link
    parsed: list[int] = []

    def spy(payload: bytes) -> str:
        parsed.append(len(payload))
        return ""

    monkeypatch.setattr(bridge, "refused_unparsed", spy)  # the first look at any byte
    _ask(station, b"x" * 1_000_000)
    incoming = _poll(rover)
    assert incoming.station == "laptop-2"
    assert incoming.parsed is not None and incoming.parsed.request is None
    assert incoming.parsed.error == f"command too large: 1000000 bytes (at most {MAX_PATH_BYTES})"
    assert incoming.payload == b"" and incoming.size == 1_000_000  # never copied
    assert parsed == []  # nor looked into
    assert rover.intake_counts["refused_unread"] == 1
    incoming.reply(b"{}")


def test_large_junk_is_refused_unparsed_and_a_command_arrives_parsed(
    link: tuple[ZenohLink, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    rover, station = link
    calls: list[int] = []
    real = parse_command

    def counted(payload: bytes) -> Parsed:
        calls.append(len(payload))
        return real(payload)

    monkeypatch.setattr(bridge, "parse_command", counted)
    _ask(station, b"\x00junk" * 30_000)  # 150 kB, no "path" in it
    junk = _poll(rover)
    assert junk.parsed is not None and "other than a path" in junk.parsed.error
    assert calls == []
    junk.reply(b"{}")
    _ask(station, json.dumps({"command": {"type": "heartbeat"}}).encode())
    good = _poll(rover)
    assert good.parsed is not None and good.parsed.request is not None
    assert good.parsed.request.command.type == "heartbeat"
    assert calls == [len(good.payload)]  # parsed once, by the intake thread
    good.reply(b"{}")


class _Query:
    def __init__(self, payload: bytes) -> None:
        self.payload = zenoh.ZBytes(payload)
        self.key_expr = "rover/max1/cmd/laptop-2"


class _Ring:
    """A queryable's ring: the queries, then closed (as an undeclared one)."""

    def __init__(self, payloads: list[bytes]) -> None:
        self._queries = [_Query(p) for p in payloads]
        self.handler = self

    def recv(self) -> _Query:
        if not self._queries:
            raise zenoh.ZError("closed")
        return self._queries.pop(0)


def _judged(payloads: list[bytes]) -> list[str]:
    discarded: list[Any] = []
    intake = _Intake("laptop-2", _Ring(payloads), 1000, lambda _s, q: discarded.append(q))
    intake.thread.join(timeout=10)
    out = []
    while (taken := intake.take(lambda _s: True)) is not None:
        out.append(taken.parsed.error or "ok")
    assert not discarded
    return out


def test_the_intake_parses_a_station_s_share_and_always_its_estop() -> None:
    heartbeat = json.dumps({"command": {"type": "heartbeat"}}).encode()
    estop = json.dumps({"command": {"type": "estop"}}).encode()
    # junk that names ESTOP but is too big to be one gets no exemption
    named = json.dumps({"command": {"type": "heartbeat"}, "x": "estop" * 100}).encode()
    results = _judged([heartbeat] * (INTAKE_BURST + 10) + [estop] * 5 + [named] * 5)
    assert results[:INTAKE_BURST] == ["ok"] * INTAKE_BURST
    assert set(results[INTAKE_BURST:-10]) == {"rate limited"}
    assert results[-10:-5] == ["ok"] * 5  # ESTOP: never refused for the rate
    # (the bucket refills at 200/s: the milliseconds this takes may give one back)
    assert results[-5:].count("rate limited") >= 4


def test_the_intake_parses_few_large_commands() -> None:
    points = [[float(i), 0.0, 1.0] for i in range(100)]
    path = json.dumps({"command": {"type": "path", "points": points, "pad": "x" * 2000}})
    results = _judged([path.encode()] * (LARGE_BURST + 3))
    assert all("too many large" not in r for r in results[:LARGE_BURST])
    assert all("too many large commands" in r for r in results[LARGE_BURST:])


def test_the_intake_prepares_a_path_on_its_own_thread_and_outlives_a_failed_preparation() -> None:
    """The daemon's link makes a path upload ready to drive (fillets, checks, its
    follower) on the intake thread: work the loop's thread could not give a tick."""
    cfg = RoverConfig()
    threads: list[str] = []

    def prepare(parsed: Parsed) -> Parsed:
        threads.append(threading.current_thread().name)
        if len(threads) == 2:
            raise RuntimeError("a preparation that fails")
        return with_prepared_path(parsed, cfg.guidance, cfg.controller.reference)

    points = [[0.0, 0.0, 1.0], [20.0, 0.0, 1.0], [20.0, 10.0, 1.0]]
    upload = json.dumps({"command": {"type": "path", "points": points}}).encode()
    heartbeat = json.dumps({"command": {"type": "heartbeat"}}).encode()
    intake = _Intake("laptop-2", _Ring([upload, upload, heartbeat]), 10, _fail, prepare=prepare)
    intake.thread.join(timeout=10)
    taken = [intake.take(lambda _s: True) for _ in range(3)]
    assert threads == ["intake laptop-2"] * 3  # each on the intake's thread, not the caller's
    first, failed, last = (t.parsed if t is not None else None for t in taken)
    assert first is not None and first.path is not None and first.path.follower is not None
    assert first.path.path is not None and len(first.path.path.points) > 3  # filleted
    # the failed one comes through as parsed (the loop prepares it); the thread went on
    assert failed is not None and failed.request is not None and failed.path is None
    assert last is not None and last.request is not None and last.path is None


def _fail(_station: str, _query: Any) -> None:
    raise AssertionError("nothing is discarded")
