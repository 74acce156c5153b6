"""The windowed NAV420 consistency check against honest driving and slow forged drifts.

    python -m tools.dev.nav_consistency            (from the repository root)

Honest: each closed-loop scenario of ``config/scenarios/suite/`` runs in the
simulator (its plant, its controller, its commands or path); its true states
then go through the scenario's own NAV420 noise model
(:func:`roverd.sim.sensors.measure_nav`), a GPS error that the INS corrects at
each GPS update (a Gauss-Markov error held between 4 Hz updates, with a jump
every 20 s as when the satellites in use change), and the real NAV420 encoder
and decoder, into :class:`roverd.loop.navcheck.NavPlausibility`. Printed per
scenario: samples, refusals, and the largest heading and position drift as a
share of its threshold. Forged: the heading +0.04 rad a packet (yaw rate
untouched), the position +9 m east a packet (velocity untouched), from 5 s of
honest straight driving: the time from the first forged packet to the first
refusal and to the NAV420 failsafe.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from roverd.drivers.nav420 import Nav420Decoder, Nav420Status, NavSample, encode_nav_packet
from roverd.geodesy import from_local
from roverd.loop.navcheck import NavLimits, NavPlausibility
from roverd.sim.runner import ControllerKind, run_scenario
from roverd.sim.scenario import Scenario, load_scenario
from roverd.sim.sensors import SensorParams, measure_nav
from roverd.sim.suite import discover

ROOT = Path(__file__).resolve().parents[2]
SUITE = ROOT / "config" / "scenarios" / "suite"
ORIGIN = (math.radians(37.41), math.radians(-122.06))
GPS_PERIOD_S = 0.25  # GPS updates the INS at 4 Hz
GPS_SIGMA_M = 1.5  # per axis: about 3 m CEP-like spread
GPS_TAU_S = 30.0  # the GPS error's correlation time
GPS_JUMP_EVERY_S = 20.0
GPS_JUMP_M = 3.0  # a change of satellites in use

Forgery = Callable[[NavSample, int], NavSample]


class GpsError:
    """The part of the INS's position the GPS brings: a slowly varying error, seen only at
    each GPS update (the INS holds it between), with a jump now and then."""

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._error = np.zeros(2)
        self._held = np.zeros(2)
        self._next_update_s = 0.0
        self._next_jump_s = GPS_JUMP_EVERY_S

    def at(self, t_s: float) -> tuple[float, float]:
        while t_s >= self._next_update_s:
            keep = math.exp(-GPS_PERIOD_S / GPS_TAU_S)
            spread = GPS_SIGMA_M * math.sqrt(1.0 - keep * keep)
            self._error = keep * self._error + spread * self._rng.standard_normal(2)
            if self._next_update_s >= self._next_jump_s:
                angle = self._rng.uniform(0.0, math.tau)
                self._error += GPS_JUMP_M * np.array([math.cos(angle), math.sin(angle)])
                self._next_jump_s += GPS_JUMP_EVERY_S
            self._held = self._error.copy()
            self._next_update_s += GPS_PERIOD_S
        return float(self._held[0]), float(self._held[1])


def nav_sample(x: np.ndarray, k: int, params: SensorParams, rng: np.random.Generator,
               gps: GpsError, rate_hz: float) -> NavSample:  # fmt: skip
    """The INS's packet for the true state ``x`` at step ``k``, through encoder and decoder."""
    m = measure_nav(x, params, rng)
    gps_north, gps_east = gps.at(k / rate_hz)
    lat, lon = from_local(m.north_m + gps_north, m.east_m + gps_east, *ORIGIN)
    sample = NavSample(
        0.0, 0.0, m.heading_rad, 0.0, 0.0, m.yaw_rate_rad_s, m.v_north_m_s, m.v_east_m_s,
        0.0, lon, lat, 10.0, round(k * 1000 / rate_hz) & 0xFFFF, Nav420Status(0),
    )  # fmt: skip
    return decoded(sample)


def decoded(sample: NavSample) -> NavSample:
    """What the rover reads of ``sample``: checksum-valid and quantised as a real packet."""
    events = Nav420Decoder().decode(encode_nav_packet(sample))
    return next(e for e in events if isinstance(e, NavSample))


