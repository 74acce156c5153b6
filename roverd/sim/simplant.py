"""A plant with its state, its faults and an integrator: what a runner steps.

The HIL runner and the lockstep runner both drive a :class:`SimPlant`; the
plant does not know about clocks (``step`` advances it by the ``dt`` given).
"""

from __future__ import annotations

import math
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


class Plant(Protocol):
    """Any plant a runner can step. ``state[:5]`` is north, east, V, psi, r."""

    @property
    def state(self) -> FloatArray: ...

    def values(self) -> list[float]:
        """``state`` as Python floats (cheaper to compute with than numpy scalars)."""
        ...

    def step(self, u: FloatArray, dt_s: float) -> None: ...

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

    def step(self, u: FloatArray, dt_s: float) -> None:
        h = dt_s / self._substeps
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
        self._const: tuple[float, ...] = ()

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
            self._const = (
                p.steer_efficiency, p.steer_max_rad, p.steer_rate_limit_rad_s,
                0.5 * p.drive_force_n, p.mass_kg, p.viscous_drag_n_s_m,
                p.mu * p.mass_kg * GRAVITY_M_S2, p.coulomb_smoothing_m_s,
                1.0 / p.motor_lag_s, 1.0 / p.steer_servo_lag_s, 1.0 / p.wheelbase_m,
                p.yaw_lag_s, p.yaw_lag_full_speed_m_s, min(STANDSTILL_YAW_LAG_S, p.yaw_lag_s),
            )  # fmt: skip
        return self._const

    def step(self, u: FloatArray, dt_s: float) -> None:
        h = dt_s / self._substeps
        (
            eff, smax, rate_max, half_force, mass, drag, coulomb, smooth,
            inv_motor, inv_servo, inv_wheelbase, yaw_lag, full_speed, standstill_lag,
        ) = self._constants()  # fmt: skip
        u0, u1, u2, u3 = u.tolist() if isinstance(u, np.ndarray) else u
        th_f = min(max(u0, -1.0), 1.0)
        th_r = min(max(u1, -1.0), 1.0)
        target_f = eff * min(max(u2, -smax), smax)
        target_r = eff * min(max(u3, -smax), smax)
        cos, sin, tan, tanh = math.cos, math.sin, math.tan, math.tanh

        def deriv(
            v: float, psi: float, r: float, mf: float, mr: float, sf: float, sr: float
        ) -> tuple[float, float, float, float, float, float, float, float, float]:
            return (
                v * cos(psi),
                v * sin(psi),
                (half_force * (mf + mr) - coulomb * tanh(v / smooth) - drag * v) / mass,
                r,
                (v * (tan(sf) + tan(sr)) * inv_wheelbase - r)
                / (
                    yaw_lag
                    if abs(v) >= full_speed
                    else max(yaw_lag * (abs(v) / full_speed), standstill_lag)
                ),
                (th_f - mf) * inv_motor,
                (th_r - mr) * inv_motor,
                min(max((target_f - sf) * inv_servo, -rate_max), rate_max),
                min(max((target_r - sr) * inv_servo, -rate_max), rate_max),
            )

        n, e, v, psi, r, mf, mr, sf, sr = self._x
        h2, h6 = 0.5 * h, h / 6.0
        for _ in range(self._substeps):
            a1 = deriv(v, psi, r, mf, mr, sf, sr)
            a2 = deriv(
                v + h2 * a1[2], psi + h2 * a1[3], r + h2 * a1[4], mf + h2 * a1[5],
                mr + h2 * a1[6], sf + h2 * a1[7], sr + h2 * a1[8],
            )  # fmt: skip
            a3 = deriv(
                v + h2 * a2[2], psi + h2 * a2[3], r + h2 * a2[4], mf + h2 * a2[5],
                mr + h2 * a2[6], sf + h2 * a2[7], sr + h2 * a2[8],
            )  # fmt: skip
            a4 = deriv(
                v + h * a3[2], psi + h * a3[3], r + h * a3[4], mf + h * a3[5],
                mr + h * a3[6], sf + h * a3[7], sr + h * a3[8],
            )  # fmt: skip
            n += h6 * (a1[0] + 2.0 * a2[0] + 2.0 * a3[0] + a4[0])
            e += h6 * (a1[1] + 2.0 * a2[1] + 2.0 * a3[1] + a4[1])
            v += h6 * (a1[2] + 2.0 * a2[2] + 2.0 * a3[2] + a4[2])
            psi += h6 * (a1[3] + 2.0 * a2[3] + 2.0 * a3[3] + a4[3])
            r += h6 * (a1[4] + 2.0 * a2[4] + 2.0 * a3[4] + a4[4])
            mf += h6 * (a1[5] + 2.0 * a2[5] + 2.0 * a3[5] + a4[5])
            mr += h6 * (a1[6] + 2.0 * a2[6] + 2.0 * a3[6] + a4[6])
            sf += h6 * (a1[7] + 2.0 * a2[7] + 2.0 * a3[7] + a4[7])
            sr += h6 * (a1[8] + 2.0 * a2[8] + 2.0 * a3[8] + a4[8])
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
            (f.at_s, CHANNEL_NAMES.index(f.channel or ""), f.kind, f.value)
            for f in faults
            if f.kind is not FaultKind.PARAM
        ]

    def apply(self, t_s: float, u: FloatArray, plant: Plant) -> FloatArray:
        while self._pending_params and self._pending_params[0].at_s <= t_s:
            fault = self._pending_params.pop(0)
            plant.set_param(fault.param or "", fault.value)
        if not self._channel_faults:
            return u
        out = u.copy()
        for at_s, index, kind, value in self._channel_faults:
            if t_s >= at_s:
                out[index] = value if kind is FaultKind.STUCK else out[index] * value
        return out
