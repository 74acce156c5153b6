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
from typing import Final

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
        step = exact - self._speed_m_s  # clamped to the step's limit (clamp(), inline)
        step = -max_step if step < -max_step else max_step if step > max_step else step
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
        self._neg_wn2 = -(self._wn**2)  # the terms of the acceleration, as they were computed
        self._two_zeta_wn = 2.0 * self._zeta * self._wn
        self._rate_limit = cfg.turn_rate_limit_rad_s
        self._accel_limit = cfg.turn_accel_limit_rad_s2
        self._heading_rad = 0.0
        self._rate_rad_s = 0.0
        self._phi_dt = -1.0
        self._phi = ((1.0, 0.0), (0.0, 1.0))
        self._nominal: tuple[float, Transition, tuple[float, float]] | None = None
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

    def output(self, command_rad: float) -> HeadingRef:
        return HeadingRef(*self.output_values(command_rad))

    def output_values(self, command_rad: float) -> tuple[float, float, float]:
        """:meth:`output` as a plain tuple: heading, rate and acceleration of the reference."""
        # the unlimited acceleration toward the command, clamped to its limit (inline: every tick)
        rate = self._rate_rad_s
        error = wrap_angle(self._heading_rad - command_rad)
        accel = self._neg_wn2 * error - self._two_zeta_wn * rate
        limit = self._accel_limit
        accel = -limit if accel < -limit else limit if accel > limit else accel
        if accel * rate > 0.0 and abs(rate) >= self._rate_limit:  # at the rate limit
            accel = 0.0
        return self._heading_rad, rate, accel

    def _transition(self, dt_s: float) -> None:
        """The transition for ``dt_s``: the first ``dt`` seen by the series, others closed form.

        Both are the exact discretisation (they agree to 1e-12). The first ``dt`` (the
        nominal period: the lockstep simulator's only one, the daemon's first tick) keeps
        the series ``expm`` it always had, worked out once and kept, so that every
        constant-``dt`` run keeps its results to the bit (a closed loop carries a
        last-bit difference into 1e-3 of a scenario's metrics, and a strict xfail of the
        suite sits within 3e-7 of its bound). Any other ``dt`` -- the daemon's measured
        one, new every tick -- is in closed form: 2 us, where the series took 54 us.
        """
        if self._nominal is None:
            self._nominal = (dt_s, *_series_transition(self._wn, self._zeta, dt_s))
        nominal_dt, phi, gamma = self._nominal
        if dt_s == nominal_dt:
            self._phi, self._gamma = phi, gamma
        else:
            self._phi, self._gamma = second_order_transition(self._wn, self._zeta, dt_s)
        self._phi_dt = dt_s

    def advance(self, command_rad: float, dt_s: float, hedge_rad_s2: float = 0.0) -> None:
        """Propagate one step; as for speed, the hedge acts after the limits."""
        if dt_s != self._phi_dt:
            self._transition(dt_s)  # the daemon's measured dt: every tick
        (p00, p01), (p10, p11) = self._phi
        g0, g1 = self._gamma
        error = wrap_angle(self._heading_rad - command_rad)
        rate = self._rate_rad_s
        next_error = p00 * error + p01 * rate
        next_rate = p10 * error + p11 * rate
        max_change = self._accel_limit * dt_s
        rate_limit = self._rate_limit
        # clamp to the acceleration limit, then to the rate limit (clamp(), inline)
        lo, hi = rate - max_change, rate + max_change
        limited_rate = lo if next_rate < lo else hi if next_rate > hi else next_rate
        if limited_rate < -rate_limit:
            limited_rate = -rate_limit
        elif limited_rate > rate_limit:
            limited_rate = rate_limit
        if limited_rate != next_rate:
            # a limit is active: integrate the limited rate (trapezoid) instead
            heading = self._heading_rad + 0.5 * (rate + limited_rate) * dt_s
        else:
            heading = command_rad + next_error
        self._heading_rad = wrap_angle(heading - g0 * hedge_rad_s2)
        rate = limited_rate - g1 * hedge_rad_s2
        self._rate_rad_s = (
            -rate_limit if rate < -rate_limit else rate_limit if rate > rate_limit else rate
        )


