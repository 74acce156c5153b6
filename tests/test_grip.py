"""The grip observer and the speed profiles it drives: slides seen, grip planned for, found again.

The closed loops run the suite's grip-loss scenario on the nonlinear plant (tyre grip
down to 0.012 g from 60 s) with and without the observer.
"""

from __future__ import annotations

import json
import math
from pathlib import Path as FilePath

import numpy as np
import pytest
import structlog

from roverd.control.grip import MIN_GRIP_M_S2, MIN_SLIDE_SPEED_M_S, GripObserver
from roverd.control.guidance import (
    Path,
    densify,
    fillet_corners,
    path_profile,
    rounded_rectangle,
)
from roverd.control.params import GuidanceConfig, ReferenceConfig
from roverd.control.paths import GRIP_LEVEL_RATIO, MIN_PLANNED_GRIP_M_S2, grip_levels
from roverd.sim.runner import ControllerKind, run_scenario
from roverd.sim.scenario import load_scenario
from tests.test_rover import Rig

CFG = GuidanceConfig()
DT = 0.01
SUITE = FilePath(__file__).resolve().parent.parent / "config" / "scenarios" / "suite"


def _drive(
    observer: GripObserver, seconds: float, speed: float, yaw_rate: float, error: float
) -> float:
    planned = math.inf
    for _ in range(round(seconds / DT)):
        planned = observer.update(speed, yaw_rate, error, DT)
    return planned


def _sliding(observer: GripObserver) -> bool:
    """Read anew (an assert on the attribute would narrow it for the rest of a test)."""
    return observer.sliding


def test_a_heading_error_under_the_threshold_is_never_a_slide() -> None:
    observer = GripObserver(CFG)
    held = 0.99 * CFG.slide_heading_error_rad
    assert _drive(observer, 30.0, 1.0, 0.3, held) == math.inf
    assert observer.slides == 0


def test_an_error_shorter_than_slide_s_is_not_a_slide_and_a_held_one_is_one() -> None:
    observer = GripObserver(CFG)
    error = 2.0 * CFG.slide_heading_error_rad
    _drive(observer, 5.0, 0.8, 0.15, 0.0)  # a corner at 0.12 m/s^2
    for _ in range(3):  # each break starts the count again
        _drive(observer, 0.8 * CFG.slide_s, 0.8, 0.15, error)
        _drive(observer, 0.05, 0.8, 0.15, 0.0)
    assert observer.slides == 0
    planned = _drive(observer, 3.0 * CFG.slide_s, 0.8, 0.15, error)
    assert observer.slides == 1  # one slide, however long it lasts
    assert observer.grip_m_s2 == pytest.approx(0.8 * 0.15, rel=0.01)
    assert planned == pytest.approx(CFG.grip_margin * 0.8 * 0.15, rel=0.01)


def test_the_grip_is_the_most_reached_in_the_seconds_before_the_slide() -> None:
    """The yaw rate falls as the slide goes on (the rover spins out of the turn): the
    lateral acceleration reached before it is the grip, not what is left at the end."""
    observer = GripObserver(CFG)
    _drive(observer, 5.0, 1.0, 0.2, 0.0)
    _drive(observer, 2.0 * CFG.slide_s, 1.0, 0.05, 0.3)
    assert 0.15 < observer.grip_m_s2 <= 0.2


def test_without_a_slide_the_figure_doubles_every_recovery_time_then_is_released() -> None:
    observer = GripObserver(CFG)
    _drive(observer, 5.0, 1.0, 0.1, 0.0)
    _drive(observer, 1.0, 1.0, 0.1, 0.5)
    slid = observer.grip_m_s2
    _drive(observer, CFG.grip_recovery_s, 1.0, 0.0, 0.0)
    assert observer.grip_m_s2 == pytest.approx(2.0 * slid, rel=0.01)
    doublings = math.log2(CFG.lateral_accel_limit_m_s2 / (CFG.grip_margin * slid))
    _drive(observer, (doublings - 1.0) * CFG.grip_recovery_s - 1.0, 1.0, 0.0, 0.0)
    assert observer.planned_m_s2 < CFG.lateral_accel_limit_m_s2
    _drive(observer, 2.0, 1.0, 0.0, 0.0)
    assert observer.planned_m_s2 == math.inf
    assert observer.slides == 1


