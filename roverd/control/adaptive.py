"""The paper's controller: reference models, PI, dynamic inversion, adaptive RBF.

One pure step per tick: :meth:`AdaptiveController.step` takes the vehicle
state, the command and ``dt`` and returns the four actuator outputs and a
diagnostics record. No I/O, no clock, no logging. With
``adaptation.enabled = false`` it is the paper's fixed controller (eq. 3-7).

Pseudo-controls (eq. 10-11), with ``e = x - x_ref``:

    nu_V = dV_ref/dt - Kp_speed e_V - Ki_speed integral(e_V) - nn_V
    nu_r = dr_ref/dt - Kp_yaw_rate e_r - Ki_heading wrap(psi - psi_ref) - nn_r

``dV_ref/dt`` and ``dr_ref/dt`` are the references' un-hedged derivatives; the
hedge only slows the references' own propagation. That way the error dynamics
are free of actuator saturation exactly, and there is no one-step hedge loop
in the feed-forward.

Design: adaptive augmentation of a margin-designed fixed controller
(Lavretsky and Wise's architecture). With adaptation off, or after a fall-back,
what runs is the fixed controller whose gains :mod:`roverd.control.tuning`
chose for phase and gain margins; the network only adds what that loop
misses. Robustness of the adaptive part (see :mod:`roverd.control.rbf`): a
training signal whose equilibrium under a sensor bias is the fixed
controller's, a low-pass filter and a dead-zone sized online from the
measured noise, projection, hedging, and learning frozen while the channel's
actuators saturate or the rover stands still.

Fall-back: a network output that is not finite or beyond its bound switches
to ``adaptation.fallback`` (the fixed controller, or the baseline), says why
in ``fallback_reason`` and ``controller_active``, and after
``fallback_retry_s`` on the fall-back starts the adaptation again from zero
weights, at most ``fallback_max_retries`` times; ``adapt reset`` or ``adapt
on`` starts it again at once.
"""

from __future__ import annotations

import math
from dataclasses import replace
from enum import StrEnum
from math import isfinite
from typing import Final

from roverd.control.allocation import Allocator
from roverd.control.baseline import BaselineController
from roverd.control.estimator import EffectivenessEstimator, GyroBiasObserver
from roverd.control.mathutil import all_finite, clamp, wrap_angle
from roverd.control.params import AdaptationConfig, ControllerConfig
from roverd.control.rbf import AdaptiveChannel, RbfBasis
from roverd.control.reference import HeadingReference, SpeedReference
from roverd.control.types import (
    NEUTRAL,
    Command,
    Diagnostics,
    StepResult,
    VehicleState,
    diagnostics_of,
    outputs_of,
    step_result_of,
    valid_inputs,
)

__all__ = ["MAX_DT_S", "ActiveController", "AdaptiveController", "valid_inputs"]

MAX_DT_S: Final = 0.2  # a controller not called for longer than this starts afresh


class ActiveController(StrEnum):
    ADAPTIVE = "adaptive"
    FIXED = "fixed"
    BASELINE = "baseline"


_ADAPTIVE, _FIXED = ActiveController.ADAPTIVE.value, ActiveController.FIXED.value


