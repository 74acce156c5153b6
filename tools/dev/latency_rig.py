"""Sensor-to-actuator latency of the whole daemon, measured from outside it.

The rig owns two raw pseudo-terminals and speaks both devices itself, with
its own codecs (not roverd's): a NAV420 that sends 'N' packets on a clock of
its own (``sensor_ppm`` slower than the host's, as a real unit's crystal is)
and a Maestro that decodes the compact protocol and timestamps each command
as it reads it. ``roverd`` runs as a child process against them (Zenoh on a
free loopback port, the flight recorder on), driven by a ground station in
AUTO at 1 m/s on the heading the NAV420 reports. Now and then, at random
packets, one packet carries a pulse: yaw rate +0.5 rad/s and the heading
moved as that rate says (a sample the plausibility check accepts). The
latency of a pulse is the time from the return of the ``write`` that put the
pulse packet's last byte on the line to the read of the first Maestro
command, within 50 ms, whose steering moved against the pulse (down) by more
than ``REACTION_US``; a pulse with no such command is counted apart. The
operator runs in a process of its own and the rig's device I/O alone on its
main thread (``SCHED_FIFO`` 30 when permitted): a Python thread of the rig
preempted while holding the GIL would otherwise delay the rig's timestamps.
That thread runs with the cyclic garbage collector off: a full collection
once held the rig's NAV420 silent for 124 ms.

    python -m tools.dev.latency_rig [--pulses 337] [--realtime 0] [--old-loop]

prints p50/p99/max over the pulses, the interval between Maestro commands,
the loop's own figures from its last status (with the run's maxima), the
longest silence of the rig's own NAV420 (a gap there is the rig's own thread
stalling, not the daemon), and the round trip of the operator's drive
commands (query to reply, about 10 a second at random). When a failsafe holds
the rover, the operator asks for AUTO again and drives on, as a person would,
so that one stall does not leave the rest of the run without reactions.
Everything stays on 127.0.0.1; the daemon is stopped at the end.
"""

from __future__ import annotations

import argparse
import bisect
import contextlib
import gc
import itertools
import json
import math
import multiprocessing
import os
import queue
import random
import select
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from roverd import native
from roverd.config import parse_rover_config
from roverd.tomlwrite import dumps
from roverd.tools.demo import add_command_poll_argument, add_cpu_dma_latency_argument, free_port
from roverd.tools.ground import GroundError, GroundStation, client_config
from roverd.tools.pty_device import PtyDevice

ORIGIN_DEG = (37.41, -122.06)
EARTH_RADIUS_M = 6_371_000.0
REACTION_US = 4.0  # a steering move this large (1/125 of the range) is a reaction
REACTION_WINDOW_NS = 50_000_000  # a move later than this is not the pulse's
PULSE_YAW_RATE = 0.5  # rad/s for one packet; heading moved by rate * dt
STEER_CHANNELS = (2, 3)
HEADING_RAD = 0.3


# -- the rig's own codecs (protocols.md; deliberately not roverd.drivers) -------------------


def nav_packet(
    heading: float, yaw_rate: float, v_north: float, v_east: float, lat: float, lon: float, ms: int
) -> bytes:
    """A NAV420 'N' packet: 55 55 'N', 32 bytes big-endian, U2 sum of type + payload."""

    def s16(x: float, scale: float) -> int:
        return max(-32768, min(32767, round(x / scale)))

    angle, rate, vel = 2 * math.pi / 65536, 7 * math.pi / 65536, 512 / 65536
    pos = 2 * math.pi / 2**32
    payload = struct.pack(
        ">9h2i3H",
        0,
        0,
        s16(math.remainder(heading, math.tau), angle),
        0,
        0,
        s16(yaw_rate, rate),
        s16(v_north, vel),
        s16(v_east, vel),
        0,
        round(lon / pos),
        round(lat / pos),
        40,  # 10 m
        ms & 0xFFFF,
        0,  # status: full GPS/INS solution
    )
    body = b"N" + payload
    return b"\x55\x55" + body + struct.pack(">H", sum(body) & 0xFFFF)


