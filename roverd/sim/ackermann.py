"""Double-Ackermann geometry: road-wheel angles from the two bicycle steering angles.

Angles are positive turning right. ``front`` and ``rear`` are the bicycle
model's angles with the rear one counted as it contributes to yaw (positive
rear = the rear wheels point left, helping a right turn), as everywhere else
in roverd. The instantaneous centre of rotation then lies at lateral distance
``R = L / (tan front + tan rear)`` to the right and longitudinal position
``x0 = a - R tan front`` from the chassis centre; each wheel is turned
perpendicular to the line from that centre to its contact point.
"""

from __future__ import annotations

import math

WHEELS = ("front_left", "front_right", "rear_left", "rear_right")


def wheel_positions(wheelbase_m: float, track_m: float) -> tuple[tuple[float, float], ...]:
    """(forward, right) of each wheel's contact point from the chassis centre."""
    a, t = wheelbase_m / 2.0, track_m / 2.0
    return ((a, -t), (a, t), (-a, -t), (-a, t))


def wheel_angles(
    front_rad: float, rear_rad: float, wheelbase_m: float, track_m: float
) -> tuple[float, float, float, float]:
    """Physical road-wheel angles (right positive) of fl, fr, rl, rr."""
    positions = wheel_positions(wheelbase_m, track_m)
    curvature_sum = math.tan(front_rad) + math.tan(rear_rad)
    if abs(curvature_sum) < 1e-9:
        # no turn: parallel (crab) steering, each axle at its own angle
        return (front_rad, front_rad, -rear_rad, -rear_rad)
    radius = wheelbase_m / curvature_sum
    x0 = wheelbase_m / 2.0 - radius * math.tan(front_rad)
    fl, fr, rl, rr = (math.atan((x - x0) / (radius - y)) for x, y in positions)
    return (fl, fr, rl, rr)
