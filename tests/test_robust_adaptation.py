"""Projection binds, the fall-back says why and comes back, bias does not drift,
and identify-then-tune gives the margins it claims."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from roverd.config import deep_merge
from roverd.control import tuning
from roverd.control.adaptive import AdaptiveController
from roverd.control.params import ActuatorConfig, AdaptationConfig
from roverd.control.rbf import AdaptiveChannel, RbfBasis, training_ratio
from roverd.control.tuning import (
    GAIN_MARGIN_MIN_DB,
    PHASE_MARGIN_MIN_DEG,
    PlantEstimate,
    design_controller,
)
from roverd.control.types import Command, VehicleState
from roverd.sim.runner import ControllerKind, run_scenario
from roverd.sim.scenario import load_scenario

from .helpers import NOISELESS, controller_config, heading_steps_scenario

HALF_STEERING = [
    {"kind": "scale", "channel": "steer_front", "value": 0.5},
    {"kind": "scale", "channel": "steer_rear", "value": 0.5},
]


def test_projection_binds_in_closed_loop_and_holds_the_bound() -> None:
    """A bound small enough to be reached: the yaw weights ride on it, never past it.

    The network alone (the estimator would leave it little to learn).
    """
    bound = 0.08
    scenario = heading_steps_scenario(
        duration_s=90.0,
        faults=HALF_STEERING,
        controller={"adaptation": {"weight_bound": bound, "estimator": False}},
    )
    ctrl = AdaptiveController(scenario.controller_config())
    result = run_scenario(scenario, controller=ctrl)
    yaw_norms = result.trace.weight_norm_yaw
    assert float(yaw_norms.max()) <= bound + 1e-9
    assert float(yaw_norms.max()) >= 0.999 * bound  # projection really acted
    assert not ctrl.fallback_reason
    fixed = run_scenario(scenario, ControllerKind.FIXED).metrics
    # bounded learning still helps, it does not destabilise
    assert result.metrics["rms_heading_error_rad"] < fixed["rms_heading_error_rad"]


def _tripped_controller(**adaptation: object) -> AdaptiveController:
    cfg = controller_config(
        {"adaptation": {"output_limit_yaw_rad_s2": 0.01, "fallback_retry_s": 1.0, **adaptation}}
    )
    ctrl = AdaptiveController(cfg)
    ctrl.nn_yaw.weights[0] = 1.0  # bias weight alone gives output 1.0 > 0.01
    return ctrl


def _drive(ctrl: AdaptiveController, seconds: float) -> list[str]:
    active = []
    for _ in range(round(seconds / 0.01)):
        d = ctrl.step(VehicleState(1.0, 0.0, 0.0), Command(1.0, 0.0), 0.01).diagnostics
        active.append(d.controller_active)
    return active


def test_fall_back_says_why_and_comes_back_after_the_retry_interval() -> None:
    ctrl = _tripped_controller()
    first = ctrl.step(VehicleState(1.0, 0.0, 0.0), Command(1.0, 0.0), 0.01).diagnostics
    assert first.controller_active == "fixed"
    assert "yaw network output" in first.fallback_reason
    active = _drive(ctrl, 1.5)
    assert active[0] == "fixed"
    assert active[-1] == "adaptive"  # back, from zero weights
    assert not ctrl.fallback_reason
    assert ctrl.nn_yaw.weight_norm < 0.5


def test_fall_back_stops_retrying_after_max_retries_until_adapt_on() -> None:
    ctrl = _tripped_controller(fallback_max_retries=0)
    _drive(ctrl, 2.0)
    assert ctrl.active.value == "fixed"
    assert ctrl.fallback_reason  # still says why
    ctrl.set_adaptation(True)  # the operator's way back
    assert ctrl.active.value == "adaptive"
    assert not ctrl.fallback_reason


def test_fall_back_to_the_baseline_runs_the_baseline() -> None:
    ctrl = _tripped_controller(fallback="baseline", fallback_retry_s=100.0)
    active = _drive(ctrl, 0.5)
    assert set(active[1:]) == {"baseline"}
    d = ctrl.step(VehicleState(1.0, 0.0, 0.0), Command(1.0, 0.0), 0.01).diagnostics
    assert "yaw network output" in d.fallback_reason


def test_training_ratio_keeps_the_lyapunov_matrices_positive() -> None:
    """P = [[Kp rho + Ki, rho], [rho, 1]] and Q = diag(2 Ki rho, 2 (Kp - rho)) are > 0."""
    for kp, ki, damping in [
        (2.67, 1.85, 0.35),
        (24.2, 35.5, 10.9),
        (2.0, 1.0, 7.6),
        (1.0, 0.3, 0.8),
    ]:
        rho = training_ratio(kp, ki, damping)
        assert 0.0 < rho < kp
        p11, p12, p22 = kp * rho + ki, rho, 1.0
        assert p11 > 0.0 and p11 * p22 - p12 * p12 > 0.0
        assert 2.0 * ki * rho > 0.0 and 2.0 * (kp - rho) > 0.0


def test_dead_zone_grows_with_the_measured_noise() -> None:
    basis = RbfBasis([(-1.0, 1.0)], 3, 1.0)
    zones = []
    for sigma in (0.005, 0.015):
        channel = AdaptiveChannel(basis, kp=2.0, ki=1.0, gamma=1.0, weight_bound=5.0, dead_zone=0.0)
        rng = __import__("random").Random(3)
        for _ in range(2000):
            channel.observe(0.0, rng.gauss(0.0, sigma), 0.01)
        zones.append(channel.dead_zone)
    assert zones[1] == pytest.approx(3.0 * zones[0], rel=0.2)


GYRO_BIAS = {**NOISELESS, "yaw_rate_bias_rad_s": 0.01}


def test_gyro_bias_does_not_drift_the_adaptation() -> None:
    """Under a gyro bias the adaptive equilibrium is the fixed controller's own."""
    scenario = heading_steps_scenario(duration_s=120.0).model_copy(
        update={"sensor": heading_steps_scenario().sensor.model_copy(update=GYRO_BIAS)}
    )
    adaptive = run_scenario(scenario, ControllerKind.ADAPTIVE).metrics
    fixed = run_scenario(scenario, ControllerKind.FIXED).metrics
    key = "rms_heading_error_rad"
    assert adaptive[key] <= 1.1 * fixed[key] + 0.002
    # and the old training signal (rho from Q = diag(0.05, 1)) did drift: the check can fail
    cfg = scenario.controller_config()
    old = AdaptiveController(cfg)
    fb = cfg.feedback
    old.nn_yaw.rho = 0.05 / (2.0 * fb.Ki_heading) * 2.0 * fb.Kp_yaw_rate  # ~p12/p22 of the old P
    drifted = run_scenario(scenario, controller=old).metrics
    assert drifted[key] > 1.1 * fixed[key] + 0.002


