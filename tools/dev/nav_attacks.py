"""Three attacks on the NAV420 data, in a closed loop, with and without the checks.

    python -m tools.dev.nav_attacks        (from the repository root)

The rover's own tick (``roverd.loop.rover.Rover``) against the nonlinear plant
and the NAV420 noise model, lockstep at 100 Hz; every sample goes through the
real NAV420 encoder and decoder, so what the rover gets is checksum-valid.
The rover follows a path at 1.5 m/s for 5 s; then for 2 s each packet is
altered: a yaw rate of 10.99 rad/s (the NAV420's full scale), a 637 km
position jump, a heading that flips by pi every other packet. Printed for
each: with the checks off (limits nothing real reaches) and on, the largest
steering angle and throttle, the jump of the state's position, the time to
HOLD, the samples refused and the failsafe's reason. Deterministic (seeded).
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from roverd.config import PlausibilityConfig, RoverConfig
from roverd.drivers.nav420 import Nav420Decoder, Nav420Status, NavSample, encode_nav_packet
from roverd.drivers.nav420_link import Nav420Health
from roverd.geodesy import from_local
from roverd.loop.rover import Rover
from roverd.messages import Mode
from roverd.sim.scenario import InitialState, PlantSpec
from roverd.sim.sensors import SensorParams, measure_nav
from roverd.sim.simplant import make_plant

if "." not in sys.path:
    sys.path.insert(0, ".")
from tests.fakes import ORIGIN, FakeLink, FakeServo

Attack = Callable[[NavSample, int], NavSample]
# limits nothing real can reach: the rover as it was before the checks
UNCHECKED = PlausibilityConfig(
    max_speed_m_s=1e9,
    max_accel_m_s2=1e9,
    max_yaw_rate_rad_s=1e9,
    max_yaw_accel_rad_s2=1e9,
    heading_tolerance_rad=math.pi,
    position_tolerance_m=1e12,
    heading_drift_rad_s=1e9,
    velocity_drift_m_s=1e12,
)


@dataclass
class BytesNav:
    """A NAV420 whose every sample goes through the real encoder and decoder: what the
    rover gets is checksum-valid by construction."""

    pending: list[NavSample]
    last_raw: bytes = b""
    last_arrival_s: float = math.nan

    def poll(self, now_s: float) -> list[NavSample]:
        raw = b"".join(encode_nav_packet(s) for s in self.pending)
        self.pending, self.last_raw, self.last_arrival_s = [], raw, now_s
        return [e for e in Nav420Decoder().decode(raw) if isinstance(e, NavSample)]

    def health(self, now_s: float) -> Nav420Health:
        return Nav420Health(True, 0.0, 100.0, 100.0, True, 0, 0, 0, 0, "")

    def close(self) -> None:
        pass


class ClosedLoop:
    """The rover's tick against the nonlinear plant and the NAV420 noise model, in step."""

    def __init__(self, plausibility: PlausibilityConfig | None = None, seed: int = 3) -> None:
        data: dict[str, Any] = {
            "nav420": {"origin_lat_deg": 37.41, "origin_lon_deg": -122.06},
            "security": {"mode": "none"},
        }
        if plausibility is not None:
            data["nav420"]["plausibility"] = plausibility.model_dump()
        self.cfg = RoverConfig.model_validate(data)
        self.nav = BytesNav([])
        self.link = FakeLink()
        self.rover = Rover(self.cfg, self.nav, FakeServo(), self.link)
        self.plant = make_plant(PlantSpec(), InitialState())
        self.rng = np.random.default_rng(seed)
        self.t = 100.0
        self.k = 0
        self.seq = 0
        self.attack: Attack | None = None
        self.link.presence.append(("laptop", True))
        self.link.inbox.append(("laptop", b'{"command": {"type": "take"}}'))  # first tick
        self.trace: list[dict[str, float]] = []
        self.start = 0  # index in the trace where the attack began

    def sample(self) -> NavSample:
        m = measure_nav(self.plant.state, SensorParams(), self.rng)
        lat, lon = from_local(m.north_m, m.east_m, ORIGIN[0], ORIGIN[1])
        return NavSample(
            0.0,
            0.0,
            m.heading_rad,
            0.0,
            0.0,
            m.yaw_rate_rad_s,
            m.v_north_m_s,
            m.v_east_m_s,
            0.0,
            lon,
            lat,
            10.0,
            round(self.k * 10) & 0xFFFF,
            Nav420Status(0),
        )

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds * 100)):
            s = self.sample()
            if self.attack is not None:
                s = self.attack(s, self.k)
            self.nav.pending.append(s)
            self.t += 0.01
            self.k += 1
            self.rover.tick(self.t)
            out = self.rover.outputs
            self.plant.step(np.array(out.as_tuple()), 0.01)
            state = self.rover.state
            self.trace.append(
                {
                    "throttle": max(out.throttle_front, out.throttle_rear),
                    "steer": max(abs(out.steer_front_rad), abs(out.steer_rear_rad)),
                    "north": state.north_m if state else math.nan,
                    "east": state.east_m if state else math.nan,
                    "hold": float(self.rover.mode is Mode.HOLD),
                }
            )
            if self.k % 10 == 0 and self.rover.mode in (Mode.AUTO, Mode.MANUAL):
                self.send({"type": "heartbeat"}, tick=False)

    def send(self, command: dict[str, Any], tick: bool = True) -> dict[str, Any]:
        self.seq += 1
        request = {"schema": 1, "seq": self.seq, "command": command}
        self.link.inbox.append(("laptop", json.dumps(request).encode()))
        if tick:
            self.run(0.01)
        return dict(json.loads(self.link.replies[-1]))

    def drive_path(self) -> None:
        """Arm, upload a 60 m straight north then east, follow it for 5 s."""
        assert self.send({"type": "arm"})["accepted"]
        points = [[0.0, 0.0, 1.5], [60.0, 0.0, 1.5], [60.0, 60.0, 1.5]]
        assert self.send({"type": "path", "points": points, "lookahead_m": 2.0})["accepted"]
        assert self.send({"type": "mode", "mode": "PATH"})["accepted"]
        self.run(5.0)
        assert self.rover.mode is Mode.PATH

    def during(self, start: int) -> list[dict[str, float]]:
        return self.trace[start:]


