"""Network exhaustion against a real roverd under mutual TLS: memory and reconnection.

``--attack churn``: sessions of a station on no list come and go, each sending junk
to a key it may not use; the daemon's RSS is sampled before, during and after.
``--attack idle``: idle TCP sockets held open on the rover's port; ``--attack
connects``: TCP connects that send no TLS byte, at a rate; ``--attack halfopen``:
TLS handshakes started and never finished. During each, a listed operator opens
a new session and sends ESTOP; the script prints how long each took.

Run: ``.venv/bin/python -m tools.dev.bench_network --attack churn`` (100 sessions by default).
Extra ``[zenoh]`` settings for the daemon: ``--json5 PATH=VALUE`` (repeatable).

``--attack estop``: while operator B floods its command key (156 kB of JSON at
100/s and 1,000 heartbeats/s), operator A, in control, sends ESTOP and then
``reset``, ``--trials`` times: each ESTOP's round trip.

``--netns``: all of it (rig, daemon, attacker) in a network namespace of its own
(``unshare -n``, as root), the attacker on source address 127.0.0.2 (``--sources
N``: 127.0.0.2 and up, in turn) and the operator on 127.0.0.1; ``--firewall FILE``
loads an nftables file there first (its ``define roverd_port`` set to the rig's
port), as ``systemd/roverd.nft`` on a rover.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import socket
import ssl
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

import zenoh

from roverd.tools.certs import load_ca, make_leaf
from roverd.tools.ground import GroundError, GroundStation
from tools.dev.security_rig import SecureRig

STRANGER = "stranger"  # a valid certificate from the rover's CA, on no list
ATTACKER = ["127.0.0.1"]  # the attacker's source addresses (--netns: 127.0.0.2, ...)
_turn = [0]


def attacker_socket(port: int, timeout_s: float) -> socket.socket:
    """A TCP connection to the rover's port from the attacker's addresses, in turn."""
    _turn[0] += 1
    source = ATTACKER[_turn[0] % len(ATTACKER)]
    return socket.create_connection(("127.0.0.1", port), timeout_s, (source, 0))


def rss_mb(pid: int) -> float:
    """The process's resident set size [MB] (VmRSS)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def station_config(rig: SecureRig, name: str) -> zenoh.Config:
    """``name``'s session config; a name the rig has no certificate for gets one from the
    rover's CA (a station on no list)."""
    if not (rig.certs / f"{name}.pem").exists():
        make_leaf(rig.certs, name, load_ca(rig.certs), [], 30, role="station")
    return rig.station_config(name)


def junk_session(rig: SecureRig, conf: zenoh.Config, name: str, messages: int, size: int) -> None:
    """One session that sends ``messages`` of ``size`` bytes: on keys it may not use, and on
    its own command key (which only an operator may use)."""
    session: Any = zenoh.open(conf)  # zenoh's stubs leave close() untyped
    try:
        junk = os.urandom(size)
        for _ in range(messages):
            with contextlib.suppress(zenoh.ZError):
                session.put("rover/max1/estop/laptop-1", junk)
                session.put("rover/max1/telemetry", junk)
                session.get("rover/max1/cmd/laptop-1", payload=junk, timeout=0.2)
                session.get(f"rover/max1/cmd/{name}", payload=junk, timeout=0.2)
        time.sleep(0.3)
    finally:
        session.close()


def churn(
    rig: SecureRig, sessions: int, messages: int, size: int, name: str = STRANGER
) -> dict[str, Any]:
    """RSS of the daemon over a churn of ``sessions`` junk sessions of ``name``, and 3 s
    after."""
    assert rig.daemon is not None
    pid = rig.daemon.pid
    conf = station_config(rig, name)
    before = rss_mb(pid)
    samples = []
    t0 = time.monotonic()
    for i in range(sessions):
        junk_session(rig, conf, name, messages, size)
        if i % 10 == 9:
            samples.append(round(rss_mb(pid), 1))
    spent = time.monotonic() - t0
    time.sleep(3.0)
    return {
        "sessions": sessions,
        "seconds": round(spent, 1),
        "rss_before_mb": round(before, 1),
        "rss_every_10_mb": samples,
        "rss_after_3s_mb": round(rss_mb(pid), 1),
    }


