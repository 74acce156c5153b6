"""Benchmark: where the HIL daemon's tick spends its time, part by part.

    python -m roverd.tools.tick_sections [--seconds 30] [--realtime 20]

Method: the run of ``roverd.tools.bench_loop`` (``roverd-hil`` and ``roverd``
as separate processes, PATH driving at 100 Hz, telemetry at 50 Hz, the
flight recorder on), with the daemon's ``Rover.tick`` and the calls it makes
(the NAV420 intake, the ground link's intake, the failsafes, the controller
with the path follower, the servo write, the reporter's snapshot; and inside
them the path follower, the adaptive step, the Maestro link's write and its
service of replies, printed indented and left out of the shares) each timed
with ``perf_counter_ns`` by wrappers that a ``sitecustomize`` on the daemon's
``PYTHONPATH`` puts around them: the daemon's code is not changed. The ground
link's intake between ticks is not counted. Prints p50/p90/p99 of each part
over the ticks after the first 500, and each part's share of the summed
medians. The wrappers add about a microsecond a part.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
from pathlib import Path

from roverd.tools.demo import add_cpu_dma_latency_argument

PARTS = (
    ("nav420 intake", "roverd.navintake", "NavIntake", "read"),
    ("ground link intake", "roverd.intake", "GroundIntake", "drain"),
    ("failsafes", "roverd.rover", "Rover", "_apply_failsafes"),
    ("controller and path follower", "roverd.rover", "Rover", "_control"),
    ("servo write", "roverd.rover", "Rover", "_write_servos"),
    ("reporter snapshot", "roverd.reporting", "Reporter", "after_tick"),
)
# parts of the parts above (printed indented, left out of the shares)
SUBPARTS = (
    ("  path follower", "roverd.guidance", "PathFollower", "update"),
    ("  adaptive controller step", "roverd.control.adaptive", "AdaptiveController", "step"),
    ("  Maestro targets write", "roverd.drivers.maestro_link", "MaestroLink", "write_targets"),
    ("  Maestro replies, error poll", "roverd.drivers.maestro_link", "MaestroLink", "service"),
)

SITECUSTOMIZE = """
import atexit, importlib, json, os, time
_OUT = os.environ.get("ROVERD_TICK_SECTIONS_DIR")
_PARTS = {parts!r}
_rows = {{name: [] for name, *_ in _PARTS}}
_rows["whole tick"] = []
_in_tick = [False]
_pc = time.perf_counter_ns

def _timed(name, fn):
    def wrapper(*args, **kwargs):
        if not _in_tick[0]:
            return fn(*args, **kwargs)
        t0 = _pc()
        try:
            return fn(*args, **kwargs)
        finally:
            _rows[name].append(_pc() - t0)
    return wrapper

def _install():
    rover = importlib.import_module("roverd.rover")
    for name, module, cls, method in _PARTS:
        klass = getattr(importlib.import_module(module), cls)
        setattr(klass, method, _timed(name, getattr(klass, method)))
    tick = rover.Rover.tick
    def timed_tick(self, now_s):
        _in_tick[0] = True
        t0 = _pc()
        try:
            return tick(self, now_s)
        finally:
            _rows["whole tick"].append(_pc() - t0)
            _in_tick[0] = False
    rover.Rover.tick = timed_tick

def _dump():
    if _rows["whole tick"]:
        with open(os.path.join(_OUT, "sections-%d.json" % os.getpid()), "w") as fh:
            json.dump(_rows, fh)

if _OUT:
    try:
        _install()
        atexit.register(_dump)
    except Exception as err:
        print("tick_sections: not installed:", repr(err))
"""


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--realtime", type=int, default=0, help="the daemon's SCHED_FIFO priority")
    add_cpu_dma_latency_argument(parser)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="roverd-sections-") as tmp:
        site = Path(tmp) / "site"
        site.mkdir()
        parts = [list(p) for p in PARTS + SUBPARTS]
        (site / "sitecustomize.py").write_text(SITECUSTOMIZE.format(parts=parts))
        os.environ["ROVERD_TICK_SECTIONS_DIR"] = tmp
        os.environ["PYTHONPATH"] = os.pathsep.join(
            [str(site), *filter(None, [os.environ.get("PYTHONPATH")])]
        )
        from roverd.tools.bench_loop import loop_figures  # noqa: PLC0415

        loop = loop_figures(
            args.seconds,
            log_enabled=True,
            realtime=args.realtime,
            cpu_dma_latency_us=args.cpu_dma_latency_us,
        )
        dumps = sorted(Path(tmp).glob("sections-*.json"))
        if not dumps:
            print("no tick was timed (the wrappers did not reach the daemon)")
            return 1
        rows: dict[str, list[int]] = json.loads(dumps[0].read_text())
    print(
        f"daemon's own figures: tick execution p50 {loop['exec_time_us'][0]:.0f} us, "
        f"p99 {loop['exec_time_us'][1]:.0f} us; realtime priority {args.realtime}"
    )
    medians = {}
    print(f"{'part of the tick':32s} {'p50 us':>8s} {'p90 us':>8s} {'p99 us':>8s}  share")
    names = [name for name, *_ in PARTS + SUBPARTS] + ["whole tick"]
    for name in names:
        values = [v / 1000.0 for v in rows[name][500:]]
        if not values:
            continue
        medians[name] = statistics.median(values)
    top = {name for name, *_ in PARTS}
    parts_total = sum(v for k, v in medians.items() if k in top)
    for name in names:
        values = [v / 1000.0 for v in rows[name][500:]]
        if not values:
            continue
        share = f"{100.0 * medians[name] / parts_total:5.1f}%" if name in top else ""
        print(
            f"{name:32s} {medians[name]:8.1f} {percentile(values, 0.9):8.1f} "
            f"{percentile(values, 0.99):8.1f}  {share}"
        )
    print(f"ticks timed: {len(rows['whole tick'])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
