"""Every failsafe and every refusal carries a stable code beside its text.

The codes are defined once (``roverd.messages.FailsafeCode`` and ``RefusalCode``), are
enums in the published schemas and rows of the tables in ``docs/protocol.md``; the rover
is driven here through each kind of refusal and failsafe it can make, and each must come
out with the code it is documented with, whatever its text says.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from roverd.codes import Failsafe, Refused
from roverd.commands import parse_command
from roverd.loop.rover import Rover
from roverd.messages import FailsafeCode, Mode, RefusalCode

from .fakes import FakeLink, FakeNav, FakeServo, nav_sample
from .test_rover import Rig

INVALID_BIT = 0x0100  # in nav420.invalid_status_mask by default
ROOT = Path(__file__).resolve().parent.parent
PROTOCOL = (ROOT / "docs/protocol.md").read_text()


def _table_codes(heading: str) -> set[str]:
    """The codes in the first column of the table under ``heading`` in docs/protocol.md."""
    section = PROTOCOL.split(heading, 1)[1].split("\n#", 1)[0]
    return set(re.findall(r"^\| `([a-z_]+)` \|", section, re.MULTILINE))


def _schema_enum(schema: str, name: str) -> set[str]:
    document = json.loads((ROOT / f"docs/schemas/{schema}.schema.json").read_text())
    return set(document["$defs"][name]["enum"])


def test_every_code_is_in_the_tables_and_the_schemas() -> None:
    failsafes = {c.value for c in FailsafeCode}
    refusals = {c.value for c in RefusalCode}
    assert _table_codes("### Failsafe codes") == failsafes
    assert _table_codes("### Refusal codes") == refusals
    assert _schema_enum("telemetry", "FailsafeCode") == failsafes
    assert _schema_enum("status", "FailsafeCode") == failsafes
    assert _schema_enum("command-reply", "RefusalCode") == refusals


def _refused(reply: dict[str, Any], code: RefusalCode) -> None:
    assert not reply["accepted"], reply
    assert reply["code"] == code.value, reply


def test_every_kind_of_refusal_comes_with_its_code() -> None:
    rig = Rig(take=False, security={"mode": "none", "supervisors": []})
    _refused(rig.send({"type": "arm"}), RefusalCode.NOT_IN_CONTROL)
    assert rig.send({"type": "take"})["accepted"]
    assert rig.send({"type": "take"})["code"] is None  # accepted: no code
    _refused(rig.send({"type": "take"}, station="other"), RefusalCode.CONTROLLED_BY_OTHER)
    _refused(rig.send({"type": "arm"}, station="other"), RefusalCode.CONTROLLED_BY_OTHER)
    _refused(rig.send_raw(b'{"command": {"type": "warp"}}'), RefusalCode.INVALID)
    _refused(rig.send_raw(b"not json"), RefusalCode.INVALID)
    _refused(
        rig.send_raw(b'{"schema": 2, "command": {"type": "arm"}}'), RefusalCode.SCHEMA_UNSUPPORTED
    )
    _refused(rig.send_raw(b" " * 2000), RefusalCode.TOO_LARGE)
    mismatch = rig.send_raw(b'{"station": "someone", "command": {"type": "arm"}}')
    _refused(mismatch, RefusalCode.STATION_MISMATCH)
    _refused(rig.send({"type": "mode", "mode": "AUTO"}), RefusalCode.NOT_ARMED)
    _refused(
        rig.send({"type": "drive", "speed_m_s": 1.0, "heading_rad": 0.0}), RefusalCode.WRONG_MODE
    )
    rig.nav.silent = True
    rig.run(0.5)
    _refused(rig.send({"type": "arm"}), RefusalCode.ARMING_CHECKS)
    rig.nav.silent = False
    rig.run(0.2)
    assert rig.send({"type": "arm"})["accepted"]
    _refused(rig.send({"type": "mode", "mode": "PATH"}), RefusalCode.NO_PATH)
    _refused(rig.send({"type": "sysid", "manoeuvre": "throttle-steps"}), RefusalCode.WRONG_MODE)
    _refused(
        rig.send({"type": "path", "points": [[0, 0, 1], [0.1, 0, 1]]}), RefusalCode.INVALID_PATH
    )
    _refused(
        rig.send({"type": "path", "points": [[0, 0, 1], [1, 0, 1], [1, 1, 1]]}),
        RefusalCode.PATH_NOT_DRIVABLE,
    )
    assert rig.send({"type": "path", "points": [[0, 0, 1], [30, 0, 1]]})["accepted"]
    rig.nav.silent = True
    rig.run(0.5)
    _refused(rig.send({"type": "mode", "mode": "AUTO"}), RefusalCode.NEEDS_NAVIGATION)
    rig.nav.silent = False
    rig.run(0.2)
    assert rig.send({"type": "mode", "mode": "PATH"})["accepted"]
    _refused(rig.send({"type": "path", "points": [[0, 0, 1], [9, 0, 1]]}), RefusalCode.PATH_IN_USE)
    rig.servo.connected = False
    rig.run(0.05)
    _refused(rig.send({"type": "mode", "mode": "MANUAL"}), RefusalCode.MAESTRO_NOT_CONNECTED)
    rig.servo.connected = True
    rig.send({"type": "estop"})
    _refused(rig.send({"type": "mode", "mode": "HOLD"}), RefusalCode.ESTOP_LATCHED)
    assert rig.rover.mode is Mode.ESTOP
    # the rate limit: a burst far beyond the configured one
    replies = [rig.send({"type": "heartbeat"}) for _ in range(60)]
    assert any(r["code"] == RefusalCode.RATE_LIMITED.value for r in replies)
    # every refusal in the run had a code, and a code the schema lists
    for raw in rig.link.replies:
        reply = json.loads(raw)
        assert (reply["code"] is None) == reply["accepted"], reply
        if reply["code"] is not None:
            RefusalCode(reply["code"])


def test_an_operator_list_refuses_other_stations_with_a_code() -> None:
    rig = Rig(take=False)
    # security "none" keeps no operator list (it is for secured sessions): set one
    rig.rover.authority.operators = frozenset({"laptop"})
    _refused(rig.send({"type": "take"}, station="intruder"), RefusalCode.NOT_OPERATOR)


def _codes(telemetry: dict[str, Any]) -> list[str]:
    codes = telemetry["failsafe_codes"]
    assert len(codes) == len(telemetry["failsafes"])
    return list(codes)


def test_every_kind_of_failsafe_comes_with_its_code() -> None:
    rig = Rig()
    rig.send({"type": "arm"})
    rig.send({"type": "mode", "mode": "AUTO"})
    rig.send({"type": "drive", "speed_m_s": 1.0, "heading_rad": 0.0})
    rig.time_to(lambda: rig.rover.mode is Mode.HOLD, 1.0)
    rig.run(0.1)
    t = json.loads(rig.link.telemetry[-1])
    assert _codes(t) == [FailsafeCode.COMMAND_STREAM_STALE.value]
    assert t["held_after"] == [FailsafeCode.COMMAND_STREAM_STALE.value]  # its cause has gone
    status = rig.rover.status(rig.t)
    assert status.held_after == [FailsafeCode.COMMAND_STREAM_STALE]

    rig.send({"type": "mode", "mode": "AUTO"})
    rig.nav.silent = True
    rig.time_to(lambda: rig.rover.mode is Mode.HOLD, 1.0)
    rig.run(0.05)
    t = json.loads(rig.link.telemetry[-1])
    assert FailsafeCode.NAV_STALE.value in _codes(t) and t["held_after"] == []
    rig.nav.silent = False
    rig.run(0.2)

    rig.servo.connected = False
    rig.run(0.05)
    assert FailsafeCode.MAESTRO_LINK_DOWN.value in _codes(json.loads(rig.link.telemetry[-1]))
    rig.servo.connected = True
    rig.run(0.05)

    rig.send({"type": "mode", "mode": "AUTO"})
    rig.send({"type": "release"})
    rig.run(0.05)
    t = json.loads(rig.link.telemetry[-1])
    assert rig.rover.mode is Mode.HOLD
    assert FailsafeCode.NOBODY_IN_CONTROL.value in _codes(t) + t["held_after"] or (
        "control released" in rig.rover.modes.last_transition
    )

    rig.link.presence.append(("laptop", False))
    rig.run(3.5)
    assert FailsafeCode.GROUND_STATION_LOST.value in _codes(json.loads(rig.link.telemetry[-1]))


def test_a_rover_with_no_sample_yet_says_so_by_code() -> None:
    rig = Rig(take=False)
    rover = Rover(rig.cfg, FakeNav(sample=None), FakeServo(), FakeLink())
    rover.tick(1.0)
    assert FailsafeCode.NAV_NO_SAMPLE in rover.status(1.0).failsafe_codes


def test_the_other_nav_faults_and_motion_carry_codes() -> None:
    """The NAV420 faults and the uncommanded-motion ESTOP, each made where it is detected."""
    rig = Rig(failsafe={"uncommanded_motion": True})
    rig.nav.sample = nav_sample(status=INVALID_BIT)
    rig.run(0.05)
    assert any(
        isinstance(f, Failsafe) and f.code is FailsafeCode.NAV_INVALID_SOLUTION
        for f in rig.rover.failsafes
    ), rig.rover.failsafes
    rig.nav.sample = nav_sample()
    rig.run(0.05)
    rig.nav.sample = nav_sample(speed=1.0)  # moving while DISARMED: uncommanded motion
    rig.run(1.0)
    assert rig.rover.mode is Mode.ESTOP
    assert any(
        isinstance(f, Failsafe) and f.code is FailsafeCode.UNCOMMANDED_MOTION
        for f in rig.rover.failsafes
    )


def test_parse_refusals_carry_codes() -> None:
    assert isinstance(parse_command(b"{").error, Refused)
    assert parse_command(b"x" * 200_000).error.code is RefusalCode.TOO_LARGE  # type: ignore[attr-defined]


def test_an_invalid_request_still_has_its_seq_echoed() -> None:
    rig = Rig()
    reply = rig.send_raw(b'{"seq": 41, "command": {"type": "fly"}}')
    assert reply["code"] == "invalid" and reply["seq"] == 41
    assert rig.send_raw(b'{"seq": "x", "command": {"type": "fly"}}')["seq"] == 0
