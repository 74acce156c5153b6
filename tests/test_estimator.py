"""Composite adaptation: the plant estimate (b, k, d) and the gyro-bias observer.

Pure, deterministic checks of the laws' signs and discretisations on the
discrete plant the estimator is derived for, then closed loops on the
low-fidelity plant where a fault must be recovered and a broken variant
(the update's sign flipped, or no estimator) must fail the same check.
"""

from __future__ import annotations

import collections
import math
import random
from pathlib import Path

import numpy as np
import pytest

from roverd.control.adaptive import AdaptiveController, disturbance_bandwidth
from roverd.control.delay import DelaySearch
from roverd.control.estimator import EffectivenessEstimator, GyroBiasObserver
from roverd.control.mathutil import wrap_angle
from roverd.control.params import AdaptationConfig
from roverd.control.types import Command, VehicleState
from roverd.sim.runner import ControllerKind, RunResult, run_scenario
from roverd.sim.scenario import Scenario, load_scenario

from .helpers import controller_config, heading_steps_scenario, speed_steps_scenario

DT = 0.01
SUITE = Path(__file__).resolve().parent.parent / "config" / "scenarios" / "suite"


def _estimator(
    sign: float = 1.0,
    learn_damping: bool = True,
    reference_noise: float = 0.0,
    disturbance_bandwidth_rad_s: float = 8.0,
    max_delay_s: float = 0.0,
) -> EffectivenessEstimator:
    return EffectivenessEstimator(
        filter_tau_s=0.2,
        gain_bandwidth_rad_s=0.3,
        disturbance_bandwidth_rad_s=disturbance_bandwidth_rad_s,
        noise_density=1e-4,
        b_bounds=(0.2, 5.0),
        d_limit=3.0,
        covariance_limit=1.0,
        sign=sign,
        learn_damping=learn_damping,
        reference_noise=reference_noise,
        max_filter_tau_s=2.0,
        max_delay_s=max_delay_s,
    )


def _drive(
    est: EffectivenessEstimator,
    seconds: float,
    truth: list[tuple[float, float, float, float]],
    noise: float | list[tuple[float, float]] = 0.0,
    seed: int = 3,
) -> list[tuple[float, float, float, float]]:
    """Euler plant ``x' = b g - k c + d`` under an exciting input; ``truth``: (from_s, b, k, d).

    ``noise``: the measurement's deviation, or a schedule of (from_s, deviation).

    The input is what a controller of the estimated plant would apply: a
    sinusoidal acceleration demand inverted through the estimate, plus the
    damping it cancels, so the test sees the estimator in its own loop.
    """
    rng = random.Random(seed)
    x, history = 0.5, []
    for i in range(round(seconds / DT)):
        t = i * DT
        b, k, d = next((b, k, d) for t0, b, k, d in reversed(truth) if t >= t0)
        sigma = (
            noise if isinstance(noise, float) else next(s for t0, s in reversed(noise) if t >= t0)
        )
        measured = x + sigma * rng.gauss(0.0, 1.0)
        est.observe(measured, DT, learn=True)
        demand = 0.6 * math.sin(0.7 * t) + 0.3 * math.sin(2.3 * t)
        c = 0.8 * x
        g = est.control_term_for(demand, c)
        est.applied(g, c)
        accel = b * g - k * c + d
        predicted = est.b * g - est.k * c + est.d
        x += DT * accel
        history.append((est.b, est.k, est.d, predicted - accel))
    return history


def _rms_prediction_error(
    history: list[tuple[float, float, float, float]], t0: float, t1: float
) -> float:
    window = np.array(history[round(t0 / DT) : round(t1 / DT)])
    return float(np.sqrt(np.mean(window[:, 3] ** 2)))


def test_effectiveness_step_is_recovered() -> None:
    """Mass doubled at 30 s (b = k = 0.5): the model's predictions are right again within 10 s."""
    est = _estimator()
    history = _drive(est, 120.0, [(0.0, 1.0, 1.0, 0.0), (30.0, 0.5, 0.5, 0.0)])
    assert abs(history[round(29.0 / DT)][0] - 1.0) < 0.05
    # the acceleration a controller would get wrong without it: 0.5 x the demand (~0.3 m/s^2 rms)
    assert _rms_prediction_error(history, 30.0, 31.0) > 0.15
    assert _rms_prediction_error(history, 40.0, 60.0) < 0.08
    assert abs(history[-1][0] - 0.5) < 0.1  # and the parameter itself converges


