"""Uncommanded motion: a rover that moves while its outputs tell it to stand still.

Shared by the daemon (``roverd.loop.rover``) and the lockstep simulator. When the
outputs say stand still (DISARMED, ESTOP, or HOLD once it has stopped: neutral
throttle), a healthy rover coasts down: its speed and yaw rate decay at least as
fast as an exponential with a generous time constant from where they were when the
standing still began. Beyond that envelope, plus a tolerance for noise, for
``time_s`` on end, something drives it that the outputs do not: a throttle stuck at a
value, a drive that ignores neutral, a slope. That is a fault: ArduPilot Rover's
"failsafe on uncommanded motion". Once raised it stays until :meth:`MotionWatch.clear`
(the operator's ``reset``). Pure: no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from roverd.codes import Failsafe
from roverd.messages import FailsafeCode

# the start of the failsafe's reason (its code: FailsafeCode.UNCOMMANDED_MOTION)
UNCOMMANDED_MOTION = "uncommanded motion"


@dataclass
class MotionWatch:
    speed_m_s: float  # allowed above the coast-down envelope
    yaw_rate_rad_s: float
    time_s: float  # beyond the envelope this long on end: the fault
    coast_s: float  # the envelope's time constant
    _since_s: float | None = None  # when standing still began (None: not standing)
    _speed0: float = 0.0
    _yaw0: float = 0.0
    _beyond_since_s: float | None = None
    fault: str = ""  # latched: why, with the figures

    def update(self, standing: bool, speed_m_s: float, yaw_rate_rad_s: float, now_s: float) -> str:
        """The latched fault ('' while there is none) after this tick's measurement."""
        if self.fault or not standing:
            if not standing:
                self._since_s = self._beyond_since_s = None
            return self.fault
        if self._since_s is None:
            self._since_s = now_s
            self._speed0, self._yaw0 = abs(speed_m_s), abs(yaw_rate_rad_s)
        decay = math.exp(-(now_s - self._since_s) / self.coast_s)
        speed_limit = self._speed0 * decay + self.speed_m_s
        yaw_limit = self._yaw0 * decay + self.yaw_rate_rad_s
        if abs(speed_m_s) <= speed_limit and abs(yaw_rate_rad_s) <= yaw_limit:
            self._beyond_since_s = None
            return ""
        if self._beyond_since_s is None:
            self._beyond_since_s = now_s
        if now_s - self._beyond_since_s >= self.time_s:
            self.fault = Failsafe(
                FailsafeCode.UNCOMMANDED_MOTION,
                f"{UNCOMMANDED_MOTION}: {abs(speed_m_s):.2f} m/s, {abs(yaw_rate_rad_s):.2f} rad/s "
                f"while standing still (limits {speed_limit:.2f} m/s, {yaw_limit:.2f} rad/s)",
            )
        return self.fault

    def clear(self) -> None:
        """The operator's reset: watch afresh from the next tick."""
        self.fault = ""
        self._since_s = self._beyond_since_s = None
