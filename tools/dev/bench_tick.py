"""Benchmark: one daemon tick in this process, and where its time goes.

Method: a :class:`~roverd.loop.rover.Rover` with the shipped configuration
(telemetry at 50 Hz, status at 1 Hz) on in-process fakes of the devices and of
the ground link (``tests/fakes.py``: the JSON is built and handed over, not
sent), following a straight path in PATH mode on a NAV420 sample that moves
1 cm a tick, ticked ``--ticks`` times back to back on a 10 ms clock of its
own; each tick is timed with ``perf_counter_ns``; p50/p99/max. Run with the
flight recorder off and on (to a temporary file), alternately ``--repeats``
times, and the CPU time of the whole process (the recorder's writer thread
included) per tick, medians of the repeats. The reports are built after each
tick on the post-tick thread, as in the daemon (``--inline``: in the tick).
``--profile`` adds a cProfile table of the tick's callees (cProfile inflates
small calls: read it for shares, not absolute times). No serial port, Zenoh or other process is in
this figure: the HIL figure is ``tools.dev.bench_loop``. ``--sleep-ms 10``
sleeps that long between ticks, as the daemon waits for its sensor: the tick
then starts with its code and data cold (on this 2-vCPU machine a tick took
about 4 x as long as back to back), which is the daemon's case. ``--spin``
busy-waits those milliseconds instead, so that this thread never leaves its CPU
idle: if the tick is still slow after a spin, the CPU's idle state (a halted
vCPU, a deep C-state) is not what made it slow.

``--gaps-ms 0,0.3,1,3,10`` asks how the cold price grows with the wait: one
run (recorder off) in which each tick follows one of those gaps, slept or
busy-waited, five ticks of one and then the next in turn, so that every gap
sees the same minutes of a machine whose speed drifts between runs; p50/p90
by gap. With ``--inline`` this process has one thread of its own, so
nothing of ours runs between the ticks.

    python -m tools.dev.bench_tick [--ticks 3000] [--repeats 3] [--sleep-ms 0 [--spin]]
        [--profile]
    python -m tools.dev.bench_tick --gaps-ms 0,0.3,1,3,10 [--ticks 5400] [--inline]
"""

from __future__ import annotations

import argparse
import cProfile
import gc
import io
import json
import math
import pstats
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]


def _rover(recorder_path: Path | None) -> tuple[Any, Any]:
    sys.path.insert(0, str(ROOT))
    from roverd.config import RoverConfig  # noqa: PLC0415
    from roverd.log.flightlog import FlightRecorder  # noqa: PLC0415
    from roverd.loop.rover import Rover  # noqa: PLC0415
    from tests.fakes import FakeLink, FakeNav, FakeServo, nav_sample  # noqa: PLC0415

    cfg = RoverConfig.model_validate({"security": {"mode": "none"}})  # as the tests' rig
    recorder = FlightRecorder(recorder_path, {"source": "bench"}, "") if recorder_path else None
    nav = FakeNav(sample=nav_sample(speed=1.0))  # moving north at 1 m/s from the start
    nav.last_raw = b"\x55\x55N" + bytes(34)  # the bytes of one packet, as the flight log gets
    link = FakeLink()
    rover = Rover(cfg, nav, FakeServo(), link, recorder=recorder)
    return rover, recorder


def busy_wait(seconds: float) -> None:
    """Spin for ``seconds`` without giving up the CPU (``--spin``)."""
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def _driving(recorder_path: Path | None, inline: bool) -> tuple[Any, Any, Any, float]:
    """The rover in PATH mode on a straight path, its reports deferred to a post-tick thread
    as in the daemon (none with ``inline``); (rover, recorder, post-tick, its clock [s])."""
    from roverd.loop.posttick import PostTick  # noqa: PLC0415

    rover, recorder = _rover(recorder_path)
    post = None if inline else PostTick()
    link = rover.link
    link.presence.append(("laptop", True))
    t = 100.0
    for command in (
        {"type": "take"},
        {"type": "arm"},
        {"type": "path", "points": [[0.0, 0.0, 1.0], [500.0, 0.0, 1.0]], "lookahead_m": 2.0},
        {"type": "mode", "mode": "PATH"},
    ):
        link.inbox.append(
            ("laptop", json.dumps({"schema": 1, "seq": 1, "command": command}).encode())
        )
        t += 0.01
        rover.tick(t)
    assert str(rover.mode) == "PATH", rover.modes.last_transition
    if post is not None:  # as the daemon: the reports are built after the tick
        rover.reporter.defer_to(post.submit, rover.cfg.log.batch_ticks)
    gc.collect()
    gc.freeze()
    return rover, recorder, post, t


def _next_input(rover: Any, k: int, north_rad: float) -> None:
    """Tick ``k``'s sample (1 cm further north) and, every 50 ticks, an operator's heartbeat."""
    link = rover.link
    rover.nav.sample = replace(rover.nav.sample, latitude_rad=north_rad + k * 0.01 / 6.371e6)
    if k % 50 == 0:
        link.inbox.append(("laptop", b'{"schema": 1, "seq": 2, "command": {"type": "heartbeat"}}'))
        link.telemetry.clear()
        link.status.clear()
        link.replies.clear()
        rover.servo.written.clear()