def honest_stream(scenario: Scenario) -> Iterator[tuple[float, NavSample]]:
    """(time, packet) of the scenario as driven in the simulator, at the scenario's rate."""
    run = run_scenario(scenario, ControllerKind.ADAPTIVE)
    tr = run.trace
    params = SensorParams(**scenario.sensor.model_dump())
    rng = np.random.default_rng(scenario.seed + 1000)
    gps = GpsError(np.random.default_rng(scenario.seed + 2000))
    states = np.column_stack(
        [tr.north_m, tr.east_m, tr.speed_m_s, tr.heading_rad, tr.yaw_rate_rad_s]
    )
    for k, x in enumerate(states):
        yield float(tr.t_s[k]), nav_sample(x, k, params, rng, gps, scenario.rate_hz)


@dataclass
class Outcome:
    samples: int = 0
    refused: int = 0
    reasons: tuple[str, ...] = ()
    heading_share: float = 0.0  # the largest heading drift / its threshold
    position_share: float = 0.0


def judge(stream: Iterator[tuple[float, NavSample]], limits: NavLimits) -> Outcome:
    """Every packet through the checker, as the rover's intake does (one a tick)."""
    check = NavPlausibility(limits)
    out = Outcome()
    reasons: list[str] = []
    for t_s, sample in stream:
        verdict = check.check(sample, 100.0 + t_s, may_reanchor=False)
        out.samples += 1
        if not verdict.accepted:
            out.refused += 1
            reasons.append(verdict.reason)
        heading, position = check.window_shares()
        out.heading_share = max(out.heading_share, heading)
        out.position_share = max(out.position_share, position)
    out.reasons = tuple(reasons[:5])
    return out


def straight_stream(seconds: float, rate_hz: float = 100.0) -> Iterator[NavSample]:
    """Honest packets of a rover driving north at 1.5 m/s (the default noise model)."""
    rng, gps = np.random.default_rng(7), GpsError(np.random.default_rng(8))
    for k in range(round(seconds * rate_hz)):
        x = np.array([1.5 * k / rate_hz, 0.0, 1.5, 0.0, 0.0])
        yield nav_sample(x, k, SensorParams(), rng, gps, rate_hz)


def heading_creep(s: NavSample, n: int) -> NavSample:
    """+0.04 rad a packet, the yaw rate untouched."""
    return replace(s, heading_rad=s.heading_rad + 0.04 * n)


def position_creep(s: NavSample, n: int) -> NavSample:
    """+9 m east a packet, the velocity untouched."""
    lat, lon = from_local(0.0, 9.0 * n, s.latitude_rad, s.longitude_rad)
    return replace(s, latitude_rad=lat, longitude_rad=lon)


@dataclass
class Caught:
    first_refusal_s: float | None
    failsafe_s: float | None
    reason: str


def forged(forgery: Forgery, limits: NavLimits, attack_s: float = 1.0) -> Caught:
    """5 s honest, then ``attack_s`` forged; when the checker refused, when the failsafe."""
    check = NavPlausibility(limits)
    period = 1.0 / 100.0
    start = round(5.0 / period)
    first = failsafe = None
    reason = ""
    for k, sample in enumerate(straight_stream(5.0 + attack_s)):
        n = k - start + 1  # forged packets so far
        t = 100.0 + k * period
        verdict = check.check(forgery(sample, n) if n > 0 else sample, t, may_reanchor=False)
        if n > 0 and not verdict.accepted and first is None:
            first, reason = n * period, verdict.reason
        if n > 0 and failsafe is None and check.fault(t):
            failsafe = n * period
    return Caught(first, failsafe, reason)


def main() -> int:
    limits = NavLimits()
    for path in discover(SUITE):
        scenario = load_scenario(path)
        try:
            outcome = judge(honest_stream(scenario), limits)
        except ImportError as err:  # the MuJoCo plant without its extra
            print(json.dumps({"scenario": scenario.name, "skipped": str(err)}))
            continue
        print(json.dumps({"scenario": scenario.name, **outcome.__dict__}))
    for name, forgery in (("heading +0.04 rad/packet", heading_creep),
                          ("position +9 m/packet", position_creep)):  # fmt: skip
        print(json.dumps({"forged": name, **forged(forgery, limits).__dict__}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
