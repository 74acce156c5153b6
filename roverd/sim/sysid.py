"""System identification of the low-fidelity model (paper section 5.1), pure numpy.

Eq. 22, ``dV/dt = -Kdv V + Kv d_th``, and eq. 24, ``dr/dt = -Kdr r + Kw V d_wh``,
are fitted in discrete time (exact for a zero-order-held input):
``x[k+1] = a x[k] + b w[k]`` with ``w = d_th`` or ``V d_wh``, by least
squares; then ``Kd = -ln(a) / dt`` and ``K = b Kd / (1 - a)``. The fit
quality is the R^2 of the *simulated* response of the fitted model against
the measurement (an output-error R^2; a one-step-ahead R^2 is near 1 for any
smooth signal and says little). As the paper does, windows are fitted
separately and the coefficients averaged; their spread is reported.

What the inversion cannot cancel is the actuator's own lag (ESC and motor on
throttle, servo and linkage on steering). :func:`fit_lagged` fits, by
output-error least squares, the cascade of a first-order actuator lag and
eq. 22 or 24, ``lag dw_a/dt = w - w_a``, ``dx/dt = -Kd x + K w_a``,
discretised exactly for the zero-order-held input. The two poles of that
cascade can be swapped without changing the response (input-output data do
not say which pole is the actuator's): by convention the slower one is the
rover's damping ``Kd`` (what the controller inverts) and the faster one the
actuator lag.

A transport delay (a servo that answers late, a bus hop) is fitted too: the
input is delayed by a whole number of samples, searched up to
``MAX_DELAY_S``, and a delay is kept only where it lowers the residual by more
than ``DELAY_GAIN`` of it and is at least ``MIN_DELAY_SAMPLES`` long (a
first-order lag and a short delay are near alike on smooth data; the MuJoCo
rover's steering, which has no transport delay, fits best with two samples
of one: the discrete loop's own, which the tuning counts already).

The sensor's noise is what the tuning's noise bound needs (:func:`sensor_noise`):
the second difference ``x[k+1] - 2 x[k] + x[k-1]`` of a sampled signal is, for
white noise of deviation ``sigma``, of deviation ``sqrt(6) sigma``, and of the
rover's own motion only ``jerk dt^2`` (at 100 Hz, a 0.7 m/s^2 throttle step is
0.007 m/s against the 0.05 m/s of 0.02 m/s of noise); a median, not a mean, so
that the steps' single spikes do not count.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import lfilter

from roverd.control.estimator import SECOND_DIFFERENCE_MEDIAN
from roverd.control.mathutil import FloatArray
from roverd.loop.manoeuvres import MANOEUVRES, manoeuvre_duration, manoeuvre_setpoint

__all__ = ["MANOEUVRES", "manoeuvre_duration", "manoeuvre_setpoint"]

MIN_LAG_S = 1e-3  # a lag below a tenth of a sample at 100 Hz is no lag
MAX_DELAY_S = 0.3  # the longest transport delay searched
DELAY_GAIN = 0.1  # a delay must cut the residual sum of squares by this share to be kept
# ... and be at least this many samples: one or two are the discrete loop's own (a sample
# of zero-order hold, the physics' substeps), which the tuning already counts
MIN_DELAY_SAMPLES = 3


def sensor_noise(x: FloatArray, *, angle: bool = False) -> float:
    """The white noise's deviation in the samples ``x`` (NaNs skipped); 0.0 when too few.

    ``angle``: ``x`` wraps at +-pi (a heading), and each difference is wrapped.
    """
    d = np.diff(np.asarray(x, dtype=float))
    if angle:
        d = np.angle(np.exp(1j * d))
    second = np.diff(d)
    second = second[np.isfinite(second)]
    if len(second) < 10:
        return 0.0
    return float(np.median(np.abs(second)) / SECOND_DIFFERENCE_MEDIAN)


@dataclass(frozen=True)
class ChannelFit:
    damping: float  # Kdv or Kdr [1/s]
    gain: float  # Kv or Kw
    r_squared: float
    samples: int


@dataclass(frozen=True)
class AveragedFit:
    damping: float
    gain: float
    damping_spread: float  # standard deviation over windows
    gain_spread: float
    r_squared_min: float
    windows: tuple[ChannelFit, ...]


def fit_first_order(x: FloatArray, w: FloatArray, dt_s: float) -> ChannelFit:
    """Fit ``dx/dt = -Kd x + K w`` to samples of ``x`` and the input ``w``."""
    if len(x) < 10 or len(x) != len(w):
        raise ValueError("need at least 10 samples of x and w, of equal length")
    design = np.column_stack([x[:-1], w[:-1]])
    (a, b), *_ = np.linalg.lstsq(design, x[1:], rcond=None)
    if not 0.0 < a < 1.0:
        raise ValueError(f"fit gave a pole at {a:.4f}: not a stable first-order response")
    damping = -math.log(a) / dt_s
    gain = b * damping / (1.0 - a)
    simulated = np.empty_like(x)
    simulated[0] = x[0]
    for k in range(len(x) - 1):
        simulated[k + 1] = a * simulated[k] + b * w[k]
    ss_res = float(np.sum((x - simulated) ** 2))
    ss_tot = float(np.sum((x - np.mean(x)) ** 2))
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0 else float("nan")
    return ChannelFit(float(damping), float(gain), r2, len(x))


def fit_speed(speed_m_s: FloatArray, throttle: FloatArray, dt_s: float) -> ChannelFit:
    """Eq. 22: ``Kdv`` and ``Kv`` (the sum of front and rear throttle gains)."""
    return fit_first_order(speed_m_s, throttle, dt_s)


def fit_yaw(
    yaw_rate_rad_s: FloatArray, speed_m_s: FloatArray, steer_rad: FloatArray, dt_s: float
) -> ChannelFit:
    """Eq. 24: ``Kdr`` and ``Kw`` (the sum of front and rear steering gains)."""
    return fit_first_order(yaw_rate_rad_s, speed_m_s * steer_rad, dt_s)


def average(fits: Sequence[ChannelFit]) -> AveragedFit:
    if not fits:
        raise ValueError("no windows to average")
    damping = np.array([f.damping for f in fits])
    gain = np.array([f.gain for f in fits])
    return AveragedFit(
        float(damping.mean()),
        float(gain.mean()),
        float(damping.std()),
        float(gain.std()),
        float(min(f.r_squared for f in fits)),
        tuple(fits),
    )


def windows(n: int, count: int, min_len: int) -> list[slice]:
    """``count`` overlapping windows over ``n`` samples (different start and end points)."""
    if n < min_len:
        return []
    out = []
    for i in range(count):
        start = (i * (n - min_len)) // max(1, 2 * count)
        end = n - ((count - 1 - i) * (n - min_len)) // max(1, 2 * count)
        out.append(slice(start, max(end, start + min_len)))
    return out


def _simulate(
    a: float, b: float, x0: float, w: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Response and its sensitivities to a and b."""
    n = len(w)
    sim = np.empty(n)
    da = np.empty(n)
    db = np.empty(n)
    sim[0], da[0], db[0] = x0, 0.0, 0.0
    for k in range(n - 1):
        sim[k + 1] = a * sim[k] + b * w[k]
        da[k + 1] = a * da[k] + sim[k]
        db[k + 1] = a * db[k] + w[k]
    return sim, da, db