def test_disturbance_step_is_recovered_within_two_seconds() -> None:
    est = _estimator()
    history = _drive(est, 40.0, [(0.0, 1.0, 1.0, 0.0), (20.0, 1.0, 1.0, -1.0)])
    assert _rms_prediction_error(history, 22.0, 40.0) < 0.1  # of a 1 m/s^2 step
    b, _, d, _ = history[round(22.0 / DT)]
    assert d < -0.5  # the step went mostly into d,
    assert abs(b - 1.0) < 0.15  # not into the effectiveness


def test_flipped_update_sign_runs_away() -> None:
    est = _estimator(sign=-1.0)
    history = _drive(est, 30.0, [(0.0, 1.0, 1.0, 0.0), (10.0, 0.5, 0.5, 0.0)])
    assert _rms_prediction_error(history, 20.0, 30.0) > 0.2  # wrong, and not getting better


def test_no_drift_under_noise() -> None:
    """Speed noise of 0.06 m/s (three times the NAV420's): the model stays the model."""
    est = _estimator()
    history = _drive(est, 120.0, [(0.0, 1.0, 1.0, 0.0)], noise=0.06)
    late = np.array(history[round(60.0 / DT) :])
    assert float(np.max(np.abs(late[:, 0] - 1.0))) < 0.25
    assert float(np.max(np.abs(late[:, 2]))) < 0.3
    assert abs(float(np.mean(late[:, 0])) - 1.0) < 0.1


def test_gyro_bias_observer_converges_and_does_not_follow_turns() -> None:
    obs = GyroBiasObserver(bandwidth_rad_s=0.2, bias_limit_rad_s=0.1)
    bias, psi = 0.01, 0.0
    for i in range(round(60.0 / DT)):
        r = 0.4 * math.sin(0.3 * i * DT)  # turning both ways, across north
        obs.update(wrap_angle(psi), r + bias, DT)
        psi += r * DT
    assert abs(obs.bias_rad_s - bias) < 1e-3


def _throttle_scaled(controller: dict[str, object], value: float) -> tuple[Scenario, Scenario]:
    """Speed steps with both throttles scaled by ``value`` from 40 s, and their unfaulted twin."""
    faults = [
        {"at_s": 40.0, "kind": "scale", "channel": channel, "value": value}
        for channel in ("throttle_front", "throttle_rear")
    ]
    # speeds the remaining throttle can still hold (no controller recovers saturation)
    base = speed_steps_scenario(
        duration_s=120.0, controller=controller, speeds=(1.0, 1.2, 0.5, 0.8)
    )
    return type(base).model_validate({**base.model_dump(), "faults": faults}), base


def _speed_fault(controller: dict[str, object]) -> tuple[RunResult, RunResult]:
    faulted, base = _throttle_scaled(controller, 0.6)
    return run_scenario(faulted), run_scenario(base)


def _late_speed_rms(result: RunResult, from_s: float) -> float:
    tr = result.trace
    use = tr.tracking & (tr.t_s >= from_s)
    e = tr.speed_error_m_s()[use]
    return float(np.sqrt(np.mean(e**2)))


@pytest.mark.parametrize("sigma", [0.02, 0.04, 0.06, 0.09])
def test_the_sensor_noise_is_measured_while_the_plant_moves(sigma: float) -> None:
    """The running median of the second difference gives the white noise's deviation
    within 15%, on the speed of a plant driven through a changing demand, and the
    filter lengthens as its square from the reference's 0.2 s (at most 2 s)."""
    est = _estimator(reference_noise=0.02)
    _drive(est, 60.0, [(0.0, 1.0, 1.0, 0.0)], noise=sigma)
    assert est.sensor_noise == pytest.approx(sigma, rel=0.15)
    expected_tau = min(2.0, 0.2 * (est.sensor_noise / 0.02) ** 2)
    assert est.filter_tau_s == pytest.approx(expected_tau, rel=0.02)


