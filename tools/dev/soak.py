"""Soak: the HIL daemon for a long time with telemetry, recording and a ground station.

    python -m tools.dev.soak --seconds 3600 [--realtime 20] [--keep DIR] [--out result.json]

The rover drives laps of the paper's path in PATH mode, re-armed and re-started
each lap, with a ground station streaming heartbeats at 10 Hz and subscribed
to telemetry, and the flight recorder on. Prints the daemon's loop statistics
(rolling percentiles and the whole run's maxima, histograms and failsafes by
reason, from its last status), its RSS once a minute (/proc), and its counters.
``--realtime N`` runs the daemon's loop at ``SCHED_FIFO`` priority N with its
memory locked, as the shipped configuration does (needs CAP_SYS_NICE and
CAP_IPC_LOCK; default 0: normal priority, memory not locked, as CI can).

Beside the daemon runs a stall witness (``tools.dev.stall_witness``: a
process that only sleeps to 100 Hz deadlines, one priority above the loop's,
so that nothing of the daemon's can make it late); with
``--cpu N`` one on the loop's CPU and one on the fake rover's, each pinned.
The fake rover (``roverd-hil``) stands in for devices whose clocks nothing on
the rover's CPU delays: with ``--realtime`` it runs at ``SCHED_FIFO`` 5 below
the loop with its memory locked, and with ``--cpu`` on another CPU; its
start-up objects are frozen out of the garbage collector's sight, as the
daemon's are. Every tick of the flight log that started more than half a
period late or ran longer than a period is a stall; each is judged "the
machine's" when a witness was late at the same moment, else "the daemon's
own", listed with the age of the sample its tick acted on (from the tick
record's ``sample_age_us``): as old as the stall, the sample had come and
waited for the loop; young, it came late too.

Each failsafe is judged too: one that says the NAV420 went stale while a
witness was late between the last NAV420 bytes the daemon read and the
failsafe is "the machine's" (a process that only sleeps did not run either);
one outside the witnesses' watch is "not watched"; any other is "unexplained"
and counted so.

When anything happened (an overrun, a failsafe, a tick error in the daemon's
log), the flight log, the daemon's log and the witnesses' records are copied
to ``--keep`` first.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Protocol

from roverd.log.flightlog_reader import read_log
from roverd.loop.modes import DRIVING
from roverd.loop.rover import HELD_PREFIX
from roverd.tools.demo import (
    add_cpu_dma_latency_argument,
    demo_path_points,
    fake_rover,
    wait_for_rover,
)
from roverd.tools.ground import GroundError
from tools.dev.stall_witness import coincident


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


DRIVING_MODES = {str(mode) for mode in DRIVING}
RATE_HZ = 100.0  # the fake rover's loop rate (config/rover.toml)
EXPECTED_WARNING = "security off"  # the fake rover listens on loopback without security


def log_levels(daemon_log: str) -> dict[str, int]:
    """Lines of the daemon's JSON log by level."""
    counts: dict[str, int] = {}
    for line in daemon_log.splitlines():
        try:
            entry = json.loads(line)
            level = str(entry.get("level", "?"))
        except (ValueError, AttributeError):
            level = "unparsed"
        else:
            if str(entry.get("event", "")).startswith(EXPECTED_WARNING):
                level = "expected warning"
        counts[level] = counts.get(level, 0) + 1
    return counts


def anything_happened(loop: dict[str, Any], levels: dict[str, int]) -> list[str]:
    """What in the run needs its flight log kept (empty: a clean run)."""
    events = []
    if loop.get("overruns"):
        events.append(f"{loop['overruns']} overruns")
    if loop.get("failsafes_by_reason"):
        events.append(f"failsafes {loop['failsafes_by_reason']}")
    for level in ("warning", "error", "critical"):
        if levels.get(level):
            events.append(f"{levels[level]} {level} lines in the daemon's log")
    return events


def log_files_in_order(log_dir: Path) -> list[Path]:
    """The recorder's files oldest first: ``NAME.mcap``, then ``NAME-0001.mcap``, ...
    (by name alone ``-0001`` sorts first)."""

    def rotation(path: Path) -> tuple[str, int]:
        base, _, number = path.stem.rpartition("-")
        if base and number.isdigit() and len(number) == 4:
            return base, int(number)
        return path.stem, 0

    return sorted(log_dir.glob("*.mcap"), key=rotation)