def test_a_slide_that_reached_nothing_plans_for_the_floor_not_for_nothing() -> None:
    observer = GripObserver(CFG)
    _drive(observer, 2.0, MIN_SLIDE_SPEED_M_S, 0.0, 0.5)
    assert observer.slides == 1
    assert observer.grip_m_s2 == MIN_GRIP_M_S2


def test_below_the_slide_speed_a_heading_held_off_is_no_slide() -> None:
    """A start from rest toward a path to one side: the steering's geometry, not grip."""
    observer = GripObserver(CFG)
    assert _drive(observer, 10.0, 0.99 * MIN_SLIDE_SPEED_M_S, 0.3, 0.5) == math.inf
    assert observer.slides == 0


def test_a_dip_of_a_tick_does_not_end_a_slide_nor_start_another() -> None:
    observer = GripObserver(CFG)
    _drive(observer, 2.0, 1.0, 0.1, 0.0)
    for _ in range(10):
        _drive(observer, 1.0, 1.0, 0.1, 0.5)
        _drive(observer, DT, 1.0, 0.1, 0.0)
    assert observer.slides == 1


def test_a_stalled_tick_is_not_a_slide() -> None:
    observer = GripObserver(CFG)
    _drive(observer, 2.0, 1.0, 0.1, 0.0)
    observer.update(1.0, 0.1, 0.5, 2.0 * CFG.slide_s)  # the loop stalled a second
    assert observer.slides == 0


def test_a_long_slide_keeps_what_it_reached_and_ends_when_the_heading_is_back() -> None:
    """The rover slows below the slide speed while its heading is still off: the slide
    goes on, and its figure does not decay with the rover's lateral acceleration."""
    observer = GripObserver(CFG)
    _drive(observer, 5.0, 1.0, 0.15, 0.0)
    _drive(observer, 1.0, 1.0, 0.15, 0.3)
    reached = observer.grip_m_s2
    _drive(observer, 30.0, 0.3, 0.0, 0.3)  # slow, not turning, heading still off
    assert observer.sliding and observer.slides == 1
    assert observer.grip_m_s2 == reached
    _drive(observer, CFG.slide_s + 0.1, 0.3, 0.0, 0.0)
    assert not _sliding(observer) and observer.grip_m_s2 > reached  # growing again


def test_each_slide_after_the_first_halves_the_rate_the_figure_grows_at() -> None:
    observer = GripObserver(CFG)
    growth = []
    for _ in range(3):
        _drive(observer, 2.0, 1.0, 0.1, 0.0)
        _drive(observer, 1.0, 1.0, 0.1, 0.5)
        _drive(observer, CFG.slide_s + 0.01, 0.0, 0.0, 0.0)  # the slide ends
        before = observer.grip_m_s2
        _drive(observer, 10.0, 0.0, 0.0, 0.0)
        growth.append(math.log2(observer.grip_m_s2 / before))
    assert observer.slides == 3
    assert growth[0] == pytest.approx(10.0 / CFG.grip_recovery_s, rel=1e-6)
    assert growth[1] == pytest.approx(growth[0] / 2.0, rel=1e-6)
    assert growth[2] == pytest.approx(growth[0] / 4.0, rel=1e-6)
    observer.reset()
    _drive(observer, 2.0, 1.0, 0.1, 0.5)
    _drive(observer, CFG.slide_s + 0.01, 0.0, 0.0, 0.0)
    before = observer.grip_m_s2
    _drive(observer, 10.0, 0.0, 0.0, 0.0)
    assert math.log2(observer.grip_m_s2 / before) == pytest.approx(growth[0], rel=1e-6)