class MaestroCommands:
    """Compact-protocol decoder: set target (0x84), set multiple (0x9F), get errors (0xA1)."""

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> tuple[list[dict[int, float]], int]:
        """Complete commands as {channel: pulse_us}; and how many error polls came."""
        self._buf += data
        out: list[dict[int, float]] = []
        polls = 0
        buf = self._buf
        while buf:
            op = buf[0]
            if op == 0x84:
                if len(buf) < 4:
                    break
                out.append({buf[1]: (buf[2] | buf[3] << 7) / 4.0})
                del buf[:4]
            elif op == 0x9F:
                if len(buf) < 3 or len(buf) < 3 + 2 * buf[1]:
                    break
                n, first = buf[1], buf[2]
                out.append(
                    {first + i: (buf[3 + 2 * i] | buf[4 + 2 * i] << 7) / 4.0 for i in range(n)}
                )
                del buf[: 3 + 2 * n]
            elif op == 0xA1:
                polls += 1
                del buf[:1]
            else:
                del buf[:1]  # anything else: skip a byte
        return out, polls


# -- the rig ---------------------------------------------------------------------------------


@dataclass
class Pulse:
    written_ns: int
    reacted_ns: int | None = None

    @property
    def latency_ms(self) -> float | None:
        return None if self.reacted_ns is None else (self.reacted_ns - self.written_ns) / 1e6


@dataclass
class RigResult:
    pulses: list[Pulse]
    packets_sent: int
    commands: list[tuple[int, dict[int, float]]]  # (read ns, targets)
    status: dict[str, Any] = field(default_factory=dict)
    driving_ns: int = 0
    round_trips_ms: list[float] = field(default_factory=list)
    packet_times_ns: list[int] = field(default_factory=list)  # each whole packet's write
    refused: list[str] = field(default_factory=list)  # drive commands refused, their reasons
    reengaged: int = 0  # AUTO granted again after a refusal (a failsafe's HOLD)

    def longest_silence(self) -> tuple[float, float]:
        """The longest gap between two of the rig's NAV420 packets while driving [ms], and
        when it ended [s after driving began]: a gap near ``stale_after_s`` is the rig's
        own sensor going quiet (its thread stalled: held off its CPU, or, before the rig
        turned it off, its garbage collector), not the daemon's reading."""
        times = [t for t in self.packet_times_ns if t >= self.driving_ns]
        gaps = [(b - a, b) for a, b in itertools.pairwise(times)]
        if not gaps:
            return (0.0, 0.0)
        gap, end = max(gaps)
        return (gap / 1e6, (end - self.driving_ns) / 1e9)

    def packets_sent_before(self, t_s: float) -> int:
        """Whole packets whose write had returned by ``t_s`` (monotonic, the daemon's clock)."""
        return bisect.bisect_right(self.packet_times_ns, round(t_s * 1e9))

    @property
    def latencies_ms(self) -> list[float]:
        return sorted(p.latency_ms for p in self.pulses if p.latency_ms is not None)

    def percentile(self, q: float) -> float:
        values = self.latencies_ms
        if not values:
            return math.nan
        return values[min(len(values) - 1, round(q / 100 * (len(values) - 1)))]

    def command_intervals_ms(self) -> list[float]:
        """Between the Maestro commands the rig read while the rover drove."""
        times = [t for t, targets in self.commands if len(targets) > 1 and t >= self.driving_ns]
        return [(b - a) / 1e6 for a, b in itertools.pairwise(times)]


