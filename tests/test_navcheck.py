"""Plausibility of NAV420 data: three attacks in a closed loop, each shown to
do its harm without the checks (so the test can fail) and to be refused with them; no
refusal of honest data from the noisy sensor model; the pure checker on its own."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from roverd.config import RoverConfig
from roverd.drivers.nav420 import Nav420Status, NavSample
from roverd.drivers.nav440 import Nav440Status
from roverd.geodesy import from_local
from roverd.loop.navcheck import NavLimits, NavPlausibility
from roverd.loop.rover import Rover
from roverd.messages import Mode
from roverd.sim.scenario import load_scenario
from tools.dev.nav_attacks import (
    UNCHECKED,
    ClosedLoop,
    _attacked,
    flipping_heading,
    heading_creep,
    jump_637_km,
    position_creep,
    yaw_rate_11,
)
from tools.dev.nav_consistency import SUITE, forged, honest_stream, judge
from tools.dev.nav_consistency import heading_creep as creep_heading
from tools.dev.nav_consistency import position_creep as creep_position

from .fakes import ORIGIN, FakeServo


def test_a_yaw_rate_of_11_rad_s_is_refused_not_steered_on() -> None:
    unchecked = _attacked(UNCHECKED, yaw_rate_11)
    assert max(t["steer"] for t in unchecked.during(unchecked.start)) > 0.4  # full lock, 0.45

    loop = _attacked(None, yaw_rate_11)
    window = loop.during(loop.start)
    before = loop.trace[loop.start - 1]["steer"]
    assert max(t["steer"] for t in window) <= before + 0.01  # held, then neutral
    assert loop.rover.mode is Mode.HOLD
    assert any("implausible" in f and "yaw rate" in f for f in loop.rover.failsafes)
    hold_at = next(i for i, t in enumerate(window) if t["hold"])
    assert hold_at <= loop.cfg.nav420.plausibility.max_refused
    assert loop.rover.counters.nav_samples_refused == 200


def test_a_637_km_position_jump_is_refused() -> None:
    unchecked = _attacked(UNCHECKED, jump_637_km)
    assert max(t["north"] for t in unchecked.during(unchecked.start)) > 600_000.0

    loop = _attacked(None, jump_637_km)
    norths = [t["north"] for t in loop.during(loop.start) if math.isfinite(t["north"])]
    assert max(norths) < 20.0  # the state never took the jump (5 s at 1.5 m/s before it)
    assert loop.rover.mode is Mode.HOLD
    assert any("implausible" in f and "position" in f for f in loop.rover.failsafes)
    again = loop.send({"type": "mode", "mode": "PATH"})  # armed (HOLD): the fault stays
    assert not again["accepted"] and "implausible" in again["reason"]
    # the way back: disarm, and after reanchor_after_s the new track is the reference
    assert loop.send({"type": "disarm"})["accepted"]
    loop.run(2.5)
    assert loop.rover.navcheck.reanchors == 1 and not loop.rover.nav_fault
    assert loop.send({"type": "arm"})["accepted"]
    assert loop.send({"type": "mode", "mode": "AUTO"})["accepted"]


def test_a_heading_that_flips_every_packet_is_refused_and_throttle_stays() -> None:
    unchecked = _attacked(UNCHECKED, flipping_heading)
    cruise = unchecked.trace[unchecked.start - 1]
    # the measured speed flips sign with the heading: the speed loop pushes the throttle up
    # (0.50 -> 0.54 with the margin-designed speed loop) and the heading loop steers (0.24
    # rad in 1 s: arming at rest does not step the controller in HOLD, so the network has
    # not adapted at a standstill before the drive; four times the checked loop's 0.05)
    window = unchecked.during(unchecked.start)
    assert max(t["throttle"] for t in window) > cruise["throttle"] + 0.03
    assert max(t["steer"] for t in window) > 0.2

    loop = _attacked(None, flipping_heading)
    before = loop.trace[loop.start - 1]
    window = loop.during(loop.start)
    # the throttle rises +0.0107 with the composite estimator; a likely cause of the rise,
    # not isolated: a refused sample between two accepted ones makes the estimator's speed
    # difference span two ticks (the controller is not stepped then). Still well below the
    # unchecked surge above (> +0.03)
    assert max(t["throttle"] for t in window) <= before["throttle"] + 0.015
    assert max(t["steer"] for t in window) < 0.05  # HOLD keeps its heading: small corrections
    assert loop.rover.mode is Mode.HOLD
    assert any("implausible" in f and "heading" in f for f in loop.rover.failsafes)
    # half the packets were the honest ones and were accepted
    assert loop.rover.counters.nav_samples_refused <= 110


def _hold_after_s(loop: ClosedLoop) -> float:
    window = loop.during(loop.start)
    return (next(i for i, t in enumerate(window) if t["hold"]) + 1) * 0.01


def test_a_heading_creeping_0_04_rad_a_packet_is_refused_within_half_a_second() -> None:
    """Each packet's step is within the 0.05 rad tolerance; unchecked, the sum steers to
    full lock and opens the throttle."""
    unchecked = _attacked(UNCHECKED, heading_creep)
    window = unchecked.during(unchecked.start)
    assert max(t["steer"] for t in window) > 0.4 and unchecked.rover.mode is Mode.PATH

    loop = _attacked(None, heading_creep)
    assert loop.rover.mode is Mode.HOLD
    assert _hold_after_s(loop) <= 0.5
    assert any("implausible" in f and "heading drifted" in f for f in loop.rover.failsafes)
    # the few forged packets accepted before the sum passed the threshold (0.1 rad and more)
    assert max(t["steer"] for t in loop.during(loop.start)) < 0.2


def test_a_position_creeping_9_m_a_packet_is_refused_within_half_a_second() -> None:
    unchecked = _attacked(UNCHECKED, position_creep)
    assert max(t["east"] for t in unchecked.during(unchecked.start)) > 1000.0

    loop = _attacked(None, position_creep)
    assert loop.rover.mode is Mode.HOLD
    assert _hold_after_s(loop) <= 0.5
    assert any("implausible" in f and "position" in f for f in loop.rover.failsafes)
    easts = [t["east"] for t in loop.during(loop.start) if math.isfinite(t["east"])]
    assert max(easts, default=0.0) < 10.0  # the state took at most the first forged step


def test_one_outlier_is_refused_held_and_adapts_nothing_without_a_failsafe() -> None:
    loop = ClosedLoop()
    assert loop.send({"type": "arm"})["accepted"]
    assert loop.send({"type": "mode", "mode": "AUTO"})["accepted"]
    loop.send({"type": "drive", "speed_m_s": 1.5, "heading_rad": 0.3})
    loop.run(4.0)
    ctl = loop.rover.controller
    assert ctl.adapting
    weights = (ctl.nn_speed.weight_norm, ctl.nn_yaw.weight_norm)
    outputs = loop.rover.outputs
    loop.attack = yaw_rate_11
    loop.run(0.01)  # one bad packet
    assert loop.rover.counters.nav_samples_refused == 1
    assert (ctl.nn_speed.weight_norm, ctl.nn_yaw.weight_norm) == weights  # frozen
    assert loop.rover.outputs == outputs  # held
    loop.attack = None
    loop.run(1.0)
    assert (ctl.nn_speed.weight_norm, ctl.nn_yaw.weight_norm) != weights  # learning again
    assert loop.rover.mode is Mode.AUTO and not loop.rover.failsafes


@pytest.mark.parametrize("seed", [1, 2])
def test_honest_noisy_driving_is_never_refused(seed: int) -> None:
    """Ten seconds of a path with turns, the NAV420's noise and quantisation: no refusal."""
    loop = ClosedLoop(seed=seed)
    loop.drive_path()
    loop.run(45.0)  # the corner at 60 m, at 1.5 m/s
    assert loop.rover.counters.nav_samples_refused == 0
    assert not loop.rover.failsafes
    assert max(t["steer"] for t in loop.trace) > 0.1  # it did turn


