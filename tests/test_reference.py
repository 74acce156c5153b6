"""Reference models against their analytic step responses, wrap and limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roverd.config import ReferenceConfig
from roverd.control.reference import HeadingReference, SpeedReference

UNLIMITED = dict(speed_accel_limit_m_s2=1e6, turn_rate_limit_rad_s=1e6, turn_accel_limit_rad_s2=1e6)


@pytest.mark.parametrize("dt", [0.01, 0.05, 0.2])
def test_speed_reference_matches_first_order_step_response(dt: float) -> None:
    cfg = ReferenceConfig(speed_tau_s=0.7, **UNLIMITED)
    ref = SpeedReference(cfg)
    for k in range(1, 60):
        ref.advance(2.0, dt)
        analytic = 2.0 * (1.0 - math.exp(-k * dt / 0.7))
        assert ref.speed_m_s == pytest.approx(analytic, abs=1e-12)


def _second_order_step(t: float, wn: float, zeta: float) -> float:
    if zeta < 1.0:
        wd = wn * math.sqrt(1 - zeta**2)
        phase = math.acos(zeta)
        return 1 - math.exp(-zeta * wn * t) * math.sin(wd * t + phase) / math.sqrt(1 - zeta**2)
    if zeta == 1.0:
        return 1 - math.exp(-wn * t) * (1 + wn * t)
    s1 = -wn * (zeta - math.sqrt(zeta**2 - 1))
    s2 = -wn * (zeta + math.sqrt(zeta**2 - 1))
    return 1 + (s2 * math.exp(s1 * t) - s1 * math.exp(s2 * t)) / (s1 - s2)


@pytest.mark.parametrize("zeta", [0.5, 1.0, 1.6])
@pytest.mark.parametrize("dt", [0.01, 0.1])
def test_heading_reference_matches_second_order_step_response(zeta: float, dt: float) -> None:
    wn, step = 1.3, 0.8
    ref = HeadingReference(ReferenceConfig(heading_wn_rad_s=wn, heading_zeta=zeta, **UNLIMITED))
    for k in range(1, 200):
        ref.advance(step, dt)
        assert ref.heading_rad == pytest.approx(
            step * _second_order_step(k * dt, wn, zeta), abs=1e-9
        )


def test_heading_reference_rate_is_derivative_of_heading() -> None:
    ref = HeadingReference(ReferenceConfig(**UNLIMITED))
    dt = 0.001
    headings, rates = [], []
    for _ in range(3000):
        ref.advance(1.0, dt)
        headings.append(ref.heading_rad)
        rates.append(ref.yaw_rate_rad_s)
    numeric = np.gradient(np.array(headings), dt)
    assert np.max(np.abs(numeric[5:-5] - np.array(rates)[5:-5])) < 1e-3


def test_heading_command_across_north_turns_the_short_way() -> None:
    """A command of 359 deg from 1 deg is a 2 deg turn to the left, not 358 deg right."""
    ref = HeadingReference(ReferenceConfig())
    ref.reset(math.radians(1.0))
    cmd = math.radians(359.0)
    min_rate = 0.0
    for _ in range(3000):
        ref.advance(cmd, 0.01)
        min_rate = min(min_rate, ref.yaw_rate_rad_s)
        assert ref.yaw_rate_rad_s <= 1e-12, "turned right"
    assert min_rate < 0.0
    assert math.degrees(ref.heading_rad) == pytest.approx(-1.0, abs=0.01)
    out = ref.output(cmd)
    assert abs(out.yaw_accel_rad_s2) < 1e-3


def test_limits_hold_on_a_large_step() -> None:
    cfg = ReferenceConfig(
        speed_accel_limit_m_s2=0.5, turn_rate_limit_rad_s=0.3, turn_accel_limit_rad_s2=0.4
    )
    sref, href = SpeedReference(cfg), HeadingReference(cfg)
    dt = 0.01
    last_v, last_r = 0.0, 0.0
    for _ in range(2000):
        sref.advance(3.0, dt)
        href.advance(math.radians(170.0), dt)
        assert abs(sref.speed_m_s - last_v) <= 0.5 * dt + 1e-12
        assert abs(href.yaw_rate_rad_s) <= 0.3 + 1e-12
        assert abs(href.yaw_rate_rad_s - last_r) <= 0.4 * dt + 1e-12
        last_v, last_r = sref.speed_m_s, href.yaw_rate_rad_s
    assert sref.speed_m_s == pytest.approx(3.0, abs=1e-6)
    assert math.degrees(href.heading_rad) == pytest.approx(170.0, abs=0.5)


def test_hedge_slows_the_reference() -> None:
    cfg = ReferenceConfig(**UNLIMITED)
    free, hedged = SpeedReference(cfg), SpeedReference(cfg)
    for _ in range(100):
        free.advance(2.0, 0.01)
        hedged.advance(2.0, 0.01, hedge_m_s2=1.0)
    assert hedged.speed_m_s < free.speed_m_s - 0.5
