"""The controller's own parameter models (frozen pydantic, validated once at start-up).

``roverd/control`` owns its parameters as a PX4 module owns its params: the
rover configuration (:mod:`roverd.config`) embeds :class:`ControllerConfig` as
its ``[controller]`` table and re-exports these names. Units are in the key
names or the docstrings; ``config/rover.toml`` documents every key.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class ReferenceConfig(_Frozen):
    """Reference models of eq. 1 (speed) and eq. 2 (heading), with user limits."""

    speed_tau_s: Positive = 1.0
    speed_accel_limit_m_s2: Positive = 1.0
    heading_wn_rad_s: Positive = 0.8
    heading_zeta: Annotated[float, Field(gt=0.0, le=5.0)] = 1.0
    turn_rate_limit_rad_s: Positive = 0.6
    turn_accel_limit_rad_s2: Positive = 0.8


class FeedbackConfig(_Frozen):
    """PI gains of eq. 3 and eq. 4 (the yaw integral is the wrapped heading error)."""

    Kp_speed: Positive = 2.43
    Ki_speed: NonNegative = 0.815
    Kp_yaw_rate: Positive = 2.67
    Ki_heading: NonNegative = 1.85
    speed_integral_limit_m: Positive = 2.94
    # the measured yaw rate the feedback and the inversion use is smoothed by 1/(tau s + 1)
    # (0: not): at one sample it halves the white noise's part of each tick's steering
    # change (rms 0.54 of it) for 0.57 deg of phase per rad/s of crossover (controller.md)
    yaw_rate_filter_s: NonNegative = 0.01


class ModelConfig(_Frozen):
    """Low-fidelity model inverted by the controller (eq. 22, 24; eq. 27 defaults).

    ``Kdv`` speed damping [1/s], ``Kv`` = Kvf + Kvr throttle gain [m/s^2 per unit
    throttle], ``Kdr`` yaw damping [1/s], ``Kw`` = Kwf + Kwr steering gain
    [1/(m s) per rad]. The paper reuses ``K_dr`` for a rear throttle gain; here
    it is only the yaw damping.
    """

    Kdv: NonNegative = 0.8
    Kv: Positive = 2.4
    Kdr: NonNegative = 0.35
    Kw: Positive = 1.6
    min_steer_speed_m_s: Positive = 0.3


class AdaptationConfig(_Frozen):
    """RBF network of eq. 17 and the Lyapunov update of eq. 18, with its safeguards."""

    enabled: bool = True
    network: bool = True  # the paper's RBF network (direct, error-driven)
    # the speed channel's network too. Off: beside the estimate of (b, k, d) it learns only
    # that estimate's lag, and then overshoots it (docs/controller.md, "The speed network")
    speed_network: bool = False
    estimator: bool = True  # composite: estimate effectiveness b and disturbance d (estimator.py)
    estimator_filter_s: Positive = 0.2
    estimator_gain_bandwidth_rad_s: Positive = 0.3  # how fast b and k may be learned
    estimator_disturbance_bandwidth_rad_s: Positive = 8.0  # how fast d may be learned
    # the yaw channel's damping scale k learned too (estimator.py: off, it biases b on a
    # crisp rover); the speed channel's always is
    estimate_yaw_damping: bool = False
    # floors of the filtered accelerations' residual noise density, (m/s^2)^2 s and (rad/s^2)^2 s
    estimator_noise_density_speed: Positive = 1e-4
    estimator_noise_density_yaw: Positive = 1e-4
    # the sensor noise (1 sigma) at which estimator_filter_s holds; the estimator measures
    # the noise and lengthens its filter as its square (estimator.py), at most to
    # estimator_max_filter_s. 0: the filter stays at estimator_filter_s. The yaw channel's
    # is off: its d is already held to the feedback's net gain, and the longer filter
    # cost 1.4-1.6 x the heading error on steering faults under three times the noise
    estimator_reference_noise_speed_m_s: NonNegative = 0.02
    estimator_reference_noise_yaw_rate_rad_s: NonNegative = 0.0
    estimator_max_filter_s: Positive = 2.0
    # the longest steering transport delay the yaw estimator looks for (delay.DelaySearch;
    # 0: none): a delay it does not know makes it learn a low b, and the inversion's gain
    # then destabilises the loop
    steering_delay_search_s: Annotated[float, Field(ge=0.0, le=0.3)] = 0.3
    # the speed estimate correlates its error with the reference's terms, not the applied
    # ones, which carry the sensor's noise through the feedback (estimator.py): it removes
    # a drift while cruising; alone it learned a lost drive slowly, which the change-gated
    # walk's covariance reset below makes up for (controller.md)
    estimator_instruments: bool = True
    # the speed estimate's random walk while its innovations show no change, as a fraction
    # of its whole intensity (1: always whole); a change (their normalised mean over the
    # window beyond the threshold, until back within half of it) makes it whole, then
    # decaying back with the hold's time constant, and raises the covariance to its
    # initial value (estimator.py, "Change-gated random walk")
    estimator_quiet_fraction_speed: Annotated[float, Field(gt=0.0, le=1.0)] = 0.01
    estimator_change_threshold: Positive = 0.3
    estimator_change_window_s: Positive = 1.0
    estimator_change_hold_s: Positive = 20.0
    effectiveness_bounds: tuple[Positive, Positive] = (0.2, 5.0)
    speed_disturbance_limit_m_s2: Positive = 3.0
    yaw_disturbance_limit_rad_s2: Positive = 3.0
    estimator_covariance_limit: Positive = 1.0
    gyro_bias_bandwidth_rad_s: NonNegative = 0.2  # 0: no gyro-bias observer
    gyro_bias_limit_rad_s: Positive = 0.1
    gamma_speed: NonNegative = 0.305
    gamma_yaw: NonNegative = 0.447
    centers_per_input: Annotated[int, Field(ge=1, le=7)] = 3
    rbf_width: Positive = 1.0
    speed_range_m_s: tuple[Finite, Finite] = (-0.5, 2.5)
    yaw_rate_range_rad_s: tuple[Finite, Finite] = (-1.0, 1.0)
    speed_pseudo_control_range_m_s2: tuple[Finite, Finite] = (-2.0, 2.0)
    yaw_pseudo_control_range_rad_s2: tuple[Finite, Finite] = (-1.5, 1.5)
    weight_bound: Positive = 5.0
    dead_zone_speed: NonNegative = 0.005
    dead_zone_yaw: NonNegative = 0.002
    noise_dead_zone_sigmas: NonNegative = 3.0
    training_filter_s: Positive = 0.05
    # the acceleration the networks' basis reads: the reference model's, or the paper's
    # pseudo-control, whose feedback closes a loop through the basis (controller.md)
    network_input: Literal["reference", "pseudo-control"] = "reference"
    min_yaw_adapt_speed_m_s: NonNegative = 0.3
    standstill_speed_m_s: NonNegative = 0.05
    # ... plus this many deviations of the speed's measured noise: where its sign is known
    standstill_noise_margin: NonNegative = 3.0
    output_limit_speed_m_s2: Positive = 4.0
    output_limit_yaw_rad_s2: Positive = 4.0
    hedging: bool = True
    fallback: Literal["fixed", "baseline"] = "fixed"
    fallback_retry_s: Positive = 30.0
    fallback_max_retries: Annotated[int, Field(ge=0, le=1000)] = 3

    @model_validator(mode="after")
    def _ranges_are_ordered(self) -> Self:
        for name in (
            "effectiveness_bounds",
            "speed_range_m_s",
            "yaw_rate_range_rad_s",
            "speed_pseudo_control_range_m_s2",
            "yaw_pseudo_control_range_rad_s2",
        ):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"{name}: lower bound {lo} must be below upper bound {hi}")
        return self


class ChannelStatus(StrEnum):
    OK = "ok"
    FAILED = "failed"  # no output at all: commanded to neutral, others compensate
    FIXED = "fixed"  # held at ``fixed_value``, others compensate


class ChannelConfig(_Frozen):
    status: ChannelStatus = ChannelStatus.OK
    fixed_value: Finite = 0.0


class ActuatorConfig(_Frozen):
    """Position and rate limits of the four channels, and their health.

    Throttle is normalised to [-1, 1]; steering is the road-wheel angle in
    radians, positive turning right (positive yaw rate) for both axles.
    """

    throttle_limit: Annotated[float, Field(gt=0.0, le=1.0)] = 1.0
    throttle_rate_limit_per_s: Positive = 4.0
    steer_limit_rad: Annotated[float, Field(gt=0.0, le=1.2)] = 0.45
    steer_rate_limit_rad_s: Positive = 3.0
    front_throttle: ChannelConfig = ChannelConfig()
    rear_throttle: ChannelConfig = ChannelConfig()
    front_steer: ChannelConfig = ChannelConfig()
    rear_steer: ChannelConfig = ChannelConfig()


class BaselineConfig(_Frozen):
    """ArduPilot-Rover-style controller used as the comparison baseline."""

    throttle_ff_per_m_s: NonNegative = 0.333
    speed_p: NonNegative = 1.2
    speed_i: NonNegative = 7.68
    speed_d: NonNegative = 0.0
    speed_i_limit: Positive = 0.5
    heading_p: NonNegative = 3.0
    turn_rate_ff: NonNegative = 0.22
    turn_rate_p: NonNegative = 1.6
    turn_rate_i: NonNegative = 6.656
    turn_rate_d: NonNegative = 0.0
    turn_rate_i_limit: Positive = 0.3


class ControllerConfig(_Frozen):
    reference: ReferenceConfig = ReferenceConfig()
    feedback: FeedbackConfig = FeedbackConfig()
    model: ModelConfig = ModelConfig()
    adaptation: AdaptationConfig = AdaptationConfig()
    actuators: ActuatorConfig = ActuatorConfig()
    baseline: BaselineConfig = BaselineConfig()


class GuidanceLaw(StrEnum):
    LINE_OF_SIGHT = "line-of-sight"
    PURE_PURSUIT = "pure-pursuit"


class GuidanceConfig(_Frozen):
    """Path guidance (``[guidance]``): the law, its gains and the speed profile's limits.

    The line-of-sight law aims at a point ``lookahead_time_s`` of travel ahead on
    the path (at least ``lookahead_min_m``, at most ``lookahead_max_m``) and
    shapes the heading reference's response toward it as a second-order system
    of ``heading_wn_rad_s`` and ``heading_zeta`` (docs/guidance.md derives the
    limits). Pure pursuit is the older law, kept as a baseline.
    """

    law: GuidanceLaw = GuidanceLaw.LINE_OF_SIGHT
    lookahead_time_s: Positive = 0.6
    lookahead_min_m: Positive = 1.0
    lookahead_max_m: Positive = 6.0
    heading_wn_rad_s: Annotated[float, Field(gt=0.0, le=5.0)] = 1.4
    heading_zeta: Annotated[float, Field(ge=0.5, le=3.0)] = 0.8
    # the cross-track observer's bandwidth: the measured position corrects a prediction
    # from the reference's heading at this rate, which filters the position noise above it
    cross_track_filter_rad_s: Annotated[float, Field(gt=0.0, le=100.0)] = 3.0
    # integral line of sight: the cross-track's integral over this time is added to it
    # (0: none); it removes a steady offset from a rover that drifts sideways
    cross_track_integral_s: NonNegative = 4.0
    lateral_accel_limit_m_s2: Positive = 1.0
    # the turn rate the profile keeps in hand at any speed: at most lateral / this
    turn_reserve_rad_s: Positive = 0.15
    # the grip observer (docs/guidance.md, slides): a heading error of at least
    # slide_heading_error_rad for slide_s is a slide; the profile then plans for
    # grip_margin of the lateral acceleration the rover reached, and that figure
    # doubles every grip_recovery_s without a slide until the configured limit is back
    grip_aware: bool = True
    slide_heading_error_rad: Annotated[float, Field(gt=0.0, le=1.0)] = 0.08
    slide_s: Positive = 0.5
    grip_margin: Annotated[float, Field(gt=0.0, le=1.0)] = 0.5
    grip_recovery_s: Positive = 300.0
    accel_limit_m_s2: Positive = 0.5
    decel_limit_m_s2: Positive = 0.5
    max_speed_m_s: Annotated[float, Field(gt=0.0, le=6.0)] = 3.0
    corner_radius_m: Positive = 2.0  # the fillet put at each sharp vertex of a path
    min_turn_radius_m: Positive = 1.5  # a path that turns tighter is refused
    pure_pursuit_stop_distance_m: Positive = 2.0

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        if self.lookahead_max_m < self.lookahead_min_m:
            raise ValueError("lookahead_max_m must be at least lookahead_min_m")
        if self.corner_radius_m < self.min_turn_radius_m:
            raise ValueError("corner_radius_m must be at least min_turn_radius_m")
        return self
