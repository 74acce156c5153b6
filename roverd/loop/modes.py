"""The rover's modes as one table-driven state machine (pure: no clock, no I/O).

DISARMED  neutral pulses; ``arm`` (if the arming checks pass) goes to HOLD.
HOLD      a controlled stop (speed 0, heading held), then neutral pulses.
MANUAL    normalised throttle and steering from the ground station.
AUTO      speed and heading commands through the controller.
PATH      onboard guidance along an uploaded path.
ESTOP     neutral pulses, latched: only ``reset`` leaves it (to DISARMED),
          and driving again needs a new ``arm``.

Failsafes send every driving mode to HOLD. The table is the whole truth: a
(mode, event) pair that is not in it is refused with the reason in
``REFUSALS`` (or a generic one), and a refused event never changes state.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from roverd.codes import Refused
from roverd.messages import Mode, RefusalCode


class Event(StrEnum):
    ARM = "arm"
    DISARM = "disarm"
    ESTOP = "estop"
    RESET = "reset"
    HOLD = "mode HOLD"
    MANUAL = "mode MANUAL"
    AUTO = "mode AUTO"
    PATH = "mode PATH"
    FAILSAFE = "failsafe"


DRIVING = (Mode.MANUAL, Mode.AUTO, Mode.PATH)
CONTROLLED = (Mode.AUTO, Mode.PATH)  # the modes the controller steers in
_TO_MODE = {
    Event.HOLD: Mode.HOLD,
    Event.MANUAL: Mode.MANUAL,
    Event.AUTO: Mode.AUTO,
    Event.PATH: Mode.PATH,
}

TRANSITIONS: dict[Mode, dict[Event, Mode]] = {
    Mode.DISARMED: {
        Event.ARM: Mode.HOLD,
        Event.DISARM: Mode.DISARMED,
        Event.ESTOP: Mode.ESTOP,
        Event.RESET: Mode.DISARMED,
        Event.FAILSAFE: Mode.DISARMED,
    },
    Mode.HOLD: {
        Event.ARM: Mode.HOLD,
        Event.DISARM: Mode.DISARMED,
        Event.ESTOP: Mode.ESTOP,
        Event.FAILSAFE: Mode.HOLD,
        **_TO_MODE,
    },
    **{
        mode: {
            Event.DISARM: Mode.DISARMED,
            Event.ESTOP: Mode.ESTOP,
            Event.FAILSAFE: Mode.HOLD,
            **_TO_MODE,
        }
        for mode in DRIVING
    },
    Mode.ESTOP: {
        Event.ESTOP: Mode.ESTOP,
        Event.RESET: Mode.DISARMED,
        Event.FAILSAFE: Mode.ESTOP,
    },
}

REFUSALS: dict[Mode, str] = {
    Mode.DISARMED: Refused(RefusalCode.NOT_ARMED, "not armed: send arm first"),
    Mode.ESTOP: Refused(RefusalCode.ESTOP_LATCHED, "e-stop latched: send reset, then arm"),
}

# Events that need the arming checks (or, for PATH, a loaded path) to pass.
GUARDED = (Event.ARM, Event.MANUAL, Event.AUTO, Event.PATH)


@dataclass(frozen=True, slots=True)
class Outcome:
    accepted: bool
    mode: Mode
    reason: str = ""


class ModeMachine:
    def __init__(self) -> None:
        self.mode = Mode.DISARMED
        self.last_transition = "start-up"

    @property
    def armed(self) -> bool:
        return self.mode not in (Mode.DISARMED, Mode.ESTOP)

    def handle(self, event: Event, *, guard_failure: str = "", why: str = "") -> Outcome:
        """Apply ``event``; ``guard_failure`` (non-empty) refuses a guarded event."""
        target = TRANSITIONS[self.mode].get(event)
        if target is None:
            reason = REFUSALS.get(self.mode) or Refused(
                RefusalCode.WRONG_MODE, f"{event} not allowed in {self.mode}"
            )
            return Outcome(False, self.mode, reason)
        if guard_failure and event in GUARDED and target is not self.mode:
            return Outcome(False, self.mode, guard_failure)
        if target is not self.mode:
            self.last_transition = f"{self.mode} -> {target} on {event}" + (
                f": {why}" if why else ""
            )
            self.mode = target
        return Outcome(True, self.mode, why)