def yaw_rate_11(s: NavSample, k: int) -> NavSample:
    return replace(s, yaw_rate_rad_s=10.99)  # the NAV420's full scale, 630 deg/s


def jump_637_km(s: NavSample, k: int) -> NavSample:
    lat, lon = from_local(637_000.0, 0.0, s.latitude_rad, s.longitude_rad)
    return replace(s, latitude_rad=lat, longitude_rad=lon)


def flipping_heading(s: NavSample, k: int) -> NavSample:
    return replace(s, heading_rad=s.heading_rad + (math.pi if k % 2 else 0.0))


def _attacked(plausibility: PlausibilityConfig | None, attack: Attack) -> ClosedLoop:
    loop = ClosedLoop(plausibility)
    loop.drive_path()
    start = len(loop.trace)
    CREEP_FROM[0] = loop.k
    loop.attack = attack
    loop.run(2.0)
    loop.start = start
    return loop


def heading_creep(s: NavSample, k: int) -> NavSample:
    """+0.04 rad more each packet (4 rad/s), the yaw rate untouched: each step is within the
    per-packet tolerance, the sum is not."""
    return replace(s, heading_rad=s.heading_rad + 0.04 * (k - CREEP_FROM[0] + 1))


def position_creep(s: NavSample, k: int) -> NavSample:
    """+9 m east more each packet, the velocity untouched."""
    lat, lon = from_local(0.0, 9.0 * (k - CREEP_FROM[0] + 1), s.latitude_rad, s.longitude_rad)
    return replace(s, latitude_rad=lat, longitude_rad=lon)


CREEP_FROM = [0]  # the packet index the attack begins at (set by _attacked)

ATTACKS: dict[str, Attack] = {
    "yaw rate 10.99 rad/s": yaw_rate_11,
    "position +637 km": jump_637_km,
    "heading flips every packet": flipping_heading,
    "heading +0.04 rad a packet": heading_creep,
    "position +9 m a packet": position_creep,
}


def figures(checked: bool, attack: Attack) -> dict[str, Any]:
    loop = _attacked(None if checked else UNCHECKED, attack)
    before, window = loop.trace[loop.start - 1], loop.during(loop.start)
    hold = next((i for i, t in enumerate(window) if t["hold"]), None)
    jumps = [
        math.hypot(t["north"] - before["north"], t["east"] - before["east"])
        for t in window
        if math.isfinite(t["north"])
    ]
    return {
        "checks": "on" if checked else "off",
        "cruise_throttle": round(before["throttle"], 3),
        "max_throttle": round(max(t["throttle"] for t in window), 3),
        "max_steer_rad": round(max(t["steer"] for t in window), 3),
        "state_jump_m": round(max(jumps, default=0.0), 1),
        "hold_after_ms": None if hold is None else (hold + 1) * 10,
        "refused": loop.rover.counters.nav_samples_refused,
        "failsafe": next((f for f in loop.rover.failsafes if f.startswith("nav420")), ""),
    }


def main() -> int:
    for name, attack in ATTACKS.items():
        for checked in (False, True):
            print(json.dumps({"attack": name, **figures(checked, attack)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
