"""The heading reference's closed-form discretisation against the matrix exponential."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from roverd.control.mathutil import expm
from roverd.control.params import ReferenceConfig
from roverd.control.reference import HeadingReference, second_order_transition

WN = (0.01, 0.05, 0.3, 0.8, 2.0, 10.0, 50.0)
ZETA = (0.05, 0.5, 0.999999, 1.0, 1.000001, 1.5, 5.0)  # under, critically, over damped
DT = (1e-5, 1e-4, 0.0099, 0.01, 0.0101, 0.2)


@pytest.mark.parametrize(("wn", "zeta", "dt"), list(itertools.product(WN, ZETA, DT)))
def test_closed_form_matches_the_augmented_matrix_exponential(
    wn: float, zeta: float, dt: float
) -> None:
    augmented = np.array([[0.0, 1.0, 0.0], [-(wn**2), -2.0 * zeta * wn, 1.0], [0.0, 0.0, 0.0]])
    e = expm(augmented * dt)
    (phi0, phi1), gamma = second_order_transition(wn, zeta, dt)
    got = np.array([*phi0, *phi1, *gamma])
    want = np.array([e[0, 0], e[0, 1], e[1, 0], e[1, 1], e[0, 2], e[1, 2]])
    # expm's own error reaches 5e-11 at wn dt = 10 (against scipy's); 1e-12 in the
    # reference's own range (wn dt <= 1)
    rtol = 1e-12 if wn * dt <= 1.0 else 1e-10
    np.testing.assert_allclose(got, want, rtol=rtol, atol=0.0)


def test_a_jittering_dt_stays_near_the_nominal_response() -> None:
    """The daemon's measured dt differs every tick: each step exact for its own dt."""
    cfg = ReferenceConfig()
    steady, jittery = HeadingReference(cfg), HeadingReference(cfg)
    rng = np.random.default_rng(3)
    for _ in range(300):  # 3 s toward 0.5 rad
        steady.advance(0.5, 0.01)
    for dt in 0.01 + 1e-4 * rng.standard_normal(300):
        jittery.advance(0.5, float(dt))
    assert abs(jittery.heading_rad - steady.heading_rad) < 5e-3
    assert abs(jittery.yaw_rate_rad_s - steady.yaw_rate_rad_s) < 5e-3
