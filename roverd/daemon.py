"""The process: open the devices and Zenoh, run the fixed-rate loop, shut down cleanly.

Each tick runs on this (the main) thread within its budget. What the tick
reports is built after it on the post-tick thread (``roverd/loop/posttick.py``:
telemetry and status JSON, flight-log records), which the loop wakes once the
tick is done, and which writes the tick's flight-log records to the file
(one write into the page cache; the recorder's own thread takes over after
a slow write); the Zenoh outbox's thread only puts what it is handed. Zenoh
callbacks are plain channel puts inside Zenoh. On SIGTERM or SIGINT the loop
ends after the current tick and neutral pulses are written before the process
exits; the Maestro's serial timeout covers the
cases where the process cannot do that (``kill -9``, a crash, a hung kernel).
"""

from __future__ import annotations

import datetime
import functools
import signal
import time
import traceback
from pathlib import Path
from types import FrameType

import structlog

from roverd import native
from roverd.commands import with_prepared_path
from roverd.config import RoverConfig
from roverd.drivers.maestro import MaestroEncoder, Protocol
from roverd.drivers.maestro_link import MaestroLink
from roverd.drivers.nav420_link import Nav420Link
from roverd.log.flightlog import FlightRecorder
from roverd.loop.devices import neutral_targets
from roverd.loop.posttick import PostTick
from roverd.loop.realtime import ProcessSettings, prepare_process
from roverd.loop.rover import Rover
from roverd.loop.timing import Scheduler
from roverd.loop.watchdog import Notifier
from roverd.tomlwrite import dumps

log = structlog.get_logger("roverd")
MAX_CONSECUTIVE_TICK_ERRORS = 100
NEUTRAL_REPEATS = 3
# the recorder writes after every tick: a kill -9 then loses at most the tick being written
# (tools/dev/fault_suite.py holds it to no tick lost); every 10th tick lost up to 10


def make_devices(cfg: RoverConfig) -> tuple[Nav420Link, MaestroLink]:
    nav = Nav420Link(
        cfg.nav420.port,
        cfg.nav420.baud,
        framing=cfg.nav420.framing,
        rate_hz=float(cfg.nav420.rate_hz),
        configure=cfg.nav420.configure_on_start,
    )
    encoder = MaestroEncoder(
        protocol=Protocol(cfg.maestro.protocol),
        device_number=cfg.maestro.device_number,
        crc=cfg.maestro.crc,
    )
    servo = MaestroLink(
        cfg.maestro.port,
        cfg.maestro.baud,
        encoder=encoder,
        use_set_multiple=cfg.maestro.set_multiple,
        error_poll_period_s=1.0 / cfg.maestro.error_poll_hz,
    )
    return nav, servo


def open_recorder(cfg: RoverConfig) -> FlightRecorder | None:
    if not cfg.log.enabled:
        return None
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ")
    path = Path(cfg.log.directory) / f"{cfg.name}-{stamp}.mcap"
    recorder = FlightRecorder(
        path,
        {"source": "roverd", "rate_hz": cfg.rate_hz, "rover": cfg.name},
        dumps(cfg.model_dump(mode="json")),
        max_bytes=round(cfg.log.max_file_mb * 1024 * 1024),
        max_total_bytes=round(cfg.log.max_total_mb * 1024 * 1024),
        queue_size=cfg.log.queue_size,
        write_at_once=True,  # by the post-tick thread that logs, each record as it logs it
        segment_s=cfg.log.segment_s,
        compact="process" if cfg.log.compact else "off",  # off the loop's process
    )
    log.info("flight log", path=str(path))
    return recorder


def make_scheduler(cfg: RoverConfig) -> Scheduler:
    """The loop's clock: deadlines at ``rate_hz``, started early by NAV420 packets."""
    poll_s = cfg.loop.command_poll_s
    return Scheduler(
        round(1e9 / cfg.rate_hz),
        time.monotonic_ns,
        time.sleep,
        sensor_period_ns=round(1e9 / cfg.nav420.rate_hz),
        idle_every_ns=round(poll_s * 1e9) if poll_s > 0 else None,
    )


