"""The adaptive element: an RBF network (eq. 17) and its Lyapunov update (eq. 18).

Sign, derived (see design.md): with the channel error ``e = x - x_ref``, the
tracking state ``z = [integral of e, e]`` obeys ``z' = A z + b (Delta - nn)``
with ``A = [[0, 1], [-Ki, -Kp]]`` and ``b = [0, 1]``. The Lyapunov function
``V = z^T P z + w~^T Gamma^-1 w~`` with ``A^T P + P A = -Q`` gives
``V' = -z^T Q z`` when ``dW/dt = +Gamma * Phi * (z^T P b)``. The opposite sign
(which a literal reading of eq. 18 with ``e = x - x_ref`` gives) diverges;
``tests/test_adaptation.py`` keeps that as a regression test.

What the paper leaves out and this design adds:
- basis = [bias, the inputs themselves (normalised), Gaussian RBFs]: the bias
  and linear terms let the network represent a constant offset or a wrong
  control gain exactly, which a ring of Gaussians only approximates;
- the channel's pseudo-control among the inputs (a state-only network cannot
  represent a wrong control gain, which is what a stuck steering wheel is);
- a dead-zone on the adaptation signal, so that sensor noise does not drift
  the weights when tracking is already good;
- discrete projection onto a ball ``|W| <= weight_bound``. Chosen over
  e-modification because e-modification leaks the weights toward zero all
  the time and so never fully learns a persistent fault (a stuck wheel is
  persistent), while projection leaves the gradient untouched inside the bound
  and still guarantees boundedness whatever the error does.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np

from roverd.control.mathutil import FloatArray, solve_continuous_lyapunov


class RbfBasis:
    """``Phi(x) = [1, x_n, exp(-|x_n - c|^2 / (2 sigma^2)) for c in grid]``.

    Inputs are normalised to [-1, 1] over their configured range (and clipped
    at +-2) so one width serves all of them.
    """

    def __init__(
        self, ranges: Sequence[tuple[float, float]], centers_per_input: int, width: float
    ) -> None:
        self._lo = np.array([r[0] for r in ranges])
        self._half = np.array([(r[1] - r[0]) / 2.0 for r in ranges])
        self._mid = self._lo + self._half
        axis = np.linspace(-1.0, 1.0, centers_per_input) if centers_per_input > 1 else np.zeros(1)
        self._centers = np.array(list(itertools.product(axis, repeat=len(ranges))))
        self._inv_two_sigma2 = 1.0 / (2.0 * width * width)
        self._n_inputs = len(ranges)
        self.size = 1 + self._n_inputs + len(self._centers)

    def __call__(self, inputs: Sequence[float]) -> FloatArray:
        x = np.clip((np.asarray(inputs, dtype=float) - self._mid) / self._half, -2.0, 2.0)
        d2 = ((self._centers - x) ** 2).sum(axis=1)
        phi = np.empty(self.size)
        phi[0] = 1.0
        phi[1 : 1 + self._n_inputs] = x
        phi[1 + self._n_inputs :] = np.exp(-d2 * self._inv_two_sigma2)
        return phi


class AdaptiveChannel:
    """One channel's weights, output and update law."""

    def __init__(
        self,
        basis: RbfBasis,
        *,
        kp: float,
        ki: float,
        q_integral: float,
        gamma: float,
        weight_bound: float,
        dead_zone: float,
        sign: float = 1.0,
    ) -> None:
        self.basis = basis
        a = np.array([[0.0, 1.0], [-ki, -kp]])
        if ki == 0.0:
            # no integral action: z reduces to e alone, P = q/(2 kp)
            p = np.array([[0.0, 0.0], [0.0, 1.0 / (2.0 * kp)]])
        else:
            p = solve_continuous_lyapunov(a, np.diag([q_integral, 1.0]))
        self.p_b = (float(p[0, 1]), float(p[1, 1]))  # P b with b = [0, 1]
        self._gamma = gamma
        self._bound = weight_bound
        self._dead_zone = dead_zone
        self._sign = sign
        self.weights = np.zeros(basis.size)

    def output(self, phi: FloatArray) -> float:
        return float(self.weights @ phi)

    def training_signal(self, z_integral: float, z_error: float) -> float:
        """``z^T P b`` with the dead-zone applied (zero inside it)."""
        s = self.p_b[0] * z_integral + self.p_b[1] * z_error
        if abs(s) <= self._dead_zone:
            return 0.0
        return s - math.copysign(self._dead_zone, s)

    def update(self, phi: FloatArray, z_integral: float, z_error: float, dt_s: float) -> bool:
        """One Euler step of ``dW/dt = sign * Gamma * Phi * (z^T P b)``, then projection.

        Returns whether the weights moved.
        """
        s = self.training_signal(z_integral, z_error)
        if s == 0.0:
            return False
        step = (self._sign * self._gamma * dt_s * s) * phi
        norm = math.hypot(*(self.weights + step)) if np.all(np.isfinite(step)) else math.inf
        if not math.isfinite(norm):
            return False  # an absurd error must not poison the weights
        self.weights += step
        if norm > self._bound:
            self.weights *= self._bound / norm
        return True

    @property
    def weight_norm(self) -> float:
        return float(np.linalg.norm(self.weights))

    def reset(self) -> None:
        self.weights[:] = 0.0
