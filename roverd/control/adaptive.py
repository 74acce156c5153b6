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
"""

from __future__ import annotations

import math

from roverd.control.allocation import Allocator
from roverd.control.inversion import (
    effective_speed,
    invert_speed,
    invert_yaw,
)
from roverd.control.mathutil import FloatArray, all_finite, clamp, wrap_angle
from roverd.control.params import ControllerConfig
from roverd.control.rbf import AdaptiveChannel, RbfBasis
from roverd.control.reference import HeadingReference, SpeedReference
from roverd.control.types import (
    NEUTRAL,
    Command,
    Diagnostics,
    StepResult,
    VehicleState,
)

MAX_DT_S = 0.2  # a controller not called for longer than this starts afresh
# beyond these a sample is not a rover's, whatever the sensor says
PLAUSIBLE_SPEED_M_S = 50.0
PLAUSIBLE_YAW_RATE_RAD_S = 20.0


def valid_inputs(state: VehicleState, command: Command, dt_s: float) -> bool:
    """Finite, physically plausible state and command, and a positive finite dt."""
    return (
        math.isfinite(dt_s)
        and dt_s > 0.0
        and all_finite(state.heading_rad, command.heading_rad)
        and abs(state.speed_m_s) < PLAUSIBLE_SPEED_M_S
        and abs(state.yaw_rate_rad_s) < PLAUSIBLE_YAW_RATE_RAD_S
        and abs(command.speed_m_s) < PLAUSIBLE_SPEED_M_S
    )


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
            q_integral=ad.q_integral_speed,
            gamma=ad.gamma_speed,
            weight_bound=ad.weight_bound,
            dead_zone=ad.dead_zone_speed,
            sign=adaptation_sign,
        )
        self.nn_yaw = AdaptiveChannel(
            yaw_basis,
            kp=fb.Kp_yaw_rate,
            ki=fb.Ki_heading,
            q_integral=ad.q_integral_yaw,
            gamma=ad.gamma_yaw,
            weight_bound=ad.weight_bound,
            dead_zone=ad.dead_zone_yaw,
            sign=adaptation_sign,
        )
        self.adaptation_enabled = ad.enabled
        self.adaptation_fault = ""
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

    def reset_adaptation(self) -> None:
        """Zero the weights and clear a latched adaptation fault."""
        self.nn_speed.reset()
        self.nn_yaw.reset()
        self.adaptation_fault = ""

    def set_adaptation(self, enabled: bool) -> None:
        self.adaptation_enabled = enabled

    @property
    def adapting(self) -> bool:
        return self.adaptation_enabled and not self.adaptation_fault

    # -- the step ---------------------------------------------------------------------

    def step(self, state: VehicleState, command: Command, dt_s: float) -> StepResult:
        if not valid_inputs(state, command, dt_s):
            # nothing is trusted: neutral out, no internal state touched
            return StepResult(NEUTRAL, Diagnostics(input_fault="non-finite input or bad dt"))
        if not self._initialised or dt_s > MAX_DT_S:
            self.reset(state)
        dt_s = min(dt_s, MAX_DT_S)
        return self._step(state, command, dt_s)

    def _step(self, state: VehicleState, command: Command, dt_s: float) -> StepResult:
        cfg = self.cfg
        fb, model, ad = cfg.feedback, cfg.model, cfg.adaptation
        v, r = state.speed_m_s, state.yaw_rate_rad_s

        sref = self.speed_ref.output(command.speed_m_s)
        href = self.heading_ref.output(command.heading_rad)
        e_v = v - sref.speed_m_s
        e_psi = wrap_angle(state.heading_rad - href.heading_rad)
        e_r = r - href.yaw_rate_rad_s

        nu0_v = sref.accel_m_s2 - fb.Kp_speed * e_v - fb.Ki_speed * self._speed_integral_m
        nu0_r = href.yaw_accel_rad_s2 - fb.Kp_yaw_rate * e_r - fb.Ki_heading * e_psi
        v_eff = effective_speed(v, sref.speed_m_s, model.min_steer_speed_m_s)

        phi_v = self.nn_speed.basis((v, nu0_v))
        phi_r = self.nn_yaw.basis((v, r, nu0_r))
        nn_v, nn_r = self._network_outputs(phi_v, phi_r)

        nu_v = nu0_v - nn_v
        nu_r = nu0_r - nn_r
        throttle_cmd = invert_speed(model, nu_v, v)
        steer_cmd = invert_yaw(model, nu_r, r, v_eff)
        if not all_finite(throttle_cmd, steer_cmd):
            return StepResult(NEUTRAL, Diagnostics(input_fault="non-finite control"))

        alloc = self.allocator.allocate(throttle_cmd, steer_cmd, dt_s)
        # hedge = what the model says the actuators failed to deliver
        hedge_v = model.Kv * (throttle_cmd - alloc.throttle_effective)
        hedge_r = model.Kw * v_eff * (steer_cmd - alloc.steer_effective_rad)

        adapting_v = adapting_r = False
        if self.adapting:
            adapting_v = self.nn_speed.update(phi_v, self._speed_integral_m, e_v, dt_s)
            if abs(v) >= ad.min_yaw_adapt_speed_m_s:
                adapting_r = self.nn_yaw.update(phi_r, e_psi, e_r, dt_s)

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
            adapting_speed=adapting_v,
            adapting_yaw=adapting_r,
            adaptation_fault=self.adaptation_fault,
        )
        return StepResult(alloc.outputs, diagnostics)

    def _network_outputs(self, phi_v: FloatArray, phi_r: FloatArray) -> tuple[float, float]:
        """Network outputs, or zeros; a non-finite or out-of-bound output latches a fault."""
        if not self.adapting:
            return 0.0, 0.0
        ad = self.cfg.adaptation
        nn_v = self.nn_speed.output(phi_v)
        nn_r = self.nn_yaw.output(phi_r)
        if not all_finite(nn_v, nn_r):
            self.adaptation_fault = "network output not finite"
        elif abs(nn_v) > ad.output_limit_speed_m_s2:
            self.adaptation_fault = f"speed network output {nn_v:.3g} m/s^2 beyond its bound"
        elif abs(nn_r) > ad.output_limit_yaw_rad_s2:
            self.adaptation_fault = f"yaw network output {nn_r:.3g} rad/s^2 beyond its bound"
        if self.adaptation_fault:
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
