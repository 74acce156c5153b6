"""The adaptive law: the derived sign converges, the flipped one diverges; bounds hold."""

from __future__ import annotations

import numpy as np

from roverd.control.adaptive import AdaptiveController
from roverd.control.rbf import AdaptiveChannel, RbfBasis
from roverd.control.types import Command, VehicleState
from roverd.sim.runner import ControllerKind, run_scenario

from .helpers import NOISELESS, controller_config, heading_steps_scenario, speed_steps_scenario

HALF_STEERING = [
    {"kind": "scale", "channel": "steer_front", "value": 0.5},
    {"kind": "scale", "channel": "steer_rear", "value": 0.5},
]
NO_BOUND = {
    "adaptation": {
        "weight_bound": 1e9,
        "output_limit_yaw_rad_s2": 1e9,
        "output_limit_speed_m_s2": 1e9,
    }
}


def test_derived_sign_learns_a_halved_steering_gain() -> None:
    scenario = heading_steps_scenario(duration_s=120.0, faults=HALF_STEERING)
    adaptive = run_scenario(scenario, ControllerKind.ADAPTIVE, window_s=30.0).metrics
    fixed = run_scenario(scenario, ControllerKind.FIXED, window_s=30.0).metrics
    key = "rms_heading_error_rad"
    windows = list(zip(adaptive["windows"], fixed["windows"], strict=True))
    # learning takes the first window (the fault is there from t = 0); then half or less
    assert windows[0][0][key] < 0.75 * windows[0][1][key]
    for a, f in windows[1:]:
        assert a[key] < 0.5 * f[key]
    assert adaptive["max_weight_norm"] < 0.5 * scenario.controller_config().adaptation.weight_bound


def test_flipped_sign_diverges_on_the_yaw_channel() -> None:
    scenario = heading_steps_scenario(duration_s=60.0, faults=HALF_STEERING, controller=NO_BOUND)
    cfg = scenario.controller_config()
    derived = run_scenario(scenario, controller=AdaptiveController(cfg)).metrics
    flipped_ctrl = AdaptiveController(cfg, adaptation_sign=-1.0)
    flipped = run_scenario(scenario, controller=flipped_ctrl).metrics
    fixed = run_scenario(scenario, ControllerKind.FIXED).metrics
    key = "rms_heading_error_rad"
    # within seconds the flipped law is far worse than no adaptation at all
    assert flipped[key] > 3.0 * fixed[key]
    assert flipped["max_weight_norm"] > 20.0 * derived["max_weight_norm"]
    assert derived[key] < fixed[key]


def test_flipped_sign_diverges_on_the_speed_channel() -> None:
    plant = {"kind": "lowfi", "params": {"Kdv": 0.2}}
    scenario = speed_steps_scenario(duration_s=60.0, plant=plant, controller=NO_BOUND)
    cfg = scenario.controller_config()
    derived = run_scenario(scenario, controller=AdaptiveController(cfg)).metrics
    flipped = run_scenario(
        scenario, controller=AdaptiveController(cfg, adaptation_sign=-1.0)
    ).metrics
    fixed = run_scenario(scenario, ControllerKind.FIXED).metrics
    key = "rms_speed_error_m_s"
    assert derived[key] < 0.7 * fixed[key]
    assert flipped[key] > 2.0 * fixed[key]


def test_weight_bound_holds_under_a_sustained_error() -> None:
    basis = RbfBasis([(-1.0, 1.0)], 3, 1.0)
    channel = AdaptiveChannel(basis, kp=1.0, ki=0.3, gamma=100.0, weight_bound=2.0, dead_zone=0.0)
    phi = basis([0.3])
    for _ in range(20000):
        channel.update(phi, z_integral=5.0, z_error=1.0, dt_s=0.01)
        assert channel.weight_norm <= 2.0 + 1e-12
    assert channel.weight_norm > 1.99  # it did push against the bound


def test_dead_zone_stops_adaptation_on_small_errors() -> None:
    basis = RbfBasis([(-1.0, 1.0)], 3, 1.0)
    channel = AdaptiveChannel(
        basis, kp=1.0, ki=0.0, gamma=10.0, weight_bound=5.0, dead_zone=0.01, filter_tau_s=0.01
    )
    assert not channel.update(basis([0.0]), 0.0, 0.005, 0.01)
    assert channel.weight_norm == 0.0
    assert channel.update(basis([0.0]), 0.0, 0.5, 0.01)


def test_hedging_prevents_weight_windup_while_saturated() -> None:
    """A speed the throttle cannot reach: hedged weights stay small, unhedged ones wind up."""
    plant = {"kind": "lowfi"}
    # 3.0 m/s needs throttle 1.0 on the model; the limit is 0.5
    base = {"actuators": {"throttle_limit": 0.5}}
    scenario = speed_steps_scenario(
        duration_s=40.0, plant=plant, speeds=(3.0,), controller=base, sensor=NOISELESS
    )
    hedged = run_scenario(scenario, ControllerKind.ADAPTIVE)
    unhedged_cfg = controller_config({**base, "adaptation": {"hedging": False}})
    unhedged_ctrl = AdaptiveController(unhedged_cfg)
    unhedged = run_scenario(scenario, controller=unhedged_ctrl)
    assert hedged.metrics["saturation_fraction"] > 0.9  # it really was saturated
    hedged_max = float(np.max(hedged.trace.weight_norm_speed))
    unhedged_max = float(np.max(unhedged.trace.weight_norm_speed))
    assert hedged_max < 0.05
    assert unhedged_max > 20.0 * hedged_max


def test_adaptation_fault_falls_back_and_keeps_weights() -> None:
    cfg = controller_config({"adaptation": {"output_limit_yaw_rad_s2": 0.01}})
    ctrl = AdaptiveController(cfg)
    ctrl.nn_yaw.weights[0] = 1.0  # bias weight alone gives output 1.0 > 0.01
    result = ctrl.step(VehicleState(1.0, 0.0, 0.0), Command(1.0, 0.0), 0.01)
    assert "yaw network output" in result.diagnostics.adaptation_fault
    assert result.diagnostics.nn_yaw_rad_s2 == 0.0
    assert ctrl.adaptation_fault
    assert ctrl.nn_yaw.weights[0] == 1.0  # kept for inspection
    assert result.diagnostics.controller_active == "fixed"
    assert result.diagnostics.fallback_reason == result.diagnostics.adaptation_fault
    ctrl.reset_adaptation()
    assert ctrl.adapting
    assert all(w == 0.0 for w in ctrl.nn_yaw.weights)
