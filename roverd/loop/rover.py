"""One tick of the rover: drain inputs, run the modes and the controller, write pulses.

:class:`Rover` holds no thread and no clock: ``tick(now_s)`` is called by the
loop (``roverd/daemon.py``) at the fixed rate, or by a test with a fake clock.
Devices and the ground link are passed in (``roverd/loop/ports.py``), so tests
run the same code against fakes. What an operator's command does is
``roverd/loop/dispatch.py``'s; the setpoints it leaves here are what the tick reads.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Literal

import structlog

from roverd.codes import Failsafe, Refused
from roverd.commands import Parsed, PreparedPath
from roverd.config import RoverConfig
from roverd.control.adaptive import AdaptiveController
from roverd.control.allocation import Allocator
from roverd.control.guidance import Path, PathFollower
from roverd.control.mathutil import all_finite
from roverd.control.mission import MissionClock
from roverd.control.types import NEUTRAL, ActuatorOutputs, Command, Diagnostics, VehicleState
from roverd.log.flightlog import FlightRecorder
from roverd.loop.authority import Authority
from roverd.loop.devices import calibrations, pulse_targets
from roverd.loop.dispatch import CommandDispatch
from roverd.loop.hold import HoldLatch, path_complete
from roverd.loop.intake import GroundIntake
from roverd.loop.manoeuvres import manoeuvre_setpoint
from roverd.loop.modes import CONTROLLED, DRIVING, Event, ModeMachine
from roverd.loop.motionwatch import MotionWatch
from roverd.loop.navcheck import NavPlausibility
from roverd.loop.navintake import NavIntake
from roverd.loop.ports import GroundLink, NavSource, ServoSink
from roverd.loop.reporting import Reporter
from roverd.loop.snapshot import Counters
from roverd.loop.timing import Scheduler
from roverd.messages import (
    CommandReply,
    FailsafeCode,
    Mode,
    RefusalCode,
    Status,
    Telemetry,
)

log = structlog.get_logger("roverd")

HELD_PREFIX = "in HOLD after: "  # a failsafe's reason once its cause has cleared
LOG_REPEAT_S = 1.0


class Rover:
    def __init__(
        self,
        cfg: RoverConfig,
        nav: NavSource,
        servo: ServoSink,
        link: GroundLink | None,
        scheduler: Scheduler | None = None,
        recorder: FlightRecorder | None = None,
        clock_s: Callable[[], float] | None = None,
    ) -> None:
        self.cfg = cfg
        self._nav = nav
        self.servo = servo
        self.link = link
        self.scheduler = scheduler
        self.recorder = recorder
        # read once a tick, right after the servo write, for the sample's age at actuation;
        # without it (tests, replay) the tick's own time stands in
        self._clock_s = clock_s
        self.controller = AdaptiveController(cfg.controller)
        self.manual_allocator = Allocator(cfg.controller.actuators)
        self.modes = ModeMachine()
        self.cals = calibrations(cfg.maestro)
        self.authority = Authority(cfg.failsafe, cfg.security)
        self.counters = Counters()
        self.nav_intake = NavIntake(cfg.nav420, nav, self._nav_sample_refused)
        self.failsafes: list[str] = []
        self._held_by: list[str] = []  # the failsafe reasons of the HOLD we are in
        self.intake = GroundIntake(self)
        self._last_tick_s: float | None = None
        self.last_operator_s = -math.inf
        self.drive_setpoint = Command(0.0, 0.0)
        self.manual_setpoint = (0.0, 0.0)
        self.manoeuvre: str | None = None
        self.manoeuvre_start_s = 0.0
        self.hold = HoldLatch(cfg.failsafe.hold_stop_speed_m_s, cfg.failsafe.hold_settle_s)
        fs = cfg.failsafe
        self.motion = MotionWatch(
            fs.uncommanded_speed_m_s, fs.uncommanded_yaw_rate_rad_s, fs.uncommanded_time_s,
            fs.uncommanded_coast_s,
        )  # fmt: skip
        self.prepared: PreparedPath | None = None  # the path uploaded, made ready to drive
        self.mission_clock: MissionClock | None = None  # the followed path's
        self.lookahead_m = 2.0
        self.path_id = 0  # 1 for the first path accepted, then 2, ...
        self.path_points: list[tuple[float, float, float]] = []  # as uploaded
        self.follower: PathFollower | None = None
        self.outputs = NEUTRAL
        self.targets: dict[int, int] = {}
        self.diagnostics = Diagnostics()
        self.command = Command(0.0, 0.0)
        self._ticks = 0
        self._servo_connected = False
        self.reporter = Reporter(self)
        self.dispatch = CommandDispatch(self)
        self._last_logged: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    # -- the tick ------------------------------------------------------------------------

    def tick(self, now_s: float) -> None:
        dt = 0.0 if self._last_tick_s is None else now_s - self._last_tick_s
        self._last_tick_s = now_s
        # one reading of the servo link per tick, so every decision in it agrees (and replays)
        self._servo_connected = self.servo.connected
        self.nav_intake.read(now_s, disarmed=self.modes.mode in (Mode.DISARMED, Mode.ESTOP))
        self.intake.new_period()
        self.intake.drain(now_s)
        self._apply_failsafes(now_s)
        outputs = self._control(now_s, dt)
        self._write_servos(outputs, now_s)
        self._note_actuation(now_s)
        self.reporter.after_tick(now_s, dt)
        self._ticks += 1

    def between_ticks(self, now_s: float) -> None:
        """Answer the commands that came in since the tick (called by the loop while it waits).

        Their effects reach the servos at the next tick, as before; what this saves is the
        reply's wait for that tick.
        """
        self.intake.drain(now_s)

    @property
    def nav(self) -> NavSource:
        return self._nav

    @nav.setter
    def nav(self, source: NavSource) -> None:
        self._nav = self.nav_intake.source = source

    @property
    def origin(self) -> tuple[float, float] | None:
        """The local frame's origin (latitude, longitude) [rad], once known."""
        return self.nav_intake.origin

    @property
    def origin_source(self) -> Literal["config", "first fix"]:
        return self.nav_intake.origin_source

    @property
    def state(self) -> VehicleState | None:
        """The state from this tick's navigation, None while it is not trusted."""
        return self.nav_intake.state

    @property
    def nav_fault(self) -> str:
        """Why the navigation is not trusted this tick ('' when it is)."""
        return self.nav_intake.fault

    @property
    def navcheck(self) -> NavPlausibility:
        return self.nav_intake.navcheck

    @property
    def samples_in_tick(self) -> int:
        return self.nav_intake.samples_in_tick

    @property
    def mode(self) -> Mode:
        return self.modes.mode

    @property
    def path(self) -> Path | None:
        """The path uploaded, as driven (None before one is taken)."""
        return self.prepared.path if self.prepared is not None else None

    @property
    def ticks(self) -> int:
        """Ticks completed so far."""
        return self._ticks

    @property
    def servo_connected(self) -> bool:
        """The servo link as this tick read it (once, at its start)."""
        return self._servo_connected

    def telemetry(self, now_s: float) -> Telemetry:
        return self.reporter.telemetry(now_s)

    def status(self, now_s: float) -> Status:
        return self.reporter.status(now_s)

    # -- inputs --------------------------------------------------------------------------

    def _note_actuation(self, now_s: float) -> None:
        """The age, at the servo write, of the sample the controller acted on."""
        arrival_s = self.nav_intake.arrival_s
        if self.nav_intake.state is None or not math.isfinite(arrival_s):
            self.reporter.sample_age(None)
            return
        actuated_s = self._clock_s() if self._clock_s is not None else now_s
        self.reporter.sample_age(max(0.0, actuated_s - arrival_s))

    def _nav_sample_refused(self, reason: str, now_s: float) -> None:
        self.counters.nav_samples_refused += 1
        self.log_throttled("nav420 sample refused", now_s, reason=reason)

    # -- commands (what each does: roverd/loop/dispatch.py) ----------------------------------

    def emergency_stop(self, station: str, now_s: float) -> None:
        """ESTOP from any operator's key: always, whatever the mode, whoever is in control."""
        self.dispatch.emergency_stop(station, now_s)

    def handle_command(
        self, payload: bytes, now_s: float, station: str, parsed: Parsed | None = None
    ) -> CommandReply:
        """A command that came on ``station``'s key (the name its session authenticated);
        ``parsed``: as the link already parsed it (None: parsed here)."""
        return self.dispatch.handle_command(payload, now_s, station, parsed)

    def arming_failure(self) -> str:
        if self.nav_fault:
            return Refused(RefusalCode.ARMING_CHECKS, f"cannot arm: {self.nav_fault}")
        if not self._servo_connected:
            return Refused(RefusalCode.ARMING_CHECKS, "cannot arm: maestro not connected")
        return ""

    def _guard(self, event: Event) -> str:
        if event is Event.ARM:
            return self.arming_failure()
        if event in (Event.AUTO, Event.PATH) and self.nav_fault:
            return Refused(
                RefusalCode.NEEDS_NAVIGATION, f"{event} needs navigation: {self.nav_fault}"
            )
        if event is Event.PATH and self.path is None:
            return Refused(RefusalCode.NO_PATH, "no path uploaded")
        if event is Event.MANUAL and not self._servo_connected:
            return Refused(RefusalCode.MAESTRO_NOT_CONNECTED, "maestro not connected")
        return ""

    def transition(self, event: Event, now_s: float, why: str = "") -> tuple[bool, str]:
        """Ask the mode table for ``event`` (guards checked here); enter the new mode if any."""
        before = self.mode
        outcome = self.modes.handle(event, guard_failure=self._guard(event), why=why)
        if outcome.accepted and event is Event.RESET:
            self.motion.clear()  # the operator has seen it: watch afresh (throttle pulses back)
        if outcome.accepted and self.mode is not before:
            self._held_by = []
            self._enter(self.mode, now_s, before)
            log.info("mode", transition=self.modes.last_transition)
        return outcome.accepted, "" if outcome.accepted else outcome.reason

    def _enter(self, mode: Mode, now_s: float, before: Mode) -> None:
        self.manoeuvre = None  # any mode change ends an identification manoeuvre
        state = self.state
        heading = state.heading_rad if state else 0.0
        self.last_operator_s = now_s
        if mode is Mode.HOLD:
            self._enter_hold(state, heading, before)
        elif mode is Mode.AUTO:
            self.drive_setpoint = Command(0.0, heading)
        elif mode is Mode.MANUAL:
            self.manual_setpoint = (0.0, 0.0)
            self.manual_allocator.reset(self.outputs)
        elif mode is Mode.PATH and self.prepared is not None:
            # made with the upload, off this thread: a long path's took seconds
            self.follower, self.mission_clock = self.prepared.follower, self.prepared.clock
            if self.follower is not None:
                self.follower.reset()
        if mode in CONTROLLED:
            self.controller.reset(state)

    def _enter_hold(self, state: VehicleState | None, heading: float, before: Mode) -> None:
        """HOLD from a drive brakes on that drive's references. From any other mode the
        controller last ran before a disarm, an ESTOP or MANUAL driving: its references
        are those of a drive that ended, and stepping them would drive the rover on (arming
        after an ESTOP did, 0.7 m on the HIL), so they start at the rover as it is; and a
        rover at rest there has nothing to brake: neutral at once."""
        if before in CONTROLLED:
            self.hold.enter(heading)
            return
        self.controller.reset(state)
        at_rest = state is not None and abs(state.speed_m_s) < self.hold.stop_speed_m_s
        self.hold.enter(heading, stopped=at_rest)

    # -- failsafes -----------------------------------------------------------------------

    def _current_failsafes(self, now_s: float) -> list[str]:
        reasons: list[str] = []
        if self.nav_fault:
            reasons.append(self.nav_fault)
        if not self._servo_connected:
            reasons.append(Failsafe(FailsafeCode.MAESTRO_LINK_DOWN, "maestro: link down"))
        if self.mode in (Mode.MANUAL, Mode.AUTO):
            silence = now_s - self.last_operator_s
            if silence > self.cfg.failsafe.command_timeout_s:
                reasons.append(
                    Failsafe(
                        FailsafeCode.COMMAND_STREAM_STALE,
                        f"command stream stale: nothing from an operator for {silence:.2f} s",
                    )
                )
        if self.link is not None and not self.authority.stations.any_present(
            now_s, self.cfg.failsafe.station_timeout_s
        ):
            reasons.append(Failsafe(FailsafeCode.GROUND_STATION_LOST, "ground station lost"))
        if self.mode in DRIVING and self.link is not None and self.authority.controller is None:
            reasons.append(Failsafe(FailsafeCode.NOBODY_IN_CONTROL, "nobody in control"))
        if self.controller.adaptation_fault:
            reasons.append(
                Failsafe(
                    FailsafeCode.ADAPTATION_OFF,
                    f"adaptation off: {self.controller.adaptation_fault}",
                )
            )
        if self.motion.fault:
            reasons.append(self.motion.fault)
        return reasons

    @property
    def standing_still(self) -> bool:
        """The outputs say stand still: DISARMED, ESTOP, or HOLD once stopped (neutral)."""
        mode = self.mode
        return mode in (Mode.DISARMED, Mode.ESTOP) or (mode is Mode.HOLD and self.hold.stopped)

    def _watch_motion(self, now_s: float) -> None:
        """Uncommanded motion (``roverd.loop.motionwatch``) under last tick's outputs: an
        ESTOP, and no throttle pulses until ``reset``, so that the drives' own
        loss-of-signal failsafe stops them."""
        if not self.cfg.failsafe.uncommanded_motion or self.motion.fault:
            return
        state = self.state
        if state is None:
            return
        if self.motion.update(self.standing_still, state.speed_m_s, state.yaw_rate_rad_s, now_s):
            self.counters.failsafes += 1
            self.reporter.failsafe([self.motion.fault])
            log.error("failsafe", reasons=[self.motion.fault], mode=str(self.mode))
            self.transition(Event.ESTOP, now_s, why=self.motion.fault)

    def _apply_failsafes(self, now_s: float) -> None:
        self._watch_motion(now_s)
        reasons = self._current_failsafes(now_s)
        stopping = [r for r in reasons if not r.startswith("adaptation off")]
        if self.mode in DRIVING and stopping:
            self.counters.failsafes += 1
            self.reporter.failsafe(stopping)
            log.warning("failsafe", reasons=stopping, mode=str(self.mode))
            self.transition(Event.FAILSAFE, now_s, why="; ".join(stopping))
            # what sent the rover to HOLD stays reported until the next mode change,
            # even once the cause has gone (a command-timeout HOLD has no cause left in HOLD)
            self._held_by = stopping
        # (marked, so that a reader can tell the cause that is gone from one still there)
        # (by code: a cause still there with new figures is the same cause, not a second one)
        # (never raising in the tick: a reason without a code, a bug, fails the report instead)
        active = {getattr(r, "code", r) for r in reasons}
        self.failsafes = reasons + [
            Failsafe(r.code, f"{HELD_PREFIX}{r}", held=True) if isinstance(r, Failsafe) else r
            for r in self._held_by
            if getattr(r, "code", r) not in active
        ]

    # -- control -------------------------------------------------------------------------

    def _control(self, now_s: float, dt: float) -> ActuatorOutputs:
        mode, state = self.mode, self.state
        if mode in (Mode.DISARMED, Mode.ESTOP):
            self.command = Command(0.0, state.heading_rad if state else 0.0)
            return NEUTRAL
        if state is None:
            return NEUTRAL  # no trusted navigation: throttle neutral, steering centred
        if mode is Mode.MANUAL:
            return self._manual_outputs(now_s, dt)
        if mode is Mode.HOLD:
            return self._hold(state, now_s, dt)
        if mode is Mode.AUTO:
            return self._controlled(state, self.drive_setpoint, dt)
        return self._follow_path(state, now_s, dt)

    def _controlled(self, state: VehicleState, command: Command, dt: float) -> ActuatorOutputs:
        if self.nav_intake.refused_newest:
            # The newest sample was refused: the state is the last accepted one. The
            # controller has no hook to freeze adaptation alone (adaptation off also drops
            # the network's output), so it is not stepped at all: the outputs of the last
            # tick are held, and neither the weights nor the integrators nor the references
            # learn from this tick. Refusals that go on are the failsafe (navcheck.fault).
            return self.outputs
        self.command = command
        result = self.controller.step(state, command, dt if dt > 0 else 1.0 / self.cfg.rate_hz)
        self.diagnostics = result.diagnostics
        return result.outputs

    def _manual_outputs(self, now_s: float, dt: float) -> ActuatorOutputs:
        throttle, steer = self.manual_setpoint
        if self.manoeuvre is not None:
            scripted = manoeuvre_setpoint(self.manoeuvre, now_s - self.manoeuvre_start_s)
            if scripted is None:
                log.info("sysid manoeuvre done", manoeuvre=self.manoeuvre)
                self.manoeuvre = None
                self.manual_setpoint = (0.0, 0.0)
                throttle, steer = self.manual_setpoint
            else:
                throttle, steer = scripted
        act = self.cfg.controller.actuators
        alloc = self.manual_allocator.allocate(
            throttle * act.throttle_limit, steer * act.steer_limit_rad, max(dt, 1e-3)
        )
        return alloc.outputs

    @property
    def hold_stopped(self) -> bool:
        """In HOLD, the rover has come to rest (outputs neutral); False in any other mode
        (the latch itself keeps its last word outside HOLD)."""
        return self.mode is Mode.HOLD and self.hold.stopped

    def _hold(self, state: VehicleState, now_s: float, dt: float) -> ActuatorOutputs:
        was_stopped = self.hold.stopped
        if self.hold.update(state.speed_m_s, now_s):
            if not was_stopped:
                log.info("hold: stopped")
            return NEUTRAL
        return self._controlled(state, Command(0.0, self.hold.heading_rad), dt)

    def _follow_path(self, state: VehicleState, now_s: float, dt: float) -> ActuatorOutputs:
        follower = self.follower
        if follower is None:
            self.transition(Event.HOLD, now_s, why="no path")
            return NEUTRAL
        command = follower.follow(state, dt)
        if path_complete(follower.finished, state.speed_m_s):
            self.transition(Event.HOLD, now_s, why="path complete")
        return self._controlled(state, command, dt)

    # -- outputs -------------------------------------------------------------------------

    def _write_servos(self, outputs: ActuatorOutputs, now_s: float) -> None:
        if not all_finite(*outputs.as_tuple()):
            self.counters.nonfinite_outputs += 1
            outputs = NEUTRAL
        self.outputs = outputs
        self.targets = pulse_targets(outputs, self.cals)
        if self.motion.fault:  # no throttle pulses: what a drive's loss of signal sees
            self.targets[self.cals[0].channel] = self.targets[self.cals[1].channel] = 0
        if not self.servo.write_targets(self.targets, now_s):
            self.counters.servo_write_failures += 1
        self.servo.service(now_s)

    def log_throttled(self, event: str, now_s: float, **fields: Any) -> None:
        """At most one line a second per event and station, with what it held back."""
        key = f"{event}:{fields.get('station', '')}"
        if now_s - self._last_logged.get(key, -math.inf) >= LOG_REPEAT_S:
            self._last_logged[key] = now_s
            if len(self._last_logged) > 256:
                self._last_logged.clear()
            log.warning(event, suppressed=self._suppressed.pop(key, 0), **fields)
        else:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
