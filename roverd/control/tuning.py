"""Identify, then tune: a complete ``[controller]`` table from an identified plant.

The controller inverts ``dV/dt = -kdv V + kv d_th`` and ``dr/dt = -kdr r +
kw V d_wh`` (eq. 22, 24), so with an exact model its feedback is, per channel,
a PD on the integrated error: for the yaw channel, with ``e_psi`` the heading
error and the damping the inversion cancels taken out,

    d_wh = -((Kp - kdr) e_r + Ki e_psi) / (kw V)       (plus feed-forward)

and the loop broken at the actuator input is

    L(s) = ((Kp - kdr) s + Ki) / (s (s + kdr)) * A(s),
    A(s) = exp(-s T_d) / (lag s + 1),

the same with ``kdv`` and the speed error for the speed channel. ``A`` is what
the inversion cannot cancel: the identified actuator lag and the loop's own
delay ``T_d = 1.5 / rate_hz`` (half a sample of zero-order hold plus one
sample from sensing to actuating) plus the transport delay identified in the
channel (``throttle_delay_s``, ``steer_delay_s``: a servo that answers late).
The ``1/V`` of the yaw inverse is the gain schedule on speed: the plant's yaw
gain is proportional to ``V`` and the inverse divides it out, so ``L`` is the
same at every speed above
``min_steer_speed_m_s``; the margins are still computed, and reported, at
each speed from 0.5 m/s to the maximum, with ``V_eff`` as the controller
forms it.

Design, per channel (loop shaping, the classical PI recipe):
- a crossover ``w_c``, the PI zero ``Ki / (Kp - k_d)`` at ``w_c / ZERO_RATIO``;
  ``Kp - k_d`` is then set so that ``|L(j w_c)| = 1``;
- ``w_c`` is the largest on a log grid that keeps phase margin >= 45 deg and
  gain margin >= 6 dB (python-control's ``stability_margins`` with a 3rd-order
  Pade delay), stays at most a third of the actuator's bandwidth ``1/lag``,
  and keeps the feedback within the actuator's authority: a speed error of
  0.5 m/s or a yaw-rate error of 0.3 rad/s (at 1 m/s) alone does not ask for
  more than full throttle or full steering;
- reference models at most as fast as the defaults (a rover does not need a
  faster heading reference than 0.8 rad/s), and slower when the loop is:
  heading ``w_n <= w_c / 3``, speed ``tau >= 1.5 / w_c``.

The baseline (ArduPilot style) gets the same loops: its speed PI is the
fixed controller's feedback divided by ``kv``; its heading P and turn-rate P
reproduce the fixed controller's yaw feedback exactly, with a small turn-rate
integral on top (zero a decade below the crossover), whose margins are
computed on their own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import control as ct
import numpy as np

from roverd.control.params import ActuatorConfig, AdaptationConfig, ControllerConfig
from roverd.control.rbf import RbfBasis

PHASE_MARGIN_MIN_DEG = 45.0
GAIN_MARGIN_MIN_DB = 6.0
ZERO_RATIO = 3.0  # PI zero this many times below the crossover
INTEGRAL_LED_RATIOS = (1.0 / 3.0, 1.0 / 10.0)  # ... or above it, where that fails (a delay)
ACTUATOR_BANDWIDTH_FRACTION = 1.0 / 3.0
PADE_ORDER = 3
DESIGN_SPEED_ERROR_M_S = 0.5
DESIGN_YAW_RATE_ERROR_RAD_S = 0.3
DESIGN_MIN_SPEED_M_S = 1.0
MAX_SPEED_CROSSOVER_RAD_S = 1.5  # speed sensing is noisy (INS rated for flight speeds)
MAX_YAW_CROSSOVER_RAD_S = 8.0
DEFAULT_HEADING_WN_RAD_S = 0.8
DEFAULT_SPEED_TAU_S = 1.0
BASELINE_RATE_I_ZERO_RATIO = 10.0
ESTIMATOR_PHASE_BUDGET_RAD = 0.35  # 20 deg: the disturbance estimate's phase lost to a delay
# the network's learning loop this many times below w_c: at w_c itself an unmodelled delay that
# leaves the fixed loop 49 deg of margin (0.15 s on the paper rover) set the pair ringing
# (docs/tuning.md, "The learning loop's bandwidth")
ADAPTATION_BANDWIDTH_RATIO = 2.0
# the sensor's noise alone may move an actuator by at most this share of its limit (1 sigma)
NOISE_ACTUATOR_FRACTION = 0.1


@dataclass(frozen=True)
class _Bounds:
    """What a channel's feedback may ask of its actuator, per unit of ``kd`` and ``ki``.

    The command is ``(kd e_x + ki e_int) / gain`` (``gain``: ``kv``, or ``kw V`` at the
    design speed), so a sensor noise ``sigma_x`` on the rate and ``sigma_int`` on the
    integrated state moves it by ``sqrt((kd sigma_x)^2 + (ki sigma_int)^2) / gain``, and
    a design-sized error ``e`` at the crossover ``w_c`` asks for the rate ``w_c kd e /
    gain``.
    """

    gain: float
    limit: float  # the actuator's position limit
    rate_limit: float  # ... and its rate limit, a second
    design_error: float
    sigma_x: float = 0.0
    sigma_int: float = 0.0

    def noise(self, kd: float, ki: float) -> float:
        """The command's deviation from the sensor's noise alone."""
        return math.hypot(kd * self.sigma_x, ki * self.sigma_int) / self.gain

    def admits(self, wc: float, kd: float, ki: float) -> bool:
        rate = wc * kd * self.design_error / self.gain
        return (
            self.noise(kd, ki) <= NOISE_ACTUATOR_FRACTION * self.limit and rate <= self.rate_limit
        )

    def shares(self, kd: float, ki: float, disturbance_bandwidth: float) -> tuple[float, float]:
        """The noise's command deviation as a share of the limit: the feedback's, and with
        the disturbance estimate's (a gain of about its bandwidth on the measured rate)."""
        feedback = self.noise(kd, ki)
        with_d = math.hypot(feedback, disturbance_bandwidth * self.sigma_x / self.gain)
        return feedback / self.limit, with_d / self.limit

    def disturbance_bandwidth(self, kd: float, ki: float) -> float:
        """The largest ``w_d`` whose estimate, a gain of about ``w_d`` on the measured rate
        above its bandwidth, keeps the channel's noise within the bound with the feedback's
        (``inf``: no noise known)."""
        if self.sigma_x <= 0.0:
            return math.inf
        budget = NOISE_ACTUATOR_FRACTION * self.limit * self.gain
        left = budget * budget - (self.noise(kd, ki) * self.gain) ** 2
        return math.sqrt(left) / self.sigma_x if left > 0.0 else 0.0


