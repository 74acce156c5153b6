"""The adaptive law: the derived sign converges, the flipped one diverges; bounds hold."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from roverd.control.adaptive import AdaptiveController
from roverd.control.params import AdaptationConfig
from roverd.control.rbf import AdaptiveChannel, RbfBasis
from roverd.control.types import Command, VehicleState
from roverd.sim.runner import ControllerKind, Trace, run_scenario
from roverd.sim.scenario import load_scenario

from .helpers import NOISELESS, controller_config, heading_steps_scenario, speed_steps_scenario

ROOT = Path(__file__).resolve().parent.parent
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
# the speed channel's network is off by default (params.AdaptationConfig.speed_network)
SPEED_NETWORK_NO_BOUND = {"adaptation": {**NO_BOUND["adaptation"], "speed_network": True}}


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
    scenario = speed_steps_scenario(duration_s=60.0, plant=plant, controller=SPEED_NETWORK_NO_BOUND)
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
    base = {"actuators": {"throttle_limit": 0.5}, "adaptation": {"speed_network": True}}
    scenario = speed_steps_scenario(
        duration_s=40.0, plant=plant, speeds=(3.0,), controller=base, sensor=NOISELESS
    )
    hedged = run_scenario(scenario, ControllerKind.ADAPTIVE)
    unhedged_cfg = controller_config(
        {**base, "adaptation": {"speed_network": True, "hedging": False}}
    )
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


def _speed_error_rms(trace: Trace, start_s: float, end_s: float) -> float:
    window = trace.tracking & (trace.t_s >= start_s) & (trace.t_s < end_s)
    return float(np.sqrt(np.mean(trace.speed_error_m_s()[window] ** 2)))


def test_the_speed_network_is_off_by_default_and_would_overshoot_a_friction_step() -> None:
    """Beside the plant estimate, a speed network learns the estimate's lag and then
    overshoots with it (docs/controller.md, "The speed network")."""
    path = ROOT / "config" / "scenarios" / "suite" / "friction-rising-nonlinear.toml"
    scenario = load_scenario(path).model_copy(update={"duration_s": 70.0})
    assert not AdaptationConfig().speed_network
    default = run_scenario(scenario, ControllerKind.ADAPTIVE)
    assert float(np.max(default.trace.weight_norm_speed)) == 0.0
    cfg = scenario.controller_config()
    on = cfg.model_copy(
        update={"adaptation": cfg.adaptation.model_copy(update={"speed_network": True})}
    )
    with_network = run_scenario(scenario, controller=AdaptiveController(on))
    assert float(np.max(with_network.trace.weight_norm_speed)) > 0.01  # it did learn
    # the friction steps at 50 s: 1-3 s after it the network's overshoot
    assert _speed_error_rms(default.trace, 51.0, 53.0) < 0.5 * _speed_error_rms(
        with_network.trace, 51.0, 53.0
    )
    assert default.metrics["rms_speed_error_m_s"] < with_network.metrics["rms_speed_error_m_s"]
