"""roverd-hil: a simulated rover behind two pseudo-terminals.

It opens a NAV420 and a Maestro pseudo-terminal pair, each behind a stable
symlink, runs a plant from ``roverd/sim`` in real time behind the fake NAV420
and the fake Maestro (with a scenario's plant parameters and faults), prints
the two device paths, writes a ready roverd config that points at them, and
exits cleanly on SIGINT or SIGTERM, leaving nothing behind.

    roverd-hil [--scenario config/scenarios/nominal.toml] [--dir DIR] [--seconds N] [--port P]

The rover it configures listens on ``tcp/127.0.0.1:P``: a free port the system gives
(``--port``: that one). On stderr it prints the ``roverd`` and ``roverctl`` lines to paste;
on stdout one JSON line for programs: the two device paths, the config, the port, and
the same two command lines.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import math
import shlex
import shutil
import signal
import socket
import sys
import tempfile
import time
from pathlib import Path
from types import FrameType

import numpy as np

from roverd.config import RoverConfig, load_rover_config
from roverd.drivers.fake_maestro import FakeMaestro
from roverd.drivers.fake_nav420 import FakeNav420
from roverd.drivers.nav420 import Nav420Status, NavSample
from roverd.errors import ConfigError
from roverd.geodesy import from_local
from roverd.loop.devices import calibrations, outputs_from_pulses
from roverd.loop.realtime import mlockall, sched_fifo, sched_pin
from roverd.sim.scenario import Scenario, load_scenario, parse_scenario
from roverd.sim.sensors import SensorParams, measure_nav
from roverd.sim.simplant import FaultSchedule, Plant, make_plant
from roverd.tomlwrite import dumps
from roverd.tools.pty_device import PtyDevice

DEFAULT_ORIGIN_DEG = (37.4100, -122.0600)  # a field near NASA Ames
PHYSICS_PERIOD_S = 0.002
IO_PERIOD_S = 0.001


def default_scenario() -> Scenario:
    return parse_scenario(
        {
            "name": "hil",
            "duration_s": 36000.0,
            "commands": [{"at_s": 0.0, "speed_m_s": 0.0, "heading_deg": 0.0}],
        },
        "<built-in HIL scenario>",
    )


class HilRig:
    """Plant + fakes + ptys. ``step(now)`` moves bytes and physics up to ``now``."""

    def __init__(
        self,
        directory: Path,
        scenario: Scenario | None = None,
        rover: RoverConfig | None = None,
        maestro_timeout_s: float | None = 0.5,
        port: int = 7447,
    ) -> None:
        self.directory = directory
        self.port = port
        self.scenario = scenario or default_scenario()
        base = rover or RoverConfig()
        self.nav_device = PtyDevice(directory / "nav420")
        self.maestro_device = PtyDevice(directory / "maestro")
        self.rover = base.model_copy(
            update={
                "nav420": base.nav420.model_copy(
                    update={
                        "port": str(self.nav_device.link),
                        "origin_lat_deg": DEFAULT_ORIGIN_DEG[0],
                        "origin_lon_deg": DEFAULT_ORIGIN_DEG[1],
                    }
                ),
                "maestro": base.maestro.model_copy(update={"port": str(self.maestro_device.link)}),
                "log": base.log.model_copy(update={"directory": str(directory / "logs")}),
                # the fake rover is for loopback use: no certificates needed
                "security": base.security.model_copy(update={"mode": "none"}),
                "zenoh": base.zenoh.model_copy(update={"listen": [f"tcp/127.0.0.1:{port}"]}),
            }
        )
        self.cals = calibrations(self.rover.maestro)
        home = {cal.channel: round(cal.neutral_us * 4) for cal in self.cals}
        self.fake_nav = FakeNav420(
            baud=self.rover.nav420.baud,
            rate_hz=0.0,
            framing=self.rover.nav420.framing,
            seed=self.scenario.seed,
        )
        self.fake_maestro = FakeMaestro(
            home_quarter_us=home,
            serial_timeout_s=maestro_timeout_s,
            crc=self.rover.maestro.crc,
            device_number=self.rover.maestro.device_number,
        )
        self.plant: Plant = make_plant(self.scenario.plant, self.scenario.initial)
        self.faults = FaultSchedule(self.scenario.faults)
        self._sensor = SensorParams(**self.scenario.sensor.model_dump())
        self._rng = np.random.default_rng(self.scenario.seed)
        self._origin = (math.radians(DEFAULT_ORIGIN_DEG[0]), math.radians(DEFAULT_ORIGIN_DEG[1]))
        self._t0: float | None = None
        self._physics_s = 0.0
        self.config_path = directory / "roverd.toml"
        self.config_path.write_text(self.config_text())

    def config_text(self) -> str:
        header = (
            "# Written by roverd-hil: the rover config, its devices pointed at the fake rover.\n"
        )
        return header + dumps(self.rover.model_dump(mode="json"))

    def _nav_sample(self) -> NavSample:
        m = measure_nav(self.plant.state, self._sensor, self._rng)
        lat, lon = from_local(m.north_m, m.east_m, *self._origin)
        return NavSample(
            roll_rad=m.roll_rad,
            pitch_rad=m.pitch_rad,
            heading_rad=m.heading_rad,
            roll_rate_rad_s=0.0,
            pitch_rate_rad_s=0.0,
            yaw_rate_rad_s=m.yaw_rate_rad_s,
            v_north_m_s=m.v_north_m_s,
            v_east_m_s=m.v_east_m_s,
            v_down_m_s=0.0,
            longitude_rad=lon,
            latitude_rad=lat,
            altitude_m=10.0,
            gps_time_ms=int(self._physics_s * 1000.0) & 0xFFFF,
            status=Nav420Status(0),
        )

    def step(self, now_s: float) -> None:
        if self._t0 is None:
            self._t0 = now_s
        t = now_s - self._t0
        self.maestro_device.write(self.fake_maestro.receive(self.maestro_device.read(), t))
        self.fake_maestro.tick(t)
        pulses = {ch: self.fake_maestro.pulse_us(ch) for ch in range(24)}
        u = np.array(outputs_from_pulses(pulses, self.cals).as_tuple())
        signal = [pulses.get(cal.channel, 0.0) != 0.0 for cal in self.cals]  # 0: no pulses
        while self._physics_s + PHYSICS_PERIOD_S <= t:
            u_faulted = self.faults.apply(self._physics_s, u, self.plant, signal)
            self.plant.step(u_faulted, PHYSICS_PERIOD_S)
            self._physics_s += PHYSICS_PERIOD_S
            if self._physics_s < t - 0.5:
                self._physics_s = t  # stalled for long: do not run the physics in a burst
        self.fake_nav.set_sample(self._nav_sample())
        self.fake_nav.receive(self.nav_device.read(), t)
        self.nav_device.write(self.fake_nav.output(t))

    def run(self, seconds: float | None, stop: list[bool]) -> None:
        """Real time on absolute deadlines until ``seconds`` pass or ``stop[0]`` is set."""
        start = time.monotonic()
        deadline = start
        while not stop[0] and (seconds is None or time.monotonic() - start < seconds):
            self.step(time.monotonic())
            deadline += IO_PERIOD_S
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.1:
                deadline = time.monotonic()

    def close(self) -> None:
        self.nav_device.close()
        self.maestro_device.close()
        with contextlib.suppress(FileNotFoundError):
            self.config_path.unlink()


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now (the system's choice)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def paste_lines(config: Path, port: int) -> dict[str, str]:
    """The command lines that run roverd on the rig's config and talk to it."""
    python = shlex.quote(str(Path(sys.executable).parent))
    return {
        "roverd": f"{python}/roverd --config {shlex.quote(str(config))}",
        "roverctl": f"{python}/roverctl --connect tcp/127.0.0.1:{port} status",
    }


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="roverd-hil", description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", type=Path, help="take plant, parameters and faults from it")
    parser.add_argument("--config", type=Path, help="rover config to start from")
    parser.add_argument("--dir", type=Path, help="where the device links and config go")
    parser.add_argument("--seconds", type=float, help="exit after this long (default: run)")
    parser.add_argument(
        "--maestro-timeout",
        type=float,
        default=0.5,
        help="the fake Maestro's serial timeout [s] (0: off)",
    )
    parser.add_argument(
        "--realtime",
        type=int,
        default=0,
        help="SCHED_FIFO priority of the rig (0: off): it stands in for devices whose clocks "
        "no other process delays",
    )
    parser.add_argument("--cpu", type=int, help="run the rig on this CPU only")
    parser.add_argument(
        "--quiet", action="store_true", help="no lines to paste on stderr (a program runs roverd)"
    )
    parser.add_argument(
        "--port",
        type=int,
        default=0,
        help="the Zenoh port the configured rover listens on, on 127.0.0.1 (0: a free one)",
    )
    return parser


