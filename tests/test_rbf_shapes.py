"""The basis's written-out shapes give the general product's values, bit for bit."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from roverd.control.rbf import RbfBasis

RANGES = [(-0.5, 2.5), (-1.0, 1.0), (-1.5, 1.5), (-2.0, 2.0)]


def _reference(basis: RbfBasis, inputs: tuple[float, ...]) -> list[float]:
    """The basis in its general form: per-input factors, itertools.product."""
    xs, factors = [], []
    for i, value in enumerate(inputs):
        x = (value - basis._mid[i]) / basis._half[i]
        x = -2.0 if x < -2.0 else 2.0 if x > 2.0 else x
        xs.append(x)
        factors.append([math.exp(-basis._k * (x - a) * (x - a)) for a in basis._axis])
    return [1.0, *xs, *[math.prod(f) for f in itertools.product(*factors)]]


@pytest.mark.parametrize(("n_inputs", "centres"), list(itertools.product((1, 2, 3, 4), (1, 3, 5))))
def test_every_shape_is_the_general_product(n_inputs: int, centres: int) -> None:
    basis = RbfBasis(RANGES[:n_inputs], centres, 0.8)
    rng = np.random.default_rng(n_inputs * 10 + centres)
    for _ in range(500):
        inputs = tuple(float(v) for v in rng.uniform(-4.0, 4.0, n_inputs))  # some clipped
        got = basis(inputs)
        assert len(got) == basis.size
        assert got == _reference(basis, inputs)