PLANTS = [
    PlantEstimate(0.8, 2.4, 0.35, 1.6, 0.1, 0.05),  # the paper's rover (nonlinear plant)
    PlantEstimate(0.97, 2.73, 10.9, 48.6, 0.1, 0.036),  # the crisp MuJoCo rover, identified
    PlantEstimate(0.5, 1.5, 0.0, 3.0, 0.3, 0.2),  # slow actuators, no yaw damping
]


@pytest.mark.parametrize("plant", PLANTS)
def test_design_meets_its_margins_below_the_actuator_bandwidth(plant: PlantEstimate) -> None:
    tuning = design_controller(plant, max_speed_m_s=2.5)
    cfg = controller_config(tuning.controller)  # the printed table loads
    assert cfg.model.Kdr == pytest.approx(plant.kdr, rel=0.01)
    speeds = sorted({m.speed_m_s for m in tuning.margins})
    assert speeds[0] == 0.5 and speeds[-1] == 2.5
    for m in tuning.margins:
        assert m.phase_margin_deg >= PHASE_MARGIN_MIN_DEG - 1.0, m
        # a negative figure is a lower gain margin (a type-3 loop: the baseline's heading
        # integral on a rover without yaw damping): the gain may fall that far
        assert abs(m.gain_margin_db) >= GAIN_MARGIN_MIN_DB, m
        lag = plant.throttle_lag_s if m.channel.endswith("speed") else plant.steer_lag_s
        assert m.crossover_rad_s <= 1.05 / (3.0 * lag), m
    # the yaw feedback never fights the damping it cancels (the crisp rover's old failure)
    assert cfg.feedback.Kp_yaw_rate > cfg.model.Kdr


def _noisy(plant: PlantEstimate, times: float) -> PlantEstimate:
    """``plant`` seen through ``times`` the NAV420 model's noise."""
    return replace(
        plant,
        speed_noise_m_s=0.02 * times,
        yaw_rate_noise_rad_s=0.005 * times,
        heading_noise_rad=0.002 * times,
    )