def test_a_non_finite_sample_does_not_poison_the_figure() -> None:
    observer = GripObserver(CFG)
    _drive(observer, 2.0, 1.0, 0.1, 0.0)
    for bad in (math.nan, math.inf):
        observer.update(bad, 0.1, 0.0, DT)
        observer.update(1.0, bad, math.nan, DT)
    _drive(observer, 1.0, 1.0, 0.1, 0.5)
    assert observer.grip_m_s2 == pytest.approx(0.1, rel=0.01)


def test_a_second_slide_never_raises_the_figure() -> None:
    observer = GripObserver(CFG)
    _drive(observer, 5.0, 1.0, 0.1, 0.0)
    _drive(observer, 1.0, 1.0, 0.1, 0.5)
    first = observer.grip_m_s2
    _drive(observer, 5.0, 1.0, 0.3, 0.0)  # more reached than the slide gave, then a slide
    _drive(observer, 1.0, 1.0, 0.3, 0.5)
    assert observer.slides == 2
    assert first < observer.grip_m_s2 <= first * 2.0 ** (6.0 / CFG.grip_recovery_s) * 1.001


def test_the_levels_are_half_octaves_from_the_limit_to_the_floor() -> None:
    levels = grip_levels(CFG)
    assert levels[0] == CFG.lateral_accel_limit_m_s2
    assert levels[-1] >= MIN_PLANNED_GRIP_M_S2 > levels[-1] * GRIP_LEVEL_RATIO
    assert np.allclose(np.diff(np.log(levels)), math.log(GRIP_LEVEL_RATIO))


def test_each_slippery_profile_keeps_its_lateral_acceleration_and_a_turn_in_hand() -> None:
    path = densify(fillet_corners(rounded_rectangle(30.0, 15.0, 4.0, 1.5, 0.8), 2.0))
    profile = path_profile(path, CFG, ReferenceConfig().turn_rate_limit_rad_s)
    bend = profile.smoothed_curvature_1_m
    levels = grip_levels(CFG)
    assert len(profile.slippery_speed_m_s) == len(levels) - 1
    slower = profile.speed_m_s
    for level, speed in zip(levels[1:], profile.slippery_speed_m_s, strict=True):
        assert (speed**2 * bend).max() <= level * (1 + 1e-9)
        assert speed.max() <= level / CFG.turn_reserve_rad_s * (1 + 1e-9)
        # and it is no slower than it must be: somewhere it reaches what the configured
        # profile, the level and the turn in hand allow there
        cap = np.minimum(profile.speed_m_s, np.sqrt(level / np.maximum(bend, 1e-9)))
        cap = np.minimum(cap, level / CFG.turn_reserve_rad_s)
        moving = cap > 0.0
        assert (speed[moving] / cap[moving]).max() > 0.99
        assert speed[-1] == 0.0  # it stops at the end
        assert np.all(speed <= slower + 1e-12)  # each lower level is nowhere faster
        slower = speed
    off = path_profile(path, CFG.model_copy(update={"grip_aware": False}), 0.6)
    assert off.slippery_speed_m_s == ()


@pytest.fixture(scope="module")
def grip_loss() -> dict[bool, dict[str, object]]:
    """The grip-loss scenario's adaptive run with the observer and without it."""
    scenario = load_scenario(SUITE / "grip-loss-nonlinear.toml")
    runs: dict[bool, dict[str, object]] = {}
    for aware in (True, False):
        guidance = scenario.guidance.model_copy(update={"grip_aware": aware})
        run = run_scenario(
            scenario.model_copy(update={"guidance": guidance}), ControllerKind.ADAPTIVE
        )
        tr = run.trace
        late = (tr.t_s >= 100.0) & tr.tracking
        runs[aware] = {
            "metrics": run.metrics,
            "late_max_heading": float(np.max(np.abs(tr.heading_error_rad()[late]))),
            "late_max_cross": float(np.max(np.abs(tr.cross_track_m[late]))),
        }
    return runs


