"""A ground station written from docs/protocol.md alone: zenoh and json, nothing of roverd.

    python tests/protocol_client.py ENDPOINT ROVER STATION

Takes control, arms, drives in AUTO, lets the command stream lapse (a failsafe), uploads
a path and follows it in PATH, latches ESTOP with a put, resets and releases, checking
each reply and telemetry message by its stable codes, never by its text. Prints one JSON
object: each step with what was expected and what came, and ``ok``; exits 1 unless all
steps matched. ``tests/test_protocol_client.py`` runs it against a HIL rover; it imports
no roverd module, so that what it needs is what the protocol's page says.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from typing import Any

import zenoh


class Station:
    def __init__(self, endpoint: str, rover: str, station: str) -> None:
        self.rover, self.station = rover, station
        config = zenoh.Config()
        # the settings of docs/protocol.md, "A station's own Zenoh settings" (no TLS here:
        # the rover under test has security "none" on loopback)
        config.insert_json5("mode", '"peer"')
        config.insert_json5("connect", json.dumps({"endpoints": [endpoint]}))
        config.insert_json5("listen", json.dumps({"endpoints": []}))
        config.insert_json5("scouting", json.dumps({"multicast": {"enabled": False}}))
        config.insert_json5(
            "transport",
            json.dumps({"link": {"tx": {"lease": 2500}, "rx": {"max_message_size": 262144}}}),
        )
        self.session = zenoh.open(config)
        self.token = self.session.liveliness().declare_token(f"station/{station}/alive")
        self._lock = threading.Lock()
        self.telemetry: dict[str, Any] | None = None
        self.status: dict[str, Any] | None = None
        self.seq = 0
        self._subs = [
            self.session.declare_subscriber(f"rover/{rover}/telemetry", self._on("telemetry")),
            self.session.declare_subscriber(f"rover/{rover}/status", self._on("status")),
        ]

    def _on(self, name: str) -> Any:
        def store(sample: zenoh.Sample) -> None:
            message = json.loads(sample.payload.to_bytes())
            with self._lock:
                setattr(self, name, message)

        return store

    def rovers(self) -> list[str]:
        replies = self.session.liveliness().get("rover/*/alive", timeout=2.0)
        return sorted(str(r.ok.key_expr).split("/")[1] for r in replies if r.ok is not None)

    def command(self, body: dict[str, Any]) -> dict[str, Any]:
        self.seq += 1
        request = {"schema": 1, "seq": self.seq, "command": body}
        replies = self.session.get(
            f"rover/{self.rover}/cmd/{self.station}",
            payload=json.dumps(request).encode(),
            timeout=2.0,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.INTERACTIVE_HIGH,
        )
        for reply in replies:
            if reply.ok is not None:
                answer: dict[str, Any] = json.loads(reply.ok.payload.to_bytes())
                assert answer["seq"] == self.seq
                return answer
        return {"accepted": False, "code": "no reply", "reason": "no reply", "mode": ""}

    def estop(self) -> None:
        self.session.put(
            f"rover/{self.rover}/estop/{self.station}",
            b"estop",
            priority=zenoh.Priority.REAL_TIME,
            express=True,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )

    def latest(self, name: str) -> dict[str, Any] | None:
        with self._lock:
            value: dict[str, Any] | None = getattr(self, name)
            return value

    def wait(self, name: str, test: Any, timeout_s: float) -> dict[str, Any] | None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            message = self.latest(name)
            if message is not None and test(message):
                return message
            time.sleep(0.02)
        return None

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.token.undeclare()
        self.session.close()


def run(gs: Station) -> list[dict[str, Any]]:
    steps: list[dict[str, Any]] = []

    def check(step: str, ok: bool, got: Any) -> bool:
        steps.append({"step": step, "ok": bool(ok), "got": got})
        return ok

    def reply(step: str, body: dict[str, Any], code: str | None) -> dict[str, Any]:
        answer = gs.command(body)
        check(step, answer.get("code") == code and answer["accepted"] == (code is None), answer)
        return answer

    check("the rover is listed", gs.rover in gs.rovers(), gs.rovers())
    check("telemetry comes", gs.wait("telemetry", lambda t: True, 10.0) is not None, None)
    gs.wait("status", lambda s: True, 5.0)
    reply("arm before take", {"type": "arm"}, "not_in_control")
    reply("heartbeat before take", {"type": "heartbeat"}, "not_in_control")
    reply("take", {"type": "take"}, None)
    reply(
        "drive while DISARMED",
        {"type": "drive", "speed_m_s": 1.0, "heading_rad": 0.0},
        "wrong_mode",
    )
    reply("AUTO while DISARMED", {"type": "mode", "mode": "AUTO"}, "not_armed")
    reply("a command the schema has not", {"type": "fly"}, "invalid")
    reply("arm", {"type": "arm"}, None)
    reply("AUTO", {"type": "mode", "mode": "AUTO"}, None)

    # drive: setpoints at 10 Hz, the heading NED (0 north, clockwise)
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        gs.command({"type": "drive", "speed_m_s": 0.8, "heading_rad": 0.0})
        time.sleep(0.1)
    t = gs.latest("telemetry") or {}
    check(
        "driving in AUTO",
        t.get("mode") == "AUTO" and t.get("speed_m_s", 0) > 0.3,
        t.get("speed_m_s"),
    )

    # stop sending: the command timeout is a failsafe, known by its code
    held = gs.wait(
        "telemetry",
        lambda t: t["mode"] == "HOLD" and "command_stream_stale" in t["failsafe_codes"],
        3.0,
    )
    check("the stream's failsafe by code", held is not None, held and held["failsafe_codes"])
    if held is not None:
        check(
            "codes pair with reasons",
            len(held["failsafe_codes"]) == len(held["failsafes"]),
            [held["failsafe_codes"], held["failsafes"]],
        )
    stale = gs.wait("telemetry", lambda t: "command_stream_stale" in t["held_after"], 2.0)
    check("held after its cause has gone", stale is not None, stale and stale["held_after"])
    gs.wait("telemetry", lambda t: t["speed_m_s"] < 0.2, 15.0)

    # a path from where the rover is: 6 m north, then 4 m east
    t = gs.latest("telemetry") or {"north_m": 0.0, "east_m": 0.0}
    n, e = t["north_m"], t["east_m"]
    points = [[n, e, 1.0], [n + 6.0, e, 1.0], [n + 6.0, e + 4.0, 0.0]]
    reply("path", {"type": "path", "points": points, "lookahead_m": 2.0}, None)
    status = gs.wait("status", lambda s: s.get("path") is not None, 3.0)
    check(
        "the path read back from the status",
        status is not None and status["path"]["points"] == points,
        status and status["path"],
    )
    reply("PATH", {"type": "mode", "mode": "PATH"}, None)
    progress = gs.wait("telemetry", lambda t: t["mode"] == "PATH" and t["path"], 3.0)
    check(
        "progress in PATH",
        progress is not None and progress["path"]["to_go_m"] > 5.0,
        progress and progress["path"],
    )
    reply("path while following", {"type": "path", "points": points}, "path_in_use")
    gs.wait("telemetry", lambda t: t["path"] and t["path"]["to_go_m"] < 6.0, 15.0)

    # ESTOP as a put: no reply; telemetry says so; then it is latched
    gs.estop()
    estopped = gs.wait("telemetry", lambda t: t["mode"] == "ESTOP", 2.0)
    check("ESTOP by put", estopped is not None, None)
    reply("HOLD while ESTOP", {"type": "mode", "mode": "HOLD"}, "estop_latched")
    reply("reset", {"type": "reset"}, None)
    check(
        "DISARMED after reset",
        gs.wait("telemetry", lambda t: t["mode"] == "DISARMED", 2.0) is not None,
        None,
    )
    reply("release", {"type": "release"}, None)
    reply("arm after release", {"type": "arm"}, "not_in_control")
    return steps


def main(argv: list[str]) -> int:
    endpoint, rover, station = argv
    gs = Station(endpoint, rover, station)
    try:
        steps = run(gs)
    finally:
        gs.close()
    ok = all(s["ok"] for s in steps)
    print(json.dumps({"ok": ok, "steps": steps}))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
