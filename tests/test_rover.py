"""The rover's tick with fake devices and a fake clock: modes, failsafes, commands."""

from __future__ import annotations

import json
import math
from typing import Any

import pytest
import structlog

from roverd.config import RoverConfig
from roverd.drivers.nav420 import Nav420Status
from roverd.loop.rover import Rover
from roverd.messages import Mode

from .fakes import FakeLink, FakeNav, FakeServo

NEUTRAL_US = 6000  # quarter-microseconds of 1500 us


class Rig:
    def __init__(self, take: bool = True, **cfg: Any) -> None:
        cfg.setdefault("security", {"mode": "none"})
        # this rig's navigation moves as a test sets it, not as the outputs drive it: a
        # speed set while disarmed is not a stuck drive (tests/test_motionwatch.py turns
        # the watch on where it is the subject)
        cfg["failsafe"] = {"uncommanded_motion": False, **cfg.get("failsafe", {})}
        self.cfg = RoverConfig.model_validate(cfg)
        self.nav, self.servo, self.link = FakeNav(), FakeServo(), FakeLink()
        self.rover = Rover(self.cfg, self.nav, self.servo, self.link)
        self.t = 100.0
        self.seq = 0
        self.link.presence.append(("laptop", True))
        self.run(0.1)
        if take:
            assert self.send({"type": "take"})["accepted"]

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds * 100)):
            self.t += 0.01
            self.rover.tick(self.t)

    def send(self, command: dict[str, Any], station: str = "laptop") -> dict[str, Any]:
        self.seq += 1
        payload = json.dumps({"schema": 1, "seq": self.seq, "command": command}).encode()
        self.link.inbox.append((station, payload))
        self.run(0.01)
        return dict(json.loads(self.link.replies[-1]))

    def send_raw(self, payload: bytes, station: str = "laptop") -> dict[str, Any]:
        self.link.inbox.append((station, payload))
        self.run(0.01)
        return dict(json.loads(self.link.replies[-1]))

    def last_pulses(self) -> dict[int, int]:
        return self.servo.written[-1]

    def time_to(self, predicate: Any, limit_s: float) -> float:
        start = self.t
        while not predicate():
            self.run(0.01)
            if self.t - start > limit_s:
                raise AssertionError(f"not within {limit_s} s")
        return self.t - start


def test_disarmed_writes_neutral_and_refuses_driving() -> None:
    rig = Rig()
    assert rig.rover.mode is Mode.DISARMED
    assert set(rig.last_pulses().values()) == {NEUTRAL_US}
    reply = rig.send({"type": "mode", "mode": "AUTO"})
    assert not reply["accepted"] and "arm" in reply["reason"]


def test_arm_auto_drive_and_hold_on_stale_commands() -> None:
    rig = Rig()
    assert rig.send({"type": "arm"})["accepted"]
    assert rig.rover.mode is Mode.HOLD
    assert rig.send({"type": "mode", "mode": "AUTO"})["accepted"]
    assert rig.send({"type": "drive", "speed_m_s": 1.0, "heading_rad": 0.0})["accepted"]
    last_command_t = rig.t
    rig.run(0.2)
    assert rig.last_pulses()[0] > NEUTRAL_US  # throttle forward
    # the operator goes quiet: HOLD once the command timeout (0.5 s) has passed, not before
    rig.time_to(lambda: rig.rover.mode is Mode.HOLD, 1.0)
    assert 0.5 <= rig.t - last_command_t <= 0.53
    assert "command stream stale" in rig.rover.modes.last_transition


def test_heartbeat_keeps_auto_alive() -> None:
    rig = Rig()
    rig.send({"type": "arm"})
    rig.send({"type": "mode", "mode": "AUTO"})
    for _ in range(20):
        rig.send({"type": "heartbeat"})
        rig.run(0.2)
    assert rig.rover.mode is Mode.AUTO


def test_ground_station_lost_goes_to_hold() -> None:
    rig = Rig(failsafe={"station_timeout_s": 1.0, "command_timeout_s": 5.0})
    rig.send({"type": "arm"})
    rig.send({"type": "mode", "mode": "AUTO"})
    rig.link.presence.append(("laptop", False))
    waited = rig.time_to(lambda: rig.rover.mode is Mode.HOLD, 2.0)
    assert waited <= 1.1
    assert "ground station lost" in rig.rover.modes.last_transition


def test_nav_stale_or_invalid_gives_neutral_and_hold() -> None:
    rig = Rig()
    rig.send({"type": "arm"})
    rig.send({"type": "mode", "mode": "AUTO"})
    rig.send({"type": "drive", "speed_m_s": 1.0, "heading_rad": 0.5})
    rig.nav.silent = True
    waited = rig.time_to(lambda: rig.rover.mode is Mode.HOLD, 1.0)
    assert waited <= 0.15  # stale_after_s = 0.1
    assert set(rig.last_pulses().values()) == {NEUTRAL_US}
    rig.nav.silent = False
    rig.nav.set(status=Nav420Status(1 << 8))  # algorithm not initialised
    rig.run(0.1)
    assert "invalid solution" in rig.rover.nav_fault
    assert set(rig.last_pulses().values()) == {NEUTRAL_US}
    reply = rig.send({"type": "mode", "mode": "AUTO"})
    assert not reply["accepted"] and "navigation" in reply["reason"]


