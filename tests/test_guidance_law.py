"""The line-of-sight guidance law, its speed profile and its paths, against what they promise.

The closed loops here use a kinematic rover that turns as the inner loop's heading
reference does (a second copy, fed the guidance's commands, as the controllers'
own are): what the law gives when the inner loop does its job.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
import pytest

from roverd import commands
from roverd.commands import with_prepared_path
from roverd.control.guidance import (
    LineOfSightFollower,
    Path,
    PathFollower,
    densify,
    drivable,
    fillet_corners,
    make_follower,
    path_profile,
    prepare_follower,
)
from roverd.control.mathutil import wrap_angle
from roverd.control.params import GuidanceConfig, GuidanceLaw, ReferenceConfig
from roverd.control.reference import HeadingReference, SpeedReference
from roverd.control.types import VehicleState
from tests.test_rover import Rig

REFERENCE = ReferenceConfig()
GUIDANCE = GuidanceConfig()
DT = 0.01


def straight(length_m: float = 60.0, speed_m_s: float = 1.5) -> Path:
    return Path(np.array([[0.0, 0.0], [length_m, 0.0]]), np.array([speed_m_s]))


def circle(radius_m: float, speed_m_s: float, turns: float = 1.5) -> Path:
    """Clockwise from the origin heading north, centre to the east (a right turn)."""
    angles = np.linspace(0.0, 2 * math.pi * turns, math.ceil(turns * 400))
    pts = np.stack([radius_m * np.sin(angles), radius_m * (1.0 - np.cos(angles))], axis=1)
    return Path(pts, np.full(len(pts) - 1, speed_m_s))


class KinematicRover:
    """Drives the guidance's commands through the inner loop's own reference models."""

    def __init__(self, north_m: float = 0.0, east_m: float = 0.0, speed_m_s: float = 0.0):
        self.north, self.east = north_m, east_m
        self.heading = HeadingReference(REFERENCE)
        self.speed = SpeedReference(REFERENCE)
        self.speed.reset(speed_m_s)

    def state(self) -> VehicleState:
        return VehicleState(
            self.speed.speed_m_s,
            self.heading.heading_rad,
            self.heading.yaw_rate_rad_s,
            self.north,
            self.east,
        )

    def run(self, follower: PathFollower, seconds: float) -> list[dict[str, float]]:
        out = []
        for k in range(round(seconds / DT)):
            cmd = follower.follow(self.state(), DT)
            out.append(
                {
                    "t": k * DT,
                    "cross": follower.cross_track_m,
                    "speed_cmd": cmd.speed_m_s,
                    "speed": self.speed.speed_m_s,
                    "rate": self.heading.yaw_rate_rad_s,
                    "progress": follower.progress_m,
                }
            )
            self.speed.advance(cmd.speed_m_s, DT)
            self.heading.advance(cmd.heading_rad, DT)
            v, psi = self.speed.speed_m_s, self.heading.heading_rad
            self.north += v * math.cos(psi) * DT
            self.east += v * math.sin(psi) * DT
        return out


def los(path: Path, **cfg: Any) -> LineOfSightFollower:
    return LineOfSightFollower(path, GUIDANCE.model_copy(update=cfg), REFERENCE)


def test_a_rover_right_of_the_line_is_turned_left() -> None:
    # NED: east of a northbound line is right of it, cross-track positive
    follower = los(straight())
    cmd = follower.follow(VehicleState(1.5, 0.0, 0.0, 5.0, 0.5), DT)
    assert follower.cross_track_m == pytest.approx(0.5)
    assert cmd.heading_rad < 0.0


@pytest.mark.parametrize(("integral_s", "past_m"), [(0.0, 0.005), (4.0, 0.06)])
def test_from_two_metres_off_the_line_it_is_on_it_within_five_seconds(
    integral_s: float, past_m: float
) -> None:
    """Without the integral the approach does not overshoot; with it (the default), the
    integral wound up in the last half metre carries it a few centimetres past."""
    rover = KinematicRover(east_m=2.0, speed_m_s=1.5)
    trace = rover.run(los(straight(), cross_track_integral_s=integral_s), 20.0)
    cross = np.array([row["cross"] for row in trace])
    t = np.array([row["t"] for row in trace])
    on_line = np.flatnonzero(np.abs(cross) > 0.1)[-1] * DT  # last moment off it
    assert on_line < 5.0
    assert -cross.min() < past_m  # how far past it, on the left
    assert abs(cross[t > 15.0]).max() < 0.01


class DriftingRover(KinematicRover):
    """A rover that also slides sideways at a steady speed (a steering channel held off
    centre, a side slope): at the reference's heading, it still leaves the line."""

    def run(self, follower: PathFollower, seconds: float) -> list[dict[str, float]]:
        out = []
        for _ in range(round(seconds / DT)):
            out += super().run(follower, DT)
            psi = self.heading.heading_rad
            self.north -= 0.05 * math.sin(psi) * DT  # 5 cm/s to the right of the heading
            self.east += 0.05 * math.cos(psi) * DT
        return out


