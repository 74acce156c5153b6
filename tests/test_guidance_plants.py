"""Guidance geometry and the plants' physics against closed-form expectations."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from roverd.control.guidance import Path, PathFollower, rounded_rectangle, window_clearances
from roverd.control.mathutil import FloatArray
from roverd.sim.plants import (
    Dynamics,
    LowFiParams,
    NonlinearParams,
    lowfi_dynamics,
    nonlinear_dynamics,
    rk4_step,
)
from roverd.sim.runner import count_sign_reversals


def test_rounded_rectangle_is_closed_continuous_and_right_sized() -> None:
    path = rounded_rectangle(length_m=30, width_m=15, corner_radius_m=4)
    gaps = np.linalg.norm(np.diff(path.points, axis=0), axis=1)
    assert gaps.max() <= 0.25 + 1e-9
    assert np.allclose(path.points[0], path.points[-1])
    expected = 2 * (30 - 8) + 2 * (15 - 8) + 2 * math.pi * 4
    assert path.length_m == pytest.approx(expected, rel=0.01)
    assert set(np.round(path.speeds_m_s, 3)) == {1.5, 0.8}


def test_follower_on_the_path_commands_the_path_direction() -> None:
    follower = PathFollower(rounded_rectangle(), lookahead_m=2.0)
    cmd = follower.update(5.0, 0.0)  # on the first (northbound) straight
    assert cmd.heading_rad == pytest.approx(0.0, abs=1e-9)
    assert cmd.speed_m_s == 1.5
    assert follower.cross_track_m == pytest.approx(0.0, abs=1e-9)


def test_cross_track_is_positive_to_the_right_and_heading_corrects_it() -> None:
    follower = PathFollower(rounded_rectangle(), lookahead_m=2.0)
    cmd = follower.update(5.0, 0.5)  # half a metre east (right of a northbound path)
    assert follower.cross_track_m == pytest.approx(0.5)
    assert cmd.heading_rad < 0.0  # turn left, back to the path


def test_follower_stops_at_the_end_of_the_path() -> None:
    path = Path(points=np.array([[0.0, 0.0], [10.0, 0.0]]), speeds_m_s=np.array([1.0]))
    follower = PathFollower(path, stop_distance_m=2.0)
    assert follower.update(5.0, 0.0).speed_m_s == 1.0
    assert follower.update(9.0, 0.0).speed_m_s == pytest.approx(0.5)
    end = follower.update(10.5, 0.0)
    assert end.speed_m_s == 0.0
    assert end.heading_rad == pytest.approx(0.0)  # keeps the last segment's direction


def test_path_validation() -> None:
    with pytest.raises(ValueError, match="two"):
        Path(points=np.zeros((1, 2)), speeds_m_s=np.zeros(0))
    with pytest.raises(ValueError, match="finite"):
        Path(points=np.array([[0.0, 0.0], [math.nan, 1.0]]), speeds_m_s=np.ones(1))


def _simulate(
    f: Dynamics, params: Any, x0: list[float], u: list[float], seconds: float, h: float = 0.01
) -> FloatArray:
    x = np.array(x0, dtype=float)
    for k in range(round(seconds / h)):
        x = rk4_step(f, k * h, x, np.array(u), params, h)
    return x


def test_lowfi_steady_state_matches_eq_22_and_24() -> None:
    p = LowFiParams()
    x = _simulate(lowfi_dynamics, p, [0, 0, 0, 0, 0], [0.5, 0.5, 0.1, 0.1], 40.0)
    v_ss = (p.Kvf + p.Kvr) * 0.5 / p.Kdv
    assert x[2] == pytest.approx(v_ss, rel=1e-4)
    assert x[4] == pytest.approx((p.Kwf + p.Kwr) * v_ss * 0.1 / p.Kdr, rel=1e-3)


def test_nonlinear_plant_kinematic_yaw_rate_and_servo_limits() -> None:
    p = NonlinearParams()
    x0 = [0, 0, 1.0, 0, 0, 0, 0, 0, 0]
    # steering beyond the servo's maximum: the road wheels stop at it
    x = _simulate(nonlinear_dynamics, p, x0, [0.4, 0.4, 1.0, 1.0], 30.0)
    assert x[7] == pytest.approx(p.steer_max_rad, abs=1e-6)
    expected_r = x[2] * 2 * math.tan(p.steer_max_rad) / p.wheelbase_m
    assert x[4] == pytest.approx(expected_r, rel=0.01)


def test_nonlinear_servo_rate_limit() -> None:
    p = NonlinearParams()
    x = _simulate(nonlinear_dynamics, p, [0] * 9, [0, 0, 0.4, 0.4], 0.05, h=0.001)
    assert x[7] <= p.steer_rate_limit_rad_s * 0.05 + 1e-9


def test_nonlinear_coulomb_friction_stops_the_rover() -> None:
    p = NonlinearParams(mu=0.2)
    x = _simulate(nonlinear_dynamics, p, [0, 0, 1.0, 0, 0, 0, 0, 0, 0], [0, 0, 0, 0], 5.0)
    assert abs(x[2]) < 0.05


def test_sign_reversal_counting_uses_hysteresis() -> None:
    assert count_sign_reversals(np.array([0.1, 0.04, -0.04, 0.1])) == 0
    assert count_sign_reversals(np.array([0.3, -0.3, 0.0, 0.3, -0.4])) == 3


def test_a_dip_of_a_few_cm_s_below_zero_is_no_reversal() -> None:
    """A surge that dipped to -0.054 m/s once is not a reversal."""
    assert count_sign_reversals(np.array([1.0, 0.2, -0.054, 0.5, 1.2])) == 0
    assert count_sign_reversals(np.array([1.0, -0.2, 0.5])) == 2


def test_nonlinear_steering_efficiency_scales_the_road_wheel_angle() -> None:
    p = NonlinearParams(steer_efficiency=0.55)
    x = _simulate(nonlinear_dynamics, p, [0, 0, 1.0, 0, 0, 0, 0, 0, 0], [0.4, 0.4, 0.1, 0.1], 5.0)
    assert x[7] == pytest.approx(0.055, rel=1e-3)


def test_the_scalar_nonlinear_plant_is_the_ode_plant() -> None:
    """NonlinearPlant (the simulator's fast path) against nonlinear_dynamics + rk4_step."""
    from roverd.sim.simplant import NonlinearPlant, OdePlant  # noqa: PLC0415

    p = NonlinearParams(mu=0.05, steer_efficiency=0.8)
    x0 = np.array([1.0, -2.0, 0.5, 3.1, 0.1, 0.2, 0.1, 0.05, -0.02])
    fast, ode = NonlinearPlant(p, x0, 2), OdePlant(nonlinear_dynamics, p, x0, 2)
    rng = np.random.default_rng(4)
    for _ in range(500):
        u = rng.uniform([-1.2, -1.2, -0.7, -0.7], [1.2, 1.2, 0.7, 0.7])
        fast.step(u, 0.01)
        ode.step(u, 0.01)
    assert np.max(np.abs(fast.state - ode.state)) < 1e-10
    fast.set_param("mass_kg", 40.0)
    assert fast.params.mass_kg == 40.0


def test_grip_limits_the_lateral_acceleration_and_the_fast_plant_agrees() -> None:
    """A turn asking more than grip_mu g slides: the yaw rate settles at grip g / V."""
    from roverd.sim.simplant import NonlinearPlant, OdePlant  # noqa: PLC0415

    free = _simulate(
        nonlinear_dynamics,
        NonlinearParams(),
        [0, 0, 1.5, 0, 0, 0, 0, 0, 0],
        [0.7] * 2 + [0.3] * 2,
        20,
    )
    p = NonlinearParams(grip_mu=0.05)
    slid = _simulate(
        nonlinear_dynamics, p, [0, 0, 1.5, 0, 0, 0, 0, 0, 0], [0.7] * 2 + [0.3] * 2, 20
    )
    assert free[2] * free[4] > 1.0  # the turn asks 1.5 m/s^2 and more
    assert slid[2] * slid[4] == pytest.approx(0.05 * 9.80665, rel=1e-3)
    x0 = np.array([0.0, 0.0, 1.5, 0.0, 0.0, 0.5, 0.5, 0.2, 0.2])
    fast, ode = NonlinearPlant(p, x0, 2), OdePlant(nonlinear_dynamics, p, x0, 2)
    rng = np.random.default_rng(5)
    for _ in range(500):
        u = rng.uniform([0.2, 0.2, -0.5, -0.5], [0.8, 0.8, 0.5, 0.5])
        fast.step(u, 0.01)
        ode.step(u, 0.01)
    assert np.max(np.abs(fast.state - ode.state)) < 1e-10


def test_a_transport_delay_fault_delivers_each_value_that_late() -> None:
    from roverd.sim.scenario import FaultKind, FaultSpec  # noqa: PLC0415
    from roverd.sim.simplant import FaultSchedule  # noqa: PLC0415

    faults = FaultSchedule(
        [FaultSpec(at_s=1.0, kind=FaultKind.DELAY, channel="steer_front", value=0.1)]
    )
    plant = object()
    seen = []
    for k in range(300):
        t = k * 0.01
        u = [0.0, 0.0, float(k), float(k)]  # each tick's command is its number
        seen.append(faults.apply(t, u, plant)[2:])  # type: ignore[arg-type]
    assert seen[50] == [50.0, 50.0]  # before the onset: as sent
    assert seen[150] == [140.0, 150.0]  # after it: what was sent 0.1 s before, front only
    assert seen[299] == [289.0, 299.0]
    with pytest.raises(ValueError, match="delay"):
        FaultSpec(kind=FaultKind.DELAY, channel="steer_front", value=-1.0)


def _vectorised_closest(
    follower: PathFollower, north_m: float, east_m: float
) -> tuple[int, float, float]:
    """The follower's search as numpy did it before (same inverse lengths, same order)."""
    pts = follower.path.points
    ab = np.diff(pts, axis=0)
    length2 = ab[:, 0] ** 2 + ab[:, 1] ** 2
    inv = np.where(length2 > 0.0, 1.0 / np.where(length2 > 0.0, length2, 1.0), 0.0)
    lo = follower._seg
    hi = min(len(ab), lo + follower._search)
    ab_n, ab_e = ab[lo:hi, 0], ab[lo:hi, 1]
    ap_n, ap_e = north_m - pts[lo:hi, 0], east_m - pts[lo:hi, 1]
    frac = np.minimum(np.maximum((ap_n * ab_n + ap_e * ab_e) * inv[lo:hi], 0.0), 1.0)
    off_n, off_e = ap_n - frac * ab_n, ap_e - frac * ab_e
    i = int((off_n * off_n + off_e * off_e).argmin())
    on, oe = float(off_n[i]), float(off_e[i])
    cross = float(ab_n[i]) * oe - float(ab_e[i]) * on
    return lo + i, float(frac[i]), math.copysign(math.hypot(on, oe), cross)


def test_follower_window_search_is_the_vectorised_search_to_the_bit() -> None:
    """The follower's loop over its window finds what numpy found, bit for bit."""
    path = rounded_rectangle(laps=2)
    follower = PathFollower(path, lookahead_m=2.0)
    rng = np.random.default_rng(7)
    pts = path.points
    for _ in range(500):
        follower._seg = int(rng.integers(0, len(pts) - 2))
        north, east = (pts[follower._seg] + rng.normal(0.0, 1.5, 2)).tolist()
        assert follower._closest(north, east) == _vectorised_closest(follower, north, east)


def _full_window_scan(
    follower: PathFollower, north_m: float, east_m: float
) -> tuple[int, float, float]:
    """The follower's loop before it learned to stop early: every segment of the window."""
    lo = follower._seg
    columns = (
        follower._north[:-1],
        follower._east[:-1],
        follower._dir_n,
        follower._dir_e,
        follower._inv_length2,
    )
    segments = list(zip(*columns, strict=True))
    best_i, best_d2, best_frac, best_on, best_oe = lo, math.inf, 0.0, 0.0, 0.0
    for i, (sn, se, an, ae, inv) in enumerate(segments[lo : lo + follower._search], lo):
        ap_n, ap_e = north_m - sn, east_m - se
        frac = (ap_n * an + ap_e * ae) * inv
        frac = 0.0 if frac < 0.0 else (1.0 if frac > 1.0 else frac)
        on, oe = ap_n - frac * an, ap_e - frac * ae
        d2 = on * on + oe * oe
        if d2 < best_d2:
            best_i, best_d2, best_frac, best_on, best_oe = i, d2, frac, on, oe
    _, _, an, ae, _ = segments[best_i]
    cross = an * best_oe - ae * best_on
    return best_i, best_frac, math.copysign(math.hypot(best_on, best_oe), cross)


def _random_path(rng: np.random.Generator) -> Path:
    """A random walk that doubles back, crosses itself, repeats vertices and stalls."""
    n = int(rng.integers(2, 300))
    steps = rng.choice([0.0, 1e-3, 0.25, 0.25, 0.25, 2.0, 7.0], size=n - 1)
    turns = rng.choice([0.0, 0.1, -0.1, 0.5, math.pi, rng.uniform(-3, 3)], size=n - 1)
    heading = np.cumsum(turns)
    moves = np.stack([steps * np.cos(heading), steps * np.sin(heading)], axis=1)
    origin = rng.choice([0.0, 1e4, -3e5]) * np.ones(2)
    points = origin + np.concatenate([[[0.0, 0.0]], np.cumsum(moves, axis=0)])
    if rng.random() < 0.3:  # a closed loop driven twice, as the shipped paths are
        points = np.concatenate([points, points[1:], points[:1]])
    return Path(points=points, speeds_m_s=np.full(len(points) - 1, 1.0))


def test_follower_search_that_stops_early_finds_what_the_full_scan_finds() -> None:
    """Bit for bit, on random paths, windows, starting segments and points near and far."""
    rng = np.random.default_rng(11)
    for _ in range(60):
        path = _random_path(rng)
        follower = PathFollower(path, search_segments=int(rng.choice([1, 2, 5, 40, 40, 120])))
        pts = path.points
        for _ in range(100):
            follower._seg = int(rng.integers(0, len(pts) - 1))
            kind = rng.random()
            if kind < 0.1:  # a vertex exactly
                north, east = pts[int(rng.integers(0, len(pts)))].tolist()
            else:
                sigma = rng.choice([1e-3, 0.05, 0.5, 3.0, 1e3])
                north, east = (pts[follower._seg] + rng.normal(0.0, sigma, 2)).tolist()
            found = follower._closest(north, east)
            assert found == _full_window_scan(follower, north, east)
            assert found == _vectorised_closest(follower, north, east)
    follower = PathFollower(rounded_rectangle(laps=2))
    for north, east in ((math.nan, 0.0), (0.0, math.inf), (math.inf, -math.inf)):
        follower._seg = 7
        got, want = follower._closest(north, east), _full_window_scan(follower, north, east)
        assert got[0] == want[0] == 7
        assert str(got) == str(want)  # NaN as NaN


def test_window_clearances_bound_the_rest_of_each_window_from_below() -> None:
    """Each clearance is at most the true distance from the window's vertex, and near it."""
    rng = np.random.default_rng(12)
    for _ in range(20):
        path = _random_path(rng)
        pts, search = path.points, int(rng.choice([1, 3, 40]))
        clearances = window_clearances(pts, search, 8)
        n = len(pts) - 1
        assert len(clearances) == n
        for i in rng.integers(0, n, size=min(n, 30)).tolist():
            for k in range(1, 9):
                rest = range(i + k, min(i + search, n))
                if not rest:
                    assert clearances[i][k - 1] == math.inf
                    continue
                true = min(_point_to_segment(pts[i], pts[j], pts[j + 1]) for j in rest)
                assert true - 1e-5 - 1e-8 * true <= clearances[i][k - 1] < true


def _point_to_segment(p: FloatArray, a: FloatArray, b: FloatArray) -> float:
    ab, ap = b - a, p - a
    length2 = float(ab @ ab)
    t = 0.0 if length2 == 0.0 else min(max(float(ap @ ab) / length2, 0.0), 1.0)
    return float(np.hypot(*(ap - t * ab)))
