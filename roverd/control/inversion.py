"""Dynamic inversion of the low-fidelity model (eq. 22, 24 with 25-26).

``dV/dt = -Kdv V + Kv d_th`` and ``dr/dt = -Kdr r + Kw V d_wh``, so

    d_th = (nu_V + Kdv V) / Kv
    d_wh = (nu_r + Kdr r) / (Kw V_eff)

Policy for the yaw inverse, which divides by the speed:
- ``V_eff = V`` when ``|V| >= min_steer_speed``: in reverse the steering gain
  changes sign, and so does the inverse (right steering backwards turns left);
- below it, ``V_eff = +-min_steer_speed`` with the sign of the direction the
  rover is asked to travel (the speed reference; forward when that is zero
  too), so that noise around standstill cannot flip the steering and the
  command stays bounded by ``|nu_r + Kdr r| / (Kw min_steer_speed)``. The
  hedge and the yaw adaptation (frozen below its own minimum speed) use the
  same ``V_eff``, so the unreachable yaw authority at standstill is hedged
  out of the reference rather than learned.
"""

from __future__ import annotations

import math

from roverd.control.params import ModelConfig


def effective_speed(speed_m_s: float, speed_ref_m_s: float, min_speed_m_s: float) -> float:
    if abs(speed_m_s) >= min_speed_m_s:
        return speed_m_s
    direction = -1.0 if speed_ref_m_s < -min_speed_m_s / 2.0 else 1.0
    return math.copysign(min_speed_m_s, direction)


def invert_speed(model: ModelConfig, nu_speed_m_s2: float, speed_m_s: float) -> float:
    return (nu_speed_m_s2 + model.Kdv * speed_m_s) / model.Kv


def invert_yaw(
    model: ModelConfig, nu_yaw_rad_s2: float, yaw_rate_rad_s: float, v_eff_m_s: float
) -> float:
    return (nu_yaw_rad_s2 + model.Kdr * yaw_rate_rad_s) / (model.Kw * v_eff_m_s)


def model_speed_accel(model: ModelConfig, throttle: float, speed_m_s: float) -> float:
    """What the model says the rover's acceleration is for ``throttle``."""
    return model.Kv * throttle - model.Kdv * speed_m_s


def model_yaw_accel(
    model: ModelConfig, steer_rad: float, yaw_rate_rad_s: float, v_eff_m_s: float
) -> float:
    return model.Kw * v_eff_m_s * steer_rad - model.Kdr * yaw_rate_rad_s