# -- the pure checker -------------------------------------------------------------------


def _s(
    heading: float = 0.0, r: float = 0.0, vn: float = 1.0, north: float = 0.0, ms: int = 0
) -> NavSample:
    lat, lon = from_local(north, 0.0, *ORIGIN)
    return NavSample(
        0.0, 0.0, heading, 0.0, 0.0, r, vn, 0.0, 0.0, lon, lat, 0.0, ms & 0xFFFF, Nav420Status(0)
    )


def test_each_check_refuses_and_counts() -> None:
    check = NavPlausibility(NavLimits())
    assert check.check(_s(), 0.0).accepted
    cases = {
        "speed": _s(vn=7.0, ms=10),
        "yaw_rate": _s(r=-6.5, ms=10),
        "accel": _s(vn=2.0, ms=10),  # 1 m/s in 10 ms: 100 m/s^2
        "yaw_accel": _s(r=1.5, heading=0.0075, ms=10),
        "heading": _s(heading=0.2, ms=10),
        "position": _s(north=11.0, ms=10),
    }
    for name, sample in cases.items():
        verdict = check.check(sample, 0.01)
        assert not verdict.accepted and verdict.check == name, (name, verdict)
    assert check.refused == 6 and set(check.refused_by) == set(cases)
    # the reference did not move: a plausible successor of the first sample is accepted
    assert check.check(_s(north=0.02, ms=20), 0.02).accepted


def test_window_makes_the_fault_and_it_clears() -> None:
    lim = NavLimits()
    check = NavPlausibility(lim)
    check.check(_s(), 0.0)
    t = 0.0
    for k in range(1, lim.max_refused):
        t = k * 0.01
        check.check(_s(heading=3.0, ms=k * 10), t)
    assert check.fault(t) == ""  # one short of the limit
    t += 0.01
    check.check(_s(heading=3.0, ms=500), t)
    assert "5 samples refused in 1 s" in check.fault(t)
    assert check.fault(t + lim.window_s + 0.01) == ""


