"""Reference models of eq. 1 (speed, first order) and eq. 2 (heading, second order).

Both are discretised exactly (zero-order hold on the command and on the hedge
signal over one step), so that their sampled step responses equal the
analytic ones whatever the step. User limits (acceleration, turn rate, turn
acceleration) are applied after the exact step; while a limit is active the
model is, on purpose, no longer linear.

The hedge input is pseudo-control hedging (Johnson and Calise): the part of the
commanded acceleration that the actuators could not deliver is taken out of
the reference's own acceleration, so that the reference slows down with the
rover instead of running away from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from roverd.control.mathutil import clamp, expm, wrap_angle
from roverd.control.params import ReferenceConfig


@dataclass(frozen=True, slots=True)
class SpeedRef:
    speed_m_s: float
    accel_m_s2: float


@dataclass(frozen=True, slots=True)
class HeadingRef:
    heading_rad: float
    yaw_rate_rad_s: float
    yaw_accel_rad_s2: float


class SpeedReference:
    """``dV_ref/dt = (V_com - V_ref)/tau - hedge``, acceleration limited."""

    def __init__(self, cfg: ReferenceConfig) -> None:
        self._tau_s = cfg.speed_tau_s
        self._accel_limit = cfg.speed_accel_limit_m_s2
        self._speed_m_s = 0.0
        self._decay_dt = -1.0
        self._decay = 0.0

    @property
    def speed_m_s(self) -> float:
        return self._speed_m_s

    def reset(self, speed_m_s: float = 0.0) -> None:
        self._speed_m_s = speed_m_s

    def output(self, command_m_s: float) -> SpeedRef:
        """Reference speed now and its un-hedged acceleration toward ``command_m_s``."""
        return SpeedRef(*self.output_values(command_m_s))

    def output_values(self, command_m_s: float) -> tuple[float, float]:
        """:meth:`output` as a plain tuple (the controller's step: no object a tick)."""
        accel = (command_m_s - self._speed_m_s) / self._tau_s
        limit = self._accel_limit
        return self._speed_m_s, -limit if accel < -limit else limit if accel > limit else accel

    def advance(self, command_m_s: float, dt_s: float, hedge_m_s2: float = 0.0) -> None:
        """Propagate one step; the hedge acts after the acceleration limit.

        Were the hedge inside the limit, a large command would keep the
        reference at its limit whatever the actuators do, and the tracking
        error would see the saturation that hedging exists to hide.
        """
        if dt_s != self._decay_dt:
            self._decay_dt = dt_s
            self._decay = math.exp(-dt_s / self._tau_s)
        exact = command_m_s + (self._speed_m_s - command_m_s) * self._decay
        max_step = self._accel_limit * dt_s
        step = clamp(exact - self._speed_m_s, -max_step, max_step)
        # exact zero-order-hold response to a constant hedge over the step
        step -= self._tau_s * hedge_m_s2 * (1.0 - self._decay)
        self._speed_m_s += step


class HeadingReference:
    """``psi_ref'' = wn^2 wrap(psi_com - psi_ref) - 2 zeta wn r_ref - hedge``.

    The state is propagated in error coordinates ``(wrap(psi_ref - psi_com),
    r_ref)``, so that a command across north turns the short way round.
    """

    def __init__(self, cfg: ReferenceConfig) -> None:
        self._wn = cfg.heading_wn_rad_s
        self._zeta = cfg.heading_zeta
        self._rate_limit = cfg.turn_rate_limit_rad_s
        self._accel_limit = cfg.turn_accel_limit_rad_s2
        self._heading_rad = 0.0
        self._rate_rad_s = 0.0
        self._phi_dt = -1.0
        self._phi: tuple[tuple[float, ...], ...] = ((1.0, 0.0), (0.0, 1.0))
        self._gamma = (0.0, 0.0)

    @property
    def heading_rad(self) -> float:
        return self._heading_rad

    @property
    def yaw_rate_rad_s(self) -> float:
        return self._rate_rad_s

    def reset(self, heading_rad: float = 0.0, yaw_rate_rad_s: float = 0.0) -> None:
        self._heading_rad = wrap_angle(heading_rad)
        self._rate_rad_s = clamp(yaw_rate_rad_s, -self._rate_limit, self._rate_limit)

    def _unlimited_accel(self, command_rad: float) -> float:
        error = wrap_angle(self._heading_rad - command_rad)
        return -(self._wn**2) * error - 2.0 * self._zeta * self._wn * self._rate_rad_s

    def output(self, command_rad: float) -> HeadingRef:
        return HeadingRef(*self.output_values(command_rad))

    def output_values(self, command_rad: float) -> tuple[float, float, float]:
        """:meth:`output` as a plain tuple: heading, rate and acceleration of the reference."""
        accel = clamp(self._unlimited_accel(command_rad), -self._accel_limit, self._accel_limit)
        rate = self._rate_rad_s
        if accel * rate > 0.0 and abs(rate) >= self._rate_limit:  # at the rate limit
            accel = 0.0
        return self._heading_rad, rate, accel

    def _transition(self, dt_s: float) -> None:
        wn, zeta = self._wn, self._zeta
        augmented = np.array([[0.0, 1.0, 0.0], [-(wn**2), -2.0 * zeta * wn, 1.0], [0.0, 0.0, 0.0]])
        exp = expm(augmented * dt_s)
        # plain floats: numpy scalars would make every step of the yaw channel slower
        self._phi = tuple(tuple(float(v) for v in row) for row in exp[:2, :2])
        self._gamma = (float(exp[0, 2]), float(exp[1, 2]))
        self._phi_dt = dt_s

    def advance(self, command_rad: float, dt_s: float, hedge_rad_s2: float = 0.0) -> None:
        """Propagate one step; as for speed, the hedge acts after the limits."""
        if dt_s != self._phi_dt:
            self._transition(dt_s)
        phi, gamma = self._phi, self._gamma
        error = wrap_angle(self._heading_rad - command_rad)
        rate = self._rate_rad_s
        next_error = phi[0][0] * error + phi[0][1] * rate
        next_rate = phi[1][0] * error + phi[1][1] * rate
        max_change = self._accel_limit * dt_s
        limited_rate = clamp(next_rate, rate - max_change, rate + max_change)
        limited_rate = clamp(limited_rate, -self._rate_limit, self._rate_limit)
        if limited_rate != next_rate:
            # a limit is active: integrate the limited rate (trapezoid) instead
            heading = self._heading_rad + 0.5 * (rate + limited_rate) * dt_s
        else:
            heading = command_rad + next_error
        self._heading_rad = wrap_angle(heading - gamma[0] * hedge_rad_s2)
        self._rate_rad_s = clamp(
            limited_rate - gamma[1] * hedge_rad_s2, -self._rate_limit, self._rate_limit
        )
