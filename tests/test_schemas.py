"""The wire messages against their published JSON Schemas, with an independent validator.

``jsonschema`` (not pydantic, which generated the schemas) checks every
telemetry, status and reply the rover sends in a run that visits every mode,
refusals and failsafes included; and the command parser accepts exactly what
the command schema allows, except where JSON Schema cannot say what the
parser refuses (duplicate keys, 1.0 as an integer, per-command size limits).
"""

from __future__ import annotations

import json
import math
import random
from pathlib import Path
from typing import Any

import jsonschema
import pytest

from roverd.commands import MAX_COMMAND_BYTES, parse_command
from roverd.config import RoverConfig
from roverd.drivers.nav420_link import Nav420Health
from roverd.loop.rover import Rover
from tools.dev.fuzz import _mutate_command

from .fakes import FakeLink, FakeNav, FakeServo
from .test_rover import Rig

SCHEMAS = Path(__file__).resolve().parent.parent / "docs/schemas"


def validator(name: str) -> jsonschema.protocols.Validator:
    schema = json.loads((SCHEMAS / f"{name}.schema.json").read_text())
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    return cls(schema)


def _every_mode_run() -> Rig:
    rig = Rig()
    rig.link.presence.append(("watcher", True))  # present, never heard: heard_s_ago null
    rig.send({"type": "mode", "mode": "AUTO"})  # refused: not armed
    rig.send_raw(b'{"command": {"type": "warp"}}')  # invalid
    rig.send({"type": "take"}, station="other")  # refused: controlled by laptop
    rig.send({"type": "arm"})
    rig.send({"type": "mode", "mode": "AUTO"})
    for _ in range(10):
        rig.send({"type": "drive", "speed_m_s": 1.0, "heading_rad": 0.3})
    rig.run(1.0)  # command timeout: HOLD with its reason
    # a speed of 0 on the second segment: no time to go can be given (eta_s null)
    rig.send({"type": "path", "points": [[0, 0, 1.0], [20, 0, 0.0], [20, 10, 0.0]]})
    rig.send({"type": "mode", "mode": "PATH"})
    rig.run(2.0)
    rig.send({"type": "mode", "mode": "MANUAL"})
    rig.send({"type": "manual", "throttle": 0.3, "steer": -0.2})
    rig.nav.silent = True  # NAV420 failsafe: null health fields, zeroed state
    rig.run(0.5)
    rig.nav.silent = False
    rig.link.estops.append("laptop")
    rig.run(1.1)
    rig.send({"type": "reset"})
    rig.send({"type": "release"})
    return rig


def test_every_message_the_rover_sends_matches_its_schema() -> None:
    rig = _every_mode_run()
    checks = {
        "telemetry": rig.link.telemetry,
        "status": rig.link.status,
        "command-reply": rig.link.replies,
    }
    modes = set()
    for name, messages in checks.items():
        v = validator(name)
        assert messages, name
        for raw in messages:
            message = json.loads(raw)
            v.validate(message)
            modes.add(message.get("mode"))
    assert {"DISARMED", "HOLD", "AUTO", "PATH", "MANUAL", "ESTOP"} <= modes
    replies = [json.loads(r) for r in rig.link.replies]
    assert any(not r["accepted"] for r in replies) and any(r["accepted"] for r in replies)
    # the nulls the schemas allow were among what was validated
    telemetry = [json.loads(t) for t in rig.link.telemetry]
    status = [json.loads(s) for s in rig.link.status]
    assert any(t["path"] is None for t in telemetry)
    assert any(t["path"] is not None and t["path"]["eta_s"] is None for t in telemetry)
    assert any(s["path"] is None for s in status) and any(s["path"] for s in status)
    links = [link for s in status for link in s["station_links"]]
    assert any(link["heard_s_ago"] is None for link in links)
    assert any(link["heard_s_ago"] is not None for link in links)
    assert any(r["code"] is None for r in replies) and any(r["code"] for r in replies)


class _NeverHeardNav(FakeNav):
    """A NAV420 that has sent nothing: its health has no sample age yet (null on the wire)."""

    def health(self, now_s: float) -> Nav420Health:
        return Nav420Health(False, math.inf, 0.0, 100.0, False, 0, 0, 0, 0, "no data")


def test_a_status_with_its_nulls_matches_its_schema() -> None:
    cfg = RoverConfig.model_validate({"security": {"mode": "none"}})
    rover = Rover(cfg, _NeverHeardNav(sample=None), FakeServo(), FakeLink())
    rover.tick(1.0)
    status = json.loads(rover.status(1.0).model_dump_json(by_alias=True))
    validator("status").validate(status)
    assert status["nav420"]["age_of_last_sample_s"] is None
    assert status["gps"] == {"fix": "none", "accuracy": None, "status_word": None}
    assert status["path"] is None and status["controller"] is None
    assert status["failsafe_codes"][0] == "nav_no_sample"


def _integral_float_as_integer(document: Any) -> bool:
    """JSON Schema counts 1.0 as an integer; the parser (strict) does not."""
    return isinstance(document, dict) and any(
        isinstance(document.get(k), float) and float(document[k]).is_integer()
        for k in ("schema", "seq")
    )


def test_the_parser_accepts_exactly_what_the_command_schema_allows() -> None:
    v = validator("command-request")
    rng = random.Random(3)
    agree = explained = 0
    for _ in range(4000):
        payload = _mutate_command(rng)
        try:
            document = json.loads(payload)
        except ValueError:
            assert parse_command(payload).request is None
            continue
        schema_ok = v.is_valid(document) and not _has_nonfinite(document)
        parsed_ok = parse_command(payload).request is not None
        if parsed_ok:
            assert schema_ok, payload[:200]  # never laxer than the schema
            agree += 1
        elif schema_ok:
            # stricter only where the schema cannot speak
            assert _integral_float_as_integer(document) or len(payload) > MAX_COMMAND_BYTES, (
                payload[:200],
                parse_command(payload).error,
            )
            explained += 1
        else:
            agree += 1
    assert agree > 3000


def _has_nonfinite(document: Any) -> bool:
    if isinstance(document, float):
        return not math.isfinite(document)
    if isinstance(document, dict):
        return any(_has_nonfinite(v) for v in document.values())
    if isinstance(document, list):
        return any(_has_nonfinite(v) for v in document)
    return False


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        # a heartbeat, then arm: a last-wins parser armed the rover
        (b'{"command": {"type": "heartbeat"}, "command": {"type": "arm"}}', "duplicate key"),
        (b'{"command": {"type": "manual", "throttle": 0.1, "throttle": 1, "steer": 0}}', "dupl"),
        (b'{"command": {"type": "drive", "speed_m_s": "0.5", "heading_rad": 0}}', "valid number"),
        (b'{"command": {"type": "manual", "throttle": true, "steer": 0}}', "valid number"),
        (b'{"seq": 1.0, "command": {"type": "arm"}}', "valid integer"),
        (b'{"schema": "1", "command": {"type": "arm"}}', "not spoken here"),
        (b'{"schema": true, "command": {"type": "arm"}}', "not spoken here"),
        (b'{"command": {"type": "drive", "speed_m_s": NaN, "heading_rad": 0}}', "not JSON"),
    ],
)
def test_duplicates_and_coercions_are_refused(payload: bytes, reason: str) -> None:
    parsed = parse_command(payload)
    assert parsed.request is None and reason in parsed.error
    rig = Rig()
    rig.send({"type": "mode", "mode": "HOLD"})  # not armed: refused, nothing changes
    reply = rig.send_raw(payload)
    assert not reply["accepted"] and rig.rover.mode.value == "DISARMED"
