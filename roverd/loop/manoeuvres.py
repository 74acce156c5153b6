"""The identification manoeuvres (paper section 5.1): scripted throttle and steering.

Apart from ``roverd.sim.sysid`` (which re-exports them) so that the daemon, which flies
them, does not import the fitting's scipy: 20 MB of OpenBLAS and its threads in a
real-time process that never fits anything.
"""

from __future__ import annotations

from collections.abc import Sequence


def _doublets(
    level: float, amplitude: float, half_periods_s: Sequence[float], rest_s: float
) -> list[tuple[float, float]]:
    """(seconds, value): +amplitude then -amplitude about ``level`` for each half-period."""
    out = []
    for half in half_periods_s:
        out += [(half, level + amplitude), (half, level - amplitude), (rest_s, level)]
    return out


# Manoeuvres: (seconds, throttle, steering normalised to the steering limit). Section
# 5.1's steps (the gains and the dominant damping), then doublets of 0.25 to 2 s
# half-period: a step holds little about a 0.1 s actuator lag at 100 Hz (a few
# samples after each edge), a doublet of a half-period near the lag puts energy
# where the lag shows, and returns the rover to where it was.
MANOEUVRES: dict[str, list[tuple[float, float, float]]] = {
    "throttle-steps": [(8.0, th, 0.0) for th in (0.2, 0.5, 0.3, 0.7, 0.1, 0.4)]
    + [(s, th, 0.0) for s, th in _doublets(0.4, 0.2, (0.25, 0.5, 1.0, 2.0), 3.0)]
    + [(4.0, 0.0, 0.0)],
    "steering-steps": [(5.0, 0.35, 0.0)]
    + [(10.0, 0.35, st) for st in (0.22, -0.22, 0.33, -0.11, 0.0, 0.27)]
    + [(5.0, 0.35, 0.0)]
    + [(s, 0.35, st) for s, st in _doublets(0.0, 0.25, (0.25, 0.5, 1.0, 2.0), 3.0)]
    + [(4.0, 0.0, 0.0)],
}


def manoeuvre_setpoint(name: str, elapsed_s: float) -> tuple[float, float] | None:
    """(throttle, steer) of the manoeuvre ``elapsed_s`` after its start; None when done."""
    t = 0.0
    for seconds, throttle, steer in MANOEUVRES[name]:
        t += seconds
        if elapsed_s < t:
            return throttle, steer
    return None


def manoeuvre_duration(name: str) -> float:
    return sum(seconds for seconds, _, _ in MANOEUVRES[name])