class AdaptiveController:
    """Stateful controller object; ``step`` is deterministic given its inputs."""

    def __init__(self, cfg: ControllerConfig, *, adaptation_sign: float = 1.0) -> None:
        self.cfg = cfg
        ad = cfg.adaptation
        fb = cfg.feedback
        self.speed_ref = SpeedReference(cfg.reference)
        self.heading_ref = HeadingReference(cfg.reference)
        self.allocator = Allocator(cfg.actuators)
        self.nn_speed = _channel(
            ad,
            [ad.speed_range_m_s, ad.speed_pseudo_control_range_m_s2],
            (fb.Kp_speed, fb.Ki_speed, cfg.model.Kdv, ad.gamma_speed, ad.dead_zone_speed),
            adaptation_sign,
        )
        self.nn_yaw = _channel(
            ad,
            [ad.speed_range_m_s, ad.yaw_rate_range_rad_s, ad.yaw_pseudo_control_range_rad_s2],
            (fb.Kp_yaw_rate, fb.Ki_heading, cfg.model.Kdr, ad.gamma_yaw, ad.dead_zone_yaw),
            adaptation_sign,
        )
        # the speed channel keeps the configured bandwidth: bounded as the yaw's is, its
        # noise rows' speed error fell from 1.75 to 1.35 x fixed, but friction-rising went
        # from 0.77 to 1.04-1.13 x the baseline and the throttle sat on a limit twice as
        # often on the fault scenarios (docs/tuning.md)
        self.est_speed = _estimator(
            ad,
            ad.estimator_noise_density_speed,
            ad.speed_disturbance_limit_m_s2,
            True,
            ad.estimator_disturbance_bandwidth_rad_s,
            ad.estimator_reference_noise_speed_m_s,
            instruments=ad.estimator_instruments,
            quiet_fraction=ad.estimator_quiet_fraction_speed,
        )
        self.est_yaw = _estimator(
            ad,
            ad.estimator_noise_density_yaw,
            ad.yaw_disturbance_limit_rad_s2,
            ad.estimate_yaw_damping,
            disturbance_bandwidth(ad, fb.Kp_yaw_rate, cfg.model.Kdr),
            ad.estimator_reference_noise_yaw_rate_rad_s,
            ad.steering_delay_search_s,
        )
        self.gyro_bias = GyroBiasObserver(ad.gyro_bias_bandwidth_rad_s, ad.gyro_bias_limit_rad_s)
        self.adaptation_enabled = ad.enabled
        self.fallback_reason = ""
        self.fallbacks = 0  # since the last adapt reset / adapt on
        self._fallback_since_s = 0.0
        self._t_s = 0.0
        self._baseline: BaselineController | None = None
        self._speed_integral_m = 0.0
        self._initialised = False
        # what the step reads of the (frozen) configuration, looked up once
        model = cfg.model
        self._fallback_active = ActiveController(ad.fallback).value
        self._to_baseline = ad.fallback == ActiveController.BASELINE.value
        self._gains = (fb.Kp_speed, fb.Ki_speed, fb.Kp_yaw_rate, fb.Ki_heading)
        self._rate_filter_s = fb.yaw_rate_filter_s
        self._rate_filter = (-1.0, 0.0)  # (dt, its coefficient exp(-dt / tau))
        self._yaw_rate_filtered: float | None = None
        self._model = (model.Kdv, model.Kv, model.Kdr, model.Kw, model.min_steer_speed_m_s)
        self._switches = (ad.estimator, ad.network, ad.gyro_bias_bandwidth_rad_s > 0.0, ad.hedging)
        self._learning_speeds = (ad.standstill_speed_m_s, ad.min_yaw_adapt_speed_m_s)
        self._output_limits = (ad.output_limit_speed_m_s2, ad.output_limit_yaw_rad_s2)
        self._integral_limit = fb.speed_integral_limit_m
        self._reference_input = ad.network_input == "reference"
        self._speed_network = ad.speed_network
        self._standstill_margin = ad.standstill_noise_margin

    # -- life cycle -----------------------------------------------------------------

    def reset(self, state: VehicleState | None = None) -> None:
        """Start the references at ``state`` (or at rest); keep the weights."""
        if state is None or not all_finite(state.speed_m_s, state.heading_rad):
            self.speed_ref.reset(0.0)
            self.heading_ref.reset(0.0)
            self._initialised = False
        else:
            self.speed_ref.reset(state.speed_m_s)
            self.heading_ref.reset(state.heading_rad, 0.0)
            self._initialised = True
        self._speed_integral_m = 0.0
        self._yaw_rate_filtered = None
        self.allocator.reset(NEUTRAL)

    def _reset_learned(self) -> None:
        self.nn_speed.reset()
        self.nn_yaw.reset()
        self.est_speed.reset()
        self.est_yaw.reset()
        self.gyro_bias.reset()

    def reset_adaptation(self) -> None:
        """Zero the weights and estimates and leave any fall-back: adapting again from now on."""
        self._reset_learned()
        self.fallbacks = 0
        self._leave_fallback()

    def set_adaptation(self, enabled: bool) -> None:
        """``adapt on`` also ends a fall-back (from zero weights); ``off``: the fixed law."""
        if enabled and self.fallback_reason:
            self.reset_adaptation()
        self.adaptation_enabled = enabled

    @property
    def adaptation_fault(self) -> str:
        """Why the adaptive controller is not running (empty when it is, or is off by choice)."""
        return self.fallback_reason

    @property
    def adapting(self) -> bool:
        return self.adaptation_enabled and not self.fallback_reason

    @property
    def steering_delay_s(self) -> float:
        """The steering's transport delay the yaw estimator found and uses (0: none found,
        or not searched: ``adaptation.steering_delay_search_s``)."""
        return self.est_yaw.delay_s

    @property
    def speed_changes(self) -> int:
        """The changes of the speed plant the speed estimator has seen and relearned since
        the start (estimator.py, "Change-gated random walk"; 0 with the walk always whole)."""
        return self.est_speed.changes

    @property
    def active(self) -> ActiveController:
        if self.fallback_reason:
            return ActiveController(self.cfg.adaptation.fallback)
        return ActiveController.ADAPTIVE if self.adaptation_enabled else ActiveController.FIXED

    def _fall_back(self, reason: str) -> None:
        self.fallback_reason = reason
        self.fallbacks += 1
        self._fallback_since_s = self._t_s

    def _leave_fallback(self) -> None:
        was_baseline = self.active is ActiveController.BASELINE
        self.fallback_reason = ""
        if was_baseline:
            self._initialised = False  # references start again from the rover's state

    def _supervise(self) -> None:
        """The way back: after ``fallback_retry_s`` on the fall-back, adapt again from zero."""
        ad = self.cfg.adaptation
        if (
            self.fallbacks <= ad.fallback_max_retries
            and self._t_s - self._fallback_since_s >= ad.fallback_retry_s
        ):
            self._reset_learned()
            self._leave_fallback()

    # -- the step ---------------------------------------------------------------------

    def step(self, state: VehicleState, command: Command, dt_s: float) -> StepResult:
        if not valid_inputs(state, command, dt_s):
            # nothing is trusted: neutral out, no internal state touched
            return StepResult(NEUTRAL, Diagnostics(input_fault="non-finite input or bad dt"))
        dt_s = MAX_DT_S if dt_s > MAX_DT_S else dt_s  # min(), without the call
        self._t_s += dt_s
        if self.fallback_reason:
            self._supervise()
        if self.fallback_reason and self._to_baseline:
            return self._baseline_step(state, command, dt_s)
        if not self._initialised or dt_s >= MAX_DT_S:
            self.reset(state)
        return self._step(state, command, dt_s)

    def _baseline_step(self, state: VehicleState, command: Command, dt_s: float) -> StepResult:
        if self._baseline is None:
            self._baseline = BaselineController(self.cfg)
        if not self._initialised:
            self._baseline.reset(state)
            self._initialised = True
        result = self._baseline.step(state, command, dt_s)
        d = replace(
            result.diagnostics,
            controller_active=ActiveController.BASELINE.value,
            fallback_reason=self.fallback_reason,
            adaptation_fault=self.fallback_reason,
            weight_norm_speed=self.nn_speed.weight_norm,
            weight_norm_yaw=self.nn_yaw.weight_norm,
        )
        return StepResult(result.outputs, d)

    def _step(self, state: VehicleState, command: Command, dt_s: float) -> StepResult:
        # The step budget (the lockstep simulator at 200 x real time leaves 50 us a tick):
        # configuration read once (``__init__``), the references and the allocator as
        # plain tuples, the inversion written out. The arithmetic is the same, in the same
        # order, as the general calls (pinned by tests/test_controller_trace.py).
        kp_v, ki_v, kp_r, ki_psi = self._gains
        kdv, kv, kdr, kw, min_steer = self._model
        estimator_on, network_on, gyro_on, hedging = self._switches
        v, psi, r = state.speed_m_s, state.heading_rad, state.yaw_rate_rad_s
        adapting = self.adaptation_enabled and not self.fallback_reason
        use_estimator = adapting and estimator_on
        if adapting and gyro_on:
            # every yaw-rate use below (error, inversion, regressor) sees the corrected rate
            r -= self.gyro_bias.update(psi, r, dt_s)
        # the estimator models the plant: it reads the rate as measured (its own filter),
        # the feedback and the inversion the smoothed one
        r_measured = r
        if self._rate_filter_s > 0.0:
            r = self._smoothed_yaw_rate(r, dt_s)

        v_ref, accel_ref = self.speed_ref.output_values(command.speed_m_s)
        psi_ref, r_ref, r_accel_ref = self.heading_ref.output_values(command.heading_rad)
        e_v = v - v_ref
        e_psi = wrap_angle(psi - psi_ref)
        e_r = r - r_ref

        nu0_v = accel_ref - kp_v * e_v - ki_v * self._speed_integral_m
        nu0_r = r_accel_ref - kp_r * e_r - ki_psi * e_psi
        # effective_speed(v, v_ref, min_steer): the reference's direction below min_steer
        slow_direction = -min_steer if v_ref < -min_steer / 2.0 else min_steer
        v_eff = v if abs(v) >= min_steer else slow_direction

        nn_v = nn_r = 0.0
        phi_v: list[float] = []
        phi_r: list[float] = []
        use_network = adapting and network_on
        nn_speed, nn_yaw = self.nn_speed, self.nn_yaw
        if use_network:
            # the acceleration asked for: the reference's, or the paper's pseudo-control
            # (feedback in it: a loop through the basis, see ``network_input``)
            ask_v, ask_r = (accel_ref, r_accel_ref) if self._reference_input else (nu0_v, nu0_r)
            if self._speed_network:
                phi_v = nn_speed.basis((v, ask_v))
            phi_r = nn_yaw.basis((v, r, ask_r))
            nn_v, nn_r = self._network_outputs(phi_v, phi_r)
            adapting = use_network = not self.fallback_reason
            use_estimator = use_estimator and adapting

        nu_v = nu0_v - nn_v
        nu_r = nu0_r - nn_r
        b_v = b_r = 1.0
        if use_estimator:
            # invert b m + d = nu: the model acceleration to ask for (control_term_for)
            th_v, th_r = self.est_speed.theta, self.est_yaw.theta
            b_v, b_r = th_v[0], th_r[0]
            throttle_cmd = (nu_v - th_v[2] + th_v[1] * (kdv * v)) / th_v[0] / kv
            steer_cmd = (nu_r - th_r[2] + th_r[1] * (kdr * r)) / th_r[0] / (kw * v_eff)
        else:
            throttle_cmd = (nu_v + kdv * v) / kv  # invert_speed
            steer_cmd = (nu_r + kdr * r) / (kw * v_eff)  # invert_yaw
        if not (isfinite(throttle_cmd) and isfinite(steer_cmd)):
            return StepResult(NEUTRAL, Diagnostics(input_fault="non-finite control"))

        th_f, th_r_out, st_f, st_r, throttle_eff, steer_eff, throttle_sat, steer_sat = (
            self.allocator.allocate_values(throttle_cmd, steer_cmd, dt_s)
        )
        # hedge = what the model says the actuators failed to deliver
        hedge_v = b_v * kv * (throttle_cmd - throttle_eff)
        hedge_r = b_r * kw * v_eff * (steer_cmd - steer_eff)

        standstill_speed, min_yaw_speed = self._learning_speeds
        # near standstill the speed's sign is not known for the sensor's noise, and a drive
        # breaking away from static friction is not the model: learning there put b at 0.74
        # under three times the NAV420's noise (docs/controller.md, "Where the speed is learned")
        sign_known = standstill_speed + self._standstill_margin * self.est_speed.sensor_noise
        near_standstill = abs(v) < sign_known
        learn_v = not (throttle_sat or near_standstill)
        learn_r = abs(v) >= min_yaw_speed and not steer_sat
        estimating_v = estimating_r = False
        if use_estimator:
            est_v, est_r = self.est_speed, self.est_yaw
            estimating_v = est_v.observe(v, dt_s, learn_v)
            estimating_r = est_r.observe(r_measured, dt_s, learn_r)
            # what the model says the delivered commands accelerate (true speed, not V_eff)
            damping_ref = kdv * v_ref
            est_v.applied(kv * throttle_eff, kdv * v, accel_ref + damping_ref, damping_ref)
            est_r.applied(kw * v * steer_eff, kdr * r_measured)

        adapting_v = adapting_r = False
        if self.adaptation_enabled and network_on:
            # the filters and noise estimates run whenever adaptation may run
            speed_network = self._speed_network
            s_v = nn_speed.observe(self._speed_integral_m, e_v, dt_s) if speed_network else 0.0
            s_r = nn_yaw.observe(e_psi, e_r, dt_s)
            if use_network:
                # frozen while the channel saturates: the error then says nothing of the model
                if learn_v and speed_network:
                    adapting_v = nn_speed.learn(phi_v, s_v, dt_s)
                if learn_r:
                    adapting_r = nn_yaw.learn(phi_r, s_r, dt_s)

        self._integrate_speed_error(e_v, dt_s, throttle_cmd, throttle_eff)
        if not hedging:
            hedge_v = hedge_r = 0.0
        self.speed_ref.advance(command.speed_m_s, dt_s, hedge_v)
        self.heading_ref.advance(command.heading_rad, dt_s, hedge_r)

        fallback = self.fallback_reason
        active = (
            self._fallback_active if fallback else _ADAPTIVE if self.adaptation_enabled else _FIXED
        )
        # every field, in the order of Diagnostics (diagnostics_of: half the cost of its
        # __init__; a field out of place fails tests/test_controller_trace.py, which reads
        # them by name)
        diagnostics = diagnostics_of(
            v_ref, accel_ref, psi_ref, r_ref, r_accel_ref,  # the references
            e_v, e_psi, e_r, self._speed_integral_m,  # errors and the speed integral
            nu_v, nu_r, nn_v, nn_r,  # pseudo-controls and network outputs
            nn_speed.weight_norm, nn_yaw.weight_norm,
            hedge_v, hedge_r, throttle_cmd, steer_cmd, throttle_sat, steer_sat,
            adapting_v or estimating_v, adapting_r or estimating_r,
            fallback, "", active, fallback,  # adaptation_fault, input_fault, active, fallback
            (),  # flags
        )  # fmt: skip
        return step_result_of(outputs_of(th_f, th_r_out, st_f, st_r), diagnostics)

    def _smoothed_yaw_rate(self, r: float, dt_s: float) -> float:
        """``r`` through ``1 / (yaw_rate_filter_s s + 1)``, exact for a held sample."""
        last_dt, a = self._rate_filter
        if dt_s != last_dt:
            a = math.exp(-dt_s / self._rate_filter_s)
            self._rate_filter = (dt_s, a)
        previous = self._yaw_rate_filtered
        smoothed = r if previous is None or not isfinite(previous) else a * previous + (1.0 - a) * r
        self._yaw_rate_filtered = smoothed
        return smoothed

    def _network_outputs(self, phi_v: list[float], phi_r: list[float]) -> tuple[float, float]:
        """Network outputs, or zeros; a non-finite or out-of-bound output falls back."""
        limit_v, limit_r = self._output_limits
        nn_v = self.nn_speed.output(phi_v) if phi_v else 0.0
        nn_r = self.nn_yaw.output(phi_r)
        if not (isfinite(nn_v) and isfinite(nn_r)):
            self._fall_back("network output not finite")
        elif abs(nn_v) > limit_v:
            self._fall_back(f"speed network output {nn_v:.3g} m/s^2 beyond its bound")
        elif abs(nn_r) > limit_r:
            self._fall_back(f"yaw network output {nn_r:.3g} rad/s^2 beyond its bound")
        if self.fallback_reason:
            return 0.0, 0.0
        return nn_v, nn_r

    def _integrate_speed_error(
        self, e_v: float, dt_s: float, throttle_cmd: float, throttle_eff: float
    ) -> None:
        """Conditional integration: while saturated the integral may shrink, never grow."""
        saturated_high = throttle_cmd > throttle_eff + 1e-9
        saturated_low = throttle_cmd < throttle_eff - 1e-9
        # nu_V holds -Ki * integral: e < 0 (too slow) grows the throttle
        if (saturated_high and e_v < 0.0) or (saturated_low and e_v > 0.0):
            return
        limit = self._integral_limit
        self._speed_integral_m = clamp(self._speed_integral_m + e_v * dt_s, -limit, limit)


