"""Benchmark: the flight recorder's cost to the daemon, thread by thread; a log's replay speed.

Method (recorder cost):
- the run: ``roverd-hil`` and ``roverd`` as separate processes (``roverd demo``'s
  fake rover, real-time priority off unless ``--realtime N``, the CPU wake-up
  latency request off unless ``--cpu-dma-latency-us N``), the rover following a straight path in
  PATH mode at 100 Hz with telemetry at 50 Hz and one heartbeat every 0.5 s,
  ``[log] enabled = false`` ("off") or ``true`` ("on", with ``[log]
  batch_ticks`` from ``--batch-ticks``, default 1 as shipped); after 2 s past
  start-up, a window of ``--seconds``;
- alternation: ``--repeats`` pairs, in the order off on, on off, off on, ...
  (each pair reversed from the last, so a drift of the machine's load over
  the benchmark falls on both settings alike);
- CPU per thread: each of the daemon's threads'
  ``/proc/<pid>/task/<tid>/schedstat`` (time on a CPU, nanoseconds) at the
  start and the end of the window, grouped by the thread's OS name
  (``roverd.osthread``): ``loop`` is the main thread (tid = pid), ``post-tick``
  and ``flight-recorder`` are named so, ``python, other`` is any other Python
  thread (the bridge's, which keep the interpreter's name), ``zenoh`` every
  other thread (Zenoh's Rust runtime); ``exited`` is the process's user +
  system time (``/proc/<pid>/stat``, all threads, dead ones included) less
  the live threads' sum (threads that ended in the window);
- per tick: each group's CPU seconds over the ticks in the window (the
  daemon's tick rate from two of its status messages, times the window's wall
  time), in microseconds, so the figure compares with the in-process cost of
  one tick's records; and as a share of one core;
- figures: per group, the median over the runs of each setting and the
  spread (min-max); the added cost is the difference of the medians; the
  added share is (on - off) / off of the total CPU per tick; the spread of the
  pairs' own differences says whether the sign holds run to run.
- checking the method: ``--burn-us N`` makes the "on" runs' recorder
  deliberately expensive (a busy loop of N us in every ``/tick`` record, on
  the post-tick thread where records are built: a ``sitecustomize`` on the
  daemon's ``PYTHONPATH`` wraps ``FlightRecorder.log``; the daemon's code is
  not changed); the benchmark must then show about N us a tick more on
  ``post-tick`` (``tests/test_bench_recorder.py`` holds it).

Method (where the recorder's time goes, ``--parts``): one run as above with
the recorder on, and the record side's calls on the post-tick thread each
timed in place with ``perf_counter_ns`` by wrappers that a ``sitecustomize``
on the daemon's ``PYTHONPATH`` puts around them (``tools.dev.timed_calls``;
the daemon's code is not changed; a wrapper adds about a microsecond, cold): the tick record's dict
(``LogFeed.tick_record``), its encoding and framing
(``FlightRecorder.log`` of ``/tick``), the whole ``/tick`` job
(``LogFeed._log_tick``, the two before included), the pose records
(``LogFeed._log_pose``, every ``POSE_EVERY_TICKS``), the write
(``FlightRecorder.kick``: since the mapped windows, only a file's opening and
the records that straddle two windows), and for scale the telemetry job. Per part: the
median and p90 of a call over its calls after the first fifth (start-up), and the
median's share of a tick (times calls a tick). These are the parts' cost as
the daemon runs them, cold (the thread runs once a tick, after the loop).
Then, for the write's floor, one ``os.write`` of a tick's 1140 bytes appended
every 10 ms to a file in the temporary directory, alone (400 writes).

Method (replay speed): a 300 s flight log of ``roverd-sim`` (rear-steer-stuck,
adaptive) and the controller replay over it, simulated seconds per wall
second, and whether it matched exactly.

    python -m tools.dev.bench_recorder [--seconds 20] [--repeats 5] [--burn-us 0] [--no-replay]
        [--realtime 20] [--cpu-dma-latency-us 0] [--batch-ticks 1]
    python -m tools.dev.bench_recorder --parts [--seconds 20]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import tempfile
import textwrap
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from roverd import native
from roverd.log.flightlog_reader import load_log
from roverd.replay import replay
from roverd.sim.runner import ControllerKind, run_scenario
from roverd.sim.scenario import load_scenario
from roverd.tools.demo import (
    add_cpu_dma_latency_argument,
    fake_rover,
    send_until_accepted,
    wait_for_rover,
)
from roverd.tools.flightlog_fixtures import sim_recorder
from tools.dev.timed_calls import Timed, daemon_rows, sitecustomize_for_children, timed_calls

SCENARIOS = Path(__file__).resolve().parents[2] / "config/scenarios"
GROUPS = ("loop", "post-tick", "flight-recorder", "python, other", "zenoh", "exited")
WARM_UP_S = 2.0


@dataclass
class Run:
    log_enabled: bool
    wall_s: float
    ticks: float
    cpu_s: dict[str, float]  # per group, and "total"
    overruns: int
    exec_p50_us: float

    def per_tick_us(self, group: str) -> float:
        return self.cpu_s[group] / self.ticks * 1e6

    def core_share(self, group: str) -> float:
        return self.cpu_s[group] / self.wall_s


def thread_cpu_ns(pid: int) -> dict[int, tuple[str, int]]:
    """tid -> (OS name, nanoseconds on a CPU so far) for each live thread of ``pid``."""
    threads: dict[int, tuple[str, int]] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            comm = (task / "comm").read_text().strip()
            runtime_ns = int((task / "schedstat").read_text().split()[0])
        except (OSError, ValueError, IndexError):
            continue  # the thread ended while we looked
        threads[int(task.name)] = (comm, runtime_ns)
    return threads


def process_cpu_s(pid: int) -> float:
    """User plus system CPU time of a process so far, all threads, ended ones included."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def thread_group(pid: int, tid: int, comm: str, main_comm: str) -> str:
    """Which of ``GROUPS`` a thread belongs to, by its id and OS name."""
    if tid == pid:
        return "loop"
    if comm in ("post-tick", "flight-recorder"):
        return comm
    if comm == main_comm:
        return "python, other"  # a Python thread that did not name itself
    return "zenoh"