def ground_station(
    port: int, stop: Any, driving: Any, out: Any, seed: int
) -> None:  # pragma: no cover (runs in a child process)
    """The operator, in a process of its own (its threads must not hold the rig's GIL):
    take control, arm, AUTO, then stream the drive command at about 10 Hz, timing each
    round trip; at ``stop``, put the round trips and the last status on ``out``."""
    gs = GroundStation(
        "max1",
        [],
        "latency-rig",
        config=client_config([f"tcp/127.0.0.1:{port}"]),
        take_control=True,
    )
    rng = random.Random(seed)
    last_status: dict[str, Any] = {}
    gs.subscribe("status", last_status.update)
    round_trips: list[float] = []
    refused: list[str] = []  # the drive commands the rover refused (held: not in AUTO)
    reengaged = 0  # times AUTO was asked for again after a refusal, and granted
    error = ""
    try:
        end = time.monotonic() + 30.0
        while not (
            last_status and not any(f.startswith("nav420") for f in last_status["failsafes"])
        ):
            if time.monotonic() > end:
                raise RuntimeError(f"roverd did not come up healthy: {last_status}")
            time.sleep(0.1)
        for command in ({"type": "arm"}, {"type": "mode", "mode": "AUTO"}):
            answer = gs.send(command)
            if not answer.accepted:
                raise RuntimeError(f"{command}: refused: {answer.reason}")
        driving.set()
        drive = {"type": "drive", "speed_m_s": 1.0, "heading_rad": HEADING_RAD}
        while not stop.is_set():
            with contextlib.suppress(GroundError):
                t0 = time.perf_counter()
                answer = gs.send(drive)
                round_trips.append((time.perf_counter() - t0) * 1000.0)
                if not answer.accepted:
                    refused.append(answer.reason)
                    # a failsafe put the rover in HOLD (a drive is refused in any mode but
                    # AUTO): drive on as an operator would, once the mode is granted again,
                    # so that one stall does not leave the rest of the run without pulses
                    if gs.send({"type": "mode", "mode": "AUTO"}).accepted:
                        reengaged += 1
            time.sleep(rng.uniform(0.05, 0.15))  # at random phases of the loop
    except Exception as err:
        error = repr(err)
    finally:
        out.put(
            {
                "round_trips_ms": round_trips,
                "refused": refused,
                "reengaged": reengaged,
                "status": dict(last_status),
                "error": error,
            }
        )
        gs.close()