def _channel(
    ad: AdaptationConfig,
    ranges: list[tuple[float, float]],
    gains: tuple[float, float, float, float, float],
    sign: float,
) -> AdaptiveChannel:
    """One channel's network: ``gains`` = (Kp, Ki, the damping inverted, gamma, dead-zone)."""
    kp, ki, damping, gamma, dead_zone = gains
    return AdaptiveChannel(
        RbfBasis(ranges, ad.centers_per_input, ad.rbf_width),
        kp=kp,
        ki=ki,
        damping=damping,
        gamma=gamma,
        weight_bound=ad.weight_bound,
        dead_zone=dead_zone,
        noise_sigmas=ad.noise_dead_zone_sigmas,
        filter_tau_s=ad.training_filter_s,
        sign=sign,
    )


def disturbance_bandwidth(ad: AdaptationConfig, kp: float, damping: float) -> float:
    """How fast the yaw channel's ``d`` may be learned: the configured bandwidth, at most
    the channel's net proportional gain ``Kp - K_damp`` (the damping the inversion cancels
    taken off).

    ``d`` is a disturbance observer: it follows the filtered derivative of the measured
    speed or yaw rate, so above its bandwidth it feeds the sensor's noise to the
    actuator with a gain of about that bandwidth, as the feedback does with ``Kp -
    K_damp``; and it is a loop inside the feedback's, which an unmodelled delay reaches
    first when it is the faster: at 8 rad/s, 0.15 s of steering delay took 69 deg of
    its phase. And a fast ``d`` explains an effectiveness fault away as a disturbance
    before ``b`` can learn it: bounded, the rear steering stuck was recovered in 17-25 s
    instead of 38-113 s.
    """
    net = kp - damping
    configured = ad.estimator_disturbance_bandwidth_rad_s
    return min(configured, net) if net > 0.0 else configured


