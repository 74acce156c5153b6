"""Shared builders for closed-loop tests (scenarios in code, run in lockstep)."""

from __future__ import annotations

from typing import Any

from roverd.config import ControllerConfig, deep_merge
from roverd.sim.scenario import Scenario, parse_scenario


def heading_steps_scenario(
    duration_s: float = 120.0,
    plant: dict[str, Any] | None = None,
    faults: list[dict[str, Any]] | None = None,
    controller: dict[str, Any] | None = None,
    speed_m_s: float = 1.5,
    period_s: float = 10.0,
    amplitude_deg: float = 25.0,
) -> Scenario:
    """Constant speed, heading alternating +-amplitude every period."""
    commands = [{"at_s": 0.0, "speed_m_s": speed_m_s, "heading_deg": 0.0}]
    t, sign = 5.0, 1.0
    while t < duration_s:
        commands.append({"at_s": t, "speed_m_s": speed_m_s, "heading_deg": sign * amplitude_deg})
        t += period_s
        sign = -sign
    data: dict[str, Any] = {
        "name": "test-heading-steps",
        "duration_s": duration_s,
        "seed": 11,
        "plant": plant or {"kind": "lowfi"},
        "faults": faults or [],
        "commands": commands,
        "controller": controller or {},
    }
    return parse_scenario(data)


def speed_steps_scenario(
    duration_s: float = 120.0,
    plant: dict[str, Any] | None = None,
    controller: dict[str, Any] | None = None,
    speeds: tuple[float, ...] = (1.0, 2.0, 0.5, 1.5),
    period_s: float = 10.0,
    sensor: dict[str, Any] | None = None,
) -> Scenario:
    commands = []
    t, i = 0.0, 0
    while t < duration_s:
        commands.append({"at_s": t, "speed_m_s": speeds[i % len(speeds)], "heading_deg": 0.0})
        t += period_s
        i += 1
    data: dict[str, Any] = {
        "name": "test-speed-steps",
        "duration_s": duration_s,
        "seed": 12,
        "sensor": sensor or {},
        "plant": plant or {"kind": "lowfi"},
        "commands": commands,
        "controller": controller or {},
    }
    return parse_scenario(data)


def controller_config(overrides: dict[str, Any] | None = None) -> ControllerConfig:
    base = ControllerConfig().model_dump(mode="json")
    return ControllerConfig.model_validate(deep_merge(base, overrides or {}))


NOISELESS = {
    "velocity_noise_m_s": 0.0,
    "heading_noise_rad": 0.0,
    "yaw_rate_noise_rad_s": 0.0,
    "position_noise_m": 0.0,
    "quantise": False,
}