@dataclass(frozen=True)
class PlantEstimate:
    """What identification gives: ``dV/dt = -kdv V + kv th``, ``dr/dt = -kdr r + kw V st``."""

    kdv: float
    kv: float
    kdr: float
    kw: float
    throttle_lag_s: float  # first-order actuator lag (or equivalent delay) not inverted
    steer_lag_s: float
    throttle_delay_s: float = 0.0  # identified transport delay before the lag
    steer_delay_s: float = 0.0
    # the INS's white noise, one sample's deviation (roverd-sysid); 0.0: not known, no bound
    speed_noise_m_s: float = 0.0
    yaw_rate_noise_rad_s: float = 0.0
    heading_noise_rad: float = 0.0


@dataclass(frozen=True)
class Margin:
    channel: str
    speed_m_s: float
    gain_margin_db: float
    phase_margin_deg: float
    crossover_rad_s: float


@dataclass(frozen=True)
class Tuning:
    controller: dict[str, Any]  # the complete [controller] table, TOML-ready
    margins: list[Margin]
    # what the sensor's noise alone moves each actuator by (1 sigma), a share of its limit:
    # "throttle", "throttle_with_disturbance" (the speed estimate's d too), "steering"
    noise_shares: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class _Loop:
    crossover_rad_s: float
    kd: float  # Kp minus the damping the inversion cancels
    ki: float