@contextlib.contextmanager
def idle_sockets(port: int, count: int) -> Iterator[list[socket.socket]]:
    held: list[socket.socket] = []
    try:
        for _ in range(count):
            with contextlib.suppress(OSError):  # refused (a firewall): keep trying the rest
                held.append(attacker_socket(port, 2.0))
        yield held
    finally:
        for s in held:
            with contextlib.suppress(OSError):
                s.close()


@contextlib.contextmanager
def background(target: Any, *args: Any) -> Iterator[None]:
    stop = threading.Event()
    thread = threading.Thread(target=target, args=(*args, stop), daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(timeout=5)


def connect_churn(port: int, rate_hz: float, stop: threading.Event) -> None:
    """TCP connects that send no TLS byte, each held until it is closed by the rover
    (or 10 s), ``rate_hz`` a second."""
    held: list[tuple[float, socket.socket]] = []
    try:
        while not stop.is_set():
            with contextlib.suppress(OSError):
                held.append((time.monotonic(), attacker_socket(port, 1.0)))
            now = time.monotonic()
            for _opened, s in [h for h in held if now - h[0] > 10.0]:
                s.close()
            held = [h for h in held if now - h[0] <= 10.0]
            stop.wait(1.0 / rate_hz)
    finally:
        for _, s in held:
            s.close()


def half_open_tls(port: int, rate_hz: float, stop: threading.Event) -> None:
    """TLS handshakes started (ClientHello sent) and never finished."""
    ctx = ssl.create_default_context()
    ctx.check_hostname = False
    ctx.verify_mode = ssl.CERT_NONE
    held: list[socket.socket] = []
    try:
        while not stop.is_set():
            with contextlib.suppress(OSError):
                raw = attacker_socket(port, 1.0)
                incoming, outgoing = ssl.MemoryBIO(), ssl.MemoryBIO()
                tls = ctx.wrap_bio(incoming, outgoing, server_hostname="max1")
                with contextlib.suppress(ssl.SSLWantReadError):
                    tls.do_handshake()
                raw.sendall(outgoing.read())  # the ClientHello, then silence
                held.append(raw)
            held = held[-300:]
            stop.wait(1.0 / rate_hz)
    finally:
        for s in held:
            s.close()


def operator_reconnects(rig: SecureRig, trials: int) -> dict[str, Any]:
    """A listed operator opens a new session and sends ESTOP, ``trials`` times: the time
    from the start of the session's opening to the ESTOP's answer (failed: none by 2 s)."""
    took, failed = [], 0
    for _ in range(trials):
        t0 = time.monotonic()
        gs = None
        try:
            gs = GroundStation("max1", [], "laptop-1", 2.0, rig.station_config("laptop-1"))
            answer = gs.send({"type": "estop"})
            elapsed = time.monotonic() - t0
            if answer.accepted and elapsed <= 2.0:
                took.append(elapsed)
            else:
                failed += 1
        except GroundError:
            failed += 1
        finally:
            if gs is not None:
                gs.close()
        # each trial is a new connection from the operator's address: at 3 a second they
        # outran the firewall's own per-source rate (2 a second after a burst of 4)
        time.sleep(0.6)
    ms = [round(x * 1000) for x in took]
    return {
        "trials": trials,
        "failed": failed,
        "session_and_estop_ms": ms,
        "median_ms": statistics.median(ms) if ms else None,
    }


def junk_flood(rig: SecureRig, stop: threading.Event) -> None:
    """Operator B's queries: 156 kB of JSON 100 times a second and 1,000 heartbeats."""
    b: Any = zenoh.open(rig.station_config("laptop-2"))
    big = json.dumps({"command": {"type": "heartbeat", "pad": "x" * 156_000}}).encode()
    small = json.dumps({"command": {"type": "heartbeat"}}).encode()
    try:
        while not stop.is_set():
            with contextlib.suppress(zenoh.ZError):
                b.get("rover/max1/cmd/laptop-2", payload=big, timeout=0.3)
                for _ in range(10):
                    b.get("rover/max1/cmd/laptop-2", payload=small, timeout=0.3)
            stop.wait(0.01)
    finally:
        b.close()


def estop_under_flood(rig: SecureRig, trials: int) -> dict[str, Any]:
    """Operator A's ESTOP round trips while B floods (each followed by a reset)."""
    a = GroundStation("max1", [], "laptop-1", 2.0, rig.station_config("laptop-1"))
    took, refused = [], 0
    try:
        assert a.take().accepted
        with background(junk_flood, rig):
            time.sleep(1.0)
            for _ in range(trials):
                t0 = time.monotonic()
                answer = a.send({"type": "estop"})
                took.append((time.monotonic() - t0) * 1000)
                refused += not answer.accepted
                a.send({"type": "reset"})
                time.sleep(0.2)
    finally:
        a.close()
    return {
        "trials": trials,
        "refused": refused,
        "estop_ms_median": round(statistics.median(took), 1),
        "estop_ms_max": round(max(took), 1),
    }


def parse_json5(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        path, _, value = item.partition("=")
        out[path] = json.loads(value)
    return out


def load_firewall(path: Path, port: int) -> None:
    """``path``'s rules with ``roverd_port`` set to ``port`` (in this network namespace)."""
    rules = re.sub(r"define roverd_port = \d+", f"define roverd_port = {port}", path.read_text())
    subprocess.run(["nft", "-f", "-"], input=rules, text=True, check=True)


def enter_netns() -> None:
    """Run this script again in a network namespace of its own (root): nothing it does
    reaches the host's network or firewall."""
    argv = [a for a in sys.argv[1:] if a != "--netns"]
    command = ["unshare", "-n", sys.executable, "-m", "tools.dev.bench_network", *argv]
    os.execvp("unshare", [*command, "--in-netns"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--attack", choices=["churn", "idle", "connects", "halfopen", "estop"])
    parser.add_argument("--sessions", type=int, default=100)
    parser.add_argument("--messages", type=int, default=3)
    parser.add_argument("--size", type=int, default=60_000)
    parser.add_argument("--sockets", type=int, default=300)
    parser.add_argument("--rate", type=float, default=20.0)
    parser.add_argument("--trials", type=int, default=5)
    parser.add_argument("--json5", action="append", default=[])
    parser.add_argument("--station", default=STRANGER, help="churn: whose sessions")
    parser.add_argument("--lock-memory", action="store_true", help="loop.lock_memory (mlockall)")
    parser.add_argument("--netns", action="store_true", help="in a network namespace (root)")
    parser.add_argument("--sources", type=int, default=1, help="--netns: attacker addresses")
    parser.add_argument("--firewall", type=Path, help="an nftables file (with --netns)")
    parser.add_argument("--in-netns", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.netns:
        enter_netns()
    if args.in_netns:
        subprocess.run(["ip", "link", "set", "lo", "up"], check=True)
        ATTACKER[:] = [f"127.0.0.{2 + i}" for i in range(args.sources)]
    overrides: dict[str, Any] = {
        "zenoh": {"json5": parse_json5(args.json5)},
        "loop": {"lock_memory": args.lock_memory},
    }
    with TemporaryDirectory() as tmp:
        rig = SecureRig(Path(tmp), overrides=overrides)
        if args.firewall is not None:
            load_firewall(args.firewall, rig.port)
        with rig.running():
            print(json.dumps({"attack": args.attack, **attack(rig, args)}))


def attack(rig: SecureRig, args: argparse.Namespace) -> dict[str, Any]:
    gs = rig.station("laptop-1")
    rig.wait_healthy(gs)
    gs.close()
    if args.attack == "churn":
        return churn(rig, args.sessions, args.messages, args.size, args.station)
    if args.attack == "estop":
        return estop_under_flood(rig, args.trials)
    if args.attack == "idle":
        with idle_sockets(rig.port, args.sockets) as held:
            time.sleep(3.0)  # past the rover's TLS handshake timeout: Zenoh gave up on them
            result: dict[str, Any] = {"held": len(held)}
            result["during"] = operator_reconnects(rig, args.trials)
        result["after"] = operator_reconnects(rig, args.trials)
        return result
    flood = connect_churn if args.attack == "connects" else half_open_tls
    with background(flood, rig.port, args.rate):
        time.sleep(3.0)
        return operator_reconnects(rig, args.trials)


if __name__ == "__main__":
    main()
