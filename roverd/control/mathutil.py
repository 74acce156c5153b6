"""Small numerical helpers: angle wrapping, clamps, matrix exponential, Lyapunov."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def wrap_angle(angle_rad: float) -> float:
    """Wrap to (-pi, pi]: the shortest signed turn that ``angle_rad`` stands for."""
    # math.* by name: compiled (roverd.native) these are C calls and constants, where
    # module-level aliases would be dictionary lookups
    wrapped = math.remainder(angle_rad, math.tau)  # in [-pi, pi]
    if wrapped <= -math.pi:
        wrapped += math.tau
    return wrapped


def clamp(value: float, low: float, high: float) -> float:
    return low if value < low else high if value > high else value


def all_finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def expm(matrix: FloatArray) -> FloatArray:
    """Matrix exponential by scaling and squaring of a Taylor series.

    Meant for the 2x2 and 3x3 matrices of the reference models: after scaling
    to norm below 0.5, 18 terms leave a truncation error far below 1e-16.
    """
    norm = float(np.linalg.norm(matrix, ord=np.inf))
    squarings = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    scaled = matrix / (2.0**squarings)
    result = np.eye(matrix.shape[0])
    term = np.eye(matrix.shape[0])
    for k in range(1, 19):
        term = term @ scaled / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def solve_continuous_lyapunov(a: FloatArray, q: FloatArray) -> FloatArray:
    """Solve ``A^T P + P A = -Q`` for ``P`` (small dense matrices, via Kronecker)."""
    n = a.shape[0]
    eye = np.eye(n)
    lhs = np.kron(eye, a.T) + np.kron(a.T, eye)
    p_vec = np.linalg.solve(lhs, -q.reshape(n * n, order="F"))
    p = p_vec.reshape(n, n, order="F")
    symmetric: FloatArray = 0.5 * (p + p.T)  # numpy 2.4's stubs type the sum as Any
    return symmetric