def _actuator(lag_s: float, delay_s: float) -> ct.TransferFunction:
    num, den = ct.pade(delay_s, PADE_ORDER)
    delay = ct.tf(num, den)
    if lag_s <= 0.0:
        return delay
    return delay * ct.tf([1.0], [lag_s, 1.0])


def _sensor_filter(tau_s: float) -> ct.TransferFunction:
    return ct.tf([1.0], [tau_s, 1.0]) if tau_s > 0.0 else ct.tf([1.0], [1.0])


def _plant_loop(damping: float, actuator: ct.TransferFunction) -> ct.TransferFunction:
    """``1 / (s (s + a))`` times the actuator: what the PD-on-integral feedback sees."""
    return ct.tf([1.0], [1.0, damping, 0.0]) * actuator


def _margins(loop: ct.TransferFunction) -> tuple[float, float, float]:
    """(gain margin dB, phase margin deg, gain-crossover rad/s); inf where none."""
    gm, pm, _, _, wgc, _ = ct.stability_margins(loop)
    gm_db = 20.0 * math.log10(gm) if np.isfinite(gm) and gm > 0 else math.inf
    return gm_db, float(pm), float(wgc)


def _closed_loop_stable(loop: ct.TransferFunction) -> bool:
    poles = ct.poles(ct.feedback(loop, 1))
    return bool(np.all(np.real(poles) < 0.0))


def _meets(loop: ct.TransferFunction) -> bool:
    gm_db, pm, _ = _margins(loop)
    return (
        _closed_loop_stable(loop)
        and pm >= PHASE_MARGIN_MIN_DEG
        and (gm_db >= GAIN_MARGIN_MIN_DB or math.isinf(gm_db))
    )


def _pd_loop(
    wc: float, plant: ct.TransferFunction, zero_ratio: float = ZERO_RATIO
) -> tuple[float, float, ct.TransferFunction]:
    zero = wc / zero_ratio
    shape = ct.tf([1.0, zero], [1.0]) * plant
    k = 1.0 / float(abs(shape(1j * wc)))
    return k, k * zero, k * shape


def _design_channel(
    damping: float,
    lag_s: float,
    delay_s: float,
    wc_max: float,
    bounds: _Bounds,
    sensor_filter_s: float = 0.0,
) -> _Loop:
    """Largest crossover on a log grid below ``wc_max`` whose loop meets the margins
    and whose gains ``bounds`` admit (the sensor's noise, the actuator's rate).

    The PI zero sits at ``w_c / ZERO_RATIO``. Where no crossover meets the margins
    that way (a fast plant behind a transport delay: below the plant's pole the
    loop's gain is flat at ``(Kp - k_d) / k_d``, near 1, and the delay's phase takes
    the margin), the integral-led shapes are tried, the zero at ``INTEGRAL_LED_RATIOS``
    of the crossover's: the crossover then falls where the integral alone gives the
    gain, and the proportional part stays small. ``sensor_filter_s``: the feedback's
    smoothing of the measurement, a lag in the loop like the actuator's.
    """
    plant = _plant_loop(damping, _actuator(lag_s, delay_s) * _sensor_filter(sensor_filter_s))
    if lag_s > 0.0:
        wc_max = min(wc_max, ACTUATOR_BANDWIDTH_FRACTION / lag_s)
    grid = np.geomspace(0.05, max(wc_max, 0.05), 60)
    for ratio in (ZERO_RATIO, *INTEGRAL_LED_RATIOS):
        best: _Loop | None = None
        for wc in grid:
            kd, ki, loop = _pd_loop(float(wc), plant, ratio)
            if bounds.admits(float(wc), kd, ki) and _meets(loop):
                best = _Loop(float(wc), kd, ki)
        if best is not None:
            return best
    kd, ki, _ = _pd_loop(0.05, plant)  # nothing met the margins: the slowest loop, as it is
    return _Loop(0.05, kd, ki)


