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

Design (issue 10): adaptive augmentation of a margin-designed fixed controller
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

from dataclasses import replace
from enum import StrEnum

from roverd.control.allocation import Allocator
from roverd.control.baseline import BaselineController
from roverd.control.estimator import EffectivenessEstimator, GyroBiasObserver
from roverd.control.inversion import (
    effective_speed,
    invert_speed,
    invert_yaw,
)
from roverd.control.mathutil import all_finite, clamp, wrap_angle
from roverd.control.params import ControllerConfig
from roverd.control.rbf import AdaptiveChannel, RbfBasis
from roverd.control.reference import HeadingReference, SpeedReference
from roverd.control.types import (
    NEUTRAL,
    Command,
    Diagnostics,
    StepResult,
    VehicleState,
    valid_inputs,
)

__all__ = ["MAX_DT_S", "ActiveController", "AdaptiveController", "valid_inputs"]

MAX_DT_S = 0.2  # a controller not called for longer than this starts afresh


class ActiveController(StrEnum):
    ADAPTIVE = "adaptive"
    FIXED = "fixed"
    BASELINE = "baseline"


class AdaptiveController:
    """Stateful controller object; ``step`` is deterministic given its inputs."""

    def __init__(self, cfg: ControllerConfig, *, adaptation_sign: float = 1.0) -> None:
        self.cfg = cfg
        ad = cfg.adaptation
        fb = cfg.feedback
        self.speed_ref = SpeedReference(cfg.reference)
        self.heading_ref = HeadingReference(cfg.reference)
        self.allocator = Allocator(cfg.actuators)
        speed_basis = RbfBasis(
            [ad.speed_range_m_s, ad.speed_pseudo_control_range_m_s2],
            ad.centers_per_input,
            ad.rbf_width,
        )
        yaw_basis = RbfBasis(
            [ad.speed_range_m_s, ad.yaw_rate_range_rad_s, ad.yaw_pseudo_control_range_rad_s2],
            ad.centers_per_input,
            ad.rbf_width,
        )
        self.nn_speed = AdaptiveChannel(
            speed_basis,
            kp=fb.Kp_speed,
            ki=fb.Ki_speed,
            damping=cfg.model.Kdv,
            gamma=ad.gamma_speed,
            weight_bound=ad.weight_bound,
            dead_zone=ad.dead_zone_speed,
            noise_sigmas=ad.noise_dead_zone_sigmas,
            filter_tau_s=ad.training_filter_s,
            sign=adaptation_sign,
        )
        self.nn_yaw = AdaptiveChannel(
            yaw_basis,
            kp=fb.Kp_yaw_rate,
            ki=fb.Ki_heading,
            damping=cfg.model.Kdr,
            gamma=ad.gamma_yaw,
            weight_bound=ad.weight_bound,
            dead_zone=ad.dead_zone_yaw,
            noise_sigmas=ad.noise_dead_zone_sigmas,
            filter_tau_s=ad.training_filter_s,
            sign=adaptation_sign,
        )
        self.est_speed = EffectivenessEstimator(
            filter_tau_s=ad.estimator_filter_s,
            gain_bandwidth_rad_s=ad.estimator_gain_bandwidth_rad_s,
            disturbance_bandwidth_rad_s=ad.estimator_disturbance_bandwidth_rad_s,
            noise_density=ad.estimator_noise_density_speed,
            b_bounds=ad.effectiveness_bounds,
            d_limit=ad.speed_disturbance_limit_m_s2,
            covariance_limit=ad.estimator_covariance_limit,
        )
        self.est_yaw = EffectivenessEstimator(
            filter_tau_s=ad.estimator_filter_s,
            gain_bandwidth_rad_s=ad.estimator_gain_bandwidth_rad_s,
            disturbance_bandwidth_rad_s=ad.estimator_disturbance_bandwidth_rad_s,
            noise_density=ad.estimator_noise_density_yaw,
            b_bounds=ad.effectiveness_bounds,
            d_limit=ad.yaw_disturbance_limit_rad_s2,
            covariance_limit=ad.estimator_covariance_limit,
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

    def _supervise(self, dt_s: float) -> None:
        """The way back: after ``fallback_retry_s`` on the fall-back, adapt again from zero."""
        self._t_s += dt_s
        ad = self.cfg.adaptation
        if (
            self.fallback_reason
            and self.fallbacks <= ad.fallback_max_retries
            and self._t_s - self._fallback_since_s >= ad.fallback_retry_s
        ):
            self._reset_learned()
            self._leave_fallback()

    # -- the step ---------------------------------------------------------------------

    def step(self, state: VehicleState, command: Command, dt_s: float) -> StepResult:
        if not valid_inputs(state, command, dt_s):
            # nothing is trusted: neutral out, no internal state touched
            return StepResult(NEUTRAL, Diagnostics(input_fault="non-finite input or bad dt"))
        dt_s = min(dt_s, MAX_DT_S)
        self._supervise(dt_s)
        if self.active is ActiveController.BASELINE:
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
        cfg = self.cfg
        fb, model, ad = cfg.feedback, cfg.model, cfg.adaptation
        v, r = state.speed_m_s, state.yaw_rate_rad_s
        adapting = self.adapting
        use_estimator = adapting and ad.estimator
        if adapting and ad.gyro_bias_bandwidth_rad_s > 0.0:
            # every yaw-rate use below (error, inversion, regressor) sees the corrected rate
            r -= self.gyro_bias.update(state.heading_rad, r, dt_s)

        sref = self.speed_ref.output(command.speed_m_s)
        href = self.heading_ref.output(command.heading_rad)
        e_v = v - sref.speed_m_s
        e_psi = wrap_angle(state.heading_rad - href.heading_rad)
        e_r = r - href.yaw_rate_rad_s

        nu0_v = sref.accel_m_s2 - fb.Kp_speed * e_v - fb.Ki_speed * self._speed_integral_m
        nu0_r = href.yaw_accel_rad_s2 - fb.Kp_yaw_rate * e_r - fb.Ki_heading * e_psi
        v_eff = effective_speed(v, sref.speed_m_s, model.min_steer_speed_m_s)

        nn_v = nn_r = 0.0
        phi_v: list[float] = []
        phi_r: list[float] = []
        use_network = adapting and ad.network
        if use_network:
            phi_v = self.nn_speed.basis((v, nu0_v))
            phi_r = self.nn_yaw.basis((v, r, nu0_r))
            nn_v, nn_r = self._network_outputs(phi_v, phi_r)
            adapting = self.adapting
            use_network = adapting
            use_estimator = use_estimator and adapting

        nu_v = nu0_v - nn_v
        nu_r = nu0_r - nn_r
        b_v = b_r = 1.0
        if use_estimator:
            # invert b m + d = nu: the model acceleration to ask for
            b_v, b_r = self.est_speed.b, self.est_yaw.b
            g_v = self.est_speed.control_term_for(nu_v, model.Kdv * v)
            g_r = self.est_yaw.control_term_for(nu_r, model.Kdr * r)
            throttle_cmd = g_v / model.Kv
            steer_cmd = g_r / (model.Kw * v_eff)
        else:
            throttle_cmd = invert_speed(model, nu_v, v)
            steer_cmd = invert_yaw(model, nu_r, r, v_eff)
        if not all_finite(throttle_cmd, steer_cmd):
            return StepResult(NEUTRAL, Diagnostics(input_fault="non-finite control"))

        alloc = self.allocator.allocate(throttle_cmd, steer_cmd, dt_s)
        # hedge = what the model says the actuators failed to deliver
        hedge_v = b_v * model.Kv * (throttle_cmd - alloc.throttle_effective)
        hedge_r = b_r * model.Kw * v_eff * (steer_cmd - alloc.steer_effective_rad)

        standstill = (
            abs(v) < ad.standstill_speed_m_s and abs(sref.speed_m_s) < ad.standstill_speed_m_s
        )
        learn_v = not (alloc.throttle_saturated or standstill)
        learn_r = abs(v) >= ad.min_yaw_adapt_speed_m_s and not alloc.steer_saturated
        estimating_v = estimating_r = False
        if use_estimator:
            estimating_v = self.est_speed.observe(v, dt_s, learn_v)
            estimating_r = self.est_yaw.observe(r, dt_s, learn_r)
            # what the model says the delivered commands accelerate (true speed, not V_eff)
            self.est_speed.applied(model.Kv * alloc.throttle_effective, model.Kdv * v)
            self.est_yaw.applied(model.Kw * v * alloc.steer_effective_rad, model.Kdr * r)

        adapting_v = adapting_r = False
        if self.adaptation_enabled and ad.network:
            # the filters and noise estimates run whenever adaptation may run
            s_v = self.nn_speed.observe(self._speed_integral_m, e_v, dt_s)
            s_r = self.nn_yaw.observe(e_psi, e_r, dt_s)
            if use_network:
                # frozen while the channel saturates: the error then says nothing of the model
                if learn_v:
                    adapting_v = self.nn_speed.learn(phi_v, s_v, dt_s)
                if learn_r:
                    adapting_r = self.nn_yaw.learn(phi_r, s_r, dt_s)

        self._integrate_speed_error(e_v, dt_s, throttle_cmd, alloc.throttle_effective)
        if not ad.hedging:
            hedge_v = hedge_r = 0.0
        self.speed_ref.advance(command.speed_m_s, dt_s, hedge_v)
        self.heading_ref.advance(command.heading_rad, dt_s, hedge_r)

        diagnostics = Diagnostics(
            speed_ref_m_s=sref.speed_m_s,
            speed_ref_accel_m_s2=sref.accel_m_s2,
            heading_ref_rad=href.heading_rad,
            yaw_rate_ref_rad_s=href.yaw_rate_rad_s,
            yaw_accel_ref_rad_s2=href.yaw_accel_rad_s2,
            speed_error_m_s=e_v,
            heading_error_rad=e_psi,
            yaw_rate_error_rad_s=e_r,
            speed_integral_m=self._speed_integral_m,
            pseudo_control_speed_m_s2=nu_v,
            pseudo_control_yaw_rad_s2=nu_r,
            nn_speed_m_s2=nn_v,
            nn_yaw_rad_s2=nn_r,
            weight_norm_speed=self.nn_speed.weight_norm,
            weight_norm_yaw=self.nn_yaw.weight_norm,
            hedge_speed_m_s2=hedge_v,
            hedge_yaw_rad_s2=hedge_r,
            throttle_cmd=throttle_cmd,
            steer_cmd_rad=steer_cmd,
            throttle_saturated=alloc.throttle_saturated,
            steer_saturated=alloc.steer_saturated,
            adapting_speed=adapting_v or estimating_v,
            adapting_yaw=adapting_r or estimating_r,
            adaptation_fault=self.fallback_reason,
            controller_active=self.active.value,
            fallback_reason=self.fallback_reason,
        )
        return StepResult(alloc.outputs, diagnostics)

    def _network_outputs(self, phi_v: list[float], phi_r: list[float]) -> tuple[float, float]:
        """Network outputs, or zeros; a non-finite or out-of-bound output falls back."""
        ad = self.cfg.adaptation
        nn_v = self.nn_speed.output(phi_v)
        nn_r = self.nn_yaw.output(phi_r)
        if not all_finite(nn_v, nn_r):
            self._fall_back("network output not finite")
        elif abs(nn_v) > ad.output_limit_speed_m_s2:
            self._fall_back(f"speed network output {nn_v:.3g} m/s^2 beyond its bound")
        elif abs(nn_r) > ad.output_limit_yaw_rad_s2:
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
        limit = self.cfg.feedback.speed_integral_limit_m
        self._speed_integral_m = clamp(self._speed_integral_m + e_v * dt_s, -limit, limit)