def test_a_quieter_sensor_than_the_reference_keeps_the_configured_filter() -> None:
    est = _estimator(reference_noise=0.02)
    _drive(est, 30.0, [(0.0, 1.0, 1.0, 0.0)], noise=0.005)
    assert est.filter_tau_s == pytest.approx(0.2, rel=0.02)
    assert est.sensor_noise == pytest.approx(0.02)  # the floor: not measured below it


def test_a_noisier_sensor_does_not_make_a_noisier_speed_loop() -> None:
    """Three times the NAV420's noise, speed steps on the low-fidelity plant: with the
    filter following the measured noise the adaptive speed error is well below the one
    with the filter held at 0.2 s (the broken variant), which is far above fixed's."""
    noise = {"velocity_noise_m_s": 0.06, "heading_noise_rad": 0.006, "yaw_rate_noise_rad_s": 0.015}

    def speed_error(kind: ControllerKind, reference_noise: float = 0.02) -> float:
        adaptation = {"estimator_reference_noise_speed_m_s": reference_noise}
        scenario = speed_steps_scenario(
            duration_s=120.0,
            controller={"adaptation": adaptation},
            sensor=noise,
            speeds=(1.0, 1.5, 1.2, 1.8),
        )
        return float(run_scenario(scenario, kind).metrics["rms_speed_error_m_s"])

    following = speed_error(ControllerKind.ADAPTIVE)
    held = speed_error(ControllerKind.ADAPTIVE, reference_noise=0.0)
    fixed = speed_error(ControllerKind.FIXED)
    assert following < 0.8 * held, (following, held)
    assert held > 1.5 * fixed, (held, fixed)
    assert following < 1.4 * fixed, (following, fixed)


def test_the_filter_follows_the_noise_without_biasing_a_fault() -> None:
    """The noise steps up at 20 s and the filter lengthens while ``b`` halves at 30 s:
    both sides of the regression go through the same time-varying filter, so the halved
    ``b`` is found, later than with the short filter (what the quieter estimate costs)."""

    def b_at(times_s: tuple[float, ...], reference_noise: float) -> list[float]:
        est = _estimator(reference_noise=reference_noise)
        truth = [(0.0, 1.0, 1.0, 0.0), (30.0, 0.5, 1.0, 0.0)]
        history = _drive(est, max(times_s) + DT, truth, noise=[(0.0, 0.02), (20.0, 0.06)], seed=9)
        assert est.filter_tau_s > (1.0 if reference_noise else 0.0)
        return [history[round(t / DT)][0] for t in times_s]

    following_90, following_300 = b_at((90.0, 300.0), reference_noise=0.02)
    (held_90,) = b_at((90.0,), reference_noise=0.0)
    assert following_300 == pytest.approx(0.5, abs=0.05)
    assert held_90 == pytest.approx(0.5, abs=0.05)
    assert following_90 > held_90 + 0.1  # slower: the longer filter keeps less excitation


def test_lost_throttle_authority_is_recovered_and_broken_variants_are_not() -> None:
    """60% of the throttle from 40 s: 30 s later the error is back to 1.25 x its unfaulted twin.

    The check is the suite's recovery bar; the same check run on the fixed
    loop and on the paper's network alone must fail (the flipped sign: below).
    """

    def recovered(adaptation: dict[str, object]) -> tuple[bool, float, float]:
        faulted, clean = _speed_fault({"adaptation": adaptation})
        late_f, late_c = _late_speed_rms(faulted, 70.0), _late_speed_rms(clean, 70.0)
        return late_f <= 1.25 * late_c + 0.002, late_f, late_c

    ok, late_f, late_c = recovered({})
    assert ok, (late_f, late_c)
    assert not recovered({"network": False, "estimator": False})[0]  # nothing adapts
    assert not recovered({"estimator": False})[0]  # the paper's network alone


def test_flipped_estimator_sign_fails_in_closed_loop() -> None:
    scenario = speed_steps_scenario(duration_s=60.0)
    good = run_scenario(scenario).metrics["rms_speed_error_m_s"]
    ctrl = AdaptiveController(scenario.controller_config())
    ctrl.est_speed._sign = -1.0  # the wrong sign, on purpose
    bad = run_scenario(scenario, controller=ctrl).metrics["rms_speed_error_m_s"]
    assert bad > 1.5 * good


