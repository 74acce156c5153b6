"""diagnostics_of builds the same frozen Diagnostics as its __init__, field for field."""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest

from roverd.control.types import Diagnostics, diagnostics_of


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
