"""Would a crab term on the rear steering help? The offset start on the MuJoCo rover.

Method: the suite's offset-start scenario (2 m right of a straight line at 1.5 m/s)
on the MuJoCo plant, cut to 25 s, adaptive controller. A wrapper adds a crab angle
``beta = clamp(-k e, +-limit)`` to the front channel and takes it from the rear one
(channel convention: both positive turn right, so the mean, the yaw command, is
unchanged and the wheels point the same way), with ``e`` the true cross-track of
that straight line, until 2 m before its corner. Rows: the line-of-sight law alone,
the law with the crab on top, and the crab alone (the law's cross-track term made
negligible by a 1 km lookahead). The nonlinear plant has no sideways velocity, so
a crab does nothing there.

    python -m tools.dev.crab_trial
"""

from __future__ import annotations

from pathlib import Path

from roverd.control.factory import ControllerKind, make_controller
from roverd.control.types import ActuatorOutputs, Command, StepResult, VehicleState
from roverd.sim.runner import run_scenario
from roverd.sim.scenario import Scenario, load_scenario

SCENARIO = Path(__file__).resolve().parents[2] / "config/scenarios/suite/offset-start-mujoco.toml"


class Crab:
    """The adaptive controller with a crab angle on the cross-track of the first leg."""

    def __init__(self, scenario: Scenario, gain: float, limit_rad: float) -> None:
        self.inner = make_controller(ControllerKind.ADAPTIVE, scenario.controller_config())
        self.gain, self.limit = gain, limit_rad

    def step(self, state: VehicleState, command: Command, dt_s: float) -> StepResult:
        result = self.inner.step(state, command, dt_s)
        out = result.outputs
        beta = 0.0
        if state.north_m < 28.0:  # the first leg is the line east = 0
            beta = max(-self.limit, min(self.limit, -self.gain * state.east_m))
        crabbed = ActuatorOutputs(
            out.throttle_front,
            out.throttle_rear,
            out.steer_front_rad + beta,
            out.steer_rear_rad - beta,
        )
        return StepResult(crabbed, result.diagnostics)


def main() -> int:
    base = load_scenario(SCENARIO).model_copy(update={"duration_s": 25.0})
    far = base.guidance.model_copy(update={"lookahead_min_m": 1000.0, "lookahead_max_m": 1000.0})
    crab_only = base.model_copy(update={"guidance": far})
    rows = [
        ("line of sight", base, 0.0, 0.0),
        ("line of sight + crab k 0.2, 0.15 rad", base, 0.2, 0.15),
        ("line of sight + crab k 0.5, 0.3 rad", base, 0.5, 0.3),
        ("crab alone k 0.3, 0.3 rad", crab_only, 0.3, 0.3),
        ("crab alone k 1.0, 0.45 rad", crab_only, 1.0, 0.45),
    ]
    print("law | onto the line s | overshoot m | heading error rms rad")
    for label, scenario, gain, limit in rows:
        m = run_scenario(
            scenario, ControllerKind.ADAPTIVE, controller=Crab(scenario, gain, limit)
        ).metrics
        print(
            f"{label} | {m['converge_s']:.2f} | {m['start_overshoot_m']:.3f} "
            f"| {m['rms_heading_error_rad']:.4f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
