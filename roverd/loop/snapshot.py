"""What a tick leaves for the reports: its counters, and the snapshot of what it did.

The loop defines these and the reports (:mod:`roverd.loop.reporting`,
:mod:`roverd.loop.logfeed`) consume them; neither of those imports the rover.
"""

from __future__ import annotations

from dataclasses import dataclass

from roverd.control.mission import MissionClock
from roverd.control.types import ActuatorOutputs, Command, Diagnostics, VehicleState
from roverd.messages import Mode


@dataclass
class Counters:
    commands_accepted: int = 0
    commands_refused: int = 0
    commands_invalid: int = 0
    commands_rate_limited: int = 0
    failsafes: int = 0
    nonfinite_outputs: int = 0
    servo_write_failures: int = 0
    telemetry_published: int = 0
    nav_samples_refused: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass(slots=True)
class TickSnapshot:
    """What one tick did, as the reports need it: values that the next tick replaces, never
    mutates (frozen dataclasses, a fresh list and dict each tick), so another thread may read
    them after the tick."""

    t_s: float
    tick: int
    dt_s: float
    mode: Mode
    hold_stopped: bool
    failsafes: list[str]
    state: VehicleState | None
    command: Command
    diagnostics: Diagnostics
    outputs: ActuatorOutputs
    targets: dict[int, int]
    adapting: bool
    controller_active: str
    fallback_reason: str
    controller: str | None
    target_m: tuple[float, float] | None
    servo_connected: bool
    period_error_us: float
    exec_time_us: float
    by_sample: bool
    sample_age_us: float | None  # None: the tick acted on no sample
    nav_raw: bytes
    # PATH: (path id, its clock, progress [m], cross-track [m], finished, slides, the
    # lateral acceleration the profile plans for [m/s^2]); None otherwise
    path_progress: tuple[int, MissionClock, float, float, bool, int, float] | None = None
