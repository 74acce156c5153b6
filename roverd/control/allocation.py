"""Allocation of the two pseudo-inputs to the four channels (eq. 25-26).

Throttle ``d_th`` and steering ``d_wh`` are each the mean of their front and
rear channels: equal allocation gives both channels the same value. A channel
marked ``fixed`` is held at its value and ``failed`` at neutral (0); its
partner then takes ``2 d - held`` so that the mean stays what was asked for,
as far as the partner's limits allow. Every channel has a position limit and a
rate limit; the effective (achieved) mean is returned for hedging.
"""

from __future__ import annotations

from dataclasses import dataclass

from roverd.control.params import ActuatorConfig, ChannelConfig, ChannelStatus
from roverd.control.types import ActuatorOutputs


@dataclass(frozen=True, slots=True)
class Allocation:
    outputs: ActuatorOutputs
    throttle_effective: float
    steer_effective_rad: float
    throttle_saturated: bool
    steer_saturated: bool


def _held_value(channel: ChannelConfig) -> float | None:
    if channel.status is ChannelStatus.FIXED:
        return channel.fixed_value
    if channel.status is ChannelStatus.FAILED:
        return 0.0
    return None


def split_pair(total: float, front: ChannelConfig, rear: ChannelConfig) -> tuple[float, float]:
    """Per-channel targets whose mean is ``total`` (before limits)."""
    held_front, held_rear = _held_value(front), _held_value(rear)
    if held_front is not None and held_rear is not None:
        return held_front, held_rear
    if held_front is not None:
        return held_front, 2.0 * total - held_front
    if held_rear is not None:
        return 2.0 * total - held_rear, held_rear
    return total, total


class _RateLimitedPair:
    def __init__(self, limit: float, rate_limit: float) -> None:
        self.limit = limit
        self.rate_limit = rate_limit
        self.front = 0.0
        self.rear = 0.0

    def step(self, front_target: float, rear_target: float, dt_s: float) -> tuple[float, float]:
        max_change = self.rate_limit * dt_s
        limit = self.limit
        # clamp(clamp(target, last - max_change, last + max_change), -limit, limit), inline
        lo, hi = self.front - max_change, self.front + max_change
        f = lo if front_target < lo else hi if front_target > hi else front_target
        f = -limit if f < -limit else limit if f > limit else f
        lo, hi = self.rear - max_change, self.rear + max_change
        r = lo if rear_target < lo else hi if rear_target > hi else rear_target
        r = -limit if r < -limit else limit if r > limit else r
        self.front, self.rear = f, r
        return f, r


class Allocator:
    """Stateful (rate limits remember the last outputs); pure otherwise."""

    _SATURATION_TOLERANCE = 1e-9

    def __init__(self, cfg: ActuatorConfig) -> None:
        self._cfg = cfg
        self._throttle = _RateLimitedPair(cfg.throttle_limit, cfg.throttle_rate_limit_per_s)
        self._steer = _RateLimitedPair(cfg.steer_limit_rad, cfg.steer_rate_limit_rad_s)
        # the channels' health is configuration (frozen): what split_pair asks, once
        self._held = (
            _held_value(cfg.front_throttle),
            _held_value(cfg.rear_throttle),
            _held_value(cfg.front_steer),
            _held_value(cfg.rear_steer),
        )

    def reset(self, outputs: ActuatorOutputs | None = None) -> None:
        out = outputs or ActuatorOutputs()
        self._throttle.front, self._throttle.rear = out.throttle_front, out.throttle_rear
        self._steer.front, self._steer.rear = out.steer_front_rad, out.steer_rear_rad

    def allocate(self, throttle: float, steer_rad: float, dt_s: float) -> Allocation:
        th_f, th_r, st_f, st_r, throttle_eff, steer_eff, th_sat, st_sat = self.allocate_values(
            throttle, steer_rad, dt_s
        )
        return Allocation(
            outputs=ActuatorOutputs(th_f, th_r, st_f, st_r),
            throttle_effective=throttle_eff,
            steer_effective_rad=steer_eff,
            throttle_saturated=th_sat,
            steer_saturated=st_sat,
        )

    def allocate_values(
        self, throttle: float, steer_rad: float, dt_s: float
    ) -> tuple[float, float, float, float, float, float, bool, bool]:
        """:meth:`allocate` as a plain tuple: the four outputs, the effective means, saturated.

        The same arithmetic as :func:`split_pair` and the rate-limited pairs, written
        out (the step budget: the controller calls this every tick).
        """
        held_tf, held_tr, held_sf, held_sr = self._held
        th_f, th_r = _split(throttle, held_tf, held_tr)
        st_f, st_r = _split(steer_rad, held_sf, held_sr)
        th_f, th_r = self._throttle.step(th_f, th_r, dt_s)
        st_f, st_r = self._steer.step(st_f, st_r, dt_s)
        throttle_eff = 0.5 * (th_f + th_r)
        steer_eff = 0.5 * (st_f + st_r)
        tol = self._SATURATION_TOLERANCE
        return (
            th_f, th_r, st_f, st_r, throttle_eff, steer_eff,
            abs(throttle_eff - throttle) > tol, abs(steer_eff - steer_rad) > tol,
        )  # fmt: skip


def _split(total: float, held_front: float | None, held_rear: float | None) -> tuple[float, float]:
    """:func:`split_pair` with the held values already looked up."""
    if held_front is None:
        if held_rear is None:
            return total, total
        return 2.0 * total - held_rear, held_rear
    if held_rear is None:
        return held_front, 2.0 * total - held_front
    return held_front, held_rear
