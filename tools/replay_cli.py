"""roverd-replay: re-run a flight log through the same decoder and controller.

roverd-replay LOG.mcap                       the logged config: outputs must match exactly
roverd-replay LOG.mcap --config OTHER.toml   what those gains would have done, side by side
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from roverd.config import load_rover_config
from roverd.errors import ConfigError
from roverd.log.flightlog_reader import load_log
from roverd.logs import configure_logging
from roverd.replay import replay, summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="roverd-replay", description=__doc__.split("\n")[0])
    parser.add_argument("log", type=Path, nargs="+", help="a flight log, or a run's segments")
    parser.add_argument("--config", type=Path, help="replay with this rover config instead")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--plot", type=Path, metavar="DIR", help="logged vs replayed outputs")
    args = parser.parse_args(argv)
    configure_logging()  # the replayed rover's log lines to stderr: stdout is the result
    try:
        other = load_rover_config(args.config) if args.config else None
    except ConfigError as err:
        print(f"roverd-replay: {err}", file=sys.stderr)
        return 2
    log = load_log(*args.log)
    t0 = time.perf_counter()
    result = replay(log, other)
    wall = time.perf_counter() - t0
    data = summary(result, other is not None)
    span = float(result.t_s[-1] - result.t_s[0]) if result.ticks > 1 else 0.0
    data["realtime_factor"] = span / wall if wall > 0 else None
    if args.plot:
        from roverd.tools.report import plot_replay  # noqa: PLC0415

        print(f"wrote {plot_replay(result, args.plot)}", file=sys.stderr)
    if args.json:
        print(json.dumps(data))
    else:
        verdict = "identical to the log" if data["identical"] else "different from the log"
        print(
            f"{data['ticks']} ticks replayed ({span:.0f} s at {data['realtime_factor'] or 0:.0f} x "
            f"real time) with the {data['config']} config: outputs {verdict} "
            f"(max |difference| {data['max_abs_difference']:.3g})"
        )
        for name, value in data["rms_difference"].items():
            print(f"  rms difference {name:16} {value:.4g}")
    if other is None and not data["identical"]:
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