def test_arming_checks_name_the_reason() -> None:
    rig = Rig()
    rig.servo.connected = False
    reply = rig.send({"type": "arm"})
    assert not reply["accepted"] and "maestro" in reply["reason"]
    rig.servo.connected = True
    rig.nav.silent = True
    rig.run(0.2)
    reply = rig.send({"type": "arm"})
    assert not reply["accepted"] and "nav420" in reply["reason"]


def test_servo_link_down_while_driving_goes_to_hold() -> None:
    rig = Rig()
    rig.send({"type": "arm"})
    rig.send({"type": "mode", "mode": "MANUAL"})
    rig.send({"type": "manual", "throttle": 0.3, "steer": 0.0})
    rig.servo.connected = False
    rig.run(0.02)
    assert rig.rover.mode is Mode.HOLD
    assert "maestro" in rig.rover.modes.last_transition


def test_estop_latches_until_reset_and_new_arm() -> None:
    rig = Rig()
    rig.send({"type": "arm"})
    rig.send({"type": "mode", "mode": "MANUAL"})
    assert rig.send({"type": "estop"})["accepted"]
    assert set(rig.last_pulses().values()) == {NEUTRAL_US}
    reply = rig.send({"type": "arm"})
    assert not reply["accepted"] and "reset" in reply["reason"]
    assert rig.send({"type": "reset"})["accepted"]
    assert rig.rover.mode is Mode.DISARMED
    assert rig.send({"type": "arm"})["accepted"]


def test_manual_maps_to_pulses() -> None:
    rig = Rig()
    rig.send({"type": "arm"})
    rig.send({"type": "mode", "mode": "MANUAL"})
    rig.send({"type": "manual", "throttle": 0.5, "steer": 1.0})
    rig.run(0.3)  # rate limits let the outputs reach their targets
    pulses = rig.last_pulses()
    assert pulses[0] == pulses[1] == 4 * 1750
    # steer 1.0 = the steering limit 0.45 rad of a 0.5 rad full scale: 1500 + 0.9 * 500 us
    assert pulses[2] == pulses[3] == 4 * 1950


def _request(command: str, schema: int = 1, station: str = "x") -> bytes:
    return f'{{"schema": {schema}, "station": "{station}", "command": {command}}}'.encode()


@pytest.mark.parametrize(
    "payload",
    [
        b"not json",
        b"{}",
        _request('{"type": "drive", "speed_m_s": "fast", "heading_rad": 0}'),
        _request('{"type": "drive", "speed_m_s": NaN, "heading_rad": 0}'),
        _request('{"type": "manual", "throttle": 7, "steer": 0}'),
        _request('{"type": "arm"}', schema=2),
        _request('{"type": "selfdestruct"}'),
        _request('{"type": "arm"}', station="bad name!"),
        _request('{"type": "path", "points": [[0, 0, 1]]}'),
    ],
)
def test_invalid_commands_are_refused_with_a_reason_and_change_nothing(payload: bytes) -> None:
    rig = Rig()
    before = rig.rover.mode
    reply = rig.send_raw(payload)
    assert not reply["accepted"] and reply["reason"]
    assert rig.rover.mode is before
    assert rig.rover.counters.commands_invalid == 1


def test_command_flood_is_rate_limited_per_station() -> None:
    rig = Rig()
    for i in range(200):
        rig.link.inbox.append(
            (
                "flood",
                json.dumps({"schema": 1, "seq": i, "command": {"type": "heartbeat"}}).encode(),
            )
        )
    rig.run(0.2)  # at most intake.MAX_COMMANDS_PER_TICK (16) a tick
    assert rig.rover.counters.commands_rate_limited > 150
    assert rig.send({"type": "arm"}, station="laptop")["accepted"]  # others are not starved


def test_path_mode_follows_and_reports() -> None:
    rig = Rig()
    rig.send({"type": "arm"})
    reply = rig.send({"type": "path", "points": [[0, 0, 1.0], [20, 0, 1.0], [20, 10, 0.0]]})
    assert reply["accepted"]
    assert rig.send({"type": "mode", "mode": "PATH"})["accepted"]
    rig.run(0.5)
    # the guidance's speed profile: up from rest at its acceleration limit (0.5 m/s^2) ...
    assert rig.rover.command.speed_m_s == pytest.approx(0.25, abs=0.02)
    rig.run(2.0)
    assert rig.rover.command.speed_m_s == pytest.approx(1.0)  # ... to the segment's speed
    telemetry = json.loads(rig.link.telemetry[-1])
    assert telemetry["mode"] == "PATH" and telemetry["schema"] == 1
    status = json.loads(rig.link.status[-1])
    assert status["rover"] == "max1" and "commands_accepted" in status["counters"]