def fit_output_error(x: FloatArray, w: FloatArray, dt_s: float, iterations: int = 12) -> ChannelFit:
    """As :func:`fit_first_order`, refined by Gauss-Newton on the simulated response.

    The equation-error fit is biased when ``x`` is noisy (the regressor is
    noisy too: with 0.02 m/s of noise at 100 Hz, Kdv comes out 15% high);
    minimising the error of the simulated response is not.
    """
    start = fit_first_order(x, w, dt_s)
    a = math.exp(-start.damping * dt_s)
    b = start.gain * (1.0 - a) / start.damping
    x0 = float(np.mean(x[: min(10, len(x))]))
    for _ in range(iterations):
        sim, da, db = _simulate(a, b, x0, w)
        jac = np.column_stack([da, db])
        step, *_ = np.linalg.lstsq(jac, x - sim, rcond=None)
        a = min(max(a + float(step[0]), 1e-9), 1.0 - 1e-12)
        b += float(step[1])
        if abs(step[0]) < 1e-12 and abs(step[1]) < 1e-12:
            break
    sim, _, _ = _simulate(a, b, x0, w)
    ss_tot = float(np.sum((x - np.mean(x)) ** 2))
    r2 = 1.0 - float(np.sum((x - sim) ** 2)) / ss_tot if ss_tot > 0 else float("nan")
    damping = -math.log(a) / dt_s
    return ChannelFit(damping, b * damping / (1.0 - a), r2, len(x))