class LatencyRig:
    def __init__(
        self,
        directory: Path,
        *,
        nav_rate_hz: int = 100,
        loop_rate_hz: float = 100.0,
        sensor_ppm: float = 250.0,
        realtime_priority: int = 0,
        sensor_driven: bool = True,
        seed: int = 0,
        rig_priority: int = 30,
        cpu_dma_latency_us: int = -1,
        command_poll_s: float | None = None,
    ) -> None:
        self.directory = directory
        self.command_poll_s = command_poll_s
        self.rig_priority = rig_priority
        self.nav_rate_hz = nav_rate_hz
        self.sensor_period_s = (1.0 / nav_rate_hz) * (1.0 + sensor_ppm * 1e-6)
        self.nav = PtyDevice(directory / "nav420")
        self.maestro = PtyDevice(directory / "maestro")
        self.port = free_port()
        self.seed = seed
        self._rng = random.Random(seed)
        self.pulses: list[Pulse] = []
        self.commands: list[tuple[int, dict[int, float]]] = []
        self.packets_sent = 0
        self.packet_times_ns: list[int] = []
        self.config = directory / "roverd.toml"
        self.cpu_dma_latency_us = cpu_dma_latency_us
        self.config.write_text(dumps(self._config(loop_rate_hz, realtime_priority, sensor_driven)))
        self.daemon: subprocess.Popen[bytes] | None = None
        self._mp = multiprocessing.get_context("spawn")
        self._stop = self._mp.Event()
        self._driving = self._mp.Event()
        self._out: Any = self._mp.Queue()
        self._gs: Any = None
        self.driving_ns = 0
        self._decoder = MaestroCommands()
        self._t0_ns: int | None = None
        self._k = 0
        self._north = 0.0
        self._gs_result: dict[str, Any] | None = None
        self._silence_ns: tuple[int, int] | None = None  # (from, to) ns into the drive

    def _config(self, rate_hz: float, priority: int, sensor_driven: bool) -> dict[str, Any]:
        data: dict[str, Any] = {
            "rate_hz": rate_hz,
            "nav420": {
                "port": str(self.nav.link),
                "rate_hz": self.nav_rate_hz,
                "origin_lat_deg": ORIGIN_DEG[0],
                "origin_lon_deg": ORIGIN_DEG[1],
                # two sensor periods: at half the loop rate a sample is 20 ms old by design
                "stale_after_s": max(0.1, 2.5 / self.nav_rate_hz),
            },
            "maestro": {"port": str(self.maestro.link)},
            "zenoh": {"listen": [f"tcp/127.0.0.1:{self.port}"], "connect": []},
            "security": {"mode": "none"},
            # the rig's NAV420 drives a straight line whatever the outputs say: moving
            # while disarmed is the script, not a stuck drive
            "failsafe": {"uncommanded_motion": False},
            "loop": {
                "realtime_priority": priority,
                "lock_memory": False,
                "sensor_driven": sensor_driven,
                "cpu_dma_latency_us": self.cpu_dma_latency_us,
            }
            | ({} if self.command_poll_s is None else {"command_poll_s": self.command_poll_s}),
            "log": {"directory": str(self.directory / "logs")},
        }
        parse_rover_config(data, "<latency rig>")
        return data

    # -- the devices' side: the rig's main thread alone, at real-time priority if it may --

    def start(self, log: Any = subprocess.DEVNULL) -> None:
        self.daemon = subprocess.Popen(
            [sys.executable, "-m", "roverd.cli", "--config", str(self.config)],
            stdout=log,
            stderr=log,
        )
        self._gs = self._mp.Process(
            target=ground_station,
            args=(self.port, self._stop, self._driving, self._out, self.seed),
            daemon=True,
        )
        self._gs.start()

    def run(
        self,
        *,
        pulses: int = 0,
        seconds: float = 0.0,
        spacing: tuple[float, float] = (0.15, 0.35),
        silence: tuple[float, float] | None = None,
    ) -> None:
        """Be the two devices: until ``pulses`` pulses (asked for at random, every
        ``spacing`` seconds, once driving has settled) or ``seconds`` of driving have passed.
        ``silence=(after_s, for_s)``: the NAV420 sends nothing for ``for_s`` from ``after_s``
        into the drive (its clock and position go on), a sensor that drops out."""
        self._silence_ns = (
            None if silence is None else (round(silence[0] * 1e9), round(sum(silence) * 1e9))
        )
        previous = None
        if self.rig_priority > 0:
            # the rig's own timestamps should not wait behind the load of a busy machine;
            # without the privilege it runs as it is
            with contextlib.suppress(PermissionError, OSError, AttributeError):
                previous = os.sched_getscheduler(0), os.sched_getparam(0)
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.rig_priority))
        # No cyclic collection while the rig is the devices: a full one over its heap took
        # 124 ms, 22 s into a drive on a 2-vCPU VM, and the rig's NAV420 went silent
        # for that long (a stale-sensor failsafe in the daemon, of the rig's own making).
        # What the run allocates (commands, timestamps) holds no cycles.
        collecting = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        try:
            self._run(pulses, seconds, spacing)
        finally:
            if collecting:
                gc.enable()
            gc.unfreeze()
            if previous is not None:
                with contextlib.suppress(PermissionError, OSError):
                    os.sched_setscheduler(0, previous[0], previous[1])

    def _run(self, pulses: int, seconds: float, spacing: tuple[float, float]) -> None:
        nav_fd, maestro_fd = self.nav.master_fd, self.maestro.master_fd
        assert nav_fd is not None and maestro_fd is not None
        give_up = time.monotonic() + 60.0
        settle_ns = 2_000_000_000  # on the straight line before the first pulse
        next_pulse_ns: int | None = None
        pulse_wanted = False
        while True:
            now = time.monotonic_ns()
            if self.driving_ns == 0 and self._driving.is_set():
                self.driving_ns = now
                next_pulse_ns = now + settle_ns
            if self.driving_ns:
                if (
                    pulses
                    and len(self.pulses) >= pulses
                    and now > self.pulses[-1].written_ns + 100_000_000
                ):
                    return
                if seconds and now >= self.driving_ns + seconds * 1e9:
                    return
            elif time.monotonic() > give_up or (self.daemon and self.daemon.poll() is not None):
                raise RuntimeError("roverd did not come up on the latency rig")
            if (
                pulses
                and next_pulse_ns is not None
                and now >= next_pulse_ns
                and len(self.pulses) < pulses
            ):
                pulse_wanted = True
                next_pulse_ns = now + round(self._rng.uniform(*spacing) * 1e9)
            due = (
                None
                if self._t0_ns is None
                else self._t0_ns + round(self._k * self.sensor_period_s * 1e9)
            )
            if due is not None and now >= due:
                if self._silent(now):
                    self._skip_packet()
                else:
                    self._send_packet(nav_fd, pulse_wanted)
                    pulse_wanted = False
                continue
            timeout = 0.05 if due is None else (due - now) / 1e9
            readable, _, _ = select.select([maestro_fd, nav_fd], [], [], timeout)
            if maestro_fd in readable:
                self._read_maestro(maestro_fd)
            if nav_fd in readable:
                with contextlib.suppress(BlockingIOError):
                    os.read(nav_fd, 4096)  # the daemon's configuration commands
                if self._t0_ns is None:
                    # the daemon has opened the port: the sensor starts (before, the pty
                    # would hold or refuse what it cannot deliver)
                    self._t0_ns = time.monotonic_ns()

    def _silent(self, now_ns: int) -> bool:
        if self._silence_ns is None or not self.driving_ns:
            return False
        start, end = self._silence_ns
        return start <= now_ns - self.driving_ns < end

    def _skip_packet(self) -> None:
        """A packet the sensor does not send (a dropout): its clock and position go on."""
        self._north += 1.0 * self.sensor_period_s
        self._k += 1

    def _send_packet(self, nav_fd: int, pulse: bool) -> None:
        dt = self.sensor_period_s
        self._north += 1.0 * dt
        rate = PULSE_YAW_RATE if pulse else 0.0
        # the heading moved as the yaw rate says, and comes back with the next packet
        heading = HEADING_RAD + rate * dt
        lat0, lon0 = math.radians(ORIGIN_DEG[0]), math.radians(ORIGIN_DEG[1])
        packet = nav_packet(
            heading,
            rate,
            math.cos(HEADING_RAD),
            math.sin(HEADING_RAD),
            lat0 + self._north * math.cos(HEADING_RAD) / EARTH_RADIUS_M,
            lon0 + self._north * math.sin(HEADING_RAD) / (EARTH_RADIUS_M * math.cos(lat0)),
            round(self._k * dt * 1000.0),
        )
        try:
            sent = os.write(nav_fd, packet)
        except BlockingIOError:
            sent = 0
        written = time.monotonic_ns()  # the write of the last byte has returned
        if sent == len(packet):
            self.packets_sent += 1
            self.packet_times_ns.append(written)
        if pulse:
            self.pulses.append(Pulse(written))
        self._k += 1

    def _read_maestro(self, maestro_fd: int) -> None:
        try:
            data = os.read(maestro_fd, 4096)
        except BlockingIOError:
            return
        read_ns = time.monotonic_ns()
        commands, polls = self._decoder.feed(data)
        if polls:
            with contextlib.suppress(BlockingIOError):
                os.write(maestro_fd, b"\x00\x00" * polls)
        for targets in commands:
            self._on_command(read_ns, targets)

    def _on_command(self, read_ns: int, targets: dict[int, float]) -> None:
        previous = next((t for _, t in reversed(self.commands) if len(t) > 1), None)
        self.commands.append((read_ns, targets))
        if previous is None or len(targets) < 2:
            return
        # a positive yaw rate is countered by steering left: the pulse moves the steering
        # down (the packet after it, back on the line, moves it up again)
        moved = min(targets.get(c, 0.0) - previous.get(c, 0.0) for c in STEER_CHANNELS)
        if moved < -REACTION_US and self.pulses:
            pulse = self.pulses[-1]
            if pulse.reacted_ns is None and 0 < read_ns - pulse.written_ns < REACTION_WINDOW_NS:
                pulse.reacted_ns = read_ns

    def result(self) -> RigResult:
        """What the rig saw, the daemon's last status and the operator's round trips."""
        if self._gs_result is None and self._gs is not None:
            self._stop.set()
            try:
                self._gs_result = self._out.get(timeout=15.0)
            except queue.Empty:
                self._gs_result = {"round_trips_ms": [], "status": {}, "error": "no answer"}
        got = self._gs_result or {}
        if got.get("error"):
            raise RuntimeError(f"the rig's ground station: {got['error']}")
        return RigResult(
            list(self.pulses),
            self.packets_sent,
            list(self.commands),
            got.get("status", {}),
            self.driving_ns,
            list(got.get("round_trips_ms", [])),
            list(self.packet_times_ns),
            list(got.get("refused", [])),
            int(got.get("reengaged", 0)),
        )

    def close(self) -> None:
        """Stop the operator and the daemon (whatever state they are in) and unplug."""
        self._stop.set()
        try:
            if self._gs is not None and self._gs.pid is not None:
                self._gs.join(timeout=15)
                if self._gs.is_alive():
                    self._gs.kill()
                    self._gs.join()
        finally:
            self._stop_daemon()

    def _stop_daemon(self) -> None:
        if self.daemon is not None and self.daemon.poll() is None:
            self.daemon.send_signal(signal.SIGTERM)
            try:
                self.daemon.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.daemon.kill()
                self.daemon.wait()
        self.nav.unplug()
        self.maestro.unplug()