def test_gyro_bias_is_not_learned_as_a_yaw_disturbance() -> None:
    """A 0.01 rad/s gyro bias: the adaptive heading offset is far below the fixed loop's."""
    sensor = {"yaw_rate_bias_rad_s": 0.01}
    scenario = heading_steps_scenario(duration_s=120.0)
    scenario = type(scenario).model_validate({**scenario.model_dump(), "sensor": sensor})
    ctrl = AdaptiveController(scenario.controller_config())
    adaptive = run_scenario(scenario, controller=ctrl)
    fixed = run_scenario(scenario, ControllerKind.FIXED)
    assert abs(ctrl.gyro_bias.bias_rad_s - 0.01) < 2e-3
    assert abs(ctrl.est_yaw.d) < 0.01  # the bias is not in the disturbance estimate
    late = adaptive.trace.t_s >= 60.0
    offset_a = abs(float(np.mean(adaptive.trace.heading_error_rad()[late])))
    offset_f = abs(float(np.mean(fixed.trace.heading_error_rad()[late])))
    assert offset_a < 0.3 * offset_f


def _crisp_yaw(est: EffectivenessEstimator, seconds: float, fault_s: float) -> list[float]:
    """A crisp rover's yaw, exactly discretised: ``r' = -Kdr r + b g_a`` with ``Kdr`` 39
    (``Kdr dt`` 0.39, as roverd-sysid finds on a MuJoCo rover with a 0.02 s steering
    servo) and ``g_a`` the command behind a 0.02 s lag; ``b`` halves at ``fault_s`` (an
    axle's steering stuck). A rate loop at 8 rad/s inverts the estimate. Returns ``b``."""
    kdr, rng = 39.0, random.Random(5)
    pole, lag = math.exp(-kdr * DT), math.exp(-DT / 0.02)
    r = applied = 0.0
    history = []
    for i in range(round(seconds / DT)):
        t = i * DT
        b = 1.0 if t < fault_s else 0.5
        measured = r + 0.002 * rng.gauss(0.0, 1.0)
        est.observe(measured, DT, learn=True)
        r_ref = 0.3 * math.sin(0.7 * t) + 0.2 * math.copysign(1.0, math.sin(0.4 * t))
        c = kdr * measured
        g = est.control_term_for(8.0 * (r_ref - measured), c)
        est.applied(g, c)
        applied = lag * applied + (1.0 - lag) * g
        r = pole * r + (1.0 - pole) / kdr * b * applied
        history.append(est.b)
    return history


def test_a_crisp_yaw_s_effectiveness_is_learned_with_its_damping_held() -> None:
    """On a yaw this fast, ``b`` and ``k`` learned together settle at the same wrong
    scale (the Euler model and the regressor's tick of delay are most wrong in the
    transients, the only data that fix it); with ``k`` held, ``b`` is right, before the
    fault and after it."""
    held_est = _estimator(learn_damping=False)
    held = _crisp_yaw(held_est, 120.0, fault_s=60.0)
    assert abs(held[5500] - 1.0) < 0.05 and abs(held[-1] - 0.5) < 0.05
    assert held_est.k == 1.0
    both = _crisp_yaw(_estimator(), 120.0, fault_s=60.0)
    assert both[5500] < 0.7 and both[-1] < 0.35  # the bias the held damping removes


def test_the_disturbance_bandwidth_is_at_most_the_channel_s_net_feedback_gain() -> None:
    """The observer of ``d`` feeds the sensor's noise to the actuator and loses phase to an
    unmodelled delay as a gain of its bandwidth would: at most the feedback's own."""
    ad = AdaptationConfig()  # 8 rad/s configured
    assert disturbance_bandwidth(ad, 2.43, 0.8) == pytest.approx(1.63)  # the paper rover's speed
    assert disturbance_bandwidth(ad, 2.67, 0.35) == pytest.approx(2.32)  # and its yaw
    assert disturbance_bandwidth(ad, 77.5, 39.0) == 8.0  # a crisp rover's yaw: the configured
    assert disturbance_bandwidth(ad, 0.3, 0.35) == 8.0  # no net gain to bound it by


