"""Tick timing of a real roverd under network floods from authenticated stations (mTLS).

    python -m tools.dev.bench_floods [--seconds 8] [--json]

On the loopback mTLS rig of ``tools.dev.security_rig``: operator A
(``laptop-1``) in control drives in MANUAL, streaming setpoints at 10 Hz;
then, one after the other, with a quiet phase before each:

- **downlink never drains**: operator B connects through a relay that stops
  passing the rover's bytes to it, subscribes to telemetry and status and
  sends 200 commands/s (its replies and the telemetry pile up in the rover's
  send path);
- **20,000 liveliness tokens** declared and then undeclared by B on its own
  key, and 20,000 by the observer on keys it may not use;
- **100 MB payloads**: B queries its command key with 100 MB, the observer
  puts 100 MB on the telemetry key; then B sends 150 kB commands for the rest
  of the phase (under ``max_message_size``, over the per-command limit);
- **156 kB junk at 100/s**: B (not in control) queries its command key with
  a 156 kB heartbeat (valid JSON, padded), 100 a second;
- **1 MB junk at 20/s**: the same with 1 MB (over ``max_message_size``: Zenoh
  drops it unread);
- **combined**: B's 1,000 heartbeats/s and 100 x 156 kB/s, and 2,000 puts/s of
  200 kB on B's ESTOP key (each latches ESTOP: the last phase).

Figures per phase come from the rover's own flight log (every tick's
execution time and start lateness): p50/p99/max, the longest gap between
tick starts, and p99 against the quiet phase before it. The rover's RSS and
the flight log's size are read from ``/proc`` and the log directory.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from roverd.loop.realtime import sched_normal
from roverd.tools.ground import GroundError, GroundStation
from tools.dev.security_rig import FreezingProxy, SecureRig, tick_figures

Phase = Callable[[SecureRig, float], dict[str, Any]]


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return 0.0


def log_bytes(rig: SecureRig) -> int:
    return sum(p.stat().st_size for p in (rig.hil.directory / "logs").glob("*.mcap"))


class Driver:
    """Operator A in control, streaming MANUAL setpoints at 10 Hz in its own thread."""

    def __init__(self, a: GroundStation) -> None:
        self.a = a
        self.stop = threading.Event()
        self.answers = 0
        self.refusals: list[str] = []
        assert a.take().accepted
        assert a.send({"type": "arm"}).accepted
        assert a.send({"type": "mode", "mode": "MANUAL"}).accepted
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            with contextlib.suppress(GroundError):
                answer = self.a.send({"type": "manual", "throttle": 0.1, "steer": 0.05})
                self.answers += 1
                if not answer.accepted:
                    self.refusals.append(answer.reason)
            self.stop.wait(0.1)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)


def quiet(rig: SecureRig, seconds: float) -> dict[str, Any]:
    time.sleep(seconds)
    return {}


def frozen_downlink(rig: SecureRig, seconds: float) -> dict[str, Any]:
    proxy = FreezingProxy(rig.port)
    sent = 0
    cycles = 0
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end:
            # each cycle lasts until B's own session gives up on the silent link (its lease)
            proxy.frozen.clear()
            b = GroundStation(
                "max1",
                [],
                "laptop-2",
                timeout_s=0.5,
                config=rig.station_config("laptop-2", proxy.port),
            )
            b.subscribe("telemetry", lambda _m: None)
            b.subscribe("status", lambda _m: None)
            time.sleep(0.3)
            proxy.freeze()
            cycles += 1
            payload = json.dumps({"command": {"type": "heartbeat"}})
            cycle_end = min(end, time.monotonic() + 3.0)
            while time.monotonic() < cycle_end:
                for _ in range(4):
                    with contextlib.suppress(zenoh.ZError):
                        b.session.get("rover/max1/cmd/laptop-2", payload=payload, timeout=0.5)
                    sent += 1
                time.sleep(0.02)
            with contextlib.suppress(Exception):
                b.close()
    finally:
        proxy.close()
    return {"commands_sent": sent, "cycles": cycles}


FOREIGN_TOKENS = [20_000]  # the observer's, on keys it may not use (tests use fewer: slow)


def tokens(rig: SecureRig, seconds: float, count: int = 20_000) -> dict[str, Any]:
    """In a process of its own: the attacker's Python must not starve the HIL rig's thread
    (the fake NAV420 lives in this process), which is not what this measures."""
    cmd = [
        sys.executable,
        "-m",
        "tools.dev.bench_floods",
        "--tokens-attacker",
        str(rig.certs),
        str(rig.port),
        str(count),
        str(FOREIGN_TOKENS[0]),
        str(seconds),
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)
    if done.returncode != 0:
        raise RuntimeError(done.stderr)
    return dict(json.loads(done.stdout.splitlines()[-1]))


def token_attacker(
    certs: Path, port: int, count: int, foreign_count: int, seconds: float
) -> dict[str, Any]:
    """B declares ``count`` tokens on its own key, the observer ``count`` on keys it may
    not use; held for half the phase, then all undeclared."""
    sched_normal()  # an attacker at normal priority (a refusal changes nothing here)
    rig = SecureRig.__new__(SecureRig)
    rig.certs, rig.port = certs, port
    b = zenoh.open(rig.station_config("laptop-2"))
    w = zenoh.open(rig.station_config("watcher"))
    try:
        start = time.monotonic()
        own = [b.liveliness().declare_token("station/laptop-2/alive") for _ in range(count)]
        foreign = [
            w.liveliness().declare_token(f"station/w{i}/alive") for i in range(foreign_count)
        ]
        declared_s = time.monotonic() - start
        time.sleep(max(0.0, seconds / 2 - declared_s))
        for token in [*own, *foreign]:
            token.undeclare()
        time.sleep(max(0.0, seconds - (time.monotonic() - start)))
    finally:
        b.close()
        w.close()
    return {"tokens": f"{len(own)} own + {len(foreign)} foreign", "declare_s": round(declared_s, 2)}


def big_payloads(rig: SecureRig, seconds: float) -> dict[str, Any]:
    assert rig.daemon is not None
    pid = rig.daemon.pid
    b = rig.station("laptop-2")
    w = rig.station("watcher")
    rss0, log0 = rss_mb(pid), log_bytes(rig)
    start = time.monotonic()
    huge = b"x" * (100 * 1024 * 1024)
    for _ in range(1):
        with contextlib.suppress(zenoh.ZError):
            list(b.session.get("rover/max1/cmd/laptop-2", payload=huge, timeout=2.0))
        with contextlib.suppress(zenoh.ZError):
            w.session.put("rover/max1/telemetry", huge)
    del huge
    rss_after_huge = rss_mb(pid)
    big = json.dumps({"command": {"type": "heartbeat", "pad": "x" * 150_000}}).encode()
    sent = 0
    while time.monotonic() - start < seconds:
        with contextlib.suppress(zenoh.ZError):
            b.session.get("rover/max1/cmd/laptop-2", payload=big, timeout=0.5)
        sent += 1
        time.sleep(0.01)
    time.sleep(0.5)
    return {
        "rss_before_mb": round(rss0, 1),
        "rss_after_100mb_mb": round(rss_after_huge, 1),
        "big_commands_sent": sent,
        "big_command_bytes": len(big),
        "flight_log_growth_mb": round((log_bytes(rig) - log0) / 1e6, 2),
    }


def _refusals(gs: GroundStation) -> int:
    """Commands the rover refused so far, by its status (invalid, rate-limited or not
    allowed): how many of a flood reached it."""
    counters = (gs.latest("status", 2.0) or {}).get("counters", {})
    keys = ("commands_invalid", "commands_rate_limited", "commands_refused")
    return sum(int(counters.get(k, 0)) for k in keys)


def _flood(
    rig: SecureRig, seconds: float, streams: list[tuple[str, bytes, float]]
) -> dict[str, int]:
    """B's queries (``cmd``) or puts (``estop``) of each payload at each rate, one thread a
    stream, for ``seconds``: how many were sent, and refused by the rover. Queries are not
    waited for."""
    b = rig.station("laptop-2", timeout_s=0.3)
    rig.wait_healthy(b)  # B's session is up: the flood reaches the rover from its start
    refused0 = _refusals(b)
    end = time.monotonic() + seconds
    sent = [0]

    def stream(kind: str, payload: bytes, rate_hz: float) -> None:
        key = f"rover/max1/{kind}/laptop-2"
        due = time.monotonic()
        while (now := time.monotonic()) < end:
            with contextlib.suppress(zenoh.ZError):
                if kind == "estop":
                    b.session.put(key, payload)
                else:
                    b.session.get(key, payload=payload, timeout=0.3)
            sent[0] += 1
            due += 1.0 / rate_hz
            time.sleep(max(0.0, due - now))

    threads = [threading.Thread(target=stream, args=s, daemon=True) for s in streams]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=seconds + 5)
    time.sleep(1.2)  # the next status
    return {"sent": sent[0], "refused": _refusals(b) - refused0}


# 156 kB of valid JSON: parsed whole before its size was checked (random bytes fail at once)
JUNK = json.dumps({"command": {"type": "heartbeat", "pad": "x" * 156_000}}).encode()
HEARTBEAT = json.dumps({"command": {"type": "heartbeat"}}).encode()


def junk_156k(rig: SecureRig, seconds: float) -> dict[str, Any]:
    return _flood(rig, seconds, [("cmd", JUNK, 100.0)])


def junk_1mb(rig: SecureRig, seconds: float) -> dict[str, Any]:
    return _flood(rig, seconds, [("cmd", b"\x01" * 1_000_000, 20.0)])


def combined(rig: SecureRig, seconds: float) -> dict[str, Any]:
    streams = [("cmd", HEARTBEAT, 1000.0), ("cmd", JUNK, 100.0)]
    streams += [("estop", b"\x02" * 200_000, 1000.0)] * 2
    return _flood(rig, seconds, streams)


PHASES: dict[str, Phase] = {
    "downlink never drains": frozen_downlink,
    "20,000 liveliness tokens": tokens,
    "100 MB payloads": big_payloads,
    "156 kB junk at 100/s": junk_156k,
    "1 MB junk at 20/s": junk_1mb,
    "combined": combined,
}


def run(
    seconds: float,
    directory: Path,
    phases: list[str] | None = None,
    overrides: dict[str, Any] | None = None,
) -> dict[str, Any]:
    # a 2 s command timeout rides out the stalls of a loaded machine (the floods' effect on
    # the loop is what is measured, not the other work on the machine)
    base = {"log": {"enabled": True}, "failsafe": {"command_timeout_s": 2.0}}
    rig = SecureRig(directory, overrides={**base, **(overrides or {})})
    windows: list[tuple[str, float, float, dict[str, Any]]] = []
    with rig.running():
        a = rig.station("laptop-1")
        rig.wait_healthy(a)
        driver = Driver(a)
        time.sleep(2.0)  # past start-up
        for name in phases or list(PHASES):
            t0 = time.monotonic()
            quiet(rig, seconds)
            t1 = time.monotonic()
            extra = PHASES[name](rig, seconds)
            t2 = time.monotonic()
            windows.append((f"quiet before {name}", t0, t1, {}))
            windows.append((name, t1, t2, extra))
        driver.close()
        status = a.latest("status", 3.0) or {}
        mode = status.get("mode")
    ticks = rig.flight_log_ticks()
    out: dict[str, Any] = {"phases": {}, "mode_at_end": mode, "driver_answers": driver.answers}
    out["driver_refusals"] = sorted(set(driver.refusals))
    for name, t0, t1, extra in windows:
        out["phases"][name] = {**tick_figures(ticks, t0 + 0.2, t1), **extra}
    for name in phases or list(PHASES):
        flood = out["phases"][name]
        calm = out["phases"][f"quiet before {name}"]
        flood["p99_vs_quiet"] = round(flood["exec_p99_us"] / max(calm["exec_p99_us"], 1.0), 2)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=8.0, help="per phase (and its quiet)")
    parser.add_argument("--json", action="store_true")
    parser.add_argument(
        "--realtime", type=int, default=0, help="loop.realtime_priority (0: off, as in the tests)"
    )
    parser.add_argument("--phase", action="append", choices=list(PHASES), help="(repeatable)")
    parser.add_argument("--tokens-attacker", nargs=5, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.tokens_attacker:
        certs, port, count, foreign, seconds = args.tokens_attacker
        result = token_attacker(Path(certs), int(port), int(count), int(foreign), float(seconds))
        print(json.dumps(result))
        return 0
    with tempfile.TemporaryDirectory(prefix="roverd-floods-") as tmp:
        loop = {"loop": {"realtime_priority": args.realtime, "lock_memory": False}}
        result = run(args.seconds, Path(tmp), phases=args.phase, overrides=loop)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    for name, f in result["phases"].items():
        ratio = f" ({f['p99_vs_quiet']}x quiet)" if "p99_vs_quiet" in f else ""
        print(
            f"{name:34} ticks {f['ticks']:5}/{f['expected_ticks']:5}  exec p50/p99/max "
            f"{f['exec_p50_us']:6.0f}/{f['exec_p99_us']:6.0f}/{f['exec_max_us']:7.0f} us{ratio}  "
            f"late p99 {f['late_p99_us']:6.0f} us  longest gap {f['longest_gap_s'] * 1000:5.1f} ms"
        )
        extra = {k: v for k, v in f.items() if not k.startswith(("exec", "late", "ticks"))}
        extra.pop("expected_ticks", None)
        extra.pop("longest_gap_s", None)
        extra.pop("p99_vs_quiet", None)
        if extra:
            print(f"{'':34} {extra}")
    print(f"mode at the end: {result['mode_at_end']}; driver answers {result['driver_answers']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
