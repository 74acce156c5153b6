"""A plant with its state, its faults and an integrator: what a runner steps.

The HIL runner and the lockstep runner both drive a :class:`SimPlant`; the
plant does not know about clocks (``step`` advances it by the ``dt`` given).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from roverd.control.mathutil import FloatArray
from roverd.errors import ScenarioError
from roverd.sim.plants import (
    CHANNEL_NAMES,
    GRAVITY_M_S2,
    STANDSTILL_YAW_LAG_S,
    Dynamics,
    LowFiParams,
    NonlinearParams,
    lowfi_dynamics,
    params_with,
    rk4_step,
)
from roverd.sim.scenario import FaultKind, FaultSpec, InitialState, PlantKind, PlantSpec

# the four actuator channels: an array, or plain floats (cheaper in the lockstep loop)
PlantInput = FloatArray | Sequence[float]


class Plant(Protocol):
    """Any plant a runner can step. ``state[:5]`` is north, east, V, psi, r."""

    @property
    def state(self) -> FloatArray: ...

    def values(self) -> list[float]:
        """``state`` as Python floats (cheaper to compute with than numpy scalars)."""
        ...

    def step(self, u: PlantInput, dt_s: float) -> None: ...

    def set_param(self, name: str, value: float) -> None: ...


class OdePlant:
    """A plant given as ``f(t, x, u, params)``, integrated by RK4 with substeps."""

    def __init__(self, f: Dynamics, params: Any, x0: FloatArray, substeps: int) -> None:
        self._f = f
        self.params = params
        self._x = x0.astype(float).copy()
        self._substeps = substeps
        self.t_s = 0.0

    @property
    def state(self) -> FloatArray:
        return self._x

    def values(self) -> list[float]:
        values: list[float] = self._x.tolist()
        return values

    def step(self, u: PlantInput, dt_s: float) -> None:
        h = dt_s / self._substeps
        u = np.asarray(u, dtype=float)
        for _ in range(self._substeps):
            self._x = rk4_step(self._f, self.t_s, self._x, u, self.params, h)
            self.t_s += h
        self._x[3] = math.remainder(self._x[3], math.tau)

    def set_param(self, name: str, value: float) -> None:
        self.params = params_with(self.params, {name: value}, "fault")


class NonlinearPlant:
    """:func:`nonlinear_dynamics` integrated by the same RK4, on Python floats.

    The lockstep simulator spends most of its time here: the numpy version
    builds a 9-element array per derivative (8 per control period), which
    costs more than the arithmetic. This one is the same equations, written
    out on scalars (tested against :class:`OdePlant` to 1e-12).
    """

    def __init__(self, params: NonlinearParams, x0: FloatArray, substeps: int) -> None:
        self.params = params
        self._x = [float(v) for v in x0]
        self._substeps = substeps
        self.t_s = 0.0
        self._constants_of: NonlinearParams | None = None
        # (not "_const": mypyc would name its C member "__const", a keyword of GCC's)
        self._derived: tuple[float, ...] = ()

    @property
    def state(self) -> FloatArray:
        return np.array(self._x)

    def values(self) -> list[float]:
        return list(self._x)

    def set_param(self, name: str, value: float) -> None:
        self.params = params_with(self.params, {name: value}, "fault")

    def _constants(self) -> tuple[float, ...]:
        """What ``step`` needs of the parameters, worked out once per parameter set."""
        p = self.params
        if self._constants_of is not p:
            self._constants_of = p
            self._derived = (
                p.steer_efficiency, p.steer_max_rad, p.steer_rate_limit_rad_s,
                0.5 * p.drive_force_n, p.mass_kg, p.viscous_drag_n_s_m,
                p.mu * p.mass_kg * GRAVITY_M_S2, p.coulomb_smoothing_m_s,
                1.0 / p.motor_lag_s, 1.0 / p.steer_servo_lag_s, 1.0 / p.wheelbase_m,
                p.yaw_lag_s, p.yaw_lag_full_speed_m_s, min(STANDSTILL_YAW_LAG_S, p.yaw_lag_s),
                p.grip_mu * GRAVITY_M_S2,
            )  # fmt: skip
        return self._derived

    def step(self, u: PlantInput, dt_s: float) -> None:
        h = dt_s / self._substeps
        (
            eff, smax, rate_max, half_force, mass, drag, coulomb, smooth,
            inv_motor, inv_servo, inv_wheelbase, yaw_lag, full_speed, standstill_lag, grip,
        ) = self._constants()  # fmt: skip
        # typed as floats: numpy's tolist() is Any, and compiled (roverd.native) Any makes
        # every operation below a boxed one
        channels: Sequence[float] = u.tolist() if isinstance(u, np.ndarray) else u
        u0, u1, u2, u3 = channels
        # min(max(u, -m), m) as comparisons: the same value, NaN and signed zeros included
        th_f = -1.0 if u0 < -1.0 else 1.0 if u0 > 1.0 else u0
        th_r = -1.0 if u1 < -1.0 else 1.0 if u1 > 1.0 else u1
        target_f = eff * (-smax if u2 < -smax else smax if u2 > smax else u2)
        target_r = eff * (-smax if u3 < -smax else smax if u3 > smax else u3)
        cos, sin, tan, tanh = math.cos, math.sin, math.tan, math.tanh
        n, e, v, psi, r, mf, mr, sf, sr = self._x
        h2, h6 = 0.5 * h, h / 6.0
        # The four RK4 stages written out (no call, no tuple a stage: the 200x real-time
        # bar). Each stage is nonlinear_dynamics at (v, psi, r, mf, mr, sf, sr) + h' k, in
        # the same operations as that function, so the same bits; the clamps are
        # min(max(x, -m), m) as comparisons, which give the same value.
        for _ in range(self._substeps):
            # stage 1, at the state
            av = abs(v)
            lag = yaw_lag if av >= full_speed else max(yaw_lag * (av / full_speed), standstill_lag)
            n1, e1 = v * cos(psi), v * sin(psi)
            v1 = (half_force * (mf + mr) - coulomb * tanh(v / smooth) - drag * v) / mass
            rk = v * (tan(sf) + tan(sr)) * inv_wheelbase
            if abs(v * rk) > grip:  # the tyres slide (nonlinear_dynamics)
                rk = math.copysign(grip / abs(v), rk)
            p1, r1 = r, (rk - r) / lag
            mf1, mr1 = (th_f - mf) * inv_motor, (th_r - mr) * inv_motor
            x = (target_f - sf) * inv_servo
            sf1 = -rate_max if x < -rate_max else rate_max if x > rate_max else x
            x = (target_r - sr) * inv_servo
            sr1 = -rate_max if x < -rate_max else rate_max if x > rate_max else x
            # stage 2, at the state + h/2 stage 1
            sv, spsi, sr_, smf, smr = (
                v + h2 * v1,
                psi + h2 * p1,
                r + h2 * r1,
                mf + h2 * mf1,
                mr + h2 * mr1,
            )
            ssf, ssr = sf + h2 * sf1, sr + h2 * sr1
            av = abs(sv)
            lag = yaw_lag if av >= full_speed else max(yaw_lag * (av / full_speed), standstill_lag)
            n2, e2 = sv * cos(spsi), sv * sin(spsi)
            v2 = (half_force * (smf + smr) - coulomb * tanh(sv / smooth) - drag * sv) / mass
            rk = sv * (tan(ssf) + tan(ssr)) * inv_wheelbase
            if abs(sv * rk) > grip:
                rk = math.copysign(grip / abs(sv), rk)
            p2, r2 = sr_, (rk - sr_) / lag
            mf2, mr2 = (th_f - smf) * inv_motor, (th_r - smr) * inv_motor
            x = (target_f - ssf) * inv_servo
            sf2 = -rate_max if x < -rate_max else rate_max if x > rate_max else x
            x = (target_r - ssr) * inv_servo
            sr2 = -rate_max if x < -rate_max else rate_max if x > rate_max else x
            # stage 3, at the state + h/2 stage 2
            sv, spsi, sr_, smf, smr = (
                v + h2 * v2,
                psi + h2 * p2,
                r + h2 * r2,
                mf + h2 * mf2,
                mr + h2 * mr2,
            )
            ssf, ssr = sf + h2 * sf2, sr + h2 * sr2
            av = abs(sv)
            lag = yaw_lag if av >= full_speed else max(yaw_lag * (av / full_speed), standstill_lag)
            n3, e3 = sv * cos(spsi), sv * sin(spsi)
            v3 = (half_force * (smf + smr) - coulomb * tanh(sv / smooth) - drag * sv) / mass
            rk = sv * (tan(ssf) + tan(ssr)) * inv_wheelbase
            if abs(sv * rk) > grip:
                rk = math.copysign(grip / abs(sv), rk)
            p3, r3 = sr_, (rk - sr_) / lag
            mf3, mr3 = (th_f - smf) * inv_motor, (th_r - smr) * inv_motor
            x = (target_f - ssf) * inv_servo
            sf3 = -rate_max if x < -rate_max else rate_max if x > rate_max else x
            x = (target_r - ssr) * inv_servo
            sr3 = -rate_max if x < -rate_max else rate_max if x > rate_max else x
            # stage 4, at the state + h stage 3
            sv, spsi, sr_, smf, smr = (
                v + h * v3,
                psi + h * p3,
                r + h * r3,
                mf + h * mf3,
                mr + h * mr3,
            )
            ssf, ssr = sf + h * sf3, sr + h * sr3
            av = abs(sv)
            lag = yaw_lag if av >= full_speed else max(yaw_lag * (av / full_speed), standstill_lag)
            n4, e4 = sv * cos(spsi), sv * sin(spsi)
            v4 = (half_force * (smf + smr) - coulomb * tanh(sv / smooth) - drag * sv) / mass
            rk = sv * (tan(ssf) + tan(ssr)) * inv_wheelbase
            if abs(sv * rk) > grip:
                rk = math.copysign(grip / abs(sv), rk)
            p4, r4 = sr_, (rk - sr_) / lag
            mf4, mr4 = (th_f - smf) * inv_motor, (th_r - smr) * inv_motor
            x = (target_f - ssf) * inv_servo
            sf4 = -rate_max if x < -rate_max else rate_max if x > rate_max else x
            x = (target_r - ssr) * inv_servo
            sr4 = -rate_max if x < -rate_max else rate_max if x > rate_max else x
            n += h6 * (n1 + 2.0 * n2 + 2.0 * n3 + n4)
            e += h6 * (e1 + 2.0 * e2 + 2.0 * e3 + e4)
            v += h6 * (v1 + 2.0 * v2 + 2.0 * v3 + v4)
            psi += h6 * (p1 + 2.0 * p2 + 2.0 * p3 + p4)
            r += h6 * (r1 + 2.0 * r2 + 2.0 * r3 + r4)
            mf += h6 * (mf1 + 2.0 * mf2 + 2.0 * mf3 + mf4)
            mr += h6 * (mr1 + 2.0 * mr2 + 2.0 * mr3 + mr4)
            sf += h6 * (sf1 + 2.0 * sf2 + 2.0 * sf3 + sf4)
            sr += h6 * (sr1 + 2.0 * sr2 + 2.0 * sr3 + sr4)
            self.t_s += h
        self._x = [n, e, v, math.remainder(psi, math.tau), r, mf, mr, sf, sr]


def _initial_vector(initial: InitialState, n_states: int) -> FloatArray:
    x0 = np.zeros(n_states)
    x0[:4] = (initial.north_m, initial.east_m, initial.speed_m_s, math.radians(initial.heading_deg))
    return x0


def make_plant(spec: PlantSpec, initial: InitialState) -> Plant:
    """Build the plant a scenario names; bad parameter names are ScenarioErrors."""
    try:
        if spec.kind is PlantKind.LOWFI:
            params: Any = params_with(LowFiParams(), spec.params, "plant.params")
            return OdePlant(lowfi_dynamics, params, _initial_vector(initial, 5), spec.substeps)
        if spec.kind is PlantKind.NONLINEAR:
            params = params_with(NonlinearParams(), spec.params, "plant.params")
            return NonlinearPlant(params, _initial_vector(initial, 9), spec.substeps)
    except ValueError as err:
        raise ScenarioError(str(err)) from err
    from roverd.sim.mujoco_plant import make_mujoco_plant  # noqa: PLC0415 (heavy, optional)

    return make_mujoco_plant(spec, initial)


class FaultSchedule:
    """Applies the scenario's faults to the actuator channels and the plant."""

    def __init__(self, faults: list[FaultSpec]) -> None:
        self._pending_params = sorted(
            (f for f in faults if f.kind is FaultKind.PARAM), key=lambda f: f.at_s
        )
        self._channel_faults = [
            (f.at_s, CHANNEL_NAMES.index(f.channel or ""), f.kind, f.value, f.holds_without_signal)
            for f in faults
            if f.kind not in (FaultKind.PARAM, FaultKind.DELAY)
        ]
        # transport delays: each channel's values as sent, (time, value), oldest first
        self._delays = [
            (f.at_s, CHANNEL_NAMES.index(f.channel or ""), f.value, deque[tuple[float, float]]())
            for f in faults
            if f.kind is FaultKind.DELAY
        ]

    @property
    def scheduled(self) -> bool:
        """Whether there are any faults at all (without, :meth:`apply` returns ``u``)."""
        return bool(self._pending_params or self._channel_faults or self._delays)

    def apply(
        self, t_s: float, u: PlantInput, plant: Plant, signal: Sequence[bool] | None = None
    ) -> PlantInput:
        """``u`` with the channel faults active at ``t_s``; due parameter faults applied.

        ``signal[i]`` False: no pulses reach channel ``i`` (``u[i]`` is then neutral), so
        a stuck drive is stopped by its loss-of-signal failsafe, unless the fault
        ``holds_without_signal`` (steering stays stuck either way); None: every channel
        has its pulses. ``u`` is not modified: a faulted copy is returned
        (a list, or an array for an array).
        """
        while self._pending_params and self._pending_params[0].at_s <= t_s:
            fault = self._pending_params.pop(0)
            plant.set_param(fault.param or "", fault.value)
        if not self._channel_faults and not self._delays:
            return u
        out = u.copy() if isinstance(u, np.ndarray) else list(u)
        for at_s, index, delay_s, sent in self._delays:
            sent.append((t_s, out[index]))
            while len(sent) > 1 and sent[1][0] <= t_s - delay_s + 1e-9:
                sent.popleft()
            if t_s >= at_s:  # from the onset, what was sent delay_s ago arrives now
                out[index] = sent[0][1]
        for at_s, index, kind, value, holds in self._channel_faults:
            if t_s < at_s:
                continue
            if kind is FaultKind.STUCK:
                if signal is None or signal[index] or index >= 2 or holds:
                    out[index] = value
            else:
                out[index] = out[index] * value
        return out