def _delay_estimator(max_delay_s: float) -> EffectivenessEstimator:
    """A yaw channel's: the damping's scale held, ``d`` at the paper rover's 2 rad/s."""
    return _estimator(learn_damping=False, disturbance_bandwidth_rad_s=2.0, max_delay_s=max_delay_s)


def _drive_delayed(est: EffectivenessEstimator, b: float, delay_ticks: int) -> None:
    """The Euler plant ``x' = b g - c``, ``g`` arriving ``delay_ticks`` late, in the
    estimator's own loop (as :func:`_drive`), with a little measurement noise."""
    rng = random.Random(5)
    x, late = 0.0, collections.deque([0.0] * delay_ticks)
    for i in range(12000):
        t = i * DT
        est.observe(x + 0.002 * rng.gauss(0.0, 1.0), DT, learn=True)
        c = 0.8 * x
        g = est.control_term_for(0.6 * math.sin(0.7 * t) + 0.3 * math.sin(2.3 * t), c)
        est.applied(g, c)
        late.append(g)
        x += DT * (b * late.popleft() - c)


@pytest.mark.parametrize("delay_ticks", [10, 20, 29])
def test_the_delay_search_finds_a_transport_delay_and_learns_b_with_it(delay_ticks: int) -> None:
    """It finds a delay, short of the truth: the disturbance term, fitted with the delay in
    use, takes up part of that delay's misfit, so the search favours it (docs/controller.md).
    Candidates 0.02-0.05 s apart: at most two below the nearest."""
    est = _delay_estimator(0.3)
    _drive_delayed(est, 0.6, delay_ticks)
    true_delay_s = (delay_ticks - 1) * DT  # beyond the regressor's own tick
    assert true_delay_s - 0.07 <= est.delay_s < true_delay_s + 0.01
    assert est.delay_s >= 0.5 * true_delay_s
    assert abs(est.b - 0.6) < 0.02


def test_the_delay_search_counts_in_the_loop_s_period_not_its_first_dt() -> None:
    """A first dt of a stall (0.2 s) or a burst must not set the candidates' spacing."""
    search = DelaySearch(0.3, (0.2, 5.0))
    search.regressor(0.0, 0.2)  # the first period, a stall
    for _ in range(49):
        search.regressor(0.0, 0.01)
    assert search._dt == pytest.approx((0.2 + 49 * 0.01) / 50, abs=1e-6)
    # and the offsets map to what the ring holds: k ticks back
    for i in range(40):
        search.regressor(float(i), 0.01)
    assert search._back(0) == 39.0 and search._back(5) == 34.0


def test_an_anti_phase_fit_is_not_taken_for_a_delay() -> None:
    """A ringing loop fits a regressor in anti-phase as well as one in phase: a b below its
    bounds is no delay."""
    search = DelaySearch(0.3, (0.2, 5.0))
    for _ in range(50):
        search.regressor(0.0, 0.01)
    switched = False
    for k in range(20000):
        g = math.sin(2.0 * math.pi * k * 0.01 / 0.5)  # a 0.5 s ringing
        search.regressor(g, 0.01)
        # the response is the regressor 0.25 s back, negated: the same as g, in anti-phase
        switched |= search.weigh(-search._back(25) if k > 30 else 0.0, 0.01)
    assert not switched and search.delay_s == 0.0
    # the same response in phase is a delay
    for k in range(20000):
        search.regressor(math.sin(2.0 * math.pi * k * 0.01 / 0.7), 0.01)
        switched |= search.weigh(search._back(16) if k > 30 else 0.0, 0.01)
    assert switched and search.delay_s == pytest.approx(0.16)


def test_a_non_finite_regressor_starts_the_search_again() -> None:
    search = DelaySearch(0.3, (0.2, 5.0))
    for _ in range(60):
        search.regressor(1.0, 0.01)
    assert search._ring
    search.regressor(math.inf, 0.01)
    assert not search._ring and search.index == 0
    assert not search.weigh(math.nan, 0.01)


