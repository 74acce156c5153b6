"""The suite's bars (tools/dev/suite_bars.py) on made-up summaries: each bar can fail."""

from __future__ import annotations

from typing import Any

from tools.dev.suite_bars import judge


def _spread(median: float | None) -> dict[str, float | None]:
    return {"median": median, "min": median, "max": median}


def _entry(channel: str, errors: dict[str, tuple[float, float]], **extra: float) -> dict[str, Any]:
    """``errors``: per channel, (adaptive, fixed); the baseline's is the fixed one's x 2."""
    entry: dict[str, Any] = {"plant": "mujoco", "fault_channel": channel}
    for ch, (adaptive, fixed) in errors.items():
        baseline = 2.0 * fixed
        entry[f"{ch}_adaptive"] = _spread(adaptive)
        entry[f"{ch}_fixed"] = _spread(fixed)
        entry[f"{ch}_baseline"] = _spread(baseline)
        entry[f"{ch}_adaptive_over_fixed"] = _spread(adaptive / fixed)
        entry[f"{ch}_adaptive_over_baseline"] = _spread(adaptive / baseline)
    for key, value in extra.items():
        entry[key] = _spread(value)
    return entry


GOOD = {"heading": (0.001, 0.002), "speed": (0.005, 0.006)}


def test_a_tuned_crisp_rover_that_chatters_misses_its_bar() -> None:
    calm = _entry(
        "heading", GOOD, steering_activity_adaptive=0.002, steering_activity_baseline=0.0016
    )
    assert judge("crisp-tuned-lag-0.02-nominal-mujoco", calm)[1] == []
    chatter = {**calm, "steering_activity_adaptive": _spread(0.01)}
    assert judge("crisp-tuned-lag-0.02-nominal-mujoco", chatter)[1] == [
        "steering activity 6.25 x baseline"
    ]
    # the miss says how fast the steering moved for its size, where the run measured it
    doubled = {
        **chatter,
        "steering_rms_frequency_hz_adaptive": _spread(0.42),
        "steering_rms_frequency_hz_baseline": _spread(0.40),
    }
    assert judge("crisp-tuned-lag-0.02-nominal-mujoco", doubled)[1] == [
        "steering activity 6.25 x baseline (its RMS frequency 1.05 x)"
    ]


def test_under_noise_adaptation_may_add_nothing_on_either_channel() -> None:
    ok = _entry("heading", GOOD, saturation_fraction_adaptive=0.03, saturation_fraction_fixed=0.02)
    assert judge("noise-x3-gyro-bias-mujoco", ok)[1] == []
    worse_speed = _entry(
        "heading",
        {"heading": (0.001, 0.002), "speed": (0.0061, 0.006)},
        saturation_fraction_adaptive=0.02,
        saturation_fraction_fixed=0.02,
    )
    assert judge("noise-x3-gyro-bias-mujoco", worse_speed)[1] == ["speed 1.02 x fixed"]
    saturating = {**ok, "saturation_fraction_adaptive": _spread(0.05)}
    assert judge("noise-x3-gyro-bias-mujoco", saturating)[1] == ["saturated 5.0% against 2.0%"]


def test_a_fault_free_cruise_is_held_to_the_noise_rows_bar_not_the_floor() -> None:
    """A cruise's speed 1.5 x fixed is within the 0.01 m/s floor of "no harm"; it is
    not within "adaptation never adds noise"."""
    drift = _entry(
        "heading",
        {"heading": (0.002, 0.003), "speed": (0.0045, 0.003)},
        saturation_fraction_adaptive=0.01,
        saturation_fraction_fixed=0.04,
    )
    assert judge("cruise-nominal-mujoco", drift)[1] == ["speed 1.50 x fixed"]
    assert judge("paper-path-mujoco", drift)[1] == []
