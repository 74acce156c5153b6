"""Between the controller's outputs and the Maestro's pulse widths (both directions)."""

from __future__ import annotations

from roverd.config import MaestroConfig, ServoChannelConfig
from roverd.control.types import ActuatorOutputs
from roverd.drivers.maestro import ChannelCalibration


def calibration(channel: ServoChannelConfig, full_scale: float) -> ChannelCalibration:
    return ChannelCalibration(
        channel=channel.channel,
        min_us=channel.min_us,
        neutral_us=channel.neutral_us,
        max_us=channel.max_us,
        reversed=channel.reversed,
        full_scale=full_scale,
    )


def calibrations(cfg: MaestroConfig) -> tuple[ChannelCalibration, ...]:
    """Front/rear throttle (full scale 1), front/rear steering (full scale in rad)."""
    return (
        calibration(cfg.front_throttle, 1.0),
        calibration(cfg.rear_throttle, 1.0),
        calibration(cfg.front_steer, cfg.steer_full_scale_rad),
        calibration(cfg.rear_steer, cfg.steer_full_scale_rad),
    )


def pulse_targets(outputs: ActuatorOutputs, cals: tuple[ChannelCalibration, ...]) -> dict[int, int]:
    """Quarter-microsecond targets by Maestro channel, clamped to each channel's limits."""
    return {
        cal.channel: cal.to_quarter_us(v) for cal, v in zip(cals, outputs.as_tuple(), strict=True)
    }


def neutral_targets(cals: tuple[ChannelCalibration, ...]) -> dict[int, int]:
    return {cal.channel: round(cal.neutral_us * 4.0) for cal in cals}


def outputs_from_pulses(
    pulses_us: dict[int, float], cals: tuple[ChannelCalibration, ...]
) -> ActuatorOutputs:
    """What the rover's servos and ESCs make of the pulses (0 = no pulses = neutral)."""
    values = [
        cal.from_us(pulses_us.get(cal.channel, 0.0)) if pulses_us.get(cal.channel, 0.0) else 0.0
        for cal in cals
    ]
    return ActuatorOutputs(*values)
