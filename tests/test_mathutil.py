from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from roverd.control.mathutil import expm, solve_continuous_lyapunov, wrap_angle


@given(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False))
def test_wrap_angle_is_in_half_open_interval_and_equivalent(angle: float) -> None:
    w = wrap_angle(angle)
    assert -math.pi < w <= math.pi
    assert math.cos(w) == pytest.approx(math.cos(angle), abs=1e-6)
    assert math.sin(w) == pytest.approx(math.sin(angle), abs=1e-6)


def test_wrap_angle_edges() -> None:
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(math.radians(359.0) - math.radians(1.0)) == pytest.approx(math.radians(-2.0))


def test_expm_of_rotation_generator() -> None:
    a = np.array([[0.0, -2.5], [2.5, 0.0]])
    expected = np.array([[math.cos(2.5), -math.sin(2.5)], [math.sin(2.5), math.cos(2.5)]])
    assert np.allclose(expm(a), expected, atol=1e-13)


def test_expm_of_diagonal() -> None:
    assert np.allclose(expm(np.diag([-30.0, 0.1])), np.diag(np.exp([-30.0, 0.1])), rtol=1e-12)


def test_lyapunov_solution_satisfies_the_equation_and_is_positive_definite() -> None:
    a = np.array([[0.0, 1.0], [-0.3, -1.0]])
    q = np.diag([0.05, 1.0])
    p = solve_continuous_lyapunov(a, q)
    assert np.allclose(a.T @ p + p @ a, -q, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(p) > 0)
