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
    Dynamics,
    LowFiParams,
    NonlinearParams,
    lowfi_dynamics,
    nonlinear_dynamics,
    params_with,
    rk4_step,
)
from roverd.sim.scenario import FaultKind, FaultSpec, InitialState, PlantKind, PlantSpec


class Plant(Protocol):
    """Any plant a runner can step. ``state[:5]`` is north, east, V, psi, r."""

    @property
    def state(self) -> FloatArray: ...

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

    def step(self, u: FloatArray, dt_s: float) -> None:
        h = dt_s / self._substeps
        for _ in range(self._substeps):
            self._x = rk4_step(self._f, self.t_s, self._x, u, self.params, h)
            self.t_s += h
        self._x[3] = math.remainder(self._x[3], math.tau)

    def set_param(self, name: str, value: float) -> None:
        self.params = params_with(self.params, {name: value}, "fault")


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
            return OdePlant(nonlinear_dynamics, params, _initial_vector(initial, 9), spec.substeps)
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
