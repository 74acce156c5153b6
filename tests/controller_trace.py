"""A recorded trace of the adaptive controller, to pin its law whatever form its code takes.

The trace was recorded (``python -m tests.controller_trace --write``) from
the controller in its general form, calls and loops, which the written-out
steps must reproduce: closed-loop runs on the nonlinear plant with sensor noise, a
gyro bias, a stuck rear steering and a halved rear throttle (both channels
saturate), speed steps up to beyond the throttle's authority, reverse and
standstill, a loop period that jitters as the daemon's measured ``dt`` does,
a gap longer than ``MAX_DT_S``, a non-finite sample, adaptation switched
off and on, a tripped fall-back (to the fixed law, and in the second run to
the baseline) with its retry, and an ``adapt reset``; a third run holds one
steering channel and one drive channel at fixed values (the partner makes up), its
yaw estimator learning the damping's scale too.

What is stored: every step's inputs (state, command, ``dt``; the events
before a step are in ``RUNS``); every step's four outputs, commanded throttle and
steering, flags and the active controller; every ``SAMPLE_EVERY``-th step
every float of the diagnostics and of the estimators' state; the weights and
the estimators' covariances every ``CHECKPOINT_EVERY`` steps.

:func:`replay` feeds the stored inputs to a controller and returns the same
record, so the test compares the two. The controller is fed the recorded
inputs open loop: a tiny difference cannot grow through the plant.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np

from roverd.config import deep_merge
from roverd.control.adaptive import AdaptiveController
from roverd.control.params import ControllerConfig
from roverd.control.types import Command, VehicleState
from roverd.sim.scenario import InitialState, PlantSpec
from roverd.sim.sensors import NavSensor, SensorParams
from roverd.sim.simplant import make_plant

FIXTURE = Path(__file__).parent / "data" / "controller_trace.npz"
SAMPLE_EVERY = 5
CHECKPOINT_EVERY = 100

DIAGNOSTIC_FLOATS = (
    "speed_ref_m_s", "speed_ref_accel_m_s2", "heading_ref_rad", "yaw_rate_ref_rad_s",
    "yaw_accel_ref_rad_s2", "speed_error_m_s", "heading_error_rad", "yaw_rate_error_rad_s",
    "speed_integral_m", "pseudo_control_speed_m_s2", "pseudo_control_yaw_rad_s2",
    "nn_speed_m_s2", "nn_yaw_rad_s2", "weight_norm_speed", "weight_norm_yaw",
    "hedge_speed_m_s2", "hedge_yaw_rad_s2",
)  # fmt: skip
FLAGS = ("throttle_saturated", "steer_saturated", "adapting_speed", "adapting_yaw")

# (name, controller overrides, steps, events {step: [event, ...]})
RUNS: tuple[tuple[str, dict[str, Any], int, dict[int, list[str]]], ...] = (
    (
        "fixed-fallback",
        {"adaptation": {"fallback_retry_s": 2.0}},
        2400,
        {
            1000: ["off"],
            1200: ["on"],
            1700: ["poke"],  # a yaw bias weight beyond the output bound: falls back
            2100: ["reset"],
            2250: ["off"],
            2300: ["on"],
        },
    ),
    (
        "baseline-fallback",
        {
            "adaptation": {
                "fallback": "baseline",
                "fallback_retry_s": 1.0,
                "output_limit_yaw_rad_s2": 0.05,
                "output_limit_speed_m_s2": 0.1,
                "gyro_bias_bandwidth_rad_s": 0.0,
            }
        },
        800,
        {600: ["reset"]},
    ),
    (
        # the allocator's other paths: a channel held, its partner making up; and the yaw
        # estimator learning its damping's scale too (off by default)
        "held-channels",
        {
            "actuators": {
                "rear_steer": {"status": "fixed", "fixed_value": 0.1},
                "front_throttle": {"status": "fixed", "fixed_value": 0.25},
            },
            "adaptation": {"estimate_yaw_damping": True},
        },
        600,
        {},
    ),
)


def _dt(k: int) -> float:
    """The loop period at step ``k``: nominal, jittering as a measured one, one long gap."""
    if k == 450:
        return 0.25  # longer than MAX_DT_S: the controller starts afresh
    if 300 <= k < 700 or 1400 <= k < 1600:
        return 0.01 + 3e-4 * math.sin(0.37 * k) + 1e-4 * math.sin(2.3 * k)
    return 0.01


def _command(k: int, n: int) -> tuple[float, float]:
    """Speed steps (beyond the throttle's authority, reverse, standstill) and heading steps."""
    f = k / n
    speed = (
        1.2 if f < 0.15 else 3.5 if f < 0.3 else 1.0 if f < 0.55 else -0.6 if f < 0.65
        else 1.5 if f < 0.9 else 0.0
    )  # fmt: skip
    heading_deg = (0.0, 40.0, -35.0, 170.0, -170.0, 20.0)[(k // 150) % 6]
    return speed, math.radians(heading_deg)


def _apply(ctrl: AdaptiveController, event: str) -> None:
    if event == "off":
        ctrl.set_adaptation(False)
    elif event == "on":
        ctrl.set_adaptation(True)
    elif event == "reset":
        ctrl.reset_adaptation()
    elif event == "poke":
        ctrl.nn_yaw.weights[0] = 10.0
    else:
        raise ValueError(event)


def _faults(k: int, u: list[float]) -> list[float]:
    out = list(u)
    if k >= 200:
        out[3] = 0.15  # rear steering stuck
    if k >= 900:
        out[1] *= 0.5  # rear drive at half
    return out


def config(overrides: dict[str, Any]) -> ControllerConfig:
    # the recorded law has the speed channel's network on (off by default), so that its
    # arithmetic is pinned too, and the learning rates it was recorded with
    recorded = {"speed_network": True, "gamma_speed": 0.61, "gamma_yaw": 0.893}
    base = deep_merge(ControllerConfig().model_dump(), {"adaptation": recorded})
    return ControllerConfig.model_validate(deep_merge(base, overrides))


def _estimates(ctrl: AdaptiveController) -> list[float]:
    values: list[float] = []
    for est in (ctrl.est_speed, ctrl.est_yaw):
        values += [*est.theta, est.noise_var, est.residual]
    for nn in (ctrl.nn_speed, ctrl.nn_yaw):
        values += [nn.filtered, nn.noise_var, nn.dead_zone]
    values.append(ctrl.gyro_bias.bias_rad_s)
    return values


def _checkpoint(ctrl: AdaptiveController) -> list[float]:
    values = [*ctrl.nn_speed.weights, *ctrl.nn_yaw.weights]
    for est in (ctrl.est_speed, ctrl.est_yaw):
        values += [v for row in est._p for v in row]
    return values


class Recorder:
    def __init__(self) -> None:
        self.per_step: list[list[float]] = []
        self.sampled: list[list[float]] = []
        self.checkpoints: list[list[float]] = []
        self.texts: list[str] = []

    def _text(self, s: str) -> float:
        if s not in self.texts:
            self.texts.append(s)
        return float(self.texts.index(s))

    def record(self, k: int, ctrl: AdaptiveController, result: Any) -> None:
        d = result.diagnostics
        flags = sum(1 << i for i, name in enumerate(FLAGS) if getattr(d, name))
        self.per_step.append(
            [
                *result.outputs.as_tuple(), d.throttle_cmd, d.steer_cmd_rad, float(flags),
                self._text(d.controller_active), self._text(d.fallback_reason),
                self._text(d.adaptation_fault), self._text(d.input_fault),
            ]
        )  # fmt: skip
        if k % SAMPLE_EVERY == 0:
            self.sampled.append([getattr(d, f) for f in DIAGNOSTIC_FLOATS] + _estimates(ctrl))
        if k % CHECKPOINT_EVERY == 0:
            self.checkpoints.append(_checkpoint(ctrl))

    def arrays(self, prefix: str) -> dict[str, Any]:
        return {
            f"{prefix}/per_step": np.array(self.per_step),
            f"{prefix}/sampled": np.array(self.sampled),
            f"{prefix}/checkpoints": np.array(self.checkpoints),
            f"{prefix}/texts": np.array(self.texts),
        }


def record_closed_loop(
    name: str, overrides: dict[str, Any], n: int, events: dict[int, list[str]]
) -> dict[str, Any]:
    """One closed-loop run: the inputs the controller saw and what it did."""
    ctrl = AdaptiveController(config(overrides))
    plant = make_plant(PlantSpec(), InitialState(speed_m_s=0.5))
    sensor = NavSensor(SensorParams(yaw_rate_bias_rad_s=0.01), np.random.default_rng(7))
    rec = Recorder()
    inputs = []
    for k in range(n):
        for event in events.get(k, []):
            _apply(ctrl, event)
        meas = sensor.measure(plant.values())
        state = (meas.speed_m_s, meas.heading_rad, meas.yaw_rate_rad_s)
        if k == 1300:
            state = (meas.speed_m_s, math.nan, meas.yaw_rate_rad_s)  # a non-finite sample
        cmd, dt = _command(k, n), _dt(k)
        inputs.append([*state, *cmd, dt])
        result = ctrl.step(VehicleState(*state), Command(*cmd), dt)
        rec.record(k, ctrl, result)
        plant.step(_faults(k, list(result.outputs.as_tuple())), dt)
    return {f"{name}/inputs": np.array(inputs), **rec.arrays(name)}


def replay(
    ctrl: AdaptiveController, inputs: np.ndarray[Any, Any], events: dict[int, list[str]]
) -> Recorder:
    """Feed the recorded inputs (and events) to ``ctrl``; what it did, in the fixture's layout."""
    rec = Recorder()
    for k, (v, psi, r, v_cmd, psi_cmd, dt) in enumerate(inputs.tolist()):
        for event in events.get(k, []):
            _apply(ctrl, event)
        result = ctrl.step(VehicleState(v, psi, r), Command(v_cmd, psi_cmd), dt)
        rec.record(k, ctrl, result)
    return rec


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--write", action="store_true", help="record the fixture anew")
    args = parser.parse_args()
    if not args.write:
        parser.error("only --write: recording anew replaces what pins the law")
    arrays: dict[str, Any] = {}
    for name, overrides, n, events in RUNS:
        arrays.update(record_closed_loop(name, overrides, n, events))
    FIXTURE.parent.mkdir(exist_ok=True)
    np.savez_compressed(FIXTURE, **arrays)
    print(f"wrote {FIXTURE} ({FIXTURE.stat().st_size} bytes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
