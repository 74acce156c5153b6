"""Dynamic inversion (standstill, reverse) and allocation to the four channels."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from roverd.config import ActuatorConfig, ChannelConfig, ChannelStatus, ModelConfig
from roverd.control.adaptive import AdaptiveController
from roverd.control.allocation import Allocator
from roverd.control.inversion import (
    effective_speed,
    invert_speed,
    invert_yaw,
    model_speed_accel,
    model_yaw_accel,
)
from roverd.control.types import Command, VehicleState

from .helpers import controller_config

MODEL = ModelConfig()


@given(
    st.floats(-3, 3),
    st.floats(-3, 3),
    st.floats(-1, 1),
    st.floats(-3, 3).filter(lambda v: abs(v) > 0.31),
)
def test_inversion_reproduces_the_asked_acceleration(
    nu_v: float, nu_r: float, r: float, v: float
) -> None:
    throttle = invert_speed(MODEL, nu_v, v)
    assert model_speed_accel(MODEL, throttle, v) == pytest.approx(nu_v, abs=1e-9)
    v_eff = effective_speed(v, v, MODEL.min_steer_speed_m_s)
    steer = invert_yaw(MODEL, nu_r, r, v_eff)
    assert model_yaw_accel(MODEL, steer, r, v_eff) == pytest.approx(nu_r, abs=1e-9)


def test_yaw_inverse_flips_sign_in_reverse() -> None:
    forward = invert_yaw(MODEL, 0.2, 0.0, effective_speed(1.0, 1.0, 0.3))
    reverse = invert_yaw(MODEL, 0.2, 0.0, effective_speed(-1.0, -1.0, 0.3))
    assert forward > 0.0 > reverse
    assert forward == pytest.approx(-reverse)


@pytest.mark.parametrize("v", [0.0, 1e-9, -1e-9, 0.05, -0.05, 0.29])
def test_yaw_inverse_is_bounded_at_standstill(v: float) -> None:
    v_eff = effective_speed(v, 1.0, MODEL.min_steer_speed_m_s)
    assert abs(v_eff) == MODEL.min_steer_speed_m_s
    assert v_eff > 0.0  # asked to go forward: noise around zero cannot flip the steering
    steer = invert_yaw(MODEL, 0.5, 0.1, v_eff)
    assert math.isfinite(steer)
    assert abs(steer) <= (0.5 + MODEL.Kdr * 0.1) / (MODEL.Kw * MODEL.min_steer_speed_m_s) + 1e-12


def test_standstill_direction_follows_the_reference_when_reversing() -> None:
    assert effective_speed(0.0, -1.0, 0.3) == -0.3
    assert effective_speed(0.0, 0.0, 0.3) == 0.3


def test_controller_at_standstill_and_in_reverse_gives_finite_bounded_outputs() -> None:
    ctrl = AdaptiveController(controller_config())
    limit = ctrl.cfg.actuators.steer_limit_rad
    for v in (0.0, -0.0, 1e-12, -0.5, -1.5):
        for _ in range(50):
            out = ctrl.step(VehicleState(v, 0.3, 0.0), Command(v, 0.0), 0.01).outputs
            assert all(math.isfinite(x) for x in out.as_tuple())
            assert abs(out.steer_front_rad) <= limit


def test_reverse_heading_correction_steers_the_right_way() -> None:
    """Reversing and pointing right of the command: the nose must swing left (r < 0)."""
    ctrl = AdaptiveController(controller_config())
    state = VehicleState(-1.0, 0.2, 0.0)
    ctrl.reset(state)
    for _ in range(100):
        result = ctrl.step(state, Command(-1.0, 0.0), 0.01)
    steer = result.outputs.steer_front_rad
    # in reverse the yaw rate is Kw * V * steer with V < 0: positive steer turns the nose left
    assert MODEL.Kw * state.speed_m_s * steer < 0.0


def _actuators(**channels: ChannelConfig) -> ActuatorConfig:
    return ActuatorConfig(throttle_rate_limit_per_s=1e6, steer_rate_limit_rad_s=1e6, **channels)


def test_equal_allocation() -> None:
    a = Allocator(_actuators()).allocate(0.4, 0.1, 0.01)
    assert a.outputs.as_tuple() == pytest.approx((0.4, 0.4, 0.1, 0.1))
    assert not a.throttle_saturated and not a.steer_saturated


def test_fixed_rear_steering_is_compensated_by_the_front() -> None:
    fixed = ChannelConfig(status=ChannelStatus.FIXED, fixed_value=0.0)
    a = Allocator(_actuators(rear_steer=fixed)).allocate(0.0, 0.1, 0.01)
    assert a.outputs.steer_rear_rad == 0.0
    assert a.outputs.steer_front_rad == pytest.approx(0.2)
    assert a.steer_effective_rad == pytest.approx(0.1)
    # beyond what the front alone can do: saturated, effective mean reported for hedging
    b = Allocator(_actuators(rear_steer=fixed)).allocate(0.0, 0.4, 0.01)
    assert b.outputs.steer_front_rad == pytest.approx(0.45)
    assert b.steer_effective_rad == pytest.approx(0.225)
    assert b.steer_saturated


def test_failed_throttle_goes_neutral_and_partner_doubles() -> None:
    failed = ChannelConfig(status=ChannelStatus.FAILED)
    a = Allocator(_actuators(front_throttle=failed)).allocate(0.3, 0.0, 0.01)
    assert a.outputs.throttle_front == 0.0
    assert a.outputs.throttle_rear == pytest.approx(0.6)


def test_rate_limits_hold_and_are_reported_as_saturation() -> None:
    alloc = Allocator(ActuatorConfig(throttle_rate_limit_per_s=2.0, steer_rate_limit_rad_s=1.0))
    a = alloc.allocate(1.0, 0.4, 0.01)
    assert a.outputs.throttle_front == pytest.approx(0.02)
    assert a.outputs.steer_front_rad == pytest.approx(0.01)
    assert a.throttle_saturated and a.steer_saturated


@given(st.floats(-10, 10), st.floats(-10, 10))
def test_outputs_never_exceed_position_limits(throttle: float, steer: float) -> None:
    cfg = _actuators()
    out = Allocator(cfg).allocate(throttle, steer, 0.01).outputs
    assert all(abs(t) <= cfg.throttle_limit for t in (out.throttle_front, out.throttle_rear))
    assert all(abs(s) <= cfg.steer_limit_rad for s in (out.steer_front_rad, out.steer_rear_rad))