@dataclass(frozen=True)
class LaggedFit:
    damping: float  # Kdv or Kdr [1/s]: the slower pole
    gain: float  # Kv or Kw
    lag_s: float  # the actuator's first-order lag: the faster pole
    r_squared: float
    samples: int
    delay_s: float = 0.0  # the transport delay before the lag


def _cascade(
    damping: float, gain: float, lag_s: float, dt_s: float
) -> tuple[FloatArray, FloatArray]:
    """Exact ZOH discretisation of ``K / ((s + Kd)(lag s + 1))``: (A, B) of state (w_a, x)."""
    p = 1.0 / lag_s
    a_w = math.exp(-p * dt_s)
    a_x = math.exp(-damping * dt_s)
    # A[1, 0]: x after one sample from w_a = 1; B[1]: from rest, w = 1 held for one sample
    if abs(p - damping) > 1e-9:
        coupling = gain * (a_w - a_x) / (damping - p)
        step = gain * (
            (1.0 - a_x) / damping - (a_w - a_x) / (damping - p)
            if damping > 1e-12
            else dt_s - (1.0 - a_w) / p
        )
    else:  # a double pole
        coupling = gain * dt_s * a_x
        step = gain * ((1.0 - a_x) / damping - dt_s * a_x)
    a_mat = np.array([[a_w, 0.0], [coupling, a_x]])
    b_vec = np.array([1.0 - a_w, step])
    return a_mat, b_vec


def simulate_lagged(
    damping: float, gain: float, lag_s: float, x0: float, w: FloatArray, dt_s: float
) -> FloatArray:
    """Response of the lagged model to ``w``, the actuator settled at ``w[0]`` at the start."""
    a_mat, b_vec = _cascade(damping, gain, lag_s, dt_s)
    # transfer function of the 2-state system from w to x (C = [0, 1], D = 0)
    den = np.array([1.0, -(a_mat[0, 0] + a_mat[1, 1]), a_mat[0, 0] * a_mat[1, 1]])
    b1 = b_vec[1]
    b2 = a_mat[1, 0] * b_vec[0] - a_mat[0, 0] * b_vec[1]
    num = np.array([0.0, b1, b2])
    s0 = np.array([w[0], x0])
    y0 = s0[1]
    y1 = (a_mat @ s0 + b_vec * w[0])[1]
    # lfilter's transposed direct form II state that reproduces the physical initial state
    zi = np.array([y0, y1 - b1 * w[0] + den[1] * y0])
    out, _ = lfilter(num, den, w, zi=zi)
    result: FloatArray = np.asarray(out, dtype=float)
    return result


def _delayed(w: FloatArray, samples: int) -> FloatArray:
    """``w`` arriving ``samples`` late (held at its first value before it starts)."""
    if samples <= 0:
        return w
    out: FloatArray = np.concatenate([np.full(samples, w[0]), w[:-samples]])
    return out