def _command_noise(plant: PlantEstimate, controller: dict[str, Any]) -> tuple[float, float]:
    """(throttle, steering) deviation the sensor's noise alone gives through the feedback,
    written out from the control law (the inversion takes ``Kd x`` back off ``Kp e``)."""
    fb = controller["feedback"]
    throttle = (fb["Kp_speed"] - plant.kdv) * plant.speed_noise_m_s / plant.kv
    steer = math.hypot(
        (fb["Kp_yaw_rate"] - plant.kdr) * plant.yaw_rate_noise_rad_s,
        fb["Ki_heading"] * plant.heading_noise_rad,
    ) / (plant.kw * 1.0)  # at the design speed, 1 m/s
    return throttle, steer


@pytest.mark.parametrize("plant", PLANTS[:2])
def test_the_nav420_model_s_noise_leaves_the_shipped_designs_as_they_were(
    plant: PlantEstimate,
) -> None:
    quiet = design_controller(plant, 2.5).controller
    assert design_controller(_noisy(plant, 1.0), 2.5).controller == quiet
    # a weaker throttle has less room for the same noise: kv 1.5 slows d to 7.4 rad/s
    weak = design_controller(_noisy(PLANTS[2], 1.0), 2.5).controller
    assert weak["adaptation"]["estimator_disturbance_bandwidth_rad_s"] < 8.0


@pytest.mark.parametrize("plant", PLANTS)
def test_a_noisy_sensor_lowers_the_gains_to_the_noise_bound(plant: PlantEstimate) -> None:
    limits = ActuatorConfig()
    quiet = design_controller(plant, 2.5).controller
    for times in (3.0, 10.0, 30.0):
        noisy = _noisy(plant, times)
        tuning = design_controller(noisy, 2.5)
        throttle, steer = _command_noise(noisy, tuning.controller)
        # what the design reports is what the printed gains give (to their rounding)
        assert tuning.noise_shares["throttle"] == pytest.approx(throttle, rel=0.02)
        assert tuning.noise_shares["steering"] == pytest.approx(
            steer / limits.steer_limit_rad, rel=0.02
        )
        # the bound (a tenth of the limit), or the slowest loop the grid has
        slowest = tuning.margins[0].crossover_rad_s <= 0.06
        assert throttle <= 0.1 * limits.throttle_limit + 1e-3 or slowest
        assert steer <= 0.1 * limits.steer_limit_rad + 1e-3 or slowest
        for key in ("Kp_speed", "Kp_yaw_rate", "Ki_heading"):
            assert tuning.controller["feedback"][key] <= quiet["feedback"][key]
        for m in tuning.margins:
            assert m.phase_margin_deg >= PHASE_MARGIN_MIN_DEG - 1.0, m
    # the feedback gives way at ten times the noise on the paper rover (throttle 0.068
    # of its limit from Kp_speed - Kdv = 1.63 at 0.2 m/s would be 0.136)
    paper = design_controller(_noisy(PLANTS[0], 10.0), 2.5).controller
    assert paper["feedback"]["Kp_speed"] < quiet["feedback"]["Kp_speed"] or plant is not PLANTS[0]


def test_the_disturbance_estimate_slows_within_what_the_noise_leaves() -> None:
    plant = PLANTS[0]
    default = AdaptationConfig().estimator_disturbance_bandwidth_rad_s
    bandwidths = []
    for times in (1.0, 3.0, 10.0):
        noisy = _noisy(plant, times)
        controller = design_controller(noisy, 2.5).controller
        wd = controller["adaptation"].get("estimator_disturbance_bandwidth_rad_s", default)
        bandwidths.append(wd)
        throttle, _ = _command_noise(noisy, controller)
        # the estimate's gain of about w_d on the measured speed, with the feedback's
        with_d = math.hypot(throttle, wd * noisy.speed_noise_m_s / plant.kv)
        floor = wd <= AdaptationConfig().estimator_gain_bandwidth_rad_s
        assert with_d <= 0.1 * 1.02 or floor
    assert bandwidths[0] == default  # nominal noise: as configured
    assert bandwidths[0] > bandwidths[1] > bandwidths[2]