def cpu_by_group(
    pid: int,
    before: dict[int, tuple[str, int]],
    after: dict[int, tuple[str, int]],
    process_s: float,
) -> dict[str, float]:
    """CPU seconds per group between two ``thread_cpu_ns`` readings; ``process_s`` the
    process's own figure over the same window (what ended threads used is the rest)."""
    main_comm = after.get(pid, before.get(pid, ("", 0)))[0]
    cpu = dict.fromkeys(GROUPS, 0.0)
    for tid, (comm, runtime_ns) in after.items():
        start_ns = before.get(tid, (comm, 0))[1]
        cpu[thread_group(pid, tid, comm, main_comm)] += (runtime_ns - start_ns) / 1e9
    live = sum(cpu.values())
    cpu["exited"] = max(0.0, process_s - live)
    cpu["total"] = max(process_s, live)
    return cpu


def _tick_count(gs: Any) -> tuple[float, int]:
    status = gs.latest("status", 3.0)
    assert status is not None, "no status from the daemon"
    return float(status["t_s"]), int(status["loop"]["ticks"])


def measure_run(
    seconds: float, log_enabled: bool, loop: dict[str, Any] | None = None, batch_ticks: int = 1
) -> Run:
    """One HIL run driving PATH; the daemon's CPU by thread group over ``seconds``;
    ``loop``: the daemon's ``[loop]`` settings beyond the demo's (no privileges);
    ``batch_ticks``: the recorder's ``[log] batch_ticks``."""
    log = {"enabled": log_enabled, "batch_ticks": batch_ticks}
    overrides: dict[str, Any] = {"log": log, "loop": loop or {}}
    with fake_rover(overrides, "bench") as rover:
        gs, pid = rover.gs, rover.daemon.pid
        wait_for_rover(gs, 20.0)
        send_until_accepted(gs, {"type": "arm"})
        send_until_accepted(gs, {"type": "path", "points": [[0.0, 0.0, 1.0], [200.0, 0.0, 1.0]]})
        send_until_accepted(gs, {"type": "mode", "mode": "PATH"})
        time.sleep(WARM_UP_S)
        t_first, n_first = _tick_count(gs)
        threads0, process0, wall0 = thread_cpu_ns(pid), process_cpu_s(pid), time.monotonic()
        end = wall0 + seconds
        while time.monotonic() < end:
            gs.send({"type": "heartbeat"})
            time.sleep(max(0.0, min(0.5, end - time.monotonic())))
        threads1, process1, wall1 = thread_cpu_ns(pid), process_cpu_s(pid), time.monotonic()
        t_last, n_last = _tick_count(gs)
        status = gs.latest("status", 3.0)
        logs = list((rover.directory / "logs").glob("*.mcap"))
    assert bool(logs) == log_enabled, "the recorder setting did not take"
    assert status is not None and t_last > t_first, "no second status message"
    wall = wall1 - wall0
    rate = (n_last - n_first) / (t_last - t_first)
    return Run(
        log_enabled,
        wall,
        rate * wall,
        cpu_by_group(pid, threads0, threads1, process1 - process0),
        int(status["loop"]["overruns"]),
        float(status["loop"]["exec_time_us"][0]),
    )


