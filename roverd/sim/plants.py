"""Plants in one convention, ``f(t, x, u, params) -> dx`` (as python-control's nlsys).

``u`` is always the four actuator channels ``[throttle_front, throttle_rear,
steer_front_rad, steer_rear_rad]``; throttle in [-1, 1], steering positive to
the right (positive yaw rate) on both axles. The first five states of every
plant are ``[north_m, east_m, speed_m_s, heading_rad, yaw_rate_rad_s]``.

- :func:`lowfi_dynamics`: the paper's low-fidelity model, eq. 20-24.
- :func:`nonlinear_dynamics`: what a real rover adds to it: first-order
  motor/ESC lag per axle, steering servos with a time constant, a rate limit
  and a maximum angle, Coulomb (friction coefficient ``mu``) plus viscous drag
  on a mass, 4WS kinematic yaw rate from the two road-wheel angles and the
  wheelbase, reached through a first-order yaw lag (tyre compliance and slip).
  Its defaults are chosen so that a least-squares fit of eq. 22 and 24 to it
  lands near the paper's eq. 27.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, Final, Protocol

import numpy as np

from roverd.control.mathutil import FloatArray, clamp

GRAVITY_M_S2 = 9.80665
N_CHANNELS: Final = 4
CHANNEL_NAMES = ("throttle_front", "throttle_rear", "steer_front", "steer_rear")


@dataclass(frozen=True)
class LowFiParams:
    """Eq. 20-24. Kvf + Kvr and Kwf + Kwr are eq. 27's Kv = 2.4 and Kw = 1.6."""

    Kdv: float = 0.8
    Kvf: float = 1.2
    Kvr: float = 1.2
    Kdr: float = 0.35
    Kwf: float = 0.8
    Kwr: float = 0.8


@dataclass(frozen=True)
class NonlinearParams:
    mass_kg: float = 20.0
    drive_force_n: float = 48.0  # both axles at full throttle: 2.4 m/s^2 on 20 kg
    viscous_drag_n_s_m: float = 14.0
    mu: float = 0.01  # Coulomb rolling/ground friction coefficient
    coulomb_smoothing_m_s: float = 0.05
    motor_lag_s: float = 0.1
    wheelbase_m: float = 0.44
    yaw_lag_s: float = 2.86  # 1 / 0.35: the paper's identified yaw damping
    # Below this speed the yaw lag shortens in proportion to the speed, to
    # STANDSTILL_YAW_LAG_S at rest: a lag from tyre compliance and slip cannot keep
    # a stopped rover turning (without it, a rover that stopped while turning kept
    # yawing for several 2.86 s time constants: degrees of heading at standstill).
    yaw_lag_full_speed_m_s: float = 0.1
    steer_servo_lag_s: float = 0.05
    steer_rate_limit_rad_s: float = 3.0
    steer_max_rad: float = 0.5
    steer_efficiency: float = 1.0  # fraction of the commanded angle the linkage delivers
    # tyre-road grip: the most lateral acceleration the tyres give, in g; a turn that asks
    # more slides (the yaw rate the steering asks is cut to grip g / V). 5: never binds
    grip_mu: float = 5.0


class Dynamics(Protocol):
    def __call__(self, t: float, x: FloatArray, u: FloatArray, params: Any) -> FloatArray: ...


def lowfi_dynamics(t: float, x: FloatArray, u: FloatArray, params: LowFiParams) -> FloatArray:
    _, _, v, psi, r = x[:5]
    th_f, th_r, st_f, st_r = u
    return np.array(
        [
            v * math.cos(psi),
            v * math.sin(psi),
            -params.Kdv * v + params.Kvf * th_f + params.Kvr * th_r,
            r,
            -params.Kdr * r + params.Kwf * v * st_f + params.Kwr * v * st_r,
        ]
    )


STANDSTILL_YAW_LAG_S: Final = 0.05


def yaw_lag_at(speed_m_s: float, p: NonlinearParams) -> float:
    """The yaw lag at this speed: ``yaw_lag_s`` from ``yaw_lag_full_speed_m_s`` up."""
    fraction = abs(speed_m_s) / p.yaw_lag_full_speed_m_s
    if fraction >= 1.0:
        return p.yaw_lag_s
    return max(p.yaw_lag_s * fraction, min(STANDSTILL_YAW_LAG_S, p.yaw_lag_s))


def nonlinear_dynamics(
    t: float, x: FloatArray, u: FloatArray, params: NonlinearParams
) -> FloatArray:
    _, _, v, psi, r, motor_f, motor_r, steer_f, steer_r = x
    p = params
    th_f, th_r, st_f_cmd, st_r_cmd = u
    drive_n = 0.5 * p.drive_force_n * (motor_f + motor_r)
    coulomb_n = p.mu * p.mass_kg * GRAVITY_M_S2 * math.tanh(v / p.coulomb_smoothing_m_s)
    accel = (drive_n - coulomb_n - p.viscous_drag_n_s_m * v) / p.mass_kg
    yaw_rate_kinematic = v * (math.tan(steer_f) + math.tan(steer_r)) / p.wheelbase_m
    grip_m_s2 = p.grip_mu * GRAVITY_M_S2
    if abs(v * yaw_rate_kinematic) > grip_m_s2:  # the tyres slide: no more than grip
        yaw_rate_kinematic = math.copysign(grip_m_s2 / abs(v), yaw_rate_kinematic)
    return np.array(
        [
            v * math.cos(psi),
            v * math.sin(psi),
            accel,
            r,
            (yaw_rate_kinematic - r) / yaw_lag_at(v, p),
            (clamp(th_f, -1.0, 1.0) - motor_f) / p.motor_lag_s,
            (clamp(th_r, -1.0, 1.0) - motor_r) / p.motor_lag_s,
            _servo_rate(st_f_cmd, steer_f, p),
            _servo_rate(st_r_cmd, steer_r, p),
        ]
    )


def _servo_rate(command_rad: float, angle_rad: float, p: NonlinearParams) -> float:
    target = p.steer_efficiency * clamp(command_rad, -p.steer_max_rad, p.steer_max_rad)
    rate = (target - angle_rad) / p.steer_servo_lag_s
    return clamp(rate, -p.steer_rate_limit_rad_s, p.steer_rate_limit_rad_s)


def rk4_step(
    f: Dynamics, t: float, x: FloatArray, u: FloatArray, params: Any, h: float
) -> FloatArray:
    k1 = f(t, x, u, params)
    k2 = f(t + h / 2, x + h / 2 * k1, u, params)
    k3 = f(t + h / 2, x + h / 2 * k2, u, params)
    k4 = f(t + h, x + h * k3, u, params)
    x_next: FloatArray = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x_next


def params_with(params: Any, updates: dict[str, float], where: str) -> Any:
    """A copy of a plant's parameter dataclass with ``updates``; unknown names are errors."""
    known = {f.name for f in fields(params)}
    unknown = sorted(set(updates) - known)
    if unknown:
        raise ValueError(f"{where}: unknown plant parameter(s) {unknown}; known: {sorted(known)}")
    return replace(params, **{k: float(v) for k, v in updates.items()})