def test_the_integral_brings_a_drifting_rover_back_onto_the_line() -> None:
    offsets = {}
    for integral_s in (0.0, 4.0):
        trace = DriftingRover(speed_m_s=1.5).run(
            los(straight(100.0), cross_track_integral_s=integral_s), 40.0
        )
        offsets[integral_s] = abs(np.mean([row["cross"] for row in trace[-500:]]))
    assert offsets[0.0] > 0.02  # the plain law leaves the drift's offset (D x 5 / 150)
    assert offsets[4.0] < 0.003


@pytest.mark.parametrize(("radius_m", "speed_m_s"), [(8.0, 1.2), (4.0, 0.8), (20.0, 2.5)])
def test_on_a_circle_the_reference_turns_at_speed_times_curvature(
    radius_m: float, speed_m_s: float
) -> None:
    """The feed-forward: at steady state the reference's turn rate is V / R, and the rover
    is on the circle. Pure pursuit, with no feed-forward, runs wide: its heading command
    turns at V / R, and the heading reference lags a turning command by 2 zeta / wn."""
    rover = KinematicRover(speed_m_s=speed_m_s)
    trace = rover.run(los(circle(radius_m, speed_m_s)), 2.0 * math.pi * radius_m / speed_m_s)
    late = trace[len(trace) // 2 :]
    rates = np.array([row["rate"] for row in late])
    assert np.median(rates) == pytest.approx(speed_m_s / radius_m, rel=0.02)
    assert max(abs(row["cross"]) for row in late) < 0.02
    pure = KinematicRover(speed_m_s=speed_m_s).run(
        PathFollower(circle(radius_m, speed_m_s), 2.0), 2.0 * math.pi * radius_m / speed_m_s
    )
    cut = np.median([row["cross"] for row in pure[len(pure) // 2 :]])
    assert cut < -0.3  # outside the right-hand circle (left of travel: negative)


def test_the_speed_profile_enters_a_corner_at_its_speed_and_stops_at_the_end() -> None:
    pts = np.array([[0.0, 0.0], [30.0, 0.0], [30.0, 20.0]])
    path = fillet_corners(Path(pts, np.array([2.0, 2.0])), 3.0)
    profile = path_profile(densify(path), GUIDANCE, REFERENCE.turn_rate_limit_rad_s)
    cum, speed = profile.cumulative_m, profile.speed_m_s
    bend = profile.smoothed_curvature_1_m
    # everywhere within lateral acceleration and 0.7 of the turn-rate limit on the
    # curvature (its mean over 1 m: the feed-forward's curvature ramps over as much)
    assert (speed**2 * bend).max() <= GUIDANCE.lateral_accel_limit_m_s2 * (1 + 1e-9)
    assert (speed * bend).max() <= 0.7 * REFERENCE.turn_rate_limit_rad_s * (1 + 1e-9)
    # in the arc (3 m: 0.7 x 0.6 x 3 = 1.26 m/s binds), and slowing before it begins
    arc = profile.curvature_1_m > 0.9 / 3.0
    arc_start = float(cum[int(np.argmax(arc))])
    assert speed[np.flatnonzero(bend > 0.99 / 3.0)].max() <= 1.26 * 1.01
    before = cum <= arc_start - 1.0
    assert speed[before][-1] < 2.0 and speed[0] == pytest.approx(2.0)
    # braking and speeding up within their limits, and zero at the end
    accel = np.diff(speed**2) / (2.0 * np.diff(cum))
    assert accel.min() >= -GUIDANCE.decel_limit_m_s2 * (1 + 1e-9)
    assert accel.max() <= GUIDANCE.accel_limit_m_s2 * (1 + 1e-9)
    assert speed[-1] == 0.0


def test_driven_to_the_end_the_commands_never_reverse_and_the_rover_stops_there() -> None:
    path = straight(length_m=12.0, speed_m_s=1.2)
    follower = los(path)
    rover = KinematicRover()
    trace = rover.run(follower, 30.0)
    assert min(row["speed_cmd"] for row in trace) >= 0.0
    assert min(row["speed"] for row in trace) >= 0.0
    assert follower.finished
    assert rover.north == pytest.approx(12.0, abs=0.1)
    # from rest, no faster than the acceleration limit
    rising = np.diff([row["speed_cmd"] for row in trace[:100]]) / DT
    assert rising.max() <= GUIDANCE.accel_limit_m_s2 * (1 + 1e-6)


def test_a_corner_gets_a_fillet_tangent_to_both_legs() -> None:
    path = fillet_corners(Path(np.array([[0.0, 0], [10, 0], [10, 10]]), np.array([1.0, 0.5])), 2.0)
    pts = path.points
    # the arc's points are 2 m from the centre (8, 2), and the path keeps both legs' ends
    arc = (pts[:, 0] > 8.0 + 1e-9) & (pts[:, 1] < 2.0 - 1e-9)
    assert np.hypot(pts[arc, 0] - 8.0, pts[arc, 1] - 2.0) == pytest.approx(2.0, abs=1e-9)
    assert tuple(pts[0]) == (0.0, 0.0) and tuple(pts[-1]) == (10.0, 10.0)
    # no vertex turns more than one arc step: the corner is gone
    d = np.diff(pts, axis=0)
    turns = np.abs(wrap_angle_array(np.diff(np.arctan2(d[:, 1], d[:, 0]))))
    assert turns.max() < 0.25 / 2.0 + 1e-6
    assert path.speeds_m_s[arc[1:]].max() == 0.5  # the slower leg's speed


def wrap_angle_array(a: np.ndarray) -> np.ndarray:
    return np.array([wrap_angle(float(x)) for x in a])


@pytest.mark.parametrize(
    ("points", "speeds", "reason"),
    [
        ([[0, 0], [1, 0], [1, 1]], [1.0, 1.0], "min_turn_radius_m"),  # legs too short to round
        ([[0, 0], [10, 0], [0, 0.01]], [1.0, 1.0], "min_turn_radius_m"),  # turns back
        ([[0, 0], [10, 0], [5, 0]], [1.0, 1.0], "min_turn_radius_m"),  # exactly back
        ([[0, 0], [10, 0]], [4.0], "max_speed_m_s"),
        ([[0, 0], [10, 0]], [-1.0], "forward"),
    ],
)
def test_a_path_the_rover_cannot_drive_is_refused_with_the_reason(
    points: list[list[float]], speeds: list[float], reason: str
) -> None:
    path = fillet_corners(Path(np.array(points, dtype=float), np.array(speeds)), 2.0)
    assert reason in drivable(path, GUIDANCE)


def test_a_drivable_path_passes() -> None:
    square = [[0, 0], [8, 0], [8, 8], [0, 8], [0, 0]]
    path = fillet_corners(Path(np.array(square, dtype=float), np.full(4, 1.0)), 2.0)
    assert drivable(path, GUIDANCE) == ""


def test_the_law_is_chosen_by_the_config() -> None:
    path = straight()
    pure = GUIDANCE.model_copy(update={"law": GuidanceLaw.PURE_PURSUIT})
    assert type(make_follower(path, pure, REFERENCE)) is PathFollower
    assert type(make_follower(path, GUIDANCE, REFERENCE)) is LineOfSightFollower


def test_the_daemon_rounds_a_drivable_upload_and_refuses_an_undrivable_one() -> None:
    rig = Rig()
    rig.send({"type": "arm"})
    good = rig.send({"type": "path", "points": [[0, 0, 1.0], [20, 0, 1.0], [20, 10, 1.0]]})
    assert good["accepted"]
    uploaded = rig.rover.path
    assert uploaded is not None and len(uploaded.points) > 3  # the fillet's arc
    reply = rig.send({"type": "path", "points": [[0, 0, 1.0], [1, 0, 1.0], [1, 1, 1.0]]})
    assert not reply["accepted"] and "min_turn_radius_m" in reply["reason"]
    assert rig.rover.path is uploaded  # the refused one replaced nothing


@pytest.mark.parametrize("law", list(GuidanceLaw))
def test_a_reset_follower_drives_its_path_again_as_a_new_one(law: GuidanceLaw) -> None:
    """The daemon builds a path's follower once, with the upload, and resets it on each
    entry to PATH: everything it learnt on the last run (progress, the observers, the
    cross-track integral, its reference models) must go."""
    corner = Path(np.array([[0.0, 0.0], [20.0, 0.0], [20.0, 15.0]]), np.array([1.5, 1.5]))
    path = fillet_corners(corner, GUIDANCE.corner_radius_m)
    cfg = GUIDANCE.model_copy(update={"law": law})
    used = make_follower(path, cfg, REFERENCE)
    first = KinematicRover(east_m=0.4).run(used, 30.0)
    assert first[-1]["progress"] > path.length_m - 1.0  # it drove the path to its end
    used.reset()
    again = KinematicRover(east_m=0.4).run(used, 30.0)
    fresh = KinematicRover(east_m=0.4).run(make_follower(path, cfg, REFERENCE), 30.0)
    assert again == fresh


def test_path_entry_drives_the_follower_the_link_prepared_with_the_upload(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    rig = Rig()
    cfg = rig.cfg
    rig.link.prepare = functools.partial(
        with_prepared_path, guidance=cfg.guidance, reference=cfg.controller.reference
    )
    built: list[object] = []
    prepare = prepare_follower

    def counted(*args: Any, **kwargs: Any) -> tuple[PathFollower | None, str]:
        follower, reason = prepare(*args, **kwargs)
        built.append(follower)
        return follower, reason

    monkeypatch.setattr(commands, "prepare_follower", counted)  # where the upload prepares
    rig.send({"type": "arm"})
    points = [[0, 0, 1.0], [20, 0, 1.0], [20, 10, 1.0]]
    assert rig.send({"type": "path", "points": points})["accepted"]
    prepared = rig.rover.prepared
    assert len(built) == 1 and prepared is not None and prepared.follower is built[0]
    for _ in range(2):  # entered twice: the one follower, reset, and none built
        assert rig.send({"type": "mode", "mode": "PATH"})["accepted"]
        rig.run(0.3)
        assert rig.rover.follower is built[0]
        assert rig.send({"type": "mode", "mode": "HOLD"})["accepted"]
    assert len(built) == 1
    refused = rig.send({"type": "path", "points": [[0, 0, 1.0], [1, 0, 1.0], [1, 1, 1.0]]})
    assert refused["code"] == "path_not_drivable" and built[1:] == [None]


def test_the_simulator_takes_the_rover_configs_guidance_unless_the_scenario_has_its_own() -> None:
    from roverd.config import RoverConfig  # noqa: PLC0415
    from roverd.sim.runner import scenario_follower  # noqa: PLC0415
    from roverd.sim.scenario import parse_scenario  # noqa: PLC0415

    data: dict[str, Any] = {
        "name": "g",
        "duration_s": 5.0,
        "path": {"kind": "points", "points": [[0, 0, 1.0], [2, 0, 1.0], [2, 2, 1.0]]},
    }
    loose = RoverConfig().model_copy(
        update={"guidance": GUIDANCE.model_copy(update={"min_turn_radius_m": 0.9})}
    )
    tight = parse_scenario(data)  # 2 m legs: a fillet of at most 1 m, below 1.5 m
    from roverd.errors import ScenarioError  # noqa: PLC0415

    with pytest.raises(ScenarioError, match="min_turn_radius_m"):
        scenario_follower(tight, REFERENCE)
    assert scenario_follower(tight, REFERENCE, loose).path.length_m > 3.0  # driven
    own = parse_scenario({**data, "guidance": {"min_turn_radius_m": 1.5}})
    with pytest.raises(ScenarioError, match="min_turn_radius_m"):
        scenario_follower(own, REFERENCE, loose)  # the scenario's own table wins
    pure = parse_scenario(
        {**data, "guidance": {"law": "pure-pursuit", "pure_pursuit_stop_distance_m": 8.0}}
    )
    assert scenario_follower(pure, REFERENCE).stop_distance_m == 8.0


def test_a_points_path_refuses_the_rounded_rectangles_corner_radius() -> None:
    from roverd.errors import ScenarioError  # noqa: PLC0415
    from roverd.sim.scenario import parse_scenario  # noqa: PLC0415

    with pytest.raises(ScenarioError, match=r"\[guidance\] corner_radius_m"):
        parse_scenario(
            {
                "name": "r",
                "duration_s": 5.0,
                "path": {"kind": "points", "points": [[0, 0, 1], [9, 0, 1]], "corner_radius_m": 1},
            }
        )