def _round(value: float, digits: int = 3) -> float:
    """Round to ``digits`` significant digits (a TOML table a person reads)."""
    if value == 0.0 or not math.isfinite(value):
        return value
    return round(value, digits - 1 - math.floor(math.log10(abs(value))))


def _speed_margins(
    name: str, kd: float, ki: float, plant: PlantEstimate, delay_s: float, speeds: list[float]
) -> list[Margin]:
    loop = ct.tf([kd, ki], [1.0]) * _plant_loop(plant.kdv, _actuator(plant.throttle_lag_s, delay_s))
    gm, pm, wc = _margins(loop)
    return [Margin(name, v, gm, pm, wc) for v in speeds]


def _yaw_margins(
    name: str,
    numerator: list[float],
    denominator: list[float],
    plant: PlantEstimate,
    delay_s: float,
    speeds: list[float],
    min_steer_speed: float,
    sensor_filter_s: float = 0.0,
) -> list[Margin]:
    """Yaw loop at each speed: the plant's ``kw V`` against the controller's ``1/(kw V_eff)``."""
    out = []
    actuator = _actuator(plant.steer_lag_s, delay_s) * _sensor_filter(sensor_filter_s)
    for v in speeds:
        schedule = v / max(v, min_steer_speed)
        loop = (
            schedule
            * ct.tf(numerator, denominator)
            * ct.tf([1.0], [1.0, plant.kdr, 0.0])
            * actuator
        )
        gm, pm, wc = _margins(loop)
        out.append(Margin(name, v, gm, pm, wc))
    return out


def _basis_energy(ad: AdaptationConfig, n_inputs: int) -> float:
    """``|Phi|^2`` at the middle of the input ranges (the learning loop's gain)."""
    ranges = [ad.speed_range_m_s, ad.yaw_rate_range_rad_s, ad.yaw_pseudo_control_range_rad_s2]
    basis = RbfBasis(ranges[:n_inputs], ad.centers_per_input, ad.rbf_width)
    phi = basis([0.5 * (lo + hi) for lo, hi in ranges[:n_inputs]])
    return sum(p * p for p in phi)


def adaptation_gain(loop_kd: float, crossover_rad_s: float, basis_energy: float) -> float:
    """``Gamma`` that puts the learning loop ``ADAPTATION_BANDWIDTH_RATIO`` below ``w_c``.

    With the network output ``nn = W^T Phi`` and ``dW/dt = Gamma Phi s``, ``s = (s + rho) /
    (s^2 + Kp s + Ki) (Delta - nn)`` has the DC gain ``rho / Ki = 1 / kd``, so at low
    frequency ``d nn/dt = (Gamma |Phi|^2 / kd) (Delta - nn)``: a first-order loop of
    bandwidth ``Gamma |Phi|^2 / kd``.
    """
    return loop_kd * crossover_rad_s / (ADAPTATION_BANDWIDTH_RATIO * basis_energy)