def _fit_lagged_theta(
    x: FloatArray, w: FloatArray, dt_s: float, starts: Sequence[FloatArray]
) -> tuple[float, FloatArray]:
    """Least residual sum of squares and its parameters, over the starting points."""

    def residual(theta: FloatArray) -> FloatArray:
        kd, lag = math.exp(theta[0]), math.exp(theta[2])
        sim = simulate_lagged(kd, theta[1] * kd, lag, float(theta[3]), w, dt_s)
        res: FloatArray = x - sim
        return res

    lower = [math.log(1e-3), -np.inf, math.log(MIN_LAG_S), -np.inf]
    upper = [math.log(1e3), np.inf, math.log(10.0), np.inf]
    best: tuple[float, FloatArray] | None = None
    for theta0 in starts:
        sol = least_squares(residual, theta0, bounds=(lower, upper), x_scale="jac")
        cost = float(np.sum(sol.fun**2))
        if best is None or cost < best[0]:
            best = (cost, sol.x)
    assert best is not None
    return best


def fit_lagged(
    x: FloatArray, w: FloatArray, dt_s: float, max_delay_s: float = MAX_DELAY_S
) -> LaggedFit:
    """Output-error fit of ``Kd``, ``K``, the actuator lag and a transport delay."""
    start = fit_output_error(x, w, dt_s)
    x0_guess = float(x[0])
    ss_tot = float(np.sum((x - np.mean(x)) ** 2))
    # the static gain K / Kd as a parameter: it is well determined whatever the poles do
    static = start.gain / start.damping
    starts = [
        np.array([math.log(start.damping), static, math.log(lag0), x0_guess])
        for lag0 in (0.02, 0.1, 0.4)
    ]
    cost, theta = _fit_lagged_theta(x, w, dt_s, starts)
    delay = 0
    # the delay: a coarse search from the delay-free fit, then its neighbours
    longest = min(round(max_delay_s / dt_s), len(x) // 4)
    tried: dict[int, tuple[float, FloatArray]] = {0: (cost, theta)}

    def attempt(samples: int) -> None:
        if 0 < samples <= longest and samples not in tried:
            shifted = _delayed(w, samples)
            tried[samples] = _fit_lagged_theta(x, shifted, dt_s, [theta, *starts[1:2]])

    for samples in sorted({round(longest * f) for f in (0.05, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0)}):
        attempt(samples)
    coarse = min(tried, key=lambda k: tried[k][0])
    for samples in range(coarse - 3, coarse + 4):
        attempt(samples)
    best_delay = min(tried, key=lambda k: tried[k][0])
    if best_delay >= MIN_DELAY_SAMPLES and tried[best_delay][0] < (1.0 - DELAY_GAIN) * cost:
        delay = best_delay
        cost, theta = tried[delay]
    kd, static_gain, lag = math.exp(theta[0]), float(theta[1]), math.exp(theta[2])
    if 1.0 / lag < kd:  # the convention: the slower pole is the rover's, the faster the lag
        kd, lag = 1.0 / lag, 1.0 / kd
    r2 = 1.0 - cost / ss_tot if ss_tot > 0 else float("nan")
    return LaggedFit(kd, static_gain * kd, lag, r2, len(x), delay * dt_s)


@dataclass(frozen=True)
class AveragedLaggedFit:
    damping: float
    gain: float
    lag_s: float
    damping_spread: float
    gain_spread: float
    lag_spread: float
    r_squared_min: float
    windows: tuple[LaggedFit, ...]
    delay_s: float = 0.0
    delay_spread: float = 0.0


def average_lagged(fits: Sequence[LaggedFit]) -> AveragedLaggedFit:
    if not fits:
        raise ValueError("no windows to average")
    cols = np.array([[f.damping, f.gain, f.lag_s, f.delay_s] for f in fits])
    mean, std = cols.mean(axis=0), cols.std(axis=0)
    return AveragedLaggedFit(
        float(mean[0]),
        float(mean[1]),
        float(mean[2]),
        float(std[0]),
        float(std[1]),
        float(std[2]),
        float(min(f.r_squared for f in fits)),
        tuple(fits),
        float(mean[3]),
        float(std[3]),
    )