class Daemon:
    def __init__(self, cfg: RoverConfig) -> None:
        from roverd.link.bridge import ZenohLink  # noqa: PLC0415 (zenoh is imported only to run)

        self.cfg = cfg
        self.stop_requested = False
        self.nav, self.servo = make_devices(cfg)
        self.link = ZenohLink(
            cfg.name,
            cfg.zenoh,
            cfg.security,
            prepare=functools.partial(
                with_prepared_path, guidance=cfg.guidance, reference=cfg.controller.reference
            ),
        )
        if cfg.security.mode == "none":
            log.warning(
                "security off: anyone who reaches the listen endpoints can drive this rover",
                listen=cfg.zenoh.listen,
            )
        self.scheduler = make_scheduler(cfg)
        self.recorder = open_recorder(cfg)
        self.rover = Rover(
            cfg, self.nav, self.servo, self.link, self.scheduler, self.recorder, time.monotonic
        )
        self.post = PostTick()
        self.rover.reporter.defer_to(self.post.submit, cfg.log.batch_ticks)
        self.post.on_idle(self.rover.reporter.log.drain)
        self.notifier = Notifier()
        self.tick_errors = 0
        self.process_settings = ProcessSettings()

    def request_stop(self, signum: int, frame: FrameType | None) -> None:
        self.stop_requested = True

    def run(self) -> int:
        signal.signal(signal.SIGTERM, self.request_stop)
        signal.signal(signal.SIGINT, self.request_stop)
        # every Python thread that can hold the GIL while the loop wants it; a station's
        # reply thread starts later, from the loop thread, and inherits its priority
        helpers = [self.post.thread_id, *self.link.thread_ids]
        if self.recorder is not None:
            helpers.append(self.recorder.writer_thread_id)
        self.process_settings = prepare_process(
            self.cfg.loop, [t for t in helpers if t is not None]
        )
        self.rover.reporter.process = self.process_settings.status
        self.link.helper_placement = self.process_settings.helpers.apply
        log.info(
            "roverd running",
            rover=self.cfg.name,
            rate_hz=self.cfg.rate_hz,
            nav420=self.cfg.nav420.port,
            maestro=self.cfg.maestro.port,
            listen=self.cfg.zenoh.listen,
            connect=self.cfg.zenoh.connect,
            code=native.mode(),
            **self.process_settings.applied,
        )
        self.notifier.ready()
        code = 0
        try:
            code = self._loop()
        finally:
            self.shutdown()
        return code

    def _between_ticks(self, now_s: float) -> None:
        try:
            self.rover.between_ticks(now_s)
        except Exception as err:
            self.tick_errors += 1
            log.error("command intake between ticks failed", error=repr(err))

    def _loop(self) -> int:
        consecutive = 0
        source = self.nav if self.cfg.loop.sensor_driven else None
        while not self.stop_requested:
            timing = self.scheduler.wait(source, self._between_ticks)
            now_s = timing.started_ns / 1e9
            try:
                self.rover.tick(now_s)
                consecutive = 0
                self.notifier.healthy_tick(now_s)
            except Exception as err:
                consecutive += 1
                self.tick_errors += 1
                self._write_neutral(now_s)
                if consecutive == 1 or consecutive % 100 == 0:
                    log.error(
                        "tick failed; neutral pulses written",
                        error=repr(err),
                        consecutive=consecutive,
                        traceback=traceback.format_exc(),
                    )
                if consecutive >= MAX_CONSECUTIVE_TICK_ERRORS:
                    log.critical("giving up after repeated tick failures")
                    return 1
            self.scheduler.finished(timing)
            # the post-tick thread builds the reports and writes the tick's flight-log
            # records while the loop waits for the next sample
            self.post.kick()
        return 0

    def _write_neutral(self, now_s: float) -> None:
        try:
            self.servo.write_targets(neutral_targets(self.rover.cals), now_s)
        except Exception as err:
            log.error("could not write neutral pulses", error=repr(err))

    def _encode_log_left(self) -> None:
        """Records the worker did not get to (it is gone, or its queue was full): here."""
        if not self.post.alive:
            self.rover.reporter.log.drain()

    def shutdown(self) -> None:
        self.notifier.stopping()
        now_s = time.monotonic()
        for _ in range(NEUTRAL_REPEATS):
            self._write_neutral(now_s)
        log.info(
            "roverd stopping: neutral pulses written",
            overruns=self.scheduler.overruns,
            ticks=self.scheduler.ticks,
        )
        # the reports already handed over go out (and into the log) before their sinks close
        self.rover.reporter.log.flush()
        closers = [
            self.post.close,
            self._encode_log_left,
            self.link.close,
            self.servo.close,
            self.nav.close,
        ]
        if self.recorder is not None:
            closers.append(self.recorder.close)
        closers.append(self.process_settings.release)
        for closer in closers:
            try:
                closer()
            except Exception as err:
                log.error("close failed", error=repr(err))
        if self.recorder is not None:  # the figures once the last records are in
            log.info(
                "flight log closed",
                files=[str(p) for p in self.recorder.paths],
                written=self.recorder.stats.written,
                dropped=self.recorder.stats.dropped,
                dropped_before_encoding=self.rover.reporter.log.dropped,
                record_errors=self.rover.reporter.log.errors,
            )