@contextlib.contextmanager
def latency_rig(**kwargs: Any) -> Any:
    directory = Path(tempfile.mkdtemp(prefix="roverd-latency-"))
    rig = LatencyRig(directory, **kwargs)
    try:
        rig.start()
        yield rig
    finally:
        rig.close()
        shutil.rmtree(directory, ignore_errors=True)


def _figure(value: Any) -> float | None:
    """A status figure as a float, or None where it is absent, not a number or not finite
    (the status's JSON writes a NaN as null; a bool is not a figure)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None


def quantiles_text(values: Any, unit: str, digits: int) -> str:
    """A status's ``[p50, p99, max]`` as a reader wants it: ``p50 521, p99 1,215, max 1,731 us``."""
    if not isinstance(values, list | tuple) or len(values) != 3:
        return "not reported"
    shown = ["?" if (x := _figure(v)) is None else f"{x:,.{digits}f}" for v in values]
    return f"p50 {shown[0]}, p99 {shown[1]}, max {shown[2]} {unit}"


RUN_MAXIMA = (  # the status's run_max keys, named and scaled for the printout
    ("period_error_us", "period error", 1e-3, "ms"),
    ("exec_time_us", "tick execution", 1e-3, "ms"),
    ("sample_age_ms", "sample age", 1.0, "ms"),
)