BURN_SITECUSTOMIZE = """\
# written by tools.dev.bench_recorder --burn-us: a deliberately expensive recorder
import time

from roverd.log import flightlog

_BURN_NS = {burn_ns}
_log = flightlog.FlightRecorder.log


def _burning_log(self, topic, t_ns, record):
    if topic == "/tick":
        end = time.perf_counter_ns() + _BURN_NS
        while time.perf_counter_ns() < end:
            pass
    return _log(self, topic, t_ns, record)


flightlog.FlightRecorder.log = _burning_log
"""


@contextlib.contextmanager
def burning_recorder(burn_us: float) -> Iterator[None]:
    """Child processes started inside get a recorder that burns ``burn_us`` a tick record."""
    text = textwrap.dedent(BURN_SITECUSTOMIZE.format(burn_ns=round(burn_us * 1000)))
    with sitecustomize_for_children(text, "roverd-burn-"):
        yield


PARTS = (
    Timed("tick record: the dict", "roverd.loop.logfeed", "LogFeed", "tick_record"),
    Timed(
        "tick record: encode and frame", "roverd.log.flightlog", "FlightRecorder", "log", "/tick"
    ),
    Timed("tick record: whole job", "roverd.loop.logfeed", "LogFeed", "_log_tick"),
    Timed("pose records: whole job", "roverd.loop.logfeed", "LogFeed", "_log_pose"),
    Timed("write (kick)", "roverd.log.flightlog", "FlightRecorder", "kick"),
    Timed(
        "telemetry job (not the recorder)",
        "roverd.loop.reporting",
        "Reporter",
        "_publish_telemetry",
    ),
)


def measure_parts(seconds: float) -> tuple[dict[str, list[int]], Run]:
    """One run with the recorder on and its calls timed in place (see the module)."""
    with timed_calls(PARTS) as out:
        run = measure_run(seconds, True)
        rows = daemon_rows(out)
    if rows is None:
        raise SystemExit("no part was timed (the wrappers did not reach the daemon)")
    return rows, run