def test_the_delay_search_finds_none_where_there_is_none() -> None:
    est = _delay_estimator(0.3)
    _drive_delayed(est, 0.6, 0)
    assert est.delay_s == 0.0
    # and then it is the estimator without a search, to the bit
    plain = _delay_estimator(0.0)
    _drive_delayed(plain, 0.6, 0)
    assert est.theta == plain.theta


def test_a_steering_delay_the_model_does_not_know_is_found_and_the_loop_holds() -> None:
    """0.2 s of steering delay from 60 s: without the search the yaw estimator learns a low
    effectiveness, the inversion raises the loop's gain and the heading rings."""
    scenario = load_scenario(SUITE / "steer-delay-nonlinear.toml")
    faults = [f.model_copy(update={"value": 0.2}) for f in scenario.faults]
    scenario = scenario.model_copy(update={"faults": faults})
    cfg = scenario.controller_config()

    def run(search_s: float) -> RunResult:
        ad = cfg.adaptation.model_copy(update={"steering_delay_search_s": search_s})
        return run_scenario(
            scenario, controller=AdaptiveController(cfg.model_copy(update={"adaptation": ad}))
        )

    fixed = run_scenario(scenario, ControllerKind.FIXED).metrics["rms_heading_error_rad"]
    searched, unsearched = run(0.3), run(0.0)
    assert 0.1 <= searched.metrics["steering_delay_s"] <= 0.2
    assert unsearched.metrics["steering_delay_s"] == 0.0
    assert searched.metrics["rms_heading_error_rad"] < 1.5 * fixed
    assert unsearched.metrics["rms_heading_error_rad"] > 3.0 * fixed


def _held_drive_b(speed_m_s: float, margin: float, noise: float = 0.0) -> float:
    """The speed channel's ``b`` after 10 s of asking for 1.5 m/s of a rover whose measured
    speed stays at ``speed_m_s`` (plus white noise): a drive that does nothing. The first
    10 s ask to hold that speed, as a rover waits in HOLD, so the noise is measured."""
    cfg = controller_config({"adaptation": {"standstill_noise_margin": margin}})
    ctrl = AdaptiveController(cfg)
    rng = random.Random(5)
    ctrl.reset(VehicleState(speed_m_s, 0.0, 0.0))
    for i in range(round(20.0 / DT)):
        measured = speed_m_s + noise * rng.gauss(0.0, 1.0)
        asked = speed_m_s if i < round(10.0 / DT) else 1.5
        ctrl.step(VehicleState(measured, 0.0, 0.0), Command(asked, 0.0), DT)
    return ctrl.est_speed.b


def test_the_speed_is_not_learned_where_its_sign_is_not_known() -> None:
    """A drive held by static friction while the reference runs away: below
    ``standstill_speed_m_s`` plus three of the measured noise's deviations nothing is
    learned, so a breakaway is not taken for lost effectiveness. At a speed the same
    drive that does nothing is learned (the check can fail), and with no margin a
    noisy standstill is too."""
    assert _held_drive_b(0.0, margin=3.0) == 1.0
    assert _held_drive_b(0.0, margin=3.0, noise=0.06) > 0.97  # a 3.8-sigma sample or two
    assert _held_drive_b(0.0, margin=0.0, noise=0.06) < 0.9
    assert _held_drive_b(1.0, margin=3.0, noise=0.06) < 0.9


def _cruise_theta(instruments: bool) -> list[float]:
    """The speed estimate after 150 s cruising at 1.2 m/s on the low-fidelity plant (the
    model itself) with the NAV420 model's noise."""
    adaptation = {"estimator_instruments": instruments}
    scenario = speed_steps_scenario(
        duration_s=150.0, controller={"adaptation": adaptation}, speeds=(1.2,), period_s=150.0
    )
    ctrl = AdaptiveController(scenario.controller_config(None))
    run_scenario(scenario, controller=ctrl)
    return list(ctrl.est_speed.theta)