def run_maxima_text(run_max: Any) -> str:
    """The status's ``run_max`` in milliseconds; a key it lacks (or no figure) is left out."""
    if not isinstance(run_max, dict):
        return "not reported"
    parts = []
    for key, name, scale, unit in RUN_MAXIMA:
        value = _figure(run_max.get(key))
        if value is not None:
            parts.append(f"{name} {value * scale:,.2f} {unit}")
    return ", ".join(parts) or "not reported"


def failsafes_text(by_reason: Any) -> str:
    """The status's failsafes by reason: ``none``, or ``nav420: stale x 2; ...``."""
    if not isinstance(by_reason, dict):
        return "not reported"
    # "; " between reasons: a reason's own text may hold commas
    return "; ".join(f"{reason} x {count}" for reason, count in by_reason.items()) or "none"


def loop_lines(loop: dict[str, Any], realtime: int, old_loop: bool) -> list[str]:
    """The daemon's own loop figures from its last status, as the rig prints them."""
    return [
        f"  loop ({'own clock' if old_loop else 'sensor-driven'}, realtime {realtime}): "
        f"tick execution {quantiles_text(loop.get('exec_time_us'), 'us', 0)}; "
        f"sample age at actuation {quantiles_text(loop.get('sample_age_ms'), 'ms', 2)}; "
        f"sample ticks {loop.get('sample_ticks')} of {loop.get('ticks')}, "
        f"overruns {loop.get('overruns')}, "
        f"failsafes {failsafes_text(loop.get('failsafes_by_reason'))}",
        f"  the run's maxima (the daemon's): {run_maxima_text(loop.get('run_max'))}",
    ]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pulses", type=int, default=337)
    parser.add_argument("--realtime", type=int, default=0, help="the daemon's SCHED_FIFO priority")
    parser.add_argument("--old-loop", action="store_true", help="loop.sensor_driven = false")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, help="write the latencies and round trips here")
    add_cpu_dma_latency_argument(parser)
    add_command_poll_argument(parser)
    args = parser.parse_args()
    print(f"roverd's controller and simulator modules: {native.mode()}")
    sys.setswitchinterval(0.0005)
    with latency_rig(
        realtime_priority=args.realtime,
        sensor_driven=not args.old_loop,
        seed=args.seed,
        cpu_dma_latency_us=args.cpu_dma_latency_us,
        command_poll_s=args.command_poll_s,
    ) as rig:
        rig.run(pulses=args.pulses)
        result = rig.result()
    lat = result.latencies_ms
    if args.json:  # first: nothing printed below can lose it
        args.json.write_text(
            json.dumps({"latencies_ms": lat, "round_trips_ms": sorted(result.round_trips_ms)})
        )
    missed = len(result.pulses) - len(lat)
    intervals = sorted(result.command_intervals_ms())
    loop = result.status.get("loop", {})
    print(
        f"sensor-to-actuator latency over {len(lat)} pulses ({missed} without a reaction): "
        f"p50 {result.percentile(50):.2f} ms, p99 {result.percentile(99):.2f} ms, "
        f"max {lat[-1] if lat else math.nan:.2f} ms"
    )
    if intervals:
        print(
            f"  interval between Maestro commands: p50 {intervals[len(intervals) // 2]:.2f} ms, "
            f"p99 {intervals[int(len(intervals) * 0.99)]:.2f} ms, max {intervals[-1]:.2f} ms"
        )
    for line in loop_lines(loop, args.realtime, args.old_loop):
        print(line)
    silence_ms, silence_at_s = result.longest_silence()
    print(
        f"  the rig's NAV420 longest silence {silence_ms:.1f} ms, "
        f"ending {silence_at_s:.1f} s into the drive"
    )
    rtt = sorted(result.round_trips_ms)
    if rtt:
        print(
            f"  command round trip (drive, query to reply) over {len(rtt)}: "
            f"p50 {rtt[len(rtt) // 2]:.2f} ms, p99 {rtt[int(len(rtt) * 0.99)]:.2f} ms, "
            f"max {rtt[-1]:.2f} ms"
        )
    if result.refused:
        print(
            f"  drive commands refused: {len(result.refused)} (the rover held; the first: "
            f"{result.refused[0]}); AUTO granted again {result.reengaged} times"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
