"""Non-finite inputs never produce a non-finite output, and never move the rover."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from roverd.control.adaptive import AdaptiveController
from roverd.control.baseline import BaselineController
from roverd.control.types import NEUTRAL, Command, VehicleState

from .helpers import controller_config

ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True)
BAD = [math.nan, math.inf, -math.inf]


def _controllers() -> list[AdaptiveController | BaselineController]:
    return [AdaptiveController(controller_config()), BaselineController(controller_config())]


@settings(max_examples=300, deadline=None)
@given(ANY_FLOAT, ANY_FLOAT, ANY_FLOAT, ANY_FLOAT, ANY_FLOAT, ANY_FLOAT)
def test_any_input_gives_finite_outputs(
    v: float, psi: float, r: float, v_cmd: float, psi_cmd: float, dt: float
) -> None:
    for ctrl in _controllers():
        result = ctrl.step(VehicleState(v, psi, r), Command(v_cmd, psi_cmd), dt)
        assert all(math.isfinite(x) for x in result.outputs.as_tuple())


def test_a_nan_sample_gives_neutral_and_does_not_poison_the_state() -> None:
    for ctrl in _controllers():
        good_state, cmd = VehicleState(1.0, 0.1, 0.0), Command(1.5, 0.5)
        for _ in range(100):
            ctrl.step(good_state, cmd, 0.01)
        for bad in BAD:
            result = ctrl.step(VehicleState(bad, 0.1, 0.0), cmd, 0.01)
            assert result.outputs == NEUTRAL
            assert result.diagnostics.input_fault
            result = ctrl.step(good_state, Command(bad, 0.5), 0.01)
            assert result.outputs == NEUTRAL
        after = ctrl.step(good_state, cmd, 0.01)
        assert all(math.isfinite(x) for x in after.outputs.as_tuple())
        assert after.outputs != NEUTRAL
        assert not after.diagnostics.input_fault