@pytest.mark.slow
def test_after_a_slide_the_rover_slows_and_holds_its_heading_and_its_line(
    grip_loss: dict[bool, dict[str, object]],
) -> None:
    aware, blind = grip_loss[True], grip_loss[False]
    m = aware["metrics"]
    assert isinstance(m, dict)
    assert m["slides"] >= 1
    assert m["lowest_lateral_accel_m_s2"] <= 0.5 * 0.012 * 9.80665 * 1.5
    # without the observer the rover slides off the path on every corner
    assert blind["late_max_heading"] > 0.5  # type: ignore[operator]
    assert aware["late_max_heading"] < 0.1  # type: ignore[operator]
    assert aware["late_max_cross"] < 0.1 * blind["late_max_cross"]  # type: ignore[operator]


@pytest.mark.slow
def test_on_grippy_ground_no_slide_is_seen_and_the_profile_is_the_configured_one() -> None:
    for name in ("paper-path-nonlinear", "rear-steer-stuck-path-nonlinear"):
        run = run_scenario(load_scenario(SUITE / f"{name}.toml"), ControllerKind.ADAPTIVE)
        assert run.metrics["slides"] == 0, name
        assert run.metrics["lowest_lateral_accel_m_s2"] == CFG.lateral_accel_limit_m_s2


def _armed_beside_a_path(rig: Rig) -> None:
    """The rig's rover at 1 m/s north, armed, with a path 0.4 rad to its right uploaded:
    its heading does not follow (the rig's navigation holds it), so PATH slides."""
    # moving before arming: a 1 m/s step in one sample is implausible (roverd.loop.navcheck)
    rig.nav.set(v_north_m_s=1.0)
    rig.run(2.0)
    assert rig.send({"type": "arm"})["accepted"]
    aside = [[0.0, 0.0, 1.0], [40.0 * math.cos(0.4), 40.0 * math.sin(0.4), 1.0]]
    assert rig.send({"type": "path", "points": aside})["accepted"]


def _enter_path_until_a_slide(rig: Rig) -> None:
    assert rig.send({"type": "mode", "mode": "PATH"})["accepted"]
    rig.time_to(lambda: rig.rover.follower is not None and rig.rover.follower.slides, 5.0)


def test_a_slide_is_in_telemetry_and_in_the_log_and_a_new_path_starts_afresh() -> None:
    """The operator sees a slide in the telemetry's path and in the log."""
    rig = Rig()
    _armed_beside_a_path(rig)
    with structlog.testing.capture_logs() as logs:
        _enter_path_until_a_slide(rig)
        rig.run(0.2)
    told = [entry for entry in logs if entry["event"].startswith("slide")]
    assert len(told) == 1 and told[0]["slides"] == 1
    assert told[0]["lateral_accel_limit_m_s2"] == round(grip_levels(CFG)[-1], 3)
    path = json.loads(rig.link.telemetry[-1])["path"]
    assert path["slides"] == 1
    assert path["lateral_accel_limit_m_s2"] == pytest.approx(grip_levels(CFG)[-1])
    # PATH entered again on the same path starts from the configured profile
    assert rig.send({"type": "mode", "mode": "HOLD"})["accepted"]
    assert rig.send({"type": "mode", "mode": "PATH"})["accepted"]
    rig.run(0.1)
    path = json.loads(rig.link.telemetry[-1])["path"]
    assert path["slides"] == 0
    assert path["lateral_accel_limit_m_s2"] == CFG.lateral_accel_limit_m_s2
    ahead = [[0.0, 0.0, 1.0], [40.0, 0.0, 1.0]]  # the way the rover is heading: no slide
    assert rig.send({"type": "mode", "mode": "HOLD"})["accepted"]
    assert rig.send({"type": "path", "points": ahead})["accepted"]
    assert rig.send({"type": "mode", "mode": "PATH"})["accepted"]
    rig.run(0.5)
    path = json.loads(rig.link.telemetry[-1])["path"]
    assert path["slides"] == 0
    assert path["lateral_accel_limit_m_s2"] == CFG.lateral_accel_limit_m_s2


