"""What the network brings the rover in a tick: presence, ESTOP puts and commands.

:class:`GroundIntake` drains the ground link within the tick period's budget
(the rest waits in the link's bounded per-station queues, or is dropped
there, never here), hands each command to the rover and each answer back to
its station, and writes what came and what was answered to the flight log.
It decides nothing: who may command is :mod:`roverd.loop.authority`'s, what a
command does is the rover's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import structlog

from roverd.commands import Parsed
from roverd.log.flightlog import FlightRecorder
from roverd.loop.authority import Authority
from roverd.loop.logfeed import ns
from roverd.loop.ports import GroundLink
from roverd.loop.reporting import Reporter
from roverd.messages import CommandReply


class IntakeTarget(Protocol):
    """Where what the network brings goes (the rover satisfies this)."""

    authority: Authority
    link: GroundLink | None
    recorder: FlightRecorder | None
    reporter: Reporter

    @property
    def ticks(self) -> int: ...
    def emergency_stop(self, station: str, now_s: float) -> None: ...
    def handle_command(
        self, payload: bytes, now_s: float, station: str, parsed: Parsed | None = None
    ) -> CommandReply: ...


log = structlog.get_logger("roverd")

# Per tick: the loop's share of what the network may bring.
MAX_COMMANDS_PER_TICK = 16
MAX_COMMAND_BYTES_PER_TICK = 200_000  # one full path upload, or many small commands
MAX_PRESENCE_PER_TICK = 16
LOGGED_REFUSAL_BYTES = 256  # refused payloads are cut to this in the flight log
ESTOP_PUT_REPLY = b'{"accepted": true, "via": "estop key"}'


@dataclass
class IntakeBudget:
    """What one tick period may take from the network, between ticks included."""

    commands: int = MAX_COMMANDS_PER_TICK
    bytes: int = MAX_COMMAND_BYTES_PER_TICK
    presence: int = MAX_PRESENCE_PER_TICK


class GroundIntake:
    def __init__(self, rover: IntakeTarget) -> None:
        self.rover = rover
        self.budget = IntakeBudget()

    def new_period(self) -> None:
        """A tick begins: the network may bring a period's worth again."""
        self.budget = IntakeBudget()

    def drain(self, now_s: float) -> None:
        """Presence, ESTOP puts and commands, within what is left of this period's budget."""
        rover = self.rover
        link = rover.link
        if link is None:
            return
        budget = self.budget
        events = link.poll_presence(budget.presence)
        budget.presence -= len(events)
        for station, alive in events:
            rover.reporter.record(
                "/presence",
                ns(now_s),
                {"t_s": now_s, "tick": rover.ticks, "station": station, "alive": alive},
            )
            rover.authority.presence(station, alive)
            if alive:
                log.info("ground station present", station=station)
            else:
                log.warning("ground station gone", station=station)
        # the ESTOP key: a put, drained whole every tick, needs no reply and no parsing; a
        # station's puts in one tick latch and are logged once (a flood of 2,000 puts/s
        # was 20 latches and flight-log records a tick)
        for station in dict.fromkeys(link.poll_estops()):
            rover.emergency_stop(station, now_s)
            self._log_command(now_s, station, b"", ESTOP_PUT_REPLY, via="put")
        incoming_commands = (
            link.poll_commands(budget.commands, budget.bytes)
            if budget.commands > 0 and budget.bytes > 0
            else []
        )
        budget.commands -= len(incoming_commands)
        budget.bytes -= sum(len(i.payload) for i in incoming_commands)
        for incoming in incoming_commands:
            reply = rover.handle_command(incoming.payload, now_s, incoming.station, incoming.parsed)
            encoded = reply.model_dump_json(by_alias=True).encode()
            incoming.reply(encoded)
            self._log_command(
                now_s, incoming.station, incoming.payload, encoded, reply, size=incoming.size
            )
        dropped = rover.authority.expire_lease(now_s)
        if dropped:
            log.warning(dropped)

    def _log_command(
        self,
        now_s: float,
        station: str,
        payload: bytes,
        encoded: bytes,
        reply: CommandReply | None = None,
        via: str = "query",
        size: int | None = None,
    ) -> None:
        """To the flight log; a refused payload is cut to LOGGED_REFUSAL_BYTES (length kept)."""
        rover = self.rover
        if rover.recorder is None:
            return
        kept = payload
        if reply is not None and not reply.accepted and len(payload) > LOGGED_REFUSAL_BYTES:
            kept = payload[:LOGGED_REFUSAL_BYTES]
        rover.reporter.record(
            "/command",
            ns(now_s),
            {
                "t_s": now_s,
                "tick": rover.ticks,
                "station": station,
                "via": via,
                "payload": kept.decode("utf-8", "replace"),
                "payload_bytes": len(payload) if size is None else size,
                "reply": encoded.decode(),
            },
        )
