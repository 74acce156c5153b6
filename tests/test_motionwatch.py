"""The uncommanded-motion failsafe: a rover that moves while its outputs say stand still is
stopped (ESTOP, no throttle pulses) and says why, until reset; a coasting rover never is."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from roverd.config import RoverConfig
from roverd.loop.motionwatch import UNCOMMANDED_MOTION, MotionWatch
from roverd.messages import Mode
from roverd.sim.runner import ControllerKind, run_scenario
from roverd.sim.scenario import FaultKind, FaultSpec, load_scenario

from .fakes import nav_sample
from .test_attacks import wait_for as wait_until
from .test_rover import Rig

ROOT = Path(__file__).resolve().parents[1]


def _watch() -> MotionWatch:
    return MotionWatch(speed_m_s=0.1, yaw_rate_rad_s=0.1, time_s=0.3, coast_s=2.5)


def test_a_rover_coasting_down_from_speed_is_not_a_fault() -> None:
    watch = _watch()
    for k in range(1000):  # 1.5 m/s and 0.5 rad/s decaying as a rover with Kdv 0.8 does
        t = k * 0.01
        decay = math.exp(-0.8 * t)
        assert watch.update(True, 1.5 * decay + 0.05, 0.5 * decay, t) == ""


def test_motion_beyond_the_envelope_for_long_enough_is_latched_with_its_figures() -> None:
    watch = _watch()
    t = 0.0
    for _ in range(100):  # at rest
        assert watch.update(True, 0.0, 0.0, t) == ""
        t += 0.01
    for k in range(40):  # a stuck drive: 0.2 m/s
        fault = watch.update(True, 0.2, 0.0, t)
        assert bool(fault) == (k >= 30)  # 0.3 s on end
        t += 0.01
    assert fault.startswith(UNCOMMANDED_MOTION) and "0.20 m/s" in fault
    assert watch.update(False, 0.0, 0.0, t) == fault  # latched, whatever comes next
    watch.clear()
    assert watch.update(True, 0.0, 0.0, t) == ""


def test_turning_on_the_spot_counts_and_a_short_excursion_does_not() -> None:
    watch = _watch()
    t = 0.0
    for k in range(200):
        r = 0.3 if 50 <= k < 70 else 0.0  # 0.2 s beyond: shorter than time_s
        assert watch.update(True, 0.0, r, t) == ""
        t += 0.01
    for _ in range(40):
        fault = watch.update(True, 0.0, -0.3, t)
        t += 0.01
    assert "0.30 rad/s" in fault


def test_leaving_standstill_restarts_the_envelope() -> None:
    watch = _watch()
    assert watch.update(True, 0.0, 0.0, 0.0) == ""
    for k in range(100):  # driving (not standing): anything goes
        assert watch.update(False, 1.5, 0.3, 0.01 * (k + 1)) == ""
    for k in range(100):  # then standing from 1.5 m/s: the envelope starts there
        assert watch.update(True, 1.5 * math.exp(-0.8 * 0.01 * k), 0.0, 1.01 + 0.01 * k) == ""


def _stuck_rig() -> Rig:
    rig = Rig(failsafe={"uncommanded_motion": True})
    assert rig.send({"type": "arm"})["accepted"]
    rig.run(1.0)
    assert rig.rover.mode is Mode.HOLD and rig.rover.hold.stopped
    return rig


def test_the_daemon_stops_throttle_pulses_and_says_why_until_reset() -> None:
    rig = _stuck_rig()
    throttles = [cal.channel for cal in rig.rover.cals[:2]]
    steering = [cal.channel for cal in rig.rover.cals[2:]]
    assert all(rig.last_pulses()[ch] > 0 for ch in throttles)
    rig.nav.sample = nav_sample(speed=0.3)  # the rover moves on its own in HOLD
    waited = rig.time_to(lambda: rig.rover.mode is Mode.ESTOP, 2.0)
    assert 0.3 <= waited <= 0.6
    assert any(f.startswith(UNCOMMANDED_MOTION) for f in rig.rover.failsafes)
    rig.run(0.5)
    pulses = rig.last_pulses()
    assert all(pulses[ch] == 0 for ch in throttles)  # no pulses: the drives' own failsafe
    assert all(pulses[ch] > 0 for ch in steering)  # steering still held centred
    assert not rig.send({"type": "arm"})["accepted"]  # latched
    rig.nav.sample = nav_sample(speed=0.0)  # stopped by its drives' loss of signal
    assert rig.send({"type": "reset"})["accepted"]
    rig.run(0.2)
    assert rig.rover.mode is Mode.DISARMED
    assert not any(f.startswith(UNCOMMANDED_MOTION) for f in rig.rover.failsafes)
    assert all(rig.last_pulses()[ch] > 0 for ch in throttles)
    assert rig.send({"type": "arm"})["accepted"]


def test_the_failsafe_is_in_telemetry_and_status() -> None:
    rig = _stuck_rig()
    rig.nav.sample = nav_sample(speed=0.4)
    rig.time_to(lambda: rig.rover.mode is Mode.ESTOP, 2.0)
    rig.run(0.3)
    telemetry = rig.rover.reporter.telemetry(rig.t)
    assert any(f.startswith(UNCOMMANDED_MOTION) for f in telemetry.failsafes)


@pytest.mark.parametrize("plant", ["nonlinear", "mujoco"])
@pytest.mark.parametrize("kind", list(ControllerKind))
def test_a_stuck_throttle_is_stopped_after_the_path_ends(plant: str, kind: ControllerKind) -> None:
    """The suite's stuck throttle: once HOLD writes neutral the stuck drive pushes on, and
    the failsafe stops it; without it the rover drives on."""
    if plant == "mujoco":
        pytest.importorskip("mujoco")
    scenario = load_scenario(ROOT / f"config/scenarios/suite/throttle-stuck-{plant}.toml")
    metrics = run_scenario(scenario, kind).metrics
    hold_entry_s = scenario.duration_s - metrics["standstill_s"]
    assert metrics["uncommanded_motion"].startswith(UNCOMMANDED_MOTION)
    assert 0.0 < metrics["uncommanded_motion_s"] - hold_entry_s < 6.0
    assert metrics["drift_after_failsafe_m"] < 0.5
    assert metrics["standstill_drift_m"] < 1.5
    unwatched = run_scenario(
        scenario, kind, rover=_rover_without_the_watch(), window_s=100.0
    ).metrics
    assert unwatched["uncommanded_motion_s"] is None
    assert unwatched["standstill_drift_m"] > 3.0 * metrics["standstill_drift_m"]


def test_no_fault_no_failsafe() -> None:
    scenario = load_scenario(ROOT / "config/scenarios/suite/throttle-stuck-nonlinear.toml")
    metrics = run_scenario(scenario.without_faults(), ControllerKind.ADAPTIVE).metrics
    assert metrics["uncommanded_motion_s"] is None and metrics["drift_after_failsafe_m"] == 0.0


def _rover_without_the_watch() -> RoverConfig:
    return RoverConfig.model_validate(
        {"security": {"mode": "none"}, "failsafe": {"uncommanded_motion": False}}
    )


def test_a_stuck_drive_on_the_fake_rover_is_stopped_end_to_end(tmp_path: Path) -> None:
    """The daemon on the HIL rig, disarmed, its front drive stuck at 0.4 from the start:
    the rover creeps off, the daemon latches ESTOP and stops the throttle pulses, and the
    drive's loss of signal stops the rover."""
    from roverd.tools.hil import default_scenario  # noqa: PLC0415

    from .daemons import hil_daemon  # noqa: PLC0415

    base = default_scenario()
    stuck = base.model_copy(
        update={
            "faults": [
                FaultSpec(at_s=0.0, kind=FaultKind.STUCK, channel="throttle_front", value=0.4)
            ]
        }
    )
    with hil_daemon(tmp_path, scenario=stuck) as run:
        rig = run.rig
        throttle = rig.cals[0].channel
        assert wait_until(lambda: "uncommanded motion" in run.log(), 20.0), run.log()
        assert wait_until(lambda: rig.fake_maestro.pulse_us(throttle) == 0.0, 2.0)
        assert wait_until(lambda: abs(rig.plant.state[2]) < 0.02, 10.0)
        moved = float(np.hypot(rig.plant.state[0], rig.plant.state[1]))
        assert moved < 1.0, moved
        assert rig.fake_maestro.pulse_us(rig.cals[2].channel) > 0.0  # steering held


def test_hold_stopped_is_true_in_hold_at_rest_only() -> None:
    """Telemetry's hold_stopped means what the protocol says: in HOLD, come to rest."""
    rig = Rig()
    assert _mode(rig) is Mode.DISARMED and not _stopped(rig)
    assert rig.send({"type": "arm"})["accepted"]
    rig.run(1.0)
    assert _mode(rig) is Mode.HOLD and _stopped(rig)
    assert rig.rover.reporter.telemetry(rig.t).hold_stopped
    assert rig.send({"type": "mode", "mode": "AUTO"})["accepted"]
    rig.nav.sample = nav_sample(speed=0.9)
    for _ in range(20):
        assert rig.send({"type": "drive", "speed_m_s": 0.9, "heading_rad": 0.0})["accepted"]
        assert _mode(rig) is Mode.AUTO and not _stopped(rig)
    assert not rig.rover.reporter.telemetry(rig.t).hold_stopped


def _mode(rig: Rig) -> Mode:  # (read afresh each time: mypy would narrow the property)
    return rig.rover.mode


def _stopped(rig: Rig) -> bool:
    return rig.rover.hold_stopped
