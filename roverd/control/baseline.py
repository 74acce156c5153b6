"""An ArduPilot-Rover-style controller, the baseline a user would otherwise pick.

Speed: throttle = FF * V_target + PID(V_target - V), integrator frozen while
the throttle saturates (it may shrink, never grow). Steering: heading P gives
a turn rate on top of the target turn rate, limited; steering = (FF * r_des +
PID(r_des - r)) / V_eff, the speed scaling that ArduPilot's steering
controller applies because yaw authority grows with speed. Targets come from
the same (un-hedged) reference models as the adaptive controller's, so both
are asked for the same trajectory.
"""

from __future__ import annotations

import math

from roverd.control.allocation import Allocator
from roverd.control.inversion import effective_speed
from roverd.control.mathutil import clamp, wrap_angle
from roverd.control.params import BaselineConfig, ControllerConfig
from roverd.control.reference import HeadingReference, SpeedReference
from roverd.control.types import (
    NEUTRAL,
    Command,
    Diagnostics,
    StepResult,
    VehicleState,
    diagnostics_of,
    step_result_of,
    valid_inputs,
)


class _Pid:
    def __init__(self, kp: float, ki: float, kd: float, i_limit: float) -> None:
        self.kp, self.ki, self.kd, self.i_limit = kp, ki, kd, i_limit
        self.integral = 0.0
        self._last_error: float | None = None

    def reset(self) -> None:
        self.integral = 0.0
        self._last_error = None

    def output(self, error: float, dt_s: float) -> float:
        derivative = 0.0 if self._last_error is None else (error - self._last_error) / dt_s
        self._last_error = error
        return self.kp * error + self.integral + self.kd * derivative

    def integrate(self, error: float, dt_s: float, saturated_sign: float) -> None:
        """Grow the integrator unless the output is saturated in the same direction."""
        if saturated_sign * error > 0.0:
            return
        self.integral = clamp(self.integral + self.ki * error * dt_s, -self.i_limit, self.i_limit)


class BaselineController:
    """Same ``step(state, command, dt)`` contract as the adaptive controller."""

    def __init__(self, cfg: ControllerConfig) -> None:
        self.cfg = cfg
        b: BaselineConfig = cfg.baseline
        self.speed_ref = SpeedReference(cfg.reference)
        self.heading_ref = HeadingReference(cfg.reference)
        self.allocator = Allocator(cfg.actuators)
        self._speed_pid = _Pid(b.speed_p, b.speed_i, b.speed_d, b.speed_i_limit)
        self._rate_pid = _Pid(b.turn_rate_p, b.turn_rate_i, b.turn_rate_d, b.turn_rate_i_limit)
        self._initialised = False

    def reset(self, state: VehicleState | None = None) -> None:
        self.speed_ref.reset(state.speed_m_s if state else 0.0)
        self.heading_ref.reset(state.heading_rad if state else 0.0)
        self._speed_pid.reset()
        self._rate_pid.reset()
        self.allocator.reset(NEUTRAL)
        self._initialised = state is not None

    def step(self, state: VehicleState, command: Command, dt_s: float) -> StepResult:
        if not valid_inputs(state, command, dt_s):
            return StepResult(NEUTRAL, Diagnostics(input_fault="non-finite input or bad dt"))
        if not self._initialised or dt_s > 0.2:
            self.reset(state)
        # a step longer than that (a stalled caller) is integrated as 0.2 s, as the adaptive
        # controller's: the reference models' exact transition overflows on a dt of 1e308
        dt_s = 0.2 if dt_s > 0.2 else dt_s
        b, cfg = self.cfg.baseline, self.cfg
        sref = self.speed_ref.output(command.speed_m_s)
        href = self.heading_ref.output(command.heading_rad)
        v, r = state.speed_m_s, state.yaw_rate_rad_s

        speed_error = sref.speed_m_s - v
        throttle = b.throttle_ff_per_m_s * sref.speed_m_s + self._speed_pid.output(
            speed_error, dt_s
        )

        heading_error = wrap_angle(href.heading_rad - state.heading_rad)
        limit = cfg.reference.turn_rate_limit_rad_s
        rate_target = clamp(href.yaw_rate_rad_s + b.heading_p * heading_error, -limit, limit)
        rate_error = rate_target - r
        v_eff = effective_speed(v, sref.speed_m_s, cfg.model.min_steer_speed_m_s)
        steer = (b.turn_rate_ff * rate_target + self._rate_pid.output(rate_error, dt_s)) / v_eff

        alloc = self.allocator.allocate(throttle, steer, dt_s)
        self._speed_pid.integrate(
            speed_error, dt_s, math.copysign(1.0, throttle) if alloc.throttle_saturated else 0.0
        )
        steer_sign = math.copysign(1.0, steer * v_eff) if alloc.steer_saturated else 0.0
        self._rate_pid.integrate(rate_error, dt_s, steer_sign)
        self.speed_ref.advance(command.speed_m_s, dt_s)
        self.heading_ref.advance(command.heading_rad, dt_s)
        # every field, positionally (the generated constructor: half the keyword
        # __init__'s cost); the adaptive terms are zero, the baseline has none
        diagnostics = diagnostics_of(
            sref.speed_m_s, sref.accel_m_s2, href.heading_rad, href.yaw_rate_rad_s,
            href.yaw_accel_rad_s2,  # the references
            -speed_error, -heading_error, r - href.yaw_rate_rad_s, 0.0,  # errors, no integral
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,  # pseudo-controls, networks, hedges
            throttle, steer, alloc.throttle_saturated, alloc.steer_saturated,
            False, False, "", "", "baseline", "",  # adapting, faults, active, fallback
            (),  # flags
        )  # fmt: skip
        return step_result_of(alloc.outputs, diagnostics)