Transition = tuple[tuple[float, float], tuple[float, float]]


def _series_transition(
    wn: float, zeta: float, dt_s: float
) -> tuple[Transition, tuple[float, float]]:
    """``(Phi, Gamma)`` from the series ``expm`` of the 3 x 3 augmented matrix (numpy)."""
    augmented = np.array([[0.0, 1.0, 0.0], [-(wn**2), -2.0 * zeta * wn, 1.0], [0.0, 0.0, 0.0]])
    exp = expm(augmented * dt_s)
    # plain floats: numpy scalars would make every step of the yaw channel slower
    phi = ((float(exp[0, 0]), float(exp[0, 1])), (float(exp[1, 0]), float(exp[1, 1])))
    return phi, (float(exp[0, 2]), float(exp[1, 2]))


def second_order_transition(
    wn: float, zeta: float, dt_s: float
) -> tuple[Transition, tuple[float, float]]:
    """Exact zero-order-hold discretisation of ``x'' = -wn^2 x - 2 zeta wn x' + u``.

    Returns ``(Phi, Gamma)``: ``Phi = exp(A dt)`` for ``A = [[0, 1], [-wn^2, -2 zeta
    wn]]`` and ``Gamma = integral_0^dt exp(A s) ds [0, 1]``. In closed form (the
    daemon's ``dt`` is measured, so this runs every tick: the series ``expm`` of the
    3x3 augmented matrix in numpy took 54 us). With ``mu = -zeta wn`` and ``q^2 =
    wn^2 (zeta^2 - 1)``, Cayley-Hamilton gives ``exp(A t) = e^(mu t) (C I + S (A - mu
    I))``, ``C = cosh(q t)`` and ``S = sinh(q t) / q`` (``cos``/``sin`` of ``|q| t``
    when underdamped; ``1`` and ``t`` when critically damped). Then ``Gamma_1 =
    Phi_01`` (as ``Phi_01' = Phi_11``) and, from the second row of ``Phi' = A Phi``,
    ``Gamma_0 = (1 - Phi_11 - 2 zeta wn Phi_01) / wn^2``. Agrees with
    :func:`roverd.control.mathutil.expm` to 1e-12 (tests/test_reference.py).
    """
    t = dt_s
    q2 = wn * wn * ((zeta - 1.0) * (zeta + 1.0))
    x = math.sqrt(abs(q2)) * t
    if x == 0.0:
        c, s = 1.0, t
    elif q2 > 0.0:
        c, s = math.cosh(x), t * math.sinh(x) / x
    else:
        c, s = math.cos(x), t * math.sin(x) / x
    decay = math.exp(-zeta * wn * t)
    zw = zeta * wn
    p00 = decay * (c + zw * s)
    p01 = decay * s
    p10 = -decay * wn * wn * s
    p11 = decay * (c - zw * s)
    if wn * t >= SERIES_BELOW:
        g0 = (1.0 - p11 - 2.0 * zw * p01) / (wn * wn)
    else:
        g0 = _gamma0_series(wn, zeta, t)
    return ((p00, p01), (p10, p11)), (g0, p01)


# wn dt below which Gamma_0's closed form would cancel (error ~ eps / (wn dt)^2)
SERIES_BELOW: Final = 0.1


def _gamma0_series(wn: float, zeta: float, t: float) -> float:
    """``Gamma_0 = sum_k (A^k b)_0 t^(k+1) / (k+1)!`` (no cancellation for small ``wn t``).

    ``T_k = A^k b t^(k+1) / (k+1)!`` obeys ``T_(k+1) = A T_k t / (k+2)`` from ``T_0 = (0,
    t)``; the terms fall at least as fast as ``(|A| t)^k / k!`` with ``|A| t`` at most
    ``(1 + 2 zeta) wn t``, so a few dozen at most reach the last bit.
    """
    a, b = 0.0, t
    total = 0.0
    w2, two_zw = wn * wn, 2.0 * zeta * wn
    for k in range(60):
        f = t / (k + 2)
        a, b = b * f, (-w2 * a - two_zw * b) * f
        total += a
        if abs(a) + abs(b) <= 1e-17 * abs(total):
            break
    return total
