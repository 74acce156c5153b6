"""The adaptive element: an RBF network (eq. 17) and its Lyapunov update (eq. 18).

Sign and training signal, derived. With the channel error ``e = x - x_ref``
the tracking state ``z = [integral of e, e]`` obeys ``z' = A z + b (Delta -
nn)`` with ``A = [[0, 1], [-Ki, -Kp]]`` and ``b = [0, 1]``. The update is

    dW/dt = +Gamma * Phi * s,        s = e + rho * integral(e) = c^T z,  c = [rho, 1],

and ``V = z^T P z + w~^T Gamma^-1 w~`` is a Lyapunov function with ``V' = -z^T
Q z`` for ``P = [[Kp rho + Ki, rho], [rho, 1]]`` (so ``P b = c``) and ``Q =
diag(2 Ki rho, 2 (Kp - rho))``: ``P > 0`` and ``Q > 0`` exactly when ``0 <
rho < Kp``, which is the condition for ``c^T (sI - A)^-1 b = (s + rho) / (s^2 +
Kp s + Ki)`` to be strictly positive real (Kalman-Yakubovich-Popov). The
opposite sign diverges; ``tests/test_adaptation.py`` keeps that as a
regression test.

Which ``rho``: ``rho = Ki / (Kp - k_damp)``, ``k_damp`` the damping the
inversion cancels (Kdv or Kdr). That is the ratio in which the fixed
controller itself weighs the integrated and the plain error, so that a
constant sensor bias (a gyro bias shifts ``e_r`` by ``b``) leaves the
adaptation's equilibrium where the fixed controller's is: ``s = 0`` at the
same heading offset, with a zero network output. Any other ``rho`` makes the
network learn the bias into a heading offset of its own (with the old ``Q =
diag(0.05, 1)`` ten times the fixed controller's). ``rho`` is kept inside
``(0, 0.9 Kp]`` so the Lyapunov argument holds whatever the gains.

What the paper leaves out and this design adds:
- basis = [bias, the inputs themselves (normalised), Gaussian RBFs]: the bias
  and linear terms represent a constant offset or a wrong control gain exactly;
- the channel's pseudo-control among the inputs (a state-only network cannot
  represent a wrong control gain, which is what a stuck steering wheel is);
- the training signal low-pass filtered (``filter_tau_s``) and a dead-zone on
  it sized online from the signal's own measured noise (``noise_sigmas`` times
  the standard deviation of the filtered noise, never below ``dead_zone``):
  three times the sensor noise gives a dead-zone three times as wide, with
  nothing to retune;
- discrete projection onto a ball ``|W| <= weight_bound``: the gradient is
  untouched inside the bound (a persistent fault is fully learned, which
  e-modification's leak never allows) and the weights stay bounded whatever
  the error does.

Plain floats and lists: the arrays are 10-31 long, where numpy's per-call cost
is larger than the arithmetic (the step budget: 50 us a tick in the simulator).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Final

SPR_MARGIN: Final = 0.9  # rho at most this fraction of Kp
NOISE_TIME_CONSTANT_S: Final = 2.0  # of the running noise variance estimate


class RbfBasis:
    """``Phi(x) = [1, x_n, exp(-|x_n - c|^2 / (2 sigma^2)) for c in grid]``.

    Inputs are normalised to [-1, 1] over their configured range (and clipped
    at +-2) so one width serves all of them. The Gaussians on a grid are
    separable, so ``n`` exponentials per input make all ``n^inputs`` of them.
    """

    def __init__(
        self, ranges: Sequence[tuple[float, float]], centers_per_input: int, width: float
    ) -> None:
        self._lo = [r[0] for r in ranges]
        self._half = [(r[1] - r[0]) / 2.0 for r in ranges]
        self._mid = [lo + h for lo, h in zip(self._lo, self._half, strict=True)]
        n = centers_per_input
        self._axis = [-1.0 + 2.0 * j / (n - 1) for j in range(n)] if n > 1 else [0.0]
        self._k = 1.0 / (2.0 * width * width)
        self._n_inputs = len(ranges)
        self.size = 1 + self._n_inputs + len(self._axis) ** self._n_inputs

    def __call__(self, inputs: Sequence[float]) -> list[float]:
        if self._n_inputs == 2:
            return self._two_by_three(inputs) if len(self._axis) == 3 else self._two(inputs)
        if self._n_inputs == 3:
            return self._three_by_three(inputs) if len(self._axis) == 3 else self._three(inputs)
        k, axis, exp = self._k, self._axis, math.exp
        xs = [self._normalised(value, i) for i, value in enumerate(inputs)]
        factors = [[exp(-k * (x - a) * (x - a)) for a in axis] for x in xs]
        return [1.0, *xs, *[math.prod(f) for f in itertools.product(*factors)]]

    def _normalised(self, value: float, i: int) -> float:
        x = (value - self._mid[i]) / self._half[i]
        return -2.0 if x < -2.0 else 2.0 if x > 2.0 else x

    # The two shapes the controller uses, written out (the step budget): the same
    # operations as the general case, (a b) c in itertools.product's order, a b made once.
    def _two(self, inputs: Sequence[float]) -> list[float]:
        k, axis, exp = self._k, self._axis, math.exp
        v0, v1 = inputs
        (m0, m1), (h0, h1) = self._mid, self._half
        x0 = (v0 - m0) / h0
        x0 = -2.0 if x0 < -2.0 else 2.0 if x0 > 2.0 else x0
        x1 = (v1 - m1) / h1
        x1 = -2.0 if x1 < -2.0 else 2.0 if x1 > 2.0 else x1
        f0 = [exp(-k * (x0 - a) * (x0 - a)) for a in axis]
        f1 = [exp(-k * (x1 - a) * (x1 - a)) for a in axis]
        return [1.0, x0, x1, *[a * b for a in f0 for b in f1]]

    def _three(self, inputs: Sequence[float]) -> list[float]:
        k, axis, exp = self._k, self._axis, math.exp
        v0, v1, v2 = inputs
        (m0, m1, m2), (h0, h1, h2) = self._mid, self._half
        x0 = (v0 - m0) / h0
        x0 = -2.0 if x0 < -2.0 else 2.0 if x0 > 2.0 else x0
        x1 = (v1 - m1) / h1
        x1 = -2.0 if x1 < -2.0 else 2.0 if x1 > 2.0 else x1
        x2 = (v2 - m2) / h2
        x2 = -2.0 if x2 < -2.0 else 2.0 if x2 > 2.0 else x2
        f0 = [exp(-k * (x0 - a) * (x0 - a)) for a in axis]
        f1 = [exp(-k * (x1 - a) * (x1 - a)) for a in axis]
        f2 = [exp(-k * (x2 - a) * (x2 - a)) for a in axis]
        return [1.0, x0, x1, x2, *[ab * c for ab in [a * b for a in f0 for b in f1] for c in f2]]

    def _three_by_three(self, inputs: Sequence[float]) -> list[float]:
        """:meth:`_three` for three centres an input (the default, the yaw channel's 31):
        the exponentials and the products written out."""
        k, exp = self._k, math.exp
        a0, a1, a2 = self._axis
        v0, v1, v2 = inputs
        (m0, m1, m2), (h0, h1, h2) = self._mid, self._half
        x0 = (v0 - m0) / h0
        x0 = -2.0 if x0 < -2.0 else 2.0 if x0 > 2.0 else x0
        x1 = (v1 - m1) / h1
        x1 = -2.0 if x1 < -2.0 else 2.0 if x1 > 2.0 else x1
        x2 = (v2 - m2) / h2
        x2 = -2.0 if x2 < -2.0 else 2.0 if x2 > 2.0 else x2
        f0 = exp(-k * (x0 - a0) * (x0 - a0))
        f1 = exp(-k * (x0 - a1) * (x0 - a1))
        f2 = exp(-k * (x0 - a2) * (x0 - a2))
        g0 = exp(-k * (x1 - a0) * (x1 - a0))
        g1 = exp(-k * (x1 - a1) * (x1 - a1))
        g2 = exp(-k * (x1 - a2) * (x1 - a2))
        c0 = exp(-k * (x2 - a0) * (x2 - a0))
        c1 = exp(-k * (x2 - a1) * (x2 - a1))
        c2 = exp(-k * (x2 - a2) * (x2 - a2))
        # the products in itertools.product's order, (a b) c with a b made once, as one
        # list display (in Python 3.11 a comprehension runs as a call of its own)
        ab00, ab01, ab02 = f0 * g0, f0 * g1, f0 * g2
        ab10, ab11, ab12 = f1 * g0, f1 * g1, f1 * g2
        ab20, ab21, ab22 = f2 * g0, f2 * g1, f2 * g2
        return [
            1.0, x0, x1, x2,
            ab00 * c0, ab00 * c1, ab00 * c2, ab01 * c0, ab01 * c1, ab01 * c2,
            ab02 * c0, ab02 * c1, ab02 * c2, ab10 * c0, ab10 * c1, ab10 * c2,
            ab11 * c0, ab11 * c1, ab11 * c2, ab12 * c0, ab12 * c1, ab12 * c2,
            ab20 * c0, ab20 * c1, ab20 * c2, ab21 * c0, ab21 * c1, ab21 * c2,
            ab22 * c0, ab22 * c1, ab22 * c2,
        ]  # fmt: skip

    def _two_by_three(self, inputs: Sequence[float]) -> list[float]:
        """:meth:`_two` for three centres an input (the default, the speed channel's 12),
        written out as :meth:`_three_by_three` is."""
        k, exp = self._k, math.exp
        a0, a1, a2 = self._axis
        v0, v1 = inputs
        (m0, m1), (h0, h1) = self._mid, self._half
        x0 = (v0 - m0) / h0
        x0 = -2.0 if x0 < -2.0 else 2.0 if x0 > 2.0 else x0
        x1 = (v1 - m1) / h1
        x1 = -2.0 if x1 < -2.0 else 2.0 if x1 > 2.0 else x1
        f0 = exp(-k * (x0 - a0) * (x0 - a0))
        f1 = exp(-k * (x0 - a1) * (x0 - a1))
        f2 = exp(-k * (x0 - a2) * (x0 - a2))
        g0 = exp(-k * (x1 - a0) * (x1 - a0))
        g1 = exp(-k * (x1 - a1) * (x1 - a1))
        g2 = exp(-k * (x1 - a2) * (x1 - a2))
        return [
            1.0, x0, x1,
            f0 * g0, f0 * g1, f0 * g2, f1 * g0, f1 * g1, f1 * g2, f2 * g0, f2 * g1, f2 * g2,
        ]  # fmt: skip


def training_ratio(kp: float, ki: float, damping: float) -> float:
    """``rho`` of ``s = e + rho * integral(e)``: the fixed controller's own ratio, SPR-safe."""
    if ki <= 0.0 or kp <= 0.0:
        return 0.0
    feedback = kp - damping
    rho = ki / feedback if feedback > 0.0 else ki / kp
    return min(rho, SPR_MARGIN * kp)


class AdaptiveChannel:
    """One channel's weights, output and update law."""

    def __init__(
        self,
        basis: RbfBasis,
        *,
        kp: float,
        ki: float,
        gamma: float,
        weight_bound: float,
        dead_zone: float,
        damping: float = 0.0,
        noise_sigmas: float = 3.0,
        filter_tau_s: float = 0.05,
        sign: float = 1.0,
    ) -> None:
        self.basis = basis
        self.rho = training_ratio(kp, ki, damping)
        self._gamma = gamma
        self._bound = weight_bound
        self._dead_zone_min = dead_zone
        self._noise_sigmas = noise_sigmas
        self._filter_tau_s = filter_tau_s
        self._sign = sign
        self.weights = [0.0] * basis.size
        self.filtered = 0.0  # the low-passed training signal
        self.noise_var = 0.0  # running variance of what the filter took out
        self.dead_zone = dead_zone
        self.at_bound = False
        self._alpha_dt = -1.0  # the dt the filter's two gains below are for
        self._alpha = self._noise_alpha = 0.0

    def output(self, phi: list[float]) -> float:
        # index loops, not sum(map(operator.mul, ...)): compiled (roverd.native) they are
        # plain C loops, where the map and sum are calls through the interpreter; the
        # same left-to-right sum from 0, so the same bits
        weights = self.weights
        if len(phi) != len(weights):
            raise ValueError(f"{len(phi)} basis values for {len(weights)} weights")
        acc = 0.0
        for i in range(len(weights)):
            acc += weights[i] * phi[i]
        return acc

    def training_signal(self, z_integral: float, z_error: float) -> float:
        """``s = c^T z = e + rho * integral(e)``, unfiltered."""
        return z_error + self.rho * z_integral

    def observe(self, z_integral: float, z_error: float, dt_s: float) -> float:
        """Filter ``s``, update the noise estimate and the dead-zone; return ``s`` past it."""
        s = z_error + self.rho * z_integral  # training_signal, inline
        if not math.isfinite(s):
            return 0.0
        if dt_s != self._alpha_dt:
            self._alpha_dt = dt_s
            self._alpha = min(1.0, dt_s / self._filter_tau_s)
            self._noise_alpha = min(1.0, dt_s / NOISE_TIME_CONSTANT_S)
        alpha = self._alpha
        self.filtered += alpha * (s - self.filtered)
        residual = s - self.filtered
        self.noise_var += self._noise_alpha * (residual * residual - self.noise_var)
        # a white noise of variance v leaves v * alpha / (2 - alpha) after the filter
        filtered_sigma = math.sqrt(self.noise_var * alpha / (2.0 - alpha))
        noise_zone = self._noise_sigmas * filtered_sigma
        # max(self._dead_zone_min, noise_zone), without the call (the same for NaN: the first)
        self.dead_zone = noise_zone if noise_zone > self._dead_zone_min else self._dead_zone_min
        f = self.filtered
        if abs(f) <= self.dead_zone:
            return 0.0
        return f - math.copysign(self.dead_zone, f)

    def update(self, phi: list[float], z_integral: float, z_error: float, dt_s: float) -> bool:
        """Observe, then one Euler step of ``dW/dt = sign Gamma Phi s`` and projection.

        Returns whether the weights moved.
        """
        return self.learn(phi, self.observe(z_integral, z_error, dt_s), dt_s)

    def learn(self, phi: list[float], s: float, dt_s: float) -> bool:
        """The gradient step with the already observed signal ``s`` (0: no step)."""
        if s == 0.0:
            return False
        gain = self._sign * self._gamma * dt_s * s
        weights = self.weights
        n = len(weights)
        if len(phi) != n:
            raise ValueError(f"{len(phi)} basis values for {n} weights")
        new = [0.0] * n
        squares = 0.0
        for i in range(n):
            w = weights[i] + gain * phi[i]
            new[i] = w
            squares += w * w
        norm = math.sqrt(squares)
        if not math.isfinite(norm):
            return False  # an absurd error must not poison the weights
        self.at_bound = norm > self._bound
        if self.at_bound:
            scale = self._bound / norm
            for i in range(n):
                new[i] *= scale
        self.weights = new
        return True

    @property
    def weight_norm(self) -> float:
        # worked out each time: the weights are a plain list that tests (and an operator
        # poking at a rover) may set directly
        weights = self.weights
        squares = 0.0
        for i in range(len(weights)):
            squares += weights[i] * weights[i]
        return math.sqrt(squares)

    def reset(self) -> None:
        self.weights = [0.0] * self.basis.size
        self.filtered = 0.0
        self.at_bound = False