def test_the_scanned_profile_is_the_looped_one_to_rounding() -> None:
    from roverd.control.paths import (  # noqa: PLC0415
        _accelerate_and_brake,
        _scan_accelerate_and_brake,
    )

    rng = np.random.default_rng(3)
    lengths = rng.uniform(0.0, 0.5, 5000)
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    limit = rng.uniform(0.0, 3.0, len(cum))
    limit[-1] = 0.0
    looped = _accelerate_and_brake(limit, lengths, CFG)
    assert np.allclose(_scan_accelerate_and_brake(limit, cum, CFG), looped, rtol=0, atol=1e-9)


def test_the_follower_drives_the_planned_level_bounds_its_turns_and_steps_back_up() -> None:
    """A rover 3 m right of a straight line whose heading does not answer slides; the
    follower drops to the level the observer plans for, asks no turn rate that level
    does not give at the speed, and, once the rover follows again, steps back up."""
    from roverd.control.guidance import LineOfSightFollower  # noqa: PLC0415
    from roverd.control.types import VehicleState  # noqa: PLC0415

    line = Path(np.array([[0.0, 0.0], [5000.0, 0.0]]), np.array([1.5]))
    follower = LineOfSightFollower(line, CFG, ReferenceConfig())
    levels = grip_levels(CFG)
    speed = 1.0
    stuck = VehicleState(speed, 0.0, 0.0, north_m=100.0, east_m=3.0)
    for _ in range(round(2.0 / DT)):
        follower.follow(stuck, DT)
    assert follower.slides == 1
    # it reached nothing (no yaw rate): the grip figure's floor, below every level
    assert follower.lateral_accel_limit_m_s2 == levels[-1]
    asked = []
    for _ in range(round(3.0 / DT)):
        follower.follow(stuck, DT)
        asked.append(abs(follower._ref.yaw_rate_rad_s))
    bound = levels[-1] / speed
    assert max(asked[round(1.0 / DT) :]) <= 1.05 * bound
    blind = LineOfSightFollower(
        line, CFG.model_copy(update={"grip_aware": False}), ReferenceConfig()
    )
    unbounded = []
    for _ in range(round(5.0 / DT)):
        blind.follow(stuck, DT)
        unbounded.append(abs(blind._ref.yaw_rate_rad_s))
    assert max(unbounded) > 3.0 * bound  # what the line of sight asks without it
    # the rover now follows its reference: the slide ends and the figure grows back
    seen = {follower.lateral_accel_limit_m_s2}
    for _ in range(round(6.0 * CFG.grip_recovery_s / DT)):
        ref = follower._ref
        follower.follow(VehicleState(speed, ref.heading_rad, ref.yaw_rate_rad_s, 100.0, 3.0), DT)
        seen.add(follower.lateral_accel_limit_m_s2)
        if follower.lateral_accel_limit_m_s2 == levels[0]:
            break
    assert follower.lateral_accel_limit_m_s2 == levels[0]
    assert follower.slides == 1
    assert len(seen) == len(levels)  # through every level on the way back up


def test_the_log_tells_of_the_profile_stepping_back_up_as_the_grip_comes_back() -> None:
    rig = Rig(guidance={"grip_recovery_s": 1.0})  # a doubling a second: quick to see
    _armed_beside_a_path(rig)
    with structlog.testing.capture_logs() as logs:
        _enter_path_until_a_slide(rig)
        heading = 0.0
        while heading < 0.4:  # the rover turns onto the path, its yaw rate explaining it
            heading = min(heading + 0.2 * DT, 0.4)
            rig.nav.set(heading_rad=heading, yaw_rate_rad_s=0.2)
            rig.run(DT)
        rig.nav.set(yaw_rate_rad_s=0.0)
        rig.run(15.0)
    assert rig.rover.mode.value == "PATH"
    follower = rig.rover.follower
    assert follower is not None and follower.slides == 1
    assert follower.lateral_accel_limit_m_s2 == CFG.lateral_accel_limit_m_s2
    steps = [e for e in logs if e["event"].startswith("grip: the path's speed profile")]
    told = [e["lateral_accel_limit_m_s2"] for e in steps]
    assert len(told) == len(grip_levels(CFG)) - 1  # each level on the way up, once
    assert told == sorted(told) and told[-1] == CFG.lateral_accel_limit_m_s2