def test_nonfinite_sample_never_reaches_the_pulses() -> None:
    rig = Rig()
    rig.send({"type": "arm"})
    rig.send({"type": "mode", "mode": "AUTO"})
    rig.nav.set(v_north_m_s=math.nan)
    rig.send({"type": "heartbeat"})
    assert "non-finite" in rig.rover.nav_fault
    assert rig.rover.mode is Mode.HOLD
    assert set(rig.last_pulses().values()) == {NEUTRAL_US}


def test_every_failsafe_hold_keeps_its_reason_until_the_next_mode_change() -> None:
    rig = Rig()
    rig.send({"type": "arm"})
    rig.send({"type": "mode", "mode": "AUTO"})
    rig.send({"type": "drive", "speed_m_s": 1.0, "heading_rad": 0.0})
    rig.time_to(lambda: rig.rover.mode is Mode.HOLD, 1.0)  # the command timeout
    rig.run(0.5)
    telemetry = json.loads(rig.link.telemetry[-1])
    (held,) = [f for f in telemetry["failsafes"] if "command stream stale" in f]
    assert held.startswith("in HOLD after: ")
    # a NAV420 fault that clears: reported as current while it lasts, then as the cause
    rig.send({"type": "mode", "mode": "AUTO"})
    assert rig.rover.failsafes == []
    rig.nav.silent = True
    rig.time_to(lambda: rig.rover.mode is Mode.HOLD, 1.0)
    assert any(f.startswith("nav420: stale") for f in rig.rover.failsafes)
    rig.nav.silent = False
    rig.run(0.2)
    assert not any(f.startswith("nav420") for f in rig.rover.failsafes)
    assert any(f.startswith("in HOLD after: nav420: stale") for f in rig.rover.failsafes)
    rig.send({"type": "mode", "mode": "HOLD"})  # still HOLD: no mode change, the cause stays
    rig.send({"type": "mode", "mode": "AUTO"})
    assert rig.rover.failsafes == []


def test_arming_after_an_estop_does_not_drive_on_the_interrupted_drive() -> None:
    """ESTOP mid-drive, reset, arm: HOLD must not step the controller from the references of
    the drive the ESTOP cut, or the rover, at rest, drives off (0.7 m on the HIL)."""
    rig = Rig()
    assert rig.send({"type": "arm"})["accepted"]
    assert rig.send({"type": "mode", "mode": "AUTO"})["accepted"]
    for _ in range(5):  # streamed, as an operator does (0.5 s of silence is a failsafe)
        assert rig.send({"type": "drive", "speed_m_s": 1.0, "heading_rad": 0.5})["accepted"]
        rig.run(0.2)  # the fake rover stays at rest: the speed reference rises towards 1 m/s
    driving = rig.rover.mode  # (each mode read into a name of its own: mypy narrows)
    assert driving is Mode.AUTO and rig.last_pulses()[0] > NEUTRAL_US
    assert rig.send({"type": "estop"})["accepted"]
    assert rig.send({"type": "reset"})["accepted"]
    reset_to = rig.rover.mode
    assert reset_to is Mode.DISARMED
    before = len(rig.servo.written)
    assert rig.send({"type": "arm"})["accepted"]
    armed_in = rig.rover.mode
    assert armed_in is Mode.HOLD
    rig.run(1.0)
    # at rest when armed: neutral from the first tick in HOLD, on every channel
    after_arm = rig.servo.written[before:]
    assert after_arm and all(set(p.values()) == {NEUTRAL_US} for p in after_arm), after_arm[:3]
    assert rig.rover.hold_stopped


def test_a_steering_delay_in_use_is_in_the_status_and_the_log() -> None:
    rig = Rig()
    rig.run(0.2)
    assert json.loads(rig.link.status[-1])["adaptation"]["steering_delay_s"] == 0.0
    # what the yaw estimator's delay search concludes from a late steering
    # (tests/test_estimator.py finds it from data); here set, to see it told
    search = rig.rover.controller.est_yaw._search
    assert search is not None
    with structlog.testing.capture_logs() as logs:
        search.delay_s = 0.13
        rig.run(1.5)
    told = [entry for entry in logs if entry["event"].startswith("steering delay")]
    assert len(told) == 1 and told[0]["steering_delay_s"] == 0.13
    assert told[0]["log_level"] == "warning"
    assert json.loads(rig.link.status[-1])["adaptation"]["steering_delay_s"] == 0.13


def test_a_change_of_the_speed_plant_is_in_the_status_and_the_log() -> None:
    rig = Rig()
    rig.run(0.2)
    assert json.loads(rig.link.status[-1])["adaptation"]["speed_changes"] == 0
    # what the speed estimator's change detector concludes from a jump in its innovations
    # (tests/test_estimator.py sees one from data); here set, to see it told
    with structlog.testing.capture_logs() as logs:
        rig.rover.controller.est_speed.changes = 1
        rig.run(1.5)
    told = [entry for entry in logs if entry["event"].startswith("speed plant changed")]
    assert len(told) == 1 and told[0]["speed_changes"] == 1
    assert told[0]["log_level"] == "warning"
    assert json.loads(rig.link.status[-1])["adaptation"]["speed_changes"] == 1