def _estimator(
    ad: AdaptationConfig,
    noise_density: float,
    d_limit: float,
    learn_damping: bool,
    disturbance_bandwidth_rad_s: float,
    reference_noise: float,
    max_delay_s: float = 0.0,
    instruments: bool = False,
    quiet_fraction: float = 1.0,
) -> EffectivenessEstimator:
    """One channel's effectiveness estimator; the two differ in noise floor, ``d`` bound
    and bandwidth, and whether the damping's scale is learned."""
    return EffectivenessEstimator(
        filter_tau_s=ad.estimator_filter_s,
        gain_bandwidth_rad_s=ad.estimator_gain_bandwidth_rad_s,
        disturbance_bandwidth_rad_s=disturbance_bandwidth_rad_s,
        noise_density=noise_density,
        b_bounds=ad.effectiveness_bounds,
        d_limit=d_limit,
        covariance_limit=ad.estimator_covariance_limit,
        learn_damping=learn_damping,
        reference_noise=reference_noise,
        max_filter_tau_s=ad.estimator_max_filter_s,
        max_delay_s=max_delay_s,
        instruments=instruments,
        quiet_fraction=quiet_fraction,
        change_threshold=ad.estimator_change_threshold,
        change_window_s=ad.estimator_change_window_s,
        change_hold_s=ad.estimator_change_hold_s,
    )
