"""What an operator's command does: admission, then one action on the rover, then the reply.

:class:`CommandDispatch` is owned by the :class:`~roverd.loop.rover.Rover` and called
on the loop thread, by :class:`~roverd.loop.intake.GroundIntake` through
``Rover.handle_command`` and ``Rover.emergency_stop``, at the point of the tick
(or of the wait between ticks) where the ground link is drained. Who may
command is :mod:`roverd.loop.authority`'s; parsing is :mod:`roverd.commands`'.
What is decided here: counting and logging a refusal, setting the drive and
manual setpoints the next tick acts on, starting a manoeuvre, switching
adaptation, taking a path, and asking the rover for a mode change (the mode
table and its guards stay the rover's, with the tick's own transitions).

ESTOP is never refused: on the estop key it goes straight to the transition,
and as a command the authority admits it before any rate limit or control
check.
"""

from __future__ import annotations

from typing import Any, Protocol

import structlog

from roverd.codes import Refused
from roverd.commands import Parsed, PreparedPath, prepare_path
from roverd.config import RoverConfig
from roverd.control.adaptive import AdaptiveController
from roverd.control.guidance import Path
from roverd.control.types import Command
from roverd.loop.authority import Authority, Refusal
from roverd.loop.modes import DRIVING, Event
from roverd.loop.snapshot import Counters
from roverd.messages import (
    Adapt,
    Arm,
    CommandReply,
    CommandRequest,
    Disarm,
    Drive,
    EStop,
    Heartbeat,
    Manual,
    Mode,
    PathUpload,
    RefusalCode,
    Release,
    Reset,
    SetMode,
    Sysid,
    Take,
)


class DispatchTarget(Protocol):
    """What a command may read and set on the rover (the rover satisfies this); the next
    tick reads what it leaves."""

    cfg: RoverConfig
    authority: Authority
    controller: AdaptiveController
    counters: Counters
    last_operator_s: float
    drive_setpoint: Command
    manual_setpoint: tuple[float, float]
    manoeuvre: str | None
    manoeuvre_start_s: float
    prepared: PreparedPath | None
    path_id: int
    path_points: list[tuple[float, float, float]]
    lookahead_m: float

    @property
    def mode(self) -> Mode: ...
    @property
    def path(self) -> Path | None: ...
    def transition(self, event: Event, now_s: float, why: str = "") -> tuple[bool, str]: ...
    def log_throttled(self, event: str, now_s: float, **fields: Any) -> None: ...


log = structlog.get_logger("roverd")


