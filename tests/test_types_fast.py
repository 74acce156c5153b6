"""The generated constructors (diagnostics_of and the tick's value types) build the same
frozen objects as the dataclasses' __init__, field for field."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import pytest

from roverd.control.types import (
    ActuatorOutputs,
    Command,
    Diagnostics,
    StepResult,
    VehicleState,
    command_of,
    diagnostics_of,
    outputs_of,
    step_result_of,
    vehicle_state_of,
)


def test_diagnostics_of_equals_the_dataclass_constructor_for_every_field() -> None:
    names = [f.name for f in dataclasses.fields(Diagnostics)]
    # a distinct value per field: a swapped pair of fields would show
    values: list[Any] = []
    for i, f in enumerate(dataclasses.fields(Diagnostics)):
        default = getattr(Diagnostics(), f.name)
        values.append(
            float(i) + 0.5 if isinstance(default, float)
            else (i % 2 == 0) if isinstance(default, bool)
            else f"text {i}" if isinstance(default, str)
            else (f"flag {i}",)
        )  # fmt: skip
    made = diagnostics_of(*values)
    assert made == Diagnostics(*values)
    assert [getattr(made, n) for n in names] == values
    assert hash(made) == hash(Diagnostics(*values))
    with pytest.raises(dataclasses.FrozenInstanceError):
        made.speed_ref_m_s = 1.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        diagnostics_of(*values[:-1])  # every field, none by default


@pytest.mark.parametrize(
    ("make", "cls", "values"),
    [
        (vehicle_state_of, VehicleState, [0.5, 1.5, 2.5, 3.5, 4.5]),
        (command_of, Command, [0.5, 1.5]),
        (outputs_of, ActuatorOutputs, [0.5, 1.5, 2.5, 3.5]),
        (step_result_of, StepResult, [ActuatorOutputs(0.1), Diagnostics(nn_yaw_rad_s2=2.0)]),
    ],
)
def test_the_tick_constructors_equal_their_dataclass_constructors(
    make: Callable[..., Any], cls: type[Any], values: list[Any]
) -> None:
    """The lockstep loop's value types, made by the generated constructor: the same objects."""
    made = make(*values)
    assert type(made) is cls
    assert made == cls(*values)
    assert [getattr(made, f.name) for f in dataclasses.fields(cls)] == values
    assert hash(made) == hash(cls(*values))
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(made, dataclasses.fields(cls)[0].name, 1.0)
    with pytest.raises(TypeError):
        make(*values[:-1])  # every field, none by default
