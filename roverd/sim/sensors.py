"""What the NAV420 would report of a true state: noise, bias and its quantisation.

Quantisation steps are those of the NAV420 'N' packet (protocols.md): heading
2 pi / 2^16 rad, body rates 7 pi / 2^16 rad/s, NED velocity 512 / 2^16 m/s.
The measured speed is the NED velocity projected on the measured heading, as
the daemon computes it from a real packet.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np

from roverd.control.mathutil import FloatArray, wrap_angle
from roverd.control.types import VehicleState, vehicle_state_of

HEADING_LSB_RAD: Final = 2.0 * math.pi / 65536.0
RATE_LSB_RAD_S: Final = 7.0 * math.pi / 65536.0
VELOCITY_LSB_M_S: Final = 512.0 / 65536.0


@dataclass(frozen=True)
class SensorParams:
    velocity_noise_m_s: float = 0.02
    heading_noise_rad: float = 0.002
    yaw_rate_noise_rad_s: float = 0.005
    yaw_rate_bias_rad_s: float = 0.0
    position_noise_m: float = 0.02
    quantise: bool = True


def _quantise(value: float, lsb: float) -> float:
    return round(value / lsb) * lsb


NOISE_BLOCK: Final = 1024  # measurements' worth of noise drawn at once (the same stream, cheaper)


class NavSensor:
    def __init__(self, params: SensorParams, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng
        self._noise: list[list[float]] = []
        self._next = 0

    def _draw(self) -> list[float]:
        """Six standard normals: the values ``rng.standard_normal(6)`` would give, in turn."""
        if self._next == len(self._noise):
            self._noise = self._rng.standard_normal((NOISE_BLOCK, 6)).tolist()
            self._next = 0
        self._next += 1
        return self._noise[self._next - 1]

    def measure(self, x: FloatArray | Sequence[float]) -> VehicleState:
        """``x``: the plant's state (an array, or its ``values()``)."""
        p = self.params
        # typed as floats (tolist() is Any): compiled, the arithmetic below is then unboxed
        state: Sequence[float] = x[:5].tolist() if isinstance(x, np.ndarray) else x[:5]
        north, east, v, psi, r = state
        noise = self._draw()
        v_north = v * math.cos(psi) + p.velocity_noise_m_s * noise[0]
        v_east = v * math.sin(psi) + p.velocity_noise_m_s * noise[1]
        heading = wrap_angle(psi + p.heading_noise_rad * noise[2])
        rate = r + p.yaw_rate_bias_rad_s + p.yaw_rate_noise_rad_s * noise[3]
        if p.quantise:  # _quantise, inline (the lockstep loop's budget)
            v_north = round(v_north / VELOCITY_LSB_M_S) * VELOCITY_LSB_M_S
            v_east = round(v_east / VELOCITY_LSB_M_S) * VELOCITY_LSB_M_S
            heading = wrap_angle(round(heading / HEADING_LSB_RAD) * HEADING_LSB_RAD)
            rate = round(rate / RATE_LSB_RAD_S) * RATE_LSB_RAD_S
        speed = v_north * math.cos(heading) + v_east * math.sin(heading)
        # a VehicleState: speed, heading, yaw rate, north, east (every field, in order)
        return vehicle_state_of(
            speed,
            heading,
            rate,
            north + p.position_noise_m * noise[4],
            east + p.position_noise_m * noise[5],
        )


@dataclass(frozen=True, slots=True)
class NavMeasurement:
    """Everything a NAV420 'N' packet carries, before encoding (local NED, SI)."""

    roll_rad: float
    pitch_rad: float
    heading_rad: float
    yaw_rate_rad_s: float
    v_north_m_s: float
    v_east_m_s: float
    north_m: float
    east_m: float


def measure_nav(x: FloatArray, params: SensorParams, rng: np.random.Generator) -> NavMeasurement:
    """The plant's state as the INS reports it (noise here; the encoder quantises)."""
    north, east, v, psi, r = (float(s) for s in x[:5])
    noise = [float(n) for n in rng.standard_normal(6)]
    return NavMeasurement(
        roll_rad=0.0,
        pitch_rad=0.0,
        heading_rad=wrap_angle(psi + params.heading_noise_rad * noise[0]),
        yaw_rate_rad_s=r + params.yaw_rate_bias_rad_s + params.yaw_rate_noise_rad_s * noise[1],
        v_north_m_s=v * math.cos(psi) + params.velocity_noise_m_s * noise[2],
        v_east_m_s=v * math.sin(psi) + params.velocity_noise_m_s * noise[3],
        north_m=north + params.position_noise_m * noise[4],
        east_m=east + params.position_noise_m * noise[5],
    )
