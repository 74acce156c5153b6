"""What HOLD means, shared by the daemon (roverd/loop/rover.py) and the lockstep simulator.

A path ends in HOLD: once the follower has passed the path's end and the
rover is slower than :data:`PATH_DONE_SPEED_M_S`, the mode becomes HOLD. In
HOLD the controller is asked for zero speed at the heading held on entry
until the speed has stayed below ``stop_speed_m_s`` for ``settle_s``; from
then on the outputs are neutral (throttle zero, steering centred) and the
controller is no longer stepped, so nothing it integrates at standstill can
move the rover. Pure: no clock, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

PATH_DONE_SPEED_M_S: Final = 0.1


def path_complete(finished: bool, speed_m_s: float) -> bool:
    """PATH hands over to HOLD: the follower is past the end and the rover nearly stopped."""
    return finished and abs(speed_m_s) < PATH_DONE_SPEED_M_S


@dataclass
class HoldLatch:
    """Decides, tick by tick in HOLD, whether the rover has stopped (then: neutral)."""

    stop_speed_m_s: float
    settle_s: float
    heading_rad: float = 0.0
    slow_since_s: float | None = None
    stopped: bool = True

    def enter(self, heading_rad: float, stopped: bool = False) -> None:
        """HOLD begins: hold this heading. ``stopped``: the rover is known to be at rest
        already (armed at a standstill), so neutral at once and nothing to brake; else
        not yet known to be stopped."""
        self.heading_rad = heading_rad
        self.slow_since_s = None
        self.stopped = stopped

    def update(self, speed_m_s: float, now_s: float) -> bool:
        """True once stopped (write neutral); False while the controller must brake."""
        if self.stopped:
            return True
        if abs(speed_m_s) < self.stop_speed_m_s:
            if self.slow_since_s is None:
                self.slow_since_s = now_s
            if now_s - self.slow_since_s >= self.settle_s:
                self.stopped = True
                return True
        else:
            self.slow_since_s = None
        return False