def _place(realtime: int, cpu: int | None) -> None:
    """The rig's scheduling (its own thread, before the ptys exist); failures are reported."""
    # on stderr: the rig's stdout carries one JSON line its caller reads, then nothing
    if cpu is not None and (reason := sched_pin(cpu)) is not None:
        print(f"roverd-hil: --cpu {cpu} not applied: {reason}", file=sys.stderr)
    if realtime > 0 and (reason := sched_fifo(realtime)) is not None:
        print(f"roverd-hil: --realtime {realtime} not applied: {reason}", file=sys.stderr)


def steady_as_a_device(lock: bool) -> None:
    """What the daemon does against its own pauses, for the rig that stands in for its
    devices: start-up objects frozen out of the collector's sight (a full collection
    of the rig's 84,000 objects took 29-46 ms, silence on the NAV420 port) and, with
    ``lock``, its memory locked (no page fault waits on the disk)."""
    gc.collect()
    gc.freeze()
    if lock and (refused := mlockall()) is not None:
        # stderr: the rig's stdout carries one JSON line its caller reads, then nothing
        print(f"roverd-hil: memory not locked: {refused}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        scenario = load_scenario(args.scenario) if args.scenario else None
        rover = load_rover_config(args.config) if args.config else None
    except ConfigError as err:
        print(f"roverd-hil: {err}", file=sys.stderr)
        return 2
    own_dir = args.dir is None
    directory = Path(tempfile.mkdtemp(prefix="roverd-hil-")) if own_dir else args.dir
    directory.mkdir(parents=True, exist_ok=True)
    stop = [False]

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop[0] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    _place(args.realtime, args.cpu)
    port = args.port or free_port()
    rig = HilRig(directory, scenario, rover, args.maestro_timeout or None, port)
    steady_as_a_device(args.realtime > 0)
    lines = paste_lines(rig.config_path, port)
    try:
        print(
            json.dumps(
                {
                    "nav420": str(rig.nav_device.link),
                    "maestro": str(rig.maestro_device.link),
                    "config": str(rig.config_path),
                    "port": port,
                    **lines,
                }
            ),
            flush=True,
        )
        if not args.quiet:
            print(
                f"roverd-hil: the fake rover is up; in another terminal run the daemon on it:\n"
                f"  {lines['roverd']}\n"
                f"and talk to it (security none, loopback only):\n"
                f"  {lines['roverctl']}\n"
                "Ctrl-C ends the rig.",
                file=sys.stderr,
                flush=True,
            )
        rig.run(args.seconds, stop)
    finally:
        rig.close()
        if own_dir:
            shutil.rmtree(directory, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
