"""The MuJoCo 5-body plant: physical sanity, and eq. 27 fitted to it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roverd.errors import ScenarioError
from roverd.sim.ackermann import wheel_angles
from roverd.sim.mujoco_plant import MujocoParams, MujocoPlant, mjcf
from roverd.sim.scenario import FaultSpec, InitialState, PlantSpec
from roverd.sim.simplant import FaultSchedule, make_plant
from roverd.sim.sysid import fit_speed, fit_yaw

DT = 0.01


def drive(plant: MujocoPlant, u: list[float], seconds: float) -> np.ndarray:
    states = []
    for _ in range(round(seconds / DT)):
        plant.step(np.array(u), DT)
        states.append(plant.state.copy())
    return np.array(states)


def test_model_is_generated_from_the_parameters() -> None:
    xml = mjcf(MujocoParams(wheelbase_m=0.5, mu=0.4, elliptic_cone=1.0))
    assert 'cone="elliptic"' in xml and 'friction="0.4' in xml
    assert xml.count("<body") == 5  # a chassis and four wheels
    assert 'cone="pyramidal"' in mjcf(MujocoParams())


def test_standing_still_stays_still() -> None:
    plant = MujocoPlant(MujocoParams(), InitialState())
    states = drive(plant, [0, 0, 0, 0], 5.0)
    assert np.max(np.abs(states[:, 2])) < 0.01
    assert np.hypot(states[-1, 0], states[-1, 1]) < 0.01


def test_constant_throttle_reaches_a_steady_speed() -> None:
    plant = MujocoPlant(MujocoParams(), InitialState())
    states = drive(plant, [0.4, 0.4, 0, 0], 12.0)
    late = states[-200:, 2]
    assert 1.0 < late.mean() < 1.4  # about 3 m/s per unit throttle, less rolling losses
    assert late.std() < 0.01
    assert abs(states[-1, 1]) < 0.05  # straight


def test_constant_steering_circle_matches_the_geometry() -> None:
    p = MujocoParams(steer_servo_lag_s=0.1)
    plant = MujocoPlant(p, InitialState())
    states = drive(plant, [0.35, 0.35, 0.15, 0.15], 25.0)
    v, r = states[-500:, 2].mean(), states[-500:, 4].mean()
    kinematic = 2.0 * math.tan(0.15) / p.wheelbase_m  # curvature of 4WS with both at 0.15
    assert r / v == pytest.approx(kinematic, rel=0.1)  # within the slip one expects
    assert r > 0  # positive steering turns right


def test_suspension_and_steering_stay_within_their_limits() -> None:
    p = MujocoParams(steer_servo_lag_s=0.05)
    plant = MujocoPlant(p, InitialState())
    for u in ([1, 1, 0.8, 0.8], [-1, -1, -0.8, -0.8], [1, 1, 0.8, -0.8]):
        drive(plant, u, 2.0)
        assert np.all(np.abs(plant.suspension_m) <= p.suspension_travel_m + 0.005)
        assert np.all(np.abs(plant.state[5:9]) <= p.steer_max_rad + 0.01)


def test_rear_steering_stuck_halves_the_yaw_rate_gain() -> None:
    both = MujocoPlant(MujocoParams(steer_servo_lag_s=0.1), InitialState())
    front = MujocoPlant(MujocoParams(steer_servo_lag_s=0.1), InitialState())
    s_both = drive(both, [0.35, 0.35, 0.08, 0.08], 20.0)
    s_front = drive(front, [0.35, 0.35, 0.08, 0.0], 20.0)
    ratio = s_front[-300:, 4].mean() / s_both[-300:, 4].mean()
    assert ratio == pytest.approx(0.5, abs=0.08)


def test_ackermann_inner_wheel_turns_more() -> None:
    fl, fr, rl, rr = wheel_angles(0.2, 0.2, 0.44, 0.40)
    assert fr > fl > 0 and rr < rl < 0  # right turn: the right wheels are inside
    assert wheel_angles(0.1, 0.0, 0.44, 0.4)[2:] == (0.0, 0.0)


@pytest.mark.slow
def test_eq27_fits_the_default_plant() -> None:
    """Kdv 0.8, Kv 2.4, Kdr 0.35, Kw 1.6 within 30%, responses explained with R^2 >= 0.9."""
    plant = MujocoPlant(MujocoParams(), InitialState())
    throttle = np.repeat([0.2, 0.5, 0.3, 0.7, 0.1, 0.4], 800)
    speed = drive_log(plant, [[t, t, 0, 0] for t in throttle])[:, 2]
    fit_v = fit_speed(speed, throttle, DT)
    plant = MujocoPlant(MujocoParams(), InitialState())
    steer = np.concatenate([np.zeros(500), np.repeat([0.1, -0.1, 0.15, -0.05, 0.0, 0.12], 1000)])
    states = drive_log(plant, [[0.35, 0.35, s, s] for s in steer])
    fit_r = fit_yaw(states[500:, 4], states[500:, 2], steer[500:], DT)
    assert fit_v.r_squared >= 0.9 and fit_r.r_squared >= 0.9
    assert fit_v.damping == pytest.approx(0.8, rel=0.3)
    assert fit_v.gain == pytest.approx(2.4, rel=0.3)
    assert fit_r.damping == pytest.approx(0.35, rel=0.3)
    assert fit_r.gain == pytest.approx(1.6, rel=0.3)


def drive_log(plant: MujocoPlant, inputs: list[list[float]]) -> np.ndarray:
    """States *before* each input is applied, as a logger sees them."""
    states = []
    for u in inputs:
        states.append(plant.state.copy())
        plant.step(np.array(u, dtype=float), DT)
    return np.array(states)


def test_a_friction_fault_changes_the_contact() -> None:
    plant = make_plant(PlantSpec(kind="mujoco"), InitialState())
    faults = FaultSchedule([FaultSpec(at_s=0.0, kind="param", param="mu", value=0.2)])
    faults.apply(0.0, np.zeros(4), plant)
    assert isinstance(plant, MujocoPlant)
    assert plant.params.mu == 0.2
    assert plant.model.geom_friction[plant.model.geom("ground").id][0] == pytest.approx(0.2)


def _steady_speed(params: MujocoParams, changes: dict[str, float], throttle: float = 0.4) -> float:
    plant = MujocoPlant(params, InitialState())
    drive(plant, [throttle, throttle, 0, 0], 4.0)
    for name, value in changes.items():
        plant.set_param(name, value)
    return float(drive(plant, [throttle, throttle, 0, 0], 8.0)[-200:, 2].mean())


def test_terrain_drag_drive_loss_and_payload_change_mid_run() -> None:
    p = MujocoParams()
    nominal = _steady_speed(p, {})
    # rolling resistance 0.1 m g = 19.6 N against about 4 x 1.2 N m / 0.08 m at stall
    assert _steady_speed(p, {"rolling_resistance": 0.1}) < nominal - 0.2
    # rear drive lost: front motors alone, the rear wheels spin freely (no back-EMF drag)
    lost = _steady_speed(p, {"drive_scale_rear": 0.0})
    assert 0.5 * nominal < lost < 1.01 * nominal
    # a payload: the chassis mass doubles, the steady speed barely changes (drag is the motors')
    plant = MujocoPlant(p, InitialState())
    plant.set_param("chassis_mass_kg", 36.0)
    assert float(np.sum(plant.model.body_mass)) == pytest.approx(40.0, abs=0.01)
    heavy = drive(plant, [0.4, 0.4, 0, 0], 2.0)[:, 2]
    light = drive(MujocoPlant(p, InitialState()), [0.4, 0.4, 0, 0], 2.0)[:, 2]
    assert heavy[50] < 0.8 * light[50]  # it accelerates more slowly
    with pytest.raises(ScenarioError, match="cannot change"):
        plant.set_param("wheelbase_m", 0.5)


def test_steering_efficiency_scales_the_delivered_angle() -> None:
    full = MujocoPlant(MujocoParams(steer_servo_lag_s=0.1), InitialState())
    weak = MujocoPlant(MujocoParams(steer_servo_lag_s=0.1, steer_efficiency=0.55), InitialState())
    r_full = drive(full, [0.35, 0.35, 0.08, 0.08], 10.0)[-300:, 4].mean()
    r_weak = drive(weak, [0.35, 0.35, 0.08, 0.08], 10.0)[-300:, 4].mean()
    assert r_weak / r_full == pytest.approx(0.55, abs=0.05)
