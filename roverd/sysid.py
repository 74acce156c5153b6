"""System identification of the low-fidelity model (paper section 5.1), pure numpy.

Eq. 22, ``dV/dt = -Kdv V + Kv d_th``, and eq. 24, ``dr/dt = -Kdr r + Kw V d_wh``,
are fitted in discrete time (exact for a zero-order-held input):
``x[k+1] = a x[k] + b w[k]`` with ``w = d_th`` or ``V d_wh``, by least
squares; then ``Kd = -ln(a) / dt`` and ``K = b Kd / (1 - a)``. The fit
quality is the R^2 of the *simulated* response of the fitted model against
the measurement (an output-error R^2; a one-step-ahead R^2 is near 1 for any
smooth signal and says little). As the paper does, windows are fitted
separately and the coefficients averaged; their spread is reported.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from roverd.control.mathutil import FloatArray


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


# Manoeuvres of section 5.1: (seconds, throttle, steering normalised to the steering limit).
MANOEUVRES: dict[str, list[tuple[float, float, float]]] = {
    "throttle-steps": [(8.0, th, 0.0) for th in (0.2, 0.5, 0.3, 0.7, 0.1, 0.4)] + [(4.0, 0.0, 0.0)],
    "steering-steps": [(5.0, 0.35, 0.0)]
    + [(10.0, 0.35, st) for st in (0.22, -0.22, 0.33, -0.11, 0.0, 0.27)]
    + [(4.0, 0.0, 0.0)],
}


def manoeuvre_setpoint(name: str, elapsed_s: float) -> tuple[float, float] | None:
    """(throttle, steer) of the manoeuvre ``elapsed_s`` after its start; None when done."""
    t = 0.0
    for seconds, throttle, steer in MANOEUVRES[name]:
        t += seconds
        if elapsed_s < t:
            return throttle, steer
    return None


def manoeuvre_duration(name: str) -> float:
    return sum(seconds for seconds, _, _ in MANOEUVRES[name])
