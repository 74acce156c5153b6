"""Value types that cross the controller's boundary. SI units, radians."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any


@dataclass(frozen=True, slots=True)
class VehicleState:
    """What the controller needs of the rover, in the NED frame.

    ``speed_m_s`` is signed along the heading (negative when reversing);
    ``heading_rad`` is 0 at north, clockwise positive; ``yaw_rate_rad_s``
    is positive turning right.
    """

    speed_m_s: float
    heading_rad: float
    yaw_rate_rad_s: float
    north_m: float = 0.0
    east_m: float = 0.0


@dataclass(frozen=True, slots=True)
class Command:
    """Speed and heading commanded by guidance or the ground station."""

    speed_m_s: float
    heading_rad: float


@dataclass(frozen=True, slots=True)
class ActuatorOutputs:
    """Per-channel outputs: throttle normalised to [-1, 1], steering in rad."""

    throttle_front: float = 0.0
    throttle_rear: float = 0.0
    steer_front_rad: float = 0.0
    steer_rear_rad: float = 0.0

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.throttle_front, self.throttle_rear, self.steer_front_rad, self.steer_rear_rad)


NEUTRAL = ActuatorOutputs()


@dataclass(frozen=True, slots=True)
class Diagnostics:
    """What one controller step did, for telemetry and the flight log."""

    speed_ref_m_s: float = 0.0
    speed_ref_accel_m_s2: float = 0.0
    heading_ref_rad: float = 0.0
    yaw_rate_ref_rad_s: float = 0.0
    yaw_accel_ref_rad_s2: float = 0.0
    speed_error_m_s: float = 0.0
    heading_error_rad: float = 0.0
    yaw_rate_error_rad_s: float = 0.0
    speed_integral_m: float = 0.0
    pseudo_control_speed_m_s2: float = 0.0
    pseudo_control_yaw_rad_s2: float = 0.0
    nn_speed_m_s2: float = 0.0
    nn_yaw_rad_s2: float = 0.0
    weight_norm_speed: float = 0.0
    weight_norm_yaw: float = 0.0
    hedge_speed_m_s2: float = 0.0
    hedge_yaw_rad_s2: float = 0.0
    throttle_cmd: float = 0.0
    steer_cmd_rad: float = 0.0
    throttle_saturated: bool = False
    steer_saturated: bool = False
    adapting_speed: bool = False
    adapting_yaw: bool = False
    adaptation_fault: str = ""  # the fall-back reason (older name, kept for the flight log)
    input_fault: str = ""
    controller_active: str = "adaptive"  # "adaptive" | "fixed" | "baseline"
    fallback_reason: str = ""  # why the adaptive controller is not the one running
    flags: tuple[str, ...] = field(default_factory=tuple)


def _frozen_constructor(cls: type[Any]) -> Callable[..., Any]:
    """A constructor of the frozen slots dataclass ``cls`` from all its fields, positionally.

    A frozen dataclass's ``__init__`` sets each field with ``object.__setattr__``
    (about 0.1 us a field): for the 28 of :class:`Diagnostics`, 3 us of a 20 us
    controller step. This sets each slot through its member descriptor instead,
    half the cost, and the instance is the same (equal, frozen, hashable). Generated
    from the fields as dataclasses generates ``__init__``, so it cannot miss one.
    """
    names = [f.name for f in fields(cls)]
    namespace: dict[str, Any] = {f"_set_{n}": cls.__dict__[n].__set__ for n in names}
    namespace.update(_new=object.__new__, _cls=cls)
    body = "".join(f"    _set_{n}(obj, {n})\n" for n in names)
    source = f"def make({', '.join(names)}):\n    obj = _new(_cls)\n{body}    return obj\n"
    exec(source, namespace)  # the source is made here, from the field names alone
    make: Callable[..., Any] = namespace["make"]
    return make


# every field of Diagnostics, in order: the controller's step builds one a tick
diagnostics_of: Callable[..., Diagnostics] = _frozen_constructor(Diagnostics)


@dataclass(frozen=True, slots=True)
class StepResult:
    outputs: ActuatorOutputs
    diagnostics: Diagnostics


# The value types made every tick of the lockstep loop (the 200 x real-time bar: 50 us a
# tick), by the same generated constructor: all fields, positionally, in field order;
# 0.1-0.25 us less each than their __init__.
vehicle_state_of: Callable[[float, float, float, float, float], VehicleState] = _frozen_constructor(
    VehicleState
)
command_of: Callable[[float, float], Command] = _frozen_constructor(Command)
outputs_of: Callable[[float, float, float, float], ActuatorOutputs] = _frozen_constructor(
    ActuatorOutputs
)
step_result_of: Callable[[ActuatorOutputs, Diagnostics], StepResult] = _frozen_constructor(
    StepResult
)


# beyond these a sample is not a rover's, whatever the sensor says
PLAUSIBLE_SPEED_M_S = 50.0
PLAUSIBLE_YAW_RATE_RAD_S = 20.0


def valid_inputs(state: VehicleState, command: Command, dt_s: float) -> bool:
    """Finite, physically plausible state and command, and a positive finite dt."""
    return (
        math.isfinite(dt_s)
        and dt_s > 0.0
        and math.isfinite(state.heading_rad)
        and math.isfinite(command.heading_rad)
        and abs(state.speed_m_s) < PLAUSIBLE_SPEED_M_S
        and abs(state.yaw_rate_rad_s) < PLAUSIBLE_YAW_RATE_RAD_S
        and abs(command.speed_m_s) < PLAUSIBLE_SPEED_M_S
    )