def test_the_reference_as_instruments_removes_the_closed_loop_noise_bias() -> None:
    """Cruising, the regressor is all but constant and only ``b g - k c + d`` at that
    point is known. With the applied terms as their own instruments, the noise the
    feedback put in them and the same noise in the differenced speed (paired by the
    filter's memory) drive ``b`` and ``k`` along the unknown directions all run,
    although the plant is the model; with the reference's terms as instruments they
    stay the model's."""
    b, k, d = _cruise_theta(instruments=True)
    assert abs(b - 1.0) < 0.05 and abs(k - 1.0) < 0.05 and abs(d) < 0.1, (b, k, d)
    b, k, _ = _cruise_theta(instruments=False)
    assert b > 1.3 and k > 1.15, (b, k)


def test_the_instruments_still_learn_a_halved_throttle() -> None:
    """With the reference's terms as instruments a fault is still learned: half the
    throttle from 40 s, speed steps, ``b`` well down from 1 by the end (the instruments
    missing, ``z = (0, 0, F(1))``, would hold ``b`` and ``k`` at 1)."""
    scenario, _ = _throttle_scaled({"adaptation": {"estimator_instruments": True}}, 0.5)
    ctrl = AdaptiveController(scenario.controller_config(None))
    run_scenario(scenario, controller=ctrl)
    assert ctrl.est_speed.b < 0.8, ctrl.est_speed.theta


def _gated(change_threshold: float = 0.3) -> EffectivenessEstimator:
    return EffectivenessEstimator(
        filter_tau_s=0.2,
        gain_bandwidth_rad_s=0.3,
        disturbance_bandwidth_rad_s=8.0,
        noise_density=1e-4,
        b_bounds=(0.2, 5.0),
        d_limit=3.0,
        covariance_limit=1.0,
        quiet_fraction=0.01,
        change_threshold=change_threshold,
        change_window_s=1.0,
        change_hold_s=20.0,
    )


def test_the_change_gated_walk_holds_still_under_noise() -> None:
    """Three times the NAV420's speed noise on a plant that is the model: with the walk
    quiet, ``d`` wanders at most half as much as with the walk whole, and no change is seen."""
    truth = [(0.0, 1.0, 1.0, 0.0)]
    whole = np.array(_drive(_estimator(), 120.0, truth, noise=0.06)[round(40.0 / DT) :])
    gated_est = _gated()
    gated = np.array(_drive(gated_est, 120.0, truth, noise=0.06)[round(40.0 / DT) :])
    assert gated_est.changes == 0
    assert float(np.std(gated[:, 2])) < 0.5 * float(np.std(whole[:, 2]))
    assert abs(float(np.mean(gated[:, 0])) - 1.0) < 0.1


def test_the_change_gated_walk_sees_a_step_and_learns_it_and_a_deaf_one_does_not() -> None:
    """Mass doubled at 60 s: the detector fires and the covariance reset learns the step
    within 10 s (prediction error 0.023 m/s^2 rms from 70 s, the whole walk's 0.081); with
    the detector deaf (a threshold no mean reaches) the quiet walk is still wrong (0.12)."""
    truth = [(0.0, 1.0, 1.0, 0.0), (60.0, 0.5, 0.5, 0.0)]
    est = _gated()
    history = _drive(est, 120.0, truth, noise=0.02)
    assert est.changes >= 1
    assert _rms_prediction_error(history, 60.0, 60.5) > 0.15  # the step is seen
    assert _rms_prediction_error(history, 70.0, 90.0) < 0.05
    deaf = _gated(change_threshold=1e9)
    assert _rms_prediction_error(_drive(deaf, 120.0, truth, noise=0.02), 70.0, 90.0) > 0.08
    assert deaf.changes == 0


def test_two_changes_six_seconds_apart_are_both_seen_and_learned() -> None:
    """The mass doubled at 60 s and back at 66 s: each is a change of its own, with its own
    covariance reset, and the model is right again within 10 s of the second."""
    truth = [(0.0, 1.0, 1.0, 0.0), (60.0, 0.5, 0.5, 0.0), (66.0, 1.0, 1.0, 0.0)]
    est = _gated()
    history = _drive(est, 100.0, truth, noise=0.02)
    assert est.changes == 2
    assert _rms_prediction_error(history, 76.0, 100.0) < 0.05
    assert abs(history[-1][0] - 1.0) < 0.1