class FailsafeOnsets:
    """(time [s, monotonic], time of the last tick that read NAV420 bytes, reasons) of
    each tick in which a failsafe took a driving rover to HOLD, from the flight log's
    ``/tick`` records fed in order (:func:`read_ticks`)."""

    def __init__(self) -> None:
        self.found: list[tuple[float, float, list[str]]] = []
        self._mode_before = ""
        self._last_bytes_s = float("nan")

    def feed(self, rec: dict[str, Any]) -> None:
        reasons = [r for r in rec.get("failsafes") or [] if not r.startswith(HELD_PREFIX)]
        if reasons and rec["mode"] == "HOLD" and self._mode_before in DRIVING_MODES:
            self.found.append((rec["t_s"], self._last_bytes_s, reasons))
        self._mode_before = rec["mode"]
        if rec.get("nav420_raw_b64"):
            self._last_bytes_s = rec["t_s"]


class LogStalls:
    """(start, end) [s, monotonic] of each tick that started more than half a period
    late or ran longer than a period, from the flight log's ``/tick`` records; and for
    each (``samples``, by start) how old the sample it acted on was at the servo write
    [ms] (None: none, or a log from before the record said), so a reader can tell a
    sample that waited for the loop (as old as the stall) from one that came late too."""

    def __init__(self, rate_hz: float) -> None:
        self.period = 1.0 / rate_hz
        self.found: list[tuple[float, float]] = []
        self.samples: dict[float, float | None] = {}

    def feed(self, rec: dict[str, Any]) -> None:
        t, dt, exec_s = rec["t_s"], rec["dt_s"], rec["exec_time_us"] / 1e6
        if dt > 1.5 * self.period:
            self._stall(t - dt + self.period, t + exec_s, rec)
        elif exec_s > self.period:
            self._stall(t, t + exec_s, rec)

    def _stall(self, start: float, end: float, rec: dict[str, Any]) -> None:
        self.found.append((start, end))
        age_us = rec.get("sample_age_us")
        self.samples[start] = None if age_us is None else round(age_us / 1000.0, 2)


class TickReader(Protocol):
    """What :func:`read_ticks` feeds: each ``/tick`` record, oldest first."""

    def feed(self, rec: dict[str, Any]) -> None: ...


def read_ticks(log_dir: Path, *readers: TickReader) -> None:
    """Feed every ``/tick`` record of the flight log, oldest first, to each reader, in
    one pass: an hour's log is about 490 MiB, and decoding it is the analysis's cost."""
    for mcap in log_files_in_order(log_dir):
        for _topic, _t, rec in read_log(mcap, topics=["/tick"]):
            for reader in readers:
                reader.feed(rec)


def failsafe_verdicts(
    onsets: list[tuple[float, float, list[str]]],
    events: list[tuple[float, float]],
    watched: tuple[float, float] = (-math.inf, math.inf),
) -> list[dict[str, Any]]:
    """Each failsafe with what the witnesses saw between the last NAV420 bytes and it.

    A stale NAV420 while a witness (which only sleeps, above the loop's priority) was
    late too is the machine's: a process that does nothing else did not run either.
    One outside the witnesses' ``watched`` span (start, end) is "not watched"; any other
    failsafe is left "unexplained" for a reader of the kept flight log.
    """
    verdicts = []
    for t, last_bytes_s, reasons in onsets:
        start = t - 0.2 if math.isnan(last_bytes_s) else last_bytes_s
        overlap = [late for woke, late in events if woke >= start and woke - late / 1000 <= t]
        stale = all(r.startswith("nav420: stale") for r in reasons)
        judged = "the machine's" if stale and overlap else "unexplained"
        if judged == "unexplained" and not watched[0] <= t <= watched[1]:
            judged = "not watched"
        verdicts.append(
            {
                "t_s": round(t, 3),
                "reasons": reasons,
                "nav420_silent_ms": round((t - start) * 1000, 1),
                "witness_late_ms": max(overlap, default=0.0),
                "verdict": judged,
            }
        )
    return verdicts


def witness_priority(loop_priority: int) -> int:
    """One above the loop's: at the loop's own, on the loop's CPU, a long tick held the
    witness off the CPU too (SCHED_FIFO does not preempt its equal), and the daemon's
    own stall read as the machine's. Above it, only the machine can make it late."""
    return loop_priority + 1 if loop_priority > 0 else 0


