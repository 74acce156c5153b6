"""Recorders for lockstep runs, as ``roverd-sim --log`` makes them (shared with tests)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from roverd.config import RoverConfig
from roverd.log.flightlog import FlightRecorder
from roverd.sim.runner import scenario_follower
from roverd.sim.scenario import Scenario
from roverd.tomlwrite import dumps


def sim_recorder(
    path: Path, scenario: Scenario, controller: str = "adaptive", rover: RoverConfig | None = None
) -> FlightRecorder:
    base = rover or RoverConfig()
    cfg = base.model_copy(
        update={
            "controller": scenario.controller_config(rover),
            "guidance": scenario.guidance_for(rover),
        }
    )
    meta: dict[str, Any] = {
        "source": "roverd-sim",
        "rate_hz": scenario.rate_hz,
        "controller": "open-loop" if scenario.open_loop else controller,
        "scenario": scenario.name,
    }
    if scenario.path is not None:
        # the path as driven: line of sight's is filleted and densified
        follower = scenario_follower(scenario, cfg.controller.reference, rover)
        meta["path"] = follower.path.points.tolist()
    # a lockstep run writes far faster than real time: let the queue (in kB, a tick
    # record is about 1 kB) hold all of it
    n = 2 * round(scenario.duration_s * scenario.rate_hz) + 64
    # simulated time starts at 0: the log's epoch times start at the wall clock now
    return FlightRecorder(
        path,
        meta,
        dumps(cfg.model_dump(mode="json")),
        queue_size=n,
        epoch_offset_ns=time.time_ns(),
        clock_ns=lambda: 0,
    )
