"""Benchmark: what the flight recorder costs the daemon, and how fast a log replays.

Method:
- recorder cost: ``roverd`` on the HIL rig following a path in PATH mode at
  100 Hz, ``--seconds`` with ``[log] enabled = false`` and then with it on,
  repeated ``--repeats`` times alternately; the daemon's CPU time (user +
  system from /proc) over wall time, median of the repeats for each; the
  added share is (on - off) / off; overruns from the daemon's own status;
- replay speed: a 300 s flight log of ``roverd-sim`` (rear-steer-stuck,
  adaptive) and the controller replay over it, simulated seconds per wall
  second, and whether it matched exactly.

    python -m roverd.tools.bench_recorder [--seconds 30] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from roverd.flightlog import load_log
from roverd.replay import replay
from roverd.sim.runner import ControllerKind, run_scenario
from roverd.sim.scenario import load_scenario
from roverd.tools.bench_loop import loop_figures
from roverd.tools.flightlog_fixtures import sim_recorder

SCENARIOS = Path(__file__).resolve().parent.parent / "config/scenarios"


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
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    off, on, overruns = [], [], []
    for _ in range(args.repeats):
        a = loop_figures(args.seconds, log_enabled=False)
        b = loop_figures(args.seconds, log_enabled=True)
        off.append(a["cpu_fraction"])
        on.append(b["cpu_fraction"])
        overruns.append((a["overruns"], b["overruns"]))
    cpu_off, cpu_on = statistics.median(off), statistics.median(on)
    print(
        f"daemon CPU at 100 Hz: {cpu_off * 100:.1f}% of a core without the recorder, "
        f"{cpu_on * 100:.1f}% with it (median of {args.repeats}); added "
        f"{(cpu_on - cpu_off) / cpu_off * 100:+.1f}%"
    )
    print(f"  overruns (without, with) per run: {overruns}")
    factor, identical, ticks = replay_figures()
    print(
        f"replay of a 300 s log ({ticks} ticks): {factor:.0f} x real time, "
        f"{'identical' if identical else 'DIFFERENT'} outputs"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