def run_gaps(
    ticks: int, gaps_ms: list[float], block: int = 5, inline: bool = False
) -> dict[str, list[float]]:
    """Tick after each of ``gaps_ms``, slept and busy-waited, in turn (``block`` ticks of one
    gap, then the next), so that every gap sees the same minutes of the machine; the tick
    times [us] by gap, sorted, keyed ``"sleep 1 ms"`` / ``"spin 1 ms"`` (a gap of 0: ``"back
    to back"``)."""
    kinds = [(g, spin) for g in gaps_ms for spin in ((False, True) if g > 0 else (False,))]
    times_by_kind: list[list[float]] = [[] for _ in kinds]
    rover, _, post, t = _driving(None, inline)
    north_rad = rover.nav.sample.latitude_rad
    for k in range(ticks):
        kind = (k // block) % len(kinds)
        gap_ms, spin = kinds[kind]
        if gap_ms > 0:
            (busy_wait if spin else time.sleep)(gap_ms / 1000.0)
        t += 0.01
        _next_input(rover, k, north_rad)
        t0 = time.perf_counter_ns()
        rover.tick(t)
        t1 = time.perf_counter_ns()  # first: building the gap's name here would be timed too
        times_by_kind[kind].append((t1 - t0) / 1000.0)
        if post is not None:
            post.kick()
    if post is not None:
        rover.reporter.log.flush()
        post.close()
    gc.unfreeze()
    return {
        _gap_name(g, spin): sorted(times)
        for (g, spin), times in zip(kinds, times_by_kind, strict=True)
    }


def _gap_name(gap_ms: float, spin: bool) -> str:
    if gap_ms <= 0:
        return "back to back"
    return f"{'spin' if spin else 'sleep'} {gap_ms:g} ms"


def run(
    ticks: int,
    record: bool,
    profile: bool = False,
    sleep_s: float = 0.0,
    inline: bool = False,
    pause: Callable[[float], None] = time.sleep,
) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        rover, recorder, post, t = _driving(Path(tmp) / "bench.mcap" if record else None, inline)
        times = []
        north_rad = rover.nav.sample.latitude_rad
        profiler = cProfile.Profile() if profile else None
        cpu0 = time.process_time()
        for k in range(ticks):
            t += 0.01
            _next_input(rover, k, north_rad)
            t0 = time.perf_counter_ns()
            if profiler:
                profiler.enable()
            rover.tick(t)
            if profiler:
                profiler.disable()
            times.append((time.perf_counter_ns() - t0) / 1000.0)
            if post is not None:
                post.kick()
                if k % 10 == 0 and recorder is not None:
                    recorder.kick()
            if sleep_s > 0:
                pause(sleep_s)
        if post is not None:
            rover.reporter.log.flush()
            post.close()
        cpu = time.process_time() - cpu0
        if recorder:
            recorder.close()
        gc.unfreeze()
    times.sort()
    out: dict[str, Any] = {
        "p50_us": times[len(times) // 2],
        "p99_us": times[int(len(times) * 0.99)],
        "max_us": times[-1],
        "cpu_us_per_tick": cpu / ticks * 1e6,
        "mode": str(rover.mode),
    }
    if profiler:
        stream = io.StringIO()
        pstats.Stats(profiler, stream=stream).sort_stats("cumulative").print_stats(35)
        out["profile"] = stream.getvalue()
    return out


def _print_gaps(ticks: int, gaps_ms: list[float], inline: bool) -> int:
    by_gap = run_gaps(ticks, gaps_ms, inline=inline)
    for name, times in by_gap.items():
        label = name if name == "back to back" else f"after a {name}"
        print(
            f"tick {label}: p50 {times[len(times) // 2]:.0f} us, "
            f"p90 {times[int(len(times) * 0.9)]:.0f} us ({len(times)} ticks, recorder off)"
        )
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--ticks", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--sleep-ms", type=float, default=0.0, help="sleep between ticks")
    parser.add_argument("--inline", action="store_true", help="reports built in the tick")
    parser.add_argument(
        "--spin", action="store_true", help="busy-wait the --sleep-ms instead of sleeping"
    )
    parser.add_argument(
        "--gaps-ms", help="comma-separated waits before a tick, in turn within one run"
    )
    args = parser.parse_args()
    if args.gaps_ms:
        return _print_gaps(args.ticks, [float(g) for g in args.gaps_ms.split(",")], args.inline)
    results: dict[bool, list[dict[str, Any]]] = {False: [], True: []}
    for _ in range(args.repeats):
        for record in (False, True):
            results[record].append(
                run(
                    args.ticks,
                    record,
                    sleep_s=args.sleep_ms / 1000.0,
                    inline=args.inline,
                    pause=busy_wait if args.spin else time.sleep,
                )
            )
    for record in (False, True):
        rs = results[record]

        def med(key: str, rs: list[dict[str, Any]] = rs) -> float:
            return float(statistics.median(r[key] for r in rs))

        print(
            f"tick, recorder {'on ' if record else 'off'}: p50 {med('p50_us'):.0f} us, "
            f"p99 {med('p99_us'):.0f} us, max {med('max_us'):.0f} us; "
            f"CPU {med('cpu_us_per_tick'):.0f} us a tick (median of {args.repeats} x "
            f"{args.ticks} ticks, mode {rs[0]['mode']})"
        )
    off = statistics.median(r["cpu_us_per_tick"] for r in results[False])
    on = statistics.median(r["cpu_us_per_tick"] for r in results[True])
    print(f"recorder adds {(on - off) / off * 100:+.1f}% CPU to the tick ({on - off:.0f} us)")
    if args.profile:
        print(run(args.ticks, True, profile=True)["profile"])
    if not math.isfinite(on):
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
