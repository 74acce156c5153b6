"""Scenarios as data: a TOML file says plant, faults, commands or path, duration, seed.

The format is documented in docs/scenarios.md ("Writing a scenario"). Validation is
strict, like the rover's own configuration: an unknown key or a bad value is a
:class:`roverd.errors.ScenarioError` that names the key.
"""

from __future__ import annotations

import math
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from roverd.config import (
    ControllerConfig,
    RoverConfig,
    deep_merge,
    format_validation_error,
    read_toml,
)
from roverd.control.params import GuidanceConfig
from roverd.errors import ConfigError, ScenarioError
from roverd.sim.plants import CHANNEL_NAMES
from roverd.sim.sysid import MANOEUVRES


class _Strict(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class PlantKind(StrEnum):
    LOWFI = "lowfi"
    NONLINEAR = "nonlinear"
    MUJOCO = "mujoco"


class PlantSpec(_Strict):
    kind: PlantKind = PlantKind.NONLINEAR
    params: dict[str, float] = Field(default_factory=dict)
    # RK4 steps per control period: one is enough at 100 Hz (metrics agree with 8 to 1e-5)
    substeps: Annotated[int, Field(ge=1, le=100)] = 1


class SensorSpec(_Strict):
    velocity_noise_m_s: Annotated[float, Field(ge=0.0)] = 0.02
    heading_noise_rad: Annotated[float, Field(ge=0.0)] = 0.002
    yaw_rate_noise_rad_s: Annotated[float, Field(ge=0.0)] = 0.005
    yaw_rate_bias_rad_s: float = 0.0
    position_noise_m: Annotated[float, Field(ge=0.0)] = 0.02
    quantise: bool = True


class InitialState(_Strict):
    north_m: float = 0.0
    east_m: float = 0.0
    speed_m_s: float = 0.0
    heading_deg: float = 0.0


class FaultKind(StrEnum):
    STUCK = "stuck"  # the channel's output is held at ``value``
    SCALE = "scale"  # the channel's output is multiplied by ``value``
    PARAM = "param"  # the plant parameter ``param`` becomes ``value``
    DELAY = "delay"  # the channel's output arrives ``value`` seconds late (a transport delay)


class FaultSpec(_Strict):
    at_s: Annotated[float, Field(ge=0.0)] = 0.0
    kind: FaultKind
    channel: str | None = None
    param: str | None = None
    value: float
    # a stuck channel: by default the fault is in what drives the actuator (an ESC that
    # latched a value), so the drive's own loss-of-signal failsafe still stops it when the
    # pulses stop; true: stuck whatever it receives (a jammed linkage)
    holds_without_signal: bool = False

    @model_validator(mode="after")
    def _target_matches_kind(self) -> Self:
        if self.kind is FaultKind.PARAM:
            if not self.param:
                raise ValueError("a 'param' fault needs 'param' (a plant parameter name)")
        elif self.channel not in CHANNEL_NAMES:
            raise ValueError(f"'channel' must be one of {list(CHANNEL_NAMES)}")
        if self.kind is FaultKind.DELAY and not 0.0 <= self.value <= 5.0:
            raise ValueError("a 'delay' fault's value is its delay in seconds, 0 to 5")
        return self


class CommandStep(_Strict):
    at_s: Annotated[float, Field(ge=0.0)]
    speed_m_s: Annotated[float, Field(ge=-5.0, le=5.0)]
    heading_deg: float


class ManualStep(_Strict):
    """Open-loop MANUAL setpoint from ``at_s`` on (normalised, as the daemon's MANUAL)."""

    at_s: Annotated[float, Field(ge=0.0)]
    throttle: Annotated[float, Field(ge=-1.0, le=1.0)]
    steer: Annotated[float, Field(ge=-1.0, le=1.0)]


class PathSpec(_Strict):
    kind: Literal["rounded-rectangle", "points", "figure-eight"] = "rounded-rectangle"
    length_m: Annotated[float, Field(gt=0.0)] = 30.0
    width_m: Annotated[float, Field(gt=0.0)] = 15.0
    corner_radius_m: Annotated[float, Field(gt=0.0)] = 4.0
    straight_speed_m_s: Annotated[float, Field(gt=0.0, le=5.0)] = 1.5
    corner_speed_m_s: Annotated[float, Field(gt=0.0, le=5.0)] = 0.8
    laps: Annotated[int, Field(ge=1, le=100)] = 1
    points: list[tuple[float, float, float]] = Field(default_factory=list)
    lookahead_m: Annotated[float, Field(gt=0.0)] = 2.0
    radius_m: Annotated[float, Field(gt=0.0)] = 8.0  # figure-eight: radius of each loop

    @model_validator(mode="after")
    def _points_when_needed(self) -> Self:
        if self.kind != "points":
            return self
        if "corner_radius_m" in self.model_fields_set:
            raise ValueError(
                "corner_radius_m is the rounded rectangle's; a 'points' path's corners are "
                "rounded by [guidance] corner_radius_m"
            )
        if len(self.points) < 2:
            raise ValueError("a 'points' path needs at least two [north_m, east_m, speed] rows")
        if self.laps > 1 and not self.closed:
            raise ValueError(
                "laps > 1 on a 'points' path needs a closed path "
                "(its last [north_m, east_m] equal to its first)"
            )
        return self

    @property
    def closed(self) -> bool:
        first, last = self.points[0], self.points[-1]
        return math.hypot(first[0] - last[0], first[1] - last[1]) < 1e-6


class Scenario(_Strict):
    name: str
    description: str = ""
    duration_s: Annotated[float, Field(gt=0.0, le=36000.0)]
    seed: int = 0
    rate_hz: Annotated[float, Field(ge=10.0, le=1000.0)] = 100.0
    plant: PlantSpec = PlantSpec()
    sensor: SensorSpec = SensorSpec()
    initial: InitialState = InitialState()
    controller: dict[str, Any] = Field(default_factory=dict)
    faults: list[FaultSpec] = Field(default_factory=list)
    commands: list[CommandStep] = Field(default_factory=list)
    path: PathSpec | None = None
    # the path's guidance law and its limits, as the daemon's [guidance] table (without
    # one, the rover config's given to the run, else the defaults: guidance_for)
    guidance: GuidanceConfig = GuidanceConfig()
    manual: list[ManualStep] = Field(default_factory=list)
    # the daemon's identification manoeuvres (roverd/sim/sysid.py MANOEUVRES), one after the other
    manoeuvres: list[str] = Field(default_factory=list)
    # what the faults are about, for the suite's ratios and recovery time
    fault_channel: Literal["speed", "heading"] | None = None
    # a TOML file (relative to the scenario) whose [controller] table is merged
    # under this scenario's own [controller] overrides, e.g. roverd-sysid --out
    controller_file: str | None = None

    def guidance_for(self, rover: RoverConfig | None) -> GuidanceConfig:
        """This scenario's ``[guidance]``, or the rover config's when it has none."""
        if "guidance" in self.model_fields_set or rover is None:
            return self.guidance
        return rover.guidance

    @model_validator(mode="after")
    def _one_command_source(self) -> Self:
        sources = [
            bool(self.commands),
            self.path is not None,
            bool(self.manual) or bool(self.manoeuvres),
        ]
        if sum(sources) != 1:
            raise ValueError("give exactly one of [[commands]], [path] or [[manual]] / manoeuvres")
        if self.manual and self.manoeuvres:
            raise ValueError("give [[manual]] or manoeuvres, not both")
        unknown = sorted(set(self.manoeuvres) - set(MANOEUVRES))
        if unknown:
            raise ValueError(f"manoeuvres: unknown {unknown}; known: {sorted(MANOEUVRES)}")
        for name, steps in (("commands", self.commands), ("manual", self.manual)):
            times = [c.at_s for c in steps]
            if times != sorted(times):
                raise ValueError(f"[[{name}]] must be in order of at_s")
        if any(not math.isfinite(c.heading_deg) for c in self.commands):
            raise ValueError("heading_deg must be finite")
        return self

    @property
    def open_loop(self) -> bool:
        """Identification manoeuvres: no controller runs, so one run says everything."""
        return bool(self.manual) or bool(self.manoeuvres)

    def manual_steps(self) -> list[ManualStep]:
        """The open-loop setpoints: ``[[manual]]`` as given, or the manoeuvres expanded."""
        if self.manual:
            return list(self.manual)
        steps, t = [], 0.0
        for name in self.manoeuvres:
            for seconds, throttle, steer in MANOEUVRES[name]:
                steps.append(ManualStep(at_s=t, throttle=throttle, steer=steer))
                t += seconds
        return steps

    @property
    def fault_onset_s(self) -> float | None:
        """When the first fault strikes (None without faults)."""
        return min((f.at_s for f in self.faults), default=None)

    def without_faults(self) -> Scenario:
        """The same run with nothing broken: the yardstick of recovery."""
        return self.model_copy(update={"faults": []})

    def with_seed(self, seed: int) -> Scenario:
        return self.model_copy(update={"seed": seed})

    def controller_config(self, base: RoverConfig | None = None) -> ControllerConfig:
        """The rover's controller config with this scenario's ``[controller]`` overrides."""
        base_dict = (base or RoverConfig()).controller.model_dump(mode="json")
        merged = deep_merge(base_dict, self.controller)
        try:
            return ControllerConfig.model_validate(merged)
        except ValidationError as err:
            msg = format_validation_error(err, f"scenario {self.name}: controller")
            raise ScenarioError(msg) from err


def parse_scenario(data: dict[str, Any], source: str = "<scenario>") -> Scenario:
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(format_validation_error(err, source)) from err
    scenario.controller_config()  # the overrides must validate too
    return scenario


def load_scenario(path: Path) -> Scenario:
    data = read_toml(path)
    ref = data.get("controller_file")
    if isinstance(ref, str):
        data = _with_controller_file(data, path.parent / ref, str(path))
    return parse_scenario(data, str(path))


def _with_controller_file(data: dict[str, Any], file: Path, source: str) -> dict[str, Any]:
    try:
        table = read_toml(file).get("controller", {})
    except ConfigError as err:
        raise ScenarioError(f"{source}: controller_file {file}: {err}") from err
    if not isinstance(table, dict):
        raise ScenarioError(f"{source}: controller_file {file}: no [controller] table")
    return {**data, "controller": deep_merge(table, data.get("controller", {}))}
