"""How much inner-loop lag the line-of-sight guidance tolerates: a 2 m offset, a lagged rover.

Method: the guidance (the shipped ``[guidance]`` and ``[controller.reference]``)
drives a kinematic rover on a straight line, starting 2 m to its right at a
constant speed. The rover's yaw rate follows the heading reference's rate (plus
2 x its heading error) through a transport delay and a first-order lag: an inner
loop that tracks its reference late. Printed: when the rover is on the line for
good (within 0.1 m), and how far it swings past it. No plant, no noise: the
guidance's own margin.

    python -m tools.dev.guidance_lag
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from roverd.control.guidance import LineOfSightFollower, Path
from roverd.control.params import GuidanceConfig, ReferenceConfig
from roverd.control.reference import HeadingReference
from roverd.control.types import VehicleState

DT = 0.01
LAGS = ((0.05, 0.0), (0.2, 0.05), (0.3, 0.1), (0.5, 0.1), (0.8, 0.2))  # (lag s, delay s)
SPEEDS = (0.8, 1.5, 2.5)


def offset_run(
    lag_s: float, delay_s: float, speed_m_s: float, offset_m: float = 2.0, seconds: float = 25.0
) -> tuple[float, float]:
    """(time onto the line for good [s], overshoot past it [m]) of one run."""
    reference = ReferenceConfig()
    line = Path(np.array([[0.0, 0.0], [200.0, 0.0]]), np.array([speed_m_s]))
    follower = LineOfSightFollower(line, GuidanceConfig(), reference)
    ref = HeadingReference(reference)
    heading = rate = north = 0.0
    east = offset_m
    late: deque[float] = deque([0.0] * (round(delay_s / DT) + 1))
    cross = np.empty(round(seconds / DT))
    for k in range(len(cross)):
        cmd = follower.follow(VehicleState(speed_m_s, heading, rate, north, east), DT)
        ref.advance(cmd.heading_rad, DT)
        late.append(ref.yaw_rate_rad_s + 2.0 * (ref.heading_rad - heading))
        rate += (late.popleft() - rate) * DT / lag_s
        heading += rate * DT
        north += speed_m_s * math.cos(heading) * DT
        east += speed_m_s * math.sin(heading) * DT
        cross[k] = east
    off = np.flatnonzero(np.abs(cross) > 0.1)
    on_line_s = (off[-1] + 1) * DT if len(off) else 0.0
    return on_line_s, max(0.0, float(-cross.min()))


def main() -> int:
    print("speed m/s | inner lag + delay s | onto the line s | overshoot m")
    for speed in SPEEDS:
        for lag, delay in LAGS:
            on_line, overshoot = offset_run(lag, delay, speed)
            row = f"{speed:9.1f} | {lag:.2f} + {delay:.2f}         | {on_line:15.1f}"
            print(f"{row} | {overshoot:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