def parts_table(rows: dict[str, list[int]], ticks: int) -> str:
    lines = [
        f"{'part (post-tick thread)':34} {'calls':>7} {'p50 us':>7} {'p90 us':>7} {'a tick':>7}"
    ]
    for name in (p.name for p in PARTS):
        skip = len(rows[name]) // 5  # start-up's calls out
        values = sorted(v / 1000.0 for v in rows[name][skip:])
        if not values:
            continue
        p50 = values[len(values) // 2]
        p90 = values[min(len(values) - 1, round(0.9 * (len(values) - 1)))]
        per_tick = p50 * len(rows[name]) / max(1, ticks)
        lines.append(f"{name:34} {len(rows[name]):7d} {p50:7.1f} {p90:7.1f} {per_tick:7.1f}")
    lines.append(
        "(a tick: the median call times the calls a tick; the whole /tick job includes "
        "the dict and the encoding)"
    )
    return "\n".join(lines)


def write_floor(n: int = 400, size: int = 1140) -> tuple[float, float]:
    """p50 and p90 (us) of one ``os.write`` of ``size`` bytes appended every 10 ms to a file
    in the temporary directory (where the benchmark's daemon logs): the kick's floor."""
    times: list[int] = []
    data = bytes(size)
    with tempfile.TemporaryDirectory(prefix="roverd-write-") as tmp:
        fd = os.open(Path(tmp) / "floor.bin", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            for _ in range(n):
                time.sleep(0.01)
                t0 = time.perf_counter_ns()
                os.write(fd, data)
                times.append(time.perf_counter_ns() - t0)
        finally:
            os.close(fd)
    times.sort()
    return times[n // 2] / 1000.0, times[(9 * n) // 10] / 1000.0


def measure(
    seconds: float,
    repeats: int,
    burn_us: float = 0.0,
    loop: dict[str, Any] | None = None,
    batch_ticks: int = 1,
) -> list[Run]:
    """``repeats`` pairs of runs, off and on, each pair in the reverse order of the last."""
    runs: list[Run] = []
    for k in range(repeats):
        for enabled in (False, True) if k % 2 == 0 else (True, False):
            if enabled and burn_us > 0:
                with burning_recorder(burn_us):
                    runs.append(measure_run(seconds, True, loop, batch_ticks))
            else:
                runs.append(measure_run(seconds, enabled, loop, batch_ticks))
    return runs


@dataclass
class Summary:
    off_us: dict[str, float]  # median CPU per tick
    on_us: dict[str, float]
    spread_off: dict[str, tuple[float, float]]
    spread_on: dict[str, tuple[float, float]]
    pair_added_share: list[float]  # each pair's (on - off) / off of the total
    core_off: float
    core_on: float

    @property
    def added_us(self) -> dict[str, float]:
        return {g: self.on_us[g] - self.off_us[g] for g in self.on_us}

    @property
    def added_share(self) -> float:
        return (self.on_us["total"] - self.off_us["total"]) / self.off_us["total"]


def summarise(runs: list[Run]) -> Summary:
    groups = (*GROUPS, "total")
    off = [r for r in runs if not r.log_enabled]
    on = [r for r in runs if r.log_enabled]

    def median(rs: list[Run], g: str) -> float:
        return statistics.median(r.per_tick_us(g) for r in rs)

    def spread(rs: list[Run], g: str) -> tuple[float, float]:
        values = [r.per_tick_us(g) for r in rs]
        return min(values), max(values)

    pairs = [
        (a.per_tick_us("total"), b.per_tick_us("total"))
        for a, b in zip(off, on, strict=False)  # the k-th off run beside the k-th on run
    ]
    return Summary(
        {g: median(off, g) for g in groups},
        {g: median(on, g) for g in groups},
        {g: spread(off, g) for g in groups},
        {g: spread(on, g) for g in groups},
        [(b - a) / a for a, b in pairs],
        statistics.median(r.core_share("total") for r in off),
        statistics.median(r.core_share("total") for r in on),
    )


def table(summary: Summary, n: int) -> str:
    lines = [
        f"daemon CPU per tick by thread, us (median [min-max] of {n} runs each; on - off: "
        "difference of the medians)",
        f"{'thread':16} {'recorder off':>22} {'recorder on':>22} {'on - off':>9}",
    ]
    for g in (*GROUPS, "total"):
        lo_off, hi_off = summary.spread_off[g]
        lo_on, hi_on = summary.spread_on[g]
        lines.append(
            f"{g:16} {summary.off_us[g]:7.1f} [{lo_off:6.1f}-{hi_off:6.1f}] "
            f"{summary.on_us[g]:7.1f} [{lo_on:6.1f}-{hi_on:6.1f}] {summary.added_us[g]:+9.1f}"
        )
    shares = ", ".join(f"{s * 100:+.1f}%" for s in summary.pair_added_share)
    lines.append(
        f"daemon CPU: {summary.core_off * 100:.1f}% of a core without the recorder, "
        f"{summary.core_on * 100:.1f}% with it; added {summary.added_share * 100:+.1f}% "
        f"(pairs: {shares})"
    )
    return "\n".join(lines)


def replay_figures() -> tuple[float, bool, int]:
    scenario = load_scenario(SCENARIOS / "rear-steer-stuck.toml").model_copy(
        update={"duration_s": 300.0}
    )
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "log.mcap"
        recorder = sim_recorder(path, scenario, "adaptive")
        run_scenario(scenario, ControllerKind.ADAPTIVE, recorder=recorder)
        recorder.close()
        log = load_log(path)
        t0 = time.perf_counter()
        result = replay(log)
        wall = time.perf_counter() - t0
    return scenario.duration_s / wall, result.identical, result.ticks


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="the window of each run")
    parser.add_argument("--repeats", type=int, default=5, help="pairs of runs, off and on")
    parser.add_argument(
        "--burn-us", type=float, default=0.0, help="a recorder made this much dearer a tick"
    )
    parser.add_argument("--no-replay", action="store_true", help="skip the replay figure")
    parser.add_argument("--parts", action="store_true", help="time the record side's calls")
    parser.add_argument("--realtime", type=int, default=0, help="the daemon's SCHED_FIFO priority")
    parser.add_argument(
        "--batch-ticks", type=int, default=1, help="the recorder's [log] batch_ticks"
    )
    add_cpu_dma_latency_argument(parser)
    args = parser.parse_args()
    print(f"roverd's controller and simulator modules: {native.mode()}")
    loop = {"realtime_priority": args.realtime, "cpu_dma_latency_us": args.cpu_dma_latency_us}
    if args.parts:
        rows, run = measure_parts(args.seconds)
        ticks = max(len(rows["tick record: whole job"]), 1)
        print(parts_table(rows, ticks))
        p50, p90 = write_floor()
        print(f"one os.write of 1140 bytes every 10 ms, alone: p50 {p50:.1f} us, p90 {p90:.1f} us")
        print(
            f"the run: {run.per_tick_us('post-tick'):.0f} us of post-tick CPU a tick, "
            f"{run.per_tick_us('total'):.0f} us in all; load average "
            + " ".join(f"{x:.2f}" for x in os.getloadavg())
        )
        return 0
    runs = measure(args.seconds, args.repeats, args.burn_us, loop, args.batch_ticks)
    for r in runs:
        print(
            f"  recorder {'on ' if r.log_enabled else 'off'}: {r.ticks:.0f} ticks in "
            f"{r.wall_s:.1f} s, {r.per_tick_us('total'):.0f} us a tick, "
            f"{r.core_share('total') * 100:.1f}% of a core, overruns {r.overruns}, "
            f"tick p50 {r.exec_p50_us:.0f} us"
        )
    if args.burn_us > 0:
        print(f"(the 'on' runs' recorder burns {args.burn_us:.0f} us in each /tick record)")
    print(table(summarise(runs), args.repeats))
    print("load average at the end: " + " ".join(f"{x:.2f}" for x in os.getloadavg()))
    if not args.no_replay:
        factor, identical, ticks = replay_figures()
        print(
            f"replay of a 300 s log ({ticks} ticks): {factor:.0f} x real time, "
            f"{'identical' if identical else 'DIFFERENT'} outputs"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