def test_persistent_refusal_reanchors_only_when_disarmed_a_gap_always() -> None:
    check = NavPlausibility(NavLimits())
    check.check(_s(north=0.0), 0.0)
    # a jumped track, refused sample after sample for 2 s while armed: never accepted
    for k in range(1, 201):
        assert not check.check(_s(north=50.0, ms=10 * k), 0.01 * k, may_reanchor=False).accepted
    # disarmed: more than 1 s after the last accepted sample, the track is the reference
    assert check.check(_s(north=50.0, ms=2010), 2.01, may_reanchor=True).accepted
    assert check.reanchors == 1
    assert check.check(_s(north=50.01, ms=2020), 2.02, may_reanchor=False).accepted
    # no data at all for over 1 s (an unplugged port): the next sample starts over
    assert check.check(_s(north=80.0, ms=4000), 4.0, may_reanchor=False).accepted
    assert check.reanchors == 2


def test_sensor_time_serves_batched_samples_but_cannot_stretch_the_allowance() -> None:
    check = NavPlausibility(NavLimits())
    check.check(_s(r=1.0), 0.0)
    # two samples read in one batch (same host time): the sensor's 10 ms interval is used
    assert check.check(_s(r=1.0, heading=0.01, ms=10), 0.01).accepted
    assert check.check(_s(r=1.0, heading=0.02, ms=20), 0.01).accepted
    # a forged time stamp 10 s on does not buy 10 s of allowed heading change
    assert not check.check(_s(r=1.0, heading=2.0, ms=10_020), 0.02).accepted


def test_nav440_bit_status_maps_to_the_invalid_solution_fault() -> None:
    from .fakes import FakeNav  # noqa: PLC0415

    cfg = RoverConfig.model_validate({"nav420": {"framing": "nav440"}})
    nav = FakeNav()
    rover = Rover(cfg, nav, FakeServo(), None)
    rover.tick(1.0)
    assert rover.nav_fault == ""
    for raw, names in ((1 << 11, "softwareStatus"), (1 << 0, "masterFail"), (1 << 3, "software")):
        nav.set(status=Nav440Status(raw))
        rover.tick(1.01)
        assert rover.nav_fault.startswith("nav420: invalid solution") and names in rover.nav_fault
    # hardware status (no DGPS, 1PPS unlocked) alone is not "no solution"
    nav.set(status=Nav440Status(1 << 9))
    rover.tick(1.02)
    assert rover.nav_fault == ""


# -- the windowed consistency check -----------------------------------------------------


@pytest.mark.parametrize("creep", [creep_heading, creep_position])
def test_the_window_refuses_a_creep_each_packet_of_which_passes(creep: object) -> None:
    caught = forged(creep, NavLimits())  # type: ignore[arg-type]
    assert caught.first_refusal_s is not None and caught.first_refusal_s <= 0.1
    assert caught.failsafe_s is not None and caught.failsafe_s <= 0.5
    assert "drifted" in caught.reason
    # the same creep without the window (its thresholds out of reach) is never refused
    off = NavLimits(heading_consistency_rad=1e9, position_consistency_m=1e12)
    assert forged(creep, off).first_refusal_s is None  # type: ignore[arg-type]


def test_a_drift_within_the_sensors_own_is_accepted() -> None:
    """A heading 0.0005 rad a packet (0.05 rad/s, the yaw-rate bias allowed) off the rate:
    the limit of the check, documented, not a forgery it can tell."""
    check = NavPlausibility(NavLimits())
    for k in range(500):
        assert check.check(_s(heading=0.0005 * k, north=0.01 * k, ms=10 * k), 0.01 * k).accepted


def test_a_gap_in_a_hard_turn_is_not_a_drift() -> None:
    """0.3 s without a sample while the yaw rate swings from 0 to 4 rad/s: the trapezoid
    over the gap misses by up to a_r dt^2 / 4, which the window allows as the packet does."""
    check = NavPlausibility(NavLimits())
    for k in range(100):
        assert check.check(_s(north=0.01 * k, ms=10 * k), 0.01 * k).accepted
    # during the gap the rate rose at 38 rad/s^2 for 0.1 s and held 3.8: 0.19 + 0.76 rad
    heading = 0.5 * 3.8 * 0.1 + 3.8 * 0.2
    assert check.check(_s(heading=heading, r=3.8, north=1.3, ms=1290), 1.29).accepted
    for k in range(1, 50):
        sample = _s(heading=heading + 3.8 * 0.01 * k, r=3.8, north=1.3, ms=1290 + 10 * k)
        assert check.check(sample, 1.29 + 0.01 * k).accepted, k


SCENARIOS = sorted(SUITE.glob("*.toml"))


@pytest.mark.slow
@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_honest_suite_scenarios_are_never_refused(path: Path) -> None:
    """Each suite scenario as driven in the simulator, through its noise model, GPS updates
    and the real NAV420 codec: not one sample refused, every drift under 0.9 of its
    threshold."""
    scenario = load_scenario(path)
    if scenario.open_loop:
        pytest.skip("open loop")
    if scenario.plant.kind == "mujoco":
        pytest.importorskip("mujoco")
    outcome = judge(honest_stream(scenario), NavLimits())
    assert outcome.refused == 0, outcome.reasons
    assert outcome.heading_share < 0.9 and outcome.position_share < 0.9, outcome
