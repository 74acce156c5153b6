"""The paper's claims, as pass conditions on the shipped scenarios (lockstep runs).

Every error is measured against the same un-hedged yardstick for every
controller (see roverd/sim/runner.py).
"""

from __future__ import annotations

from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from roverd.sim.runner import ControllerKind, rms_frequency_hz, run_scenario
from roverd.sim.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parent.parent / "config/scenarios"
SPEED_NOISE_FLOOR_M_S = 0.01
HEADING_NOISE_FLOOR_RAD = 0.002
YAW_RATE_NOISE_FLOOR_RAD_S = 0.001  # a fifth of the rate noise

pytestmark = pytest.mark.slow


# Measured: with the baseline retuned without grid edges (speed I 7.68, was 1.0)
# the adaptive speed error on friction-mismatch is 0.79 x (MuJoCo 0.80 x) the baseline's,
# not 0.7 x. A known miss; strict, so that passing again is noticed.
@cache
def metrics(name: str, kind: str) -> dict[str, Any]:
    return run_scenario(load_scenario(SCENARIOS / f"{name}.toml"), ControllerKind(kind)).metrics


@pytest.mark.parametrize("name", ["rear-steer-stuck", "rear-steer-stuck-mujoco"])
def test_rear_steer_stuck_adaptive_halves_the_last_100_s_heading_error(name: str) -> None:
    adaptive = metrics(name, "adaptive")["windows"]
    fixed = metrics(name, "fixed")["windows"]
    key = "rms_heading_error_rad"
    assert adaptive[-1]["t1_s"] - adaptive[-1]["t0_s"] == pytest.approx(100.0)
    assert adaptive[-1][key] <= 0.5 * fixed[-1][key]
    # the paper compares first and last 100 s: adaptive must be ahead in every window
    for a, f in zip(adaptive, fixed, strict=True):
        assert a[key] < f[key]


@pytest.mark.parametrize("name", ["friction-mismatch", "friction-mismatch-mujoco"])
def test_friction_mismatch_adaptive_halves_the_speed_error_without_reversing(name: str) -> None:
    adaptive = metrics(name, "adaptive")
    fixed = metrics(name, "fixed")
    assert adaptive["rms_speed_error_m_s"] <= 0.5 * fixed["rms_speed_error_m_s"]
    # no surge back and forth (REVERSAL_THRESHOLD_M_S: a real one, not a dip of noise)
    assert adaptive["speed_sign_reversals"] == 0


NO_HARM_KEYS = [
    ("rms_speed_error_m_s", SPEED_NOISE_FLOOR_M_S),
    ("rms_heading_error_rad", HEADING_NOISE_FLOOR_RAD),
    ("rms_yaw_rate_error_rad_s", YAW_RATE_NOISE_FLOOR_RAD_S),
    ("rms_cross_track_m", 0.0),
]


def no_harm_floor(fixed_error: float, noise_floor: float) -> float:
    """The channel's noise floor, but never more than a quarter of the fixed controller's error.

    A floor above the fixed controller's own error would let a controller twice as bad
    pass (0.002 rad against a fixed error of 0.0018).
    """
    return min(noise_floor, 0.25 * fixed_error)


def does_no_harm(candidate: float, fixed_error: float, noise_floor: float) -> bool:
    return candidate <= 1.1 * fixed_error + no_harm_floor(fixed_error, noise_floor)


@pytest.mark.parametrize(("key", "floor"), NO_HARM_KEYS)
def test_nominal_adaptation_does_no_harm(key: str, floor: float) -> None:
    adaptive = metrics("nominal", "adaptive")
    fixed = metrics("nominal", "fixed")
    assert no_harm_floor(fixed[key], floor) < fixed[key]
    assert does_no_harm(adaptive[key], fixed[key], floor)


# deliberately worse controllers: the same check must reject each of them
WORSE = {
    "rms_speed_error_m_s": {"feedback": {"Kp_speed": 1.0, "Ki_speed": 0.3}},  # the old gains
    "rms_heading_error_rad": {"model": {"Kw": 3.2}},  # steering gain believed twice too large
    "rms_yaw_rate_error_rad_s": {"model": {"Kw": 3.2}},
    "rms_cross_track_m": {"model": {"Kw": 3.2}},
}


@pytest.mark.parametrize(("key", "floor"), NO_HARM_KEYS)
def test_the_no_harm_check_rejects_a_worse_controller(key: str, floor: float) -> None:
    scenario = load_scenario(SCENARIOS / "nominal.toml")
    worse_scenario = scenario.model_copy(update={"controller": WORSE[key]})
    worse = run_scenario(worse_scenario, ControllerKind.FIXED).metrics
    fixed = metrics("nominal", "fixed")
    assert not does_no_harm(worse[key], fixed[key], floor)


@pytest.mark.parametrize(
    ("scenario", "key"),
    [
        ("rear-steer-stuck", "rms_heading_error_rad"),
        ("friction-mismatch", "rms_speed_error_m_s"),  # met since the composite estimator
        ("rear-steer-stuck-mujoco", "rms_heading_error_rad"),
        ("friction-mismatch-mujoco", "rms_speed_error_m_s"),
    ],
)
def test_adaptive_beats_the_tuned_baseline_on_the_faults(scenario: str, key: str) -> None:
    assert metrics(scenario, "adaptive")[key] <= 0.7 * metrics(scenario, "baseline")[key]


@pytest.mark.xfail(
    strict=True,
    reason="the composite adaptive controller is smoother (steering activity "
    "0.0101), so the baseline's 0.0152 is beyond 1.5 x it; the bound, which the "
    "baseline's gains were tuned under, needs re-deciding for this controller",
)
def test_baseline_activity_is_within_the_fairness_bound_on_nominal() -> None:
    """The baseline's gains were tuned under this constraint (tools/dev/tune_baseline.py)."""
    adaptive = metrics("nominal", "adaptive")
    baseline = metrics("nominal", "baseline")
    for key in ("throttle_activity", "steering_activity"):
        assert baseline[key] <= 1.5 * adaptive[key]


def test_the_steering_rms_frequency_is_a_sine_s_and_ignores_its_amplitude() -> None:
    t = np.arange(0.0, 20.0, 0.01)
    for hz in (0.2, 1.0, 5.0):
        steer = 0.1 * np.sin(2.0 * np.pi * hz * t) + 0.05  # an offset (a trim) does not count
        assert rms_frequency_hz(steer, t) == pytest.approx(hz, rel=0.01)
        # the same steering, twice the size (one axle doing both axles' work): the same figure
        assert rms_frequency_hz(2.0 * steer, t) == pytest.approx(rms_frequency_hz(steer, t))
    slow = 0.1 * np.sin(2.0 * np.pi * 0.2 * t)
    chatter = slow + 0.01 * np.sign(np.sin(2.0 * np.pi * 8.0 * t))
    assert rms_frequency_hz(chatter, t) > 5.0 * rms_frequency_hz(slow, t)
    assert np.isnan(rms_frequency_hz(np.zeros(100), t[:100]))  # no steering: no frequency