class CommandDispatch:
    """The command path of one rover: its state is the rover's, read by the next tick."""

    def __init__(self, rover: DispatchTarget) -> None:
        self.rover = rover

    def emergency_stop(self, station: str, now_s: float) -> None:
        """ESTOP from any operator's key: always, whatever the mode, whoever is in control."""
        rover = self.rover
        if rover.mode is not Mode.ESTOP:
            rover.transition(Event.ESTOP, now_s, why=f"by {station} (estop key)")

    def handle_command(
        self, payload: bytes, now_s: float, station: str, parsed: Parsed | None = None
    ) -> CommandReply:
        """A command that came on ``station``'s key (the name its session authenticated);
        ``parsed``: as the link parsed it off the loop's thread (None: parsed here)."""
        rover = self.rover
        counters = rover.counters
        admission = rover.authority.admit(station, payload, now_s, parsed)
        request = admission.request
        if request is None:
            if admission.refusal is Refusal.RATE_LIMITED:
                counters.commands_rate_limited += 1
            elif admission.refusal is Refusal.INVALID:
                counters.commands_invalid += 1
            else:
                counters.commands_refused += 1
            rover.log_throttled("command refused", now_s, reason=admission.reason, station=station)
            return self._reply(False, admission.reason, admission.seq)
        prepared = parsed.path if parsed is not None and parsed.request is request else None
        accepted, reason = self._dispatch(request, station, now_s, prepared)
        if accepted:
            counters.commands_accepted += 1
        else:
            counters.commands_refused += 1
            rover.log_throttled(
                "command refused",
                now_s,
                reason=reason,
                station=station,
                command=request.command.type,
            )
        return self._reply(accepted, reason, request.seq)

    def _reply(self, accepted: bool, reason: str, seq: int) -> CommandReply:
        return CommandReply(
            accepted=accepted,
            reason=reason,
            # made with its reason (roverd.codes); every refusal the rover makes has one
            code=None if accepted else getattr(reason, "code", None),
            mode=self.rover.mode,
            seq=seq,
            controller=self.rover.authority.controller,
        )

    def _dispatch(
        self, request: CommandRequest, station: str, now_s: float, prepared: PreparedPath | None
    ) -> tuple[bool, str]:
        cmd = request.command
        if isinstance(cmd, Heartbeat):
            self.rover.last_operator_s = now_s
            return True, ""
        if isinstance(cmd, Take):
            return self._take(station, now_s)
        if isinstance(cmd, Release):
            return self._release(station, now_s)
        if isinstance(cmd, Drive):
            return self._setpoint(Mode.AUTO, now_s, drive=Command(cmd.speed_m_s, cmd.heading_rad))
        if isinstance(cmd, Manual):
            if self.rover.manoeuvre is not None:
                log.info(
                    "sysid manoeuvre aborted by a manual command", manoeuvre=self.rover.manoeuvre
                )
                self.rover.manoeuvre = None
            return self._setpoint(Mode.MANUAL, now_s, manual=(cmd.throttle, cmd.steer))
        if isinstance(cmd, Sysid):
            return self._start_manoeuvre(cmd.manoeuvre, now_s)
        if isinstance(cmd, Adapt):
            return self._adapt(cmd.action)
        if isinstance(cmd, PathUpload):
            return self._upload_path(cmd, prepared)
        event = self._event_for(cmd)
        return self.rover.transition(event, now_s, why=f"by {station}")

    def _take(self, station: str, now_s: float) -> tuple[bool, str]:
        authority = self.rover.authority
        before = authority.controller
        accepted, reason = authority.take(station, now_s)
        if accepted and before != station:
            log.info("control taken", station=station, previous=before)
        return accepted, reason

    def _release(self, station: str, now_s: float) -> tuple[bool, str]:
        rover = self.rover
        accepted, reason = rover.authority.release(station)
        if accepted:
            log.info("control released", station=station)
            if rover.mode in DRIVING:
                rover.transition(Event.HOLD, now_s, why=f"control released by {station}")
        return accepted, reason

    @staticmethod
    def _event_for(cmd: Arm | Disarm | EStop | Reset | SetMode) -> Event:
        if isinstance(cmd, SetMode):
            return Event(f"mode {cmd.mode}")
        return {Arm: Event.ARM, Disarm: Event.DISARM, EStop: Event.ESTOP, Reset: Event.RESET}[
            type(cmd)
        ]

    def _setpoint(
        self,
        mode: Mode,
        now_s: float,
        *,
        drive: Command | None = None,
        manual: tuple[float, float] | None = None,
    ) -> tuple[bool, str]:
        rover = self.rover
        if rover.mode is not mode:
            return (
                False,
                Refused(
                    RefusalCode.WRONG_MODE,
                    f"{'drive' if drive else 'manual'} needs mode {mode}; mode is {rover.mode}",
                ),
            )
        rover.last_operator_s = now_s
        if drive is not None:
            rover.drive_setpoint = drive
        if manual is not None:
            rover.manual_setpoint = manual
        return True, ""

    def _start_manoeuvre(self, name: str, now_s: float) -> tuple[bool, str]:
        rover = self.rover
        if rover.mode is not Mode.MANUAL:
            return False, Refused(
                RefusalCode.WRONG_MODE, f"sysid needs mode MANUAL; mode is {rover.mode}"
            )
        rover.manoeuvre, rover.manoeuvre_start_s = name, now_s
        rover.last_operator_s = now_s
        log.info("sysid manoeuvre started", manoeuvre=name)
        return True, ""

    def _adapt(self, action: str) -> tuple[bool, str]:
        controller = self.rover.controller
        if action == "reset":
            controller.reset_adaptation()
        else:
            controller.set_adaptation(action == "on")
        log.info("adaptation", action=action)
        return True, ""

    def _upload_path(self, cmd: PathUpload, prepared: PreparedPath | None) -> tuple[bool, str]:
        """Take a path for PATH. ``prepared``: as the link prepared it with the command's
        parse; a command the link did not parse (a test's, a replay's) is prepared here."""
        rover = self.rover
        if rover.mode is Mode.PATH:
            return False, Refused(
                RefusalCode.PATH_IN_USE,
                "cannot replace the path while following it: send mode HOLD first",
            )
        guidance = rover.cfg.guidance
        if prepared is None:
            prepared = prepare_path(cmd, guidance, rover.cfg.controller.reference)
        path = prepared.path
        if path is None:
            return False, prepared.refusal
        rover.prepared, rover.lookahead_m = prepared, cmd.lookahead_m
        rover.path_points, rover.path_id = cmd.points, rover.path_id + 1
        log.info(
            "path uploaded",
            points=len(cmd.points),
            length_m=round(path.length_m, 1),
            guidance=str(guidance.law),
        )
        return True, ""