def test_a_slow_servo_rate_lowers_the_crossover() -> None:
    plant = PLANTS[1]
    fast = design_controller(plant, 2.5)
    slow_rate = 0.2
    slow = design_controller(plant, 2.5, actuators=ActuatorConfig(steer_rate_limit_rad_s=slow_rate))
    wc = [next(m for m in t.margins if m.channel == "yaw").crossover_rad_s for t in (fast, slow)]
    assert wc[1] < 0.75 * wc[0]
    kd = slow.controller["feedback"]["Kp_yaw_rate"] - plant.kdr
    # a 0.3 rad/s yaw-rate error at the crossover asks for at most the servo's rate
    assert wc[1] * kd * 0.3 / plant.kw <= slow_rate * 1.05


QUIET_SENSOR = {
    "velocity_noise_m_s": 0.0,
    "heading_noise_rad": 0.0,
    "yaw_rate_noise_rad_s": 0.0,
    "position_noise_m": 0.0,
}


@pytest.mark.slow
def test_the_network_reading_the_pseudo_control_oscillates_and_the_reference_does_not() -> None:
    """The crisp rover with a 0.02 s servo (Kp_yaw_rate 77.5), rear steering stuck at 60 s,
    no sensor noise: the pseudo-control's feedback closes a loop through the basis that
    oscillated at 11.8 Hz once the weights grew (8 x the baseline's steering activity);
    the reference's acceleration closes none (1.4 x). With the learning loop at the
    crossover (twice the committed rate), where the loop through the basis was found; at
    half it the pseudo-control's activity is 2.6 x."""
    path = Path(__file__).parent.parent / "config/scenarios/suite"
    scenario = load_scenario(path / "crisp-tuned-lag-0.02-rear-steer-stuck-mujoco.toml")
    scenario = scenario.model_copy(
        update={"sensor": scenario.sensor.model_copy(update=QUIET_SENSOR)}
    )
    baseline = run_scenario(scenario, ControllerKind.BASELINE).metrics["steering_activity"]
    at_crossover = 2.0 * scenario.controller_config().adaptation.gamma_yaw
    activity = {}
    for source in ("reference", "pseudo-control"):
        adaptation = {"network_input": source, "gamma_yaw": at_crossover}
        controller = deep_merge(scenario.controller, {"adaptation": adaptation})
        run = scenario.model_copy(update={"controller": controller})
        activity[source] = run_scenario(run, ControllerKind.ADAPTIVE).metrics["steering_activity"]
    assert activity["reference"] <= 1.5 * baseline
    assert activity["pseudo-control"] > 3.0 * baseline


def _rear_stuck_run(kind: ControllerKind, yaw_rate_filter_s: float) -> tuple[float, float]:
    scenario = heading_steps_scenario(
        duration_s=60.0,
        controller={"feedback": {"yaw_rate_filter_s": yaw_rate_filter_s}},
        faults=[{"at_s": 20.0, "kind": "stuck", "channel": "steer_rear", "value": 0.0}],
    )
    metrics = run_scenario(scenario, kind).metrics
    return metrics["rms_heading_error_rad"], metrics["steering_activity"]


@pytest.mark.parametrize("kind", [ControllerKind.ADAPTIVE, ControllerKind.FIXED])
def test_the_yaw_rate_filter_takes_noise_out_of_the_steering_not_tracking(
    kind: ControllerKind,
) -> None:
    """The NAV420 model's gyro noise, heading steps, the rear steering stuck at 20 s (the
    adaptive inversion then doubles its gain on the noise): one sample of smoothing cuts
    the steering's per-tick change by a fifth or more and leaves the heading error."""
    error_raw, activity_raw = _rear_stuck_run(kind, 0.0)
    error, activity = _rear_stuck_run(kind, 0.01)
    assert activity < 0.8 * activity_raw, (activity, activity_raw)
    assert error < 1.05 * error_raw + 1e-4, (error, error_raw)


def test_the_designed_yaw_margin_counts_the_rate_filter() -> None:
    """The yaw loop the design checks has the filter's lag in it: at the paper rover's
    2.4 rad/s crossover the phase margin is about atan(2.4 x 0.01) lower than without."""
    plant = PlantEstimate(0.8, 2.4, 0.35, 1.6, 0.1, 0.05)
    yaw = next(m for m in design_controller(plant, 2.0).margins if m.channel == "yaw")
    without = tuning._yaw_margins(
        "yaw", [2.67 - 0.35, 1.85], [1.0], plant, 0.015, [yaw.speed_m_s], 0.3, 0.0
    )[0]
    lost = without.phase_margin_deg - yaw.phase_margin_deg
    assert lost == pytest.approx(math.degrees(math.atan(yaw.crossover_rad_s * 0.01)), abs=0.3)