def design_controller(
    plant: PlantEstimate,
    max_speed_m_s: float,
    rate_hz: float = 100.0,
    actuators: ActuatorConfig | None = None,
) -> Tuning:
    """Model, feedback gains, reference bandwidths and baseline gains for ``plant``, driving
    ``actuators`` (their limits and rates; the defaults when not given)."""
    if not (plant.kv > 0.0 and plant.kw > 0.0 and max_speed_m_s > 0.0 and rate_hz > 0.0):
        raise ValueError("kv, kw, max_speed_m_s and rate_hz must be positive")
    loop_delay_s = 1.5 / rate_hz
    speed_delay_s = loop_delay_s + plant.throttle_delay_s
    yaw_delay_s = loop_delay_s + plant.steer_delay_s
    defaults = ControllerConfig()
    act = defaults.actuators if actuators is None else actuators
    # authority: the feedback alone does not saturate the actuator for a design-sized error
    speed_cap = min(
        MAX_SPEED_CROSSOVER_RAD_S, plant.kv * act.throttle_limit / DESIGN_SPEED_ERROR_M_S
    )
    yaw_cap = min(
        MAX_YAW_CROSSOVER_RAD_S,
        plant.kw * DESIGN_MIN_SPEED_M_S * act.steer_limit_rad / DESIGN_YAW_RATE_ERROR_RAD_S,
    )
    speed_bounds = _Bounds(
        gain=plant.kv,
        limit=act.throttle_limit,
        rate_limit=act.throttle_rate_limit_per_s,
        design_error=DESIGN_SPEED_ERROR_M_S,
        sigma_x=plant.speed_noise_m_s,
    )
    yaw_bounds = _Bounds(
        gain=plant.kw * DESIGN_MIN_SPEED_M_S,
        limit=act.steer_limit_rad,
        rate_limit=act.steer_rate_limit_rad_s,
        design_error=DESIGN_YAW_RATE_ERROR_RAD_S,
        sigma_x=plant.yaw_rate_noise_rad_s,
        sigma_int=plant.heading_noise_rad,
    )
    speed = _design_channel(
        max(plant.kdv, 0.0), plant.throttle_lag_s, speed_delay_s, speed_cap, speed_bounds
    )
    rate_filter_s = defaults.feedback.yaw_rate_filter_s
    yaw = _design_channel(
        max(plant.kdr, 0.0), plant.steer_lag_s, yaw_delay_s, yaw_cap, yaw_bounds, rate_filter_s
    )

    kp_speed = speed.kd + plant.kdv
    kp_yaw = yaw.kd + plant.kdr
    # the integral must be able to hold off a disturbance as large as full throttle
    speed_integral_limit = plant.kv * act.throttle_limit / speed.ki
    heading_wn = min(DEFAULT_HEADING_WN_RAD_S, yaw.crossover_rad_s / 3.0)
    speed_tau = max(DEFAULT_SPEED_TAU_S, 1.5 / speed.crossover_rad_s)

    # baseline: speed PI = fixed feedback / kv; heading P and rate P reproduce kd, ki
    b_speed_p = speed.kd / plant.kv
    b_speed_i = speed.ki / plant.kv
    b_rate_ff = plant.kdr / plant.kw
    b_rate_p = yaw.kd / plant.kw
    b_heading_p = yaw.ki / (plant.kdr + yaw.kd)
    b_rate_i = b_heading_p * (plant.kdr + yaw.kd) / (plant.kw * BASELINE_RATE_I_ZERO_RATIO)

    controller: dict[str, Any] = {
        "reference": {
            "speed_tau_s": _round(speed_tau),
            "heading_wn_rad_s": _round(heading_wn),
        },
        "feedback": {
            "Kp_speed": _round(kp_speed),
            "Ki_speed": _round(speed.ki),
            "Kp_yaw_rate": _round(kp_yaw),
            "Ki_heading": _round(yaw.ki),
            "speed_integral_limit_m": _round(speed_integral_limit),
        },
        "adaptation": {
            "gamma_speed": _round(
                adaptation_gain(
                    speed.kd, speed.crossover_rad_s, _basis_energy(defaults.adaptation, 2)
                )
            ),
            "gamma_yaw": _round(
                adaptation_gain(yaw.kd, yaw.crossover_rad_s, _basis_energy(defaults.adaptation, 3))
            ),
        },
        "model": {
            "Kdv": _round(max(plant.kdv, 0.0)),
            "Kv": _round(plant.kv),
            "Kdr": _round(max(plant.kdr, 0.0)),
            "Kw": _round(plant.kw),
        },
        "baseline": {
            "throttle_ff_per_m_s": _round(max(plant.kdv, 0.0) / plant.kv),
            "speed_p": _round(b_speed_p),
            "speed_i": _round(b_speed_i),
            "speed_i_limit": _round(act.throttle_limit / 2.0),
            "heading_p": _round(b_heading_p),
            "turn_rate_ff": _round(b_rate_ff),
            "turn_rate_p": _round(b_rate_p),
            "turn_rate_i": _round(b_rate_i),
        },
    }
    ControllerConfig.model_validate(controller)  # what we print must load

    steps = max(2, math.ceil((max_speed_m_s - 0.5) / 0.5) + 1)
    speeds = [float(v) for v in np.linspace(0.5, max(max_speed_m_s, 0.5), steps)]
    min_steer = defaults.model.min_steer_speed_m_s
    kw = plant.kw
    margins = _speed_margins("speed", speed.kd, speed.ki, plant, speed_delay_s, speeds)
    margins += _yaw_margins(
        "yaw", [yaw.kd, yaw.ki], [1.0], plant, yaw_delay_s, speeds, min_steer, rate_filter_s
    )
    margins += _speed_margins(
        "baseline-speed", b_speed_p * plant.kv, b_speed_i * plant.kv, plant, speed_delay_s, speeds
    )
    # baseline yaw: kw * [tp s^2 + ((ff + tp) hp + ti) s + ti hp] / s on the heading
    b_num = [
        kw * b_rate_p,
        kw * ((b_rate_ff + b_rate_p) * b_heading_p + b_rate_i),
        kw * b_rate_i * b_heading_p,
    ]
    margins += _yaw_margins(
        "baseline-yaw", b_num, [1.0, 0.0], plant, yaw_delay_s, speeds, min_steer
    )
    bandwidth = _disturbance_bandwidth(
        defaults.adaptation,
        max(plant.throttle_delay_s, plant.steer_delay_s),
        loop_delay_s,
        speed_bounds.disturbance_bandwidth(speed.kd, speed.ki),
        yaw_bounds.disturbance_bandwidth(yaw.kd, yaw.ki),
    )
    if bandwidth < defaults.adaptation.estimator_disturbance_bandwidth_rad_s:
        controller["adaptation"]["estimator_disturbance_bandwidth_rad_s"] = _round(bandwidth)
    throttle, with_d = speed_bounds.shares(speed.kd, speed.ki, bandwidth)
    steering, _ = yaw_bounds.shares(yaw.kd, yaw.ki, 0.0)
    shares = {"throttle": throttle, "throttle_with_disturbance": with_d, "steering": steering}
    return Tuning(controller=controller, margins=margins, noise_shares=shares)


def _disturbance_bandwidth(
    ad: AdaptationConfig, transport_s: float, loop_delay_s: float, *noise_bounds: float
) -> float:
    """How fast the estimators' ``d`` may be learned: the default, at most

    - what loses ``ESTIMATOR_PHASE_BUDGET_RAD`` of phase to an identified transport
      delay (the loop's own sample and a half are within the default's budget);
    - what keeps each channel's noise, with its feedback's, within the noise bound;

    and never below ``b``'s own bandwidth: slower, ``d`` could not be told from a change
    of effectiveness.
    """
    bandwidth = ad.estimator_disturbance_bandwidth_rad_s
    if transport_s > 0.0:
        bandwidth = min(bandwidth, ESTIMATOR_PHASE_BUDGET_RAD / (loop_delay_s + transport_s))
    bandwidth = min(bandwidth, *noise_bounds)
    return max(bandwidth, ad.estimator_gain_bandwidth_rad_s)
