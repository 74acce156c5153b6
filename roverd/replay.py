"""Replay a flight log through the same decoder and controller.

A log from ``roverd`` is replayed whole: the logged raw NAV420 bytes go
through the same decoder, the logged commands and ground-station presence
through the same command handling, at the logged tick times, with the
Maestro link up or down as logged; the rover's tick runs unchanged. A log
from ``roverd-sim`` holds the exact state the controller saw each tick, so
its replay feeds those states and commands to the controller.

With the logged configuration the replayed outputs equal the logged ones to
the bit (the controller is deterministic); with another configuration they
show, open loop, what those gains would have done on the same inputs.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from roverd.config import ControllerConfig, RoverConfig, parse_rover_config
from roverd.control.types import NEUTRAL, Command, VehicleState
from roverd.drivers.maestro_link import MaestroHealth
from roverd.drivers.nav420 import Nav420Decoder, NavSample
from roverd.drivers.nav420_link import Nav420Health
from roverd.drivers.nav440 import Nav440Decoder, nav_samples
from roverd.log.flightlog_reader import LoadedLog
from roverd.loop.ports import Incoming
from roverd.loop.rover import Rover
from roverd.sim.runner import ControllerKind, make_controller


@dataclass(frozen=True)
class ReplayResult:
    ticks: int
    logged: np.ndarray  # (n, 4) outputs as logged
    replayed: np.ndarray  # (n, 4) outputs as replayed
    t_s: np.ndarray

    @property
    def identical(self) -> bool:
        return bool(np.array_equal(self.logged, self.replayed))

    @property
    def max_abs_difference(self) -> float:
        return float(np.max(np.abs(self.logged - self.replayed))) if self.ticks else 0.0


class _ReplayNav:
    def __init__(self, log: LoadedLog, framing: str) -> None:
        self._raw = log.nav_raw
        self._decoder: Nav420Decoder | Nav440Decoder = (
            Nav440Decoder() if framing == "nav440" else Nav420Decoder()
        )
        self.tick = 0
        self.last_raw = b""
        self.last_arrival_s = float("nan")

    def poll(self, now_s: float) -> list[NavSample]:
        data = self._raw.get(self.tick, b"")
        self.last_raw = data
        self.last_arrival_s = now_s
        return nav_samples(self._decoder.decode(data))

    def health(self, now_s: float) -> Nav420Health:
        return Nav420Health(
            True,
            0.0,
            0.0,
            0.0,
            False,
            0,
            self._decoder.checksum_errors,
            self._decoder.bytes_discarded,
            0,
            "",
        )

    def close(self) -> None:
        pass


class _ReplayServo:
    def __init__(self) -> None:
        self.connected = True

    def write_targets(self, targets: Mapping[int, int], now_s: float) -> bool:
        return self.connected

    def service(self, now_s: float) -> None:
        pass

    def health(self) -> MaestroHealth:
        return MaestroHealth(self.connected, 0, 0, 0, 0, 0, 0, "")

    def close(self) -> None:
        pass


class _ReplayLink:
    """The logged commands of a tick, each at the time it was handled: ``at`` is the
    tick's own time, or the time of an intake between ticks (``Rover.between_ticks``)."""

    def __init__(self, log: LoadedLog) -> None:
        self._commands = log.commands
        self._presence = log.presence
        self.tick = 0
        self.at: float | None = None
        self.in_tick = True

    def _now(self) -> list[dict[str, Any]]:
        return [
            c for c in self._commands.get(self.tick, []) if self.at is None or c["t_s"] == self.at
        ]

    def early_times(self, tick_s: float) -> list[float]:
        return sorted({c["t_s"] for c in self._commands.get(self.tick, []) if c["t_s"] < tick_s})

    def poll_commands(self, limit: int, max_bytes: int = 0) -> list[Incoming]:
        return [
            Incoming(c["payload"].encode(), c.get("station", ""), lambda _r: None)
            for c in self._now()
            if c.get("via", "query") == "query"
        ]

    def poll_presence(self, limit: int = 0) -> list[tuple[str, bool]]:
        return list(self._presence.get(self.tick, [])) if self.in_tick else []

    def poll_estops(self) -> list[str]:
        return [c.get("station", "") for c in self._now() if c.get("via", "query") == "put"]

    def publish_telemetry(self, payload: bytes) -> None:
        pass

    def publish_status(self, payload: bytes) -> None:
        pass

    def close(self) -> None:
        pass