def start_witness(
    seconds: float, realtime: int, out: Path, cpu: int | None
) -> subprocess.Popen[bytes]:
    pin = ["--cpu", str(cpu)] if cpu is not None else []
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "tools.dev.stall_witness",
            "--seconds",
            str(seconds),
            "--realtime",
            str(realtime),
            "--out",
            str(out),
            *pin,
        ]
    )


def witness_events(witness_out: Path) -> tuple[dict[str, Any], list[tuple[float, float]]]:
    witness = json.loads(witness_out.read_text()) if witness_out.exists() else {}
    return witness, [(float(t), float(late)) for t, late in witness.get("events", [])]


def witnesses_seen(
    outs: list[Path],
) -> tuple[list[dict[str, Any]], list[tuple[float, float]], tuple[float, float]]:
    """Each witness's record, all their late wake-ups in time order, and the span all
    of them watched (the latest start, the earliest end)."""
    infos, events = [], []
    for out in outs:
        info, late = witness_events(out)
        infos.append(info)
        events += late
    watched = (
        max((i.get("started_s", -math.inf) for i in infos), default=-math.inf),
        min((i.get("ended_s", math.inf) for i in infos), default=math.inf),
    )
    return infos, sorted(events), watched


def witness_verdict(
    seen: tuple[list[dict[str, Any]], list[tuple[float, float]], tuple[float, float]],
    stalls: list[tuple[float, float]],
    sample_age_ms: dict[float, float | None] | None = None,
) -> dict[str, Any]:
    """The stalls judged against what the witnesses saw (:func:`witnesses_seen`); each of
    the daemon's own as [start, length ms, its sample's age at actuation ms]
    (``LogStalls.samples``)."""
    ages = sample_age_ms or {}
    infos, events, watched = seen
    # only while the witnesses watched (the log goes on until the daemon stops)
    stalls = [s for s in stalls if watched[0] <= s[0] and s[1] <= watched[1]]
    both = coincident(stalls, events)
    return {
        "witnesses": [
            {
                "cpu": info.get("cpu"),
                "late_wakeups": info.get("late"),
                "max_late_ms": info.get("max_late_ms"),
                "realtime": info.get("realtime"),
                "steal_s": info.get("steal_s"),
            }
            for info in infos
        ],
        "daemon_stalls": len(stalls),
        "stalls_with_a_witness_late": sum(both),
        # how many, and the first 50 of them: (t_s, ms, the sample's age [ms])
        "stalls_the_daemons_own_count": len(both) - sum(both),
        "stalls_the_daemons_own": [
            [round(a, 3), round((b - a) * 1000, 1), ages.get(a)]
            for (a, b), w in zip(stalls, both, strict=True)
            if not w
        ][:50],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=300.0)
    parser.add_argument("--out", type=Path, help="also write the result as JSON here")
    parser.add_argument(
        "--keep", type=Path, default=Path("soak-logs"), help="where a flight log is kept"
    )
    parser.add_argument(
        "--realtime", type=int, default=0, help="the daemon's SCHED_FIFO priority (0: off)"
    )
    parser.add_argument(
        "--cpu",
        type=int,
        help="pin the daemon's loop thread to this CPU, the fake rover to another, and a "
        "witness to each",
    )
    add_cpu_dma_latency_argument(parser)
    args = parser.parse_args()
    # --realtime: the shipped [loop] settings (SCHED_FIFO, memory locked)
    loop_cfg: dict[str, Any] = {}
    if args.realtime:
        loop_cfg.update(realtime_priority=args.realtime, lock_memory=True)
    if args.cpu_dma_latency_us >= 0:
        loop_cfg["cpu_dma_latency_us"] = args.cpu_dma_latency_us
    if args.cpu is not None:
        loop_cfg["cpu"] = args.cpu
    overrides = {"loop": loop_cfg} if loop_cfg else None
    # the fake rover stands in for devices with clocks of their own: at --realtime it runs
    # just below the loop, on the other CPU when the loop is pinned
    hil_args: list[str] = []
    if args.realtime:
        hil_args += ["--realtime", str(max(1, args.realtime - 5))]
    witness_cpus: list[int | None] = [None]
    if args.cpu is not None:
        others = sorted(os.sched_getaffinity(0) - {args.cpu})
        witness_cpus = [args.cpu]
        if others:
            hil_args += ["--cpu", str(others[0])]
            witness_cpus.append(others[0])
    points = demo_path_points()
    log_path = Path(tempfile.mkstemp(prefix="roverd-soak-", suffix=".log")[1])
    rss: list[float] = []
    witness_outs = [
        log_path.with_suffix(f".witness-cpu{'-any' if cpu is None else cpu}.json")
        for cpu in witness_cpus
    ]
    with (
        log_path.open("w") as daemon_out,
        fake_rover(overrides, "soak", None, daemon_out, hil_args=hil_args) as rover,
    ):
        gs, daemon = rover.gs, rover.daemon
        telemetry_count = [0]
        gs.subscribe("telemetry", lambda _m: telemetry_count.__setitem__(0, telemetry_count[0] + 1))
        wait_for_rover(gs, 30.0)
        witnesses = [
            start_witness(args.seconds + 5.0, witness_priority(args.realtime), out, cpu)
            for out, cpu in zip(witness_outs, witness_cpus, strict=True)
        ]
        start = time.monotonic()
        next_rss = start + 60.0
        laps = 0
        unanswered: list[float] = []  # a command the rover did not answer within 2 s

        def send(command: dict[str, Any]) -> bool:
            try:
                return gs.send(command).accepted
            except GroundError:
                unanswered.append(round(time.monotonic() - start, 1))
                return False

        send({"type": "arm"})
        while time.monotonic() - start < args.seconds:
            status = gs.latest("status", 2.0) or {}
            if status.get("mode") == "HOLD":
                send({"type": "path", "points": points})
                if send({"type": "mode", "mode": "PATH"}):
                    laps += 1
            for _ in range(10):
                send({"type": "heartbeat"})
                time.sleep(0.1)
            if time.monotonic() >= next_rss:
                rss.append(round(rss_mb(daemon.pid), 1))
                next_rss += 60.0
        rss_end = rss_mb(daemon.pid)
        for witness in witnesses:
            witness.terminate()
        for witness in witnesses:
            witness.wait(10.0)
        final = gs.latest("status", 3.0) or {}
        loop = final.get("loop", {})
        daemon_out.flush()
        levels = log_levels(log_path.read_text())
        events = anything_happened(loop, levels)
        if unanswered:
            events.append(f"{len(unanswered)} commands unanswered (at s {unanswered[:20]})")
        stalls, onsets = LogStalls(RATE_HZ), FailsafeOnsets()
        read_ticks(rover.directory / "logs", stalls, onsets)
        seen = witnesses_seen(witness_outs)
        verdict = witness_verdict(seen, stalls.found, stalls.samples)
        _infos, witnessed, watched = seen
        failsafes = failsafe_verdicts(onsets.found, witnessed, watched)
        kept = None
        if events:
            kept = args.keep / time.strftime("soak-%Y%m%dT%H%M%SZ", time.gmtime())
            kept.mkdir(parents=True, exist_ok=True)
            for mcap in (rover.directory / "logs").glob("*.mcap"):
                shutil.copy2(mcap, kept)
            shutil.copy2(log_path, kept / "roverd.log")
            for out in witness_outs:
                if out.exists():
                    shutil.copy2(out, kept / out.name.removeprefix(log_path.stem + "."))
    result = {
        "seconds": args.seconds,
        "realtime_priority": args.realtime,
        "cpu": args.cpu,
        "laps": laps,
        "ticks": loop.get("ticks"),
        "sample_ticks": loop.get("sample_ticks"),
        "period_error_us_p50_p99_max": loop.get("period_error_us"),
        "exec_time_us_p50_p99_max": loop.get("exec_time_us"),
        "sample_age_ms_p50_p99_max": loop.get("sample_age_ms"),
        "run_max": loop.get("run_max"),
        "period_error_hist_us": loop.get("period_error_hist_us"),
        "sample_age_hist_ms": loop.get("sample_age_hist_ms"),
        "failsafes_by_reason": loop.get("failsafes_by_reason"),
        "failsafes_judged": failsafes,
        "failsafes_unexplained": sum(f["verdict"] == "unexplained" for f in failsafes),
        "overruns": loop.get("overruns"),
        "missed_periods": loop.get("missed_periods"),
        "rss_mb_each_minute": rss,
        "rss_mb_end": rss_end,
        "telemetry_received": telemetry_count[0],
        "counters": final.get("counters"),
        "daemon_log_lines": levels,
        "unanswered_commands": unanswered,
        "stalls": verdict,
        "events": events,
        "kept": str(kept) if kept else None,
    }
    log_path.unlink()
    for out in witness_outs:
        out.unlink(missing_ok=True)
    print(json.dumps(result, indent=2))
    if args.out:
        args.out.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