def _result(logged: list[Any], replayed: list[Any], times: list[float]) -> ReplayResult:
    return ReplayResult(
        len(times),
        np.array(logged, dtype=float).reshape(-1, 4),
        np.array(replayed, dtype=float).reshape(-1, 4),
        np.array(times),
    )


def logged_config(log: LoadedLog) -> RoverConfig:
    return parse_rover_config(tomllib.loads(log.config_toml), "<logged config>")


def replay_rover(log: LoadedLog, cfg: RoverConfig | None = None) -> ReplayResult:
    """Re-run a roverd log tick by tick; ``cfg`` defaults to the logged one."""
    cfg = cfg or logged_config(log)
    nav, servo, link = _ReplayNav(log, cfg.nav420.framing), _ReplayServo(), _ReplayLink(log)
    rover = Rover(cfg, nav, servo, link)
    rover.cfg = cfg
    logged, replayed, times = [], [], []
    for record in log.ticks:
        nav.tick = link.tick = record["tick"]
        rover._ticks = record["tick"]
        servo.connected = bool(record["servo_connected"])
        link.in_tick = False
        for at in link.early_times(record["t_s"]):  # answered while the loop waited
            link.at = at
            rover.between_ticks(at)
        link.at, link.in_tick = record["t_s"], True
        rover.tick(record["t_s"])
        logged.append(record["outputs"])
        replayed.append(rover.outputs.as_tuple())
        times.append(record["t_s"])
    return _result(logged, replayed, times)


def replay_controller(log: LoadedLog, cfg: ControllerConfig | None = None) -> ReplayResult:
    """Re-run a roverd-sim log through the controller on the logged states."""
    cfg = cfg or logged_config(log).controller
    name = log.meta.get("controller", "adaptive")
    if name == "open-loop":
        raise ValueError("an open-loop (identification) run has no controller to replay")
    kind = ControllerKind(name)
    controller = make_controller(kind, cfg)
    logged, replayed, times = [], [], []
    for r in log.ticks:
        state = VehicleState(
            r["speed_m_s"], r["heading_rad"], r["yaw_rate_rad_s"], r["north_m"], r["east_m"]
        )
        if r.get("hold_stopped"):
            outputs = NEUTRAL  # HOLD once stopped: neutral, the controller not stepped
        else:
            command = Command(r["speed_cmd_m_s"], r["heading_cmd_rad"])
            outputs = controller.step(state, command, r["dt_s"]).outputs
        logged.append(r["outputs"])
        replayed.append(outputs.as_tuple())
        times.append(r["t_s"])
    return _result(logged, replayed, times)


def replay(log: LoadedLog, cfg: RoverConfig | None = None) -> ReplayResult:
    if log.meta.get("source") == "roverd-sim":
        return replay_controller(log, cfg.controller if cfg else None)
    return replay_rover(log, cfg)


def summary(result: ReplayResult, other: bool) -> dict[str, Any]:
    diff = result.replayed - result.logged
    rms = [float(math.sqrt(np.mean(d**2))) if len(d) else 0.0 for d in diff.T]
    return {
        "ticks": result.ticks,
        "identical": result.identical,
        "max_abs_difference": result.max_abs_difference,
        "rms_difference": dict(
            zip(
                ("throttle_front", "throttle_rear", "steer_front_rad", "steer_rear_rad"),
                rms,
                strict=True,
            )
        ),
        "config": "other" if other else "logged",
    }
