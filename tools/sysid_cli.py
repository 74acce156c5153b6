"""``roverd-sysid``: fit eq. 22 and eq. 24 to the identification manoeuvres in flight logs.

    roverd-sysid LOG.mcap [LOG2.mcap ...] [--windows 5] [--json]

Throttle-step data are the contiguous stretches of MANUAL (or simulated)
driving with the steering at zero and the throttle changing; steering-step
data the stretches at a constant throttle with the steering changing. Each
stretch is fitted over several windows with different start and end points
(paper section 5.1), by output-error least squares; the coefficients are
averaged, their spread and the worst R^2 reported, and the TOML for the
rover's ``[controller.model]`` printed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from roverd.flightlog import load_log
from roverd.sysid import AveragedFit, ChannelFit, average, fit_output_error, windows

MIN_WINDOW_S = 15.0
DRIVING_MODES = ("MANUAL", "SIM")


def _runs(mask: np.ndarray, min_len: int) -> list[slice]:
    """Contiguous runs of True at least ``min_len`` long."""
    runs, start = [], None
    for i, flag in enumerate([*mask.tolist(), False]):
        if flag and start is None:
            start = i
        elif not flag and start is not None:
            if i - start >= min_len:
                runs.append(slice(start, i))
            start = None
    return runs


def _series(ticks: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    def col(key: str) -> np.ndarray:
        return np.array([np.nan if t[key] is None else t[key] for t in ticks], dtype=float)

    outputs = np.array([t["outputs"] for t in ticks], dtype=float)
    valid = np.array([t["state_valid"] and t["mode"] in DRIVING_MODES for t in ticks])
    return {
        "t": col("t_s"),
        "v": col("speed_m_s"),
        "r": col("yaw_rate_rad_s"),
        "throttle": outputs[:, :2].mean(axis=1),
        "steer": outputs[:, 2:].mean(axis=1),
        "valid": valid,
    }


def fit_logs(paths: list[Path], n_windows: int) -> tuple[AveragedFit | None, AveragedFit | None]:
    speed_fits: list[ChannelFit] = []
    yaw_fits: list[ChannelFit] = []
    for path in paths:
        log = load_log(path)
        if not log.ticks:
            continue
        s = _series(log.ticks)
        dt = float(np.median(np.diff(s["t"])))
        min_len = round(MIN_WINDOW_S / dt)
        straight = s["valid"] & (np.abs(s["steer"]) < 1e-6)
        for run in _runs(straight, min_len):
            if np.ptp(s["throttle"][run]) > 0.05:
                for w in windows(run.stop - run.start, n_windows, min_len):
                    seg = slice(run.start + w.start, run.start + w.stop)
                    speed_fits.append(fit_output_error(s["v"][seg], s["throttle"][seg], dt))
        steady = s["valid"] & (np.abs(s["throttle"] - 0.35) < 0.01) & (np.abs(s["v"]) > 0.3)
        for run in _runs(steady, min_len):
            if np.ptp(s["steer"][run]) > 0.02:
                for w in windows(run.stop - run.start, n_windows, min_len):
                    seg = slice(run.start + w.start, run.start + w.stop)
                    yaw_fits.append(
                        fit_output_error(s["r"][seg], s["v"][seg] * s["steer"][seg], dt)
                    )
    return (average(speed_fits) if speed_fits else None, average(yaw_fits) if yaw_fits else None)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="roverd-sysid", description=__doc__.split("\n")[0])
    parser.add_argument("logs", type=Path, nargs="+")
    parser.add_argument("--windows", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    speed, yaw = fit_logs(args.logs, args.windows)
    if speed is None and yaw is None:
        print(
            "roverd-sysid: no throttle-step or steering-step data in these logs "
            "(run roverctl sysid throttle-steps / steering-steps in MANUAL)",
            file=sys.stderr,
        )
        return 1
    result: dict[str, Any] = {}
    if speed:
        result.update(
            Kdv=speed.damping,
            Kv=speed.gain,
            Kdv_spread=speed.damping_spread,
            Kv_spread=speed.gain_spread,
            speed_r_squared_min=speed.r_squared_min,
            speed_windows=len(speed.windows),
        )
    if yaw:
        result.update(
            Kdr=yaw.damping,
            Kw=yaw.gain,
            Kdr_spread=yaw.damping_spread,
            Kw_spread=yaw.gain_spread,
            yaw_r_squared_min=yaw.r_squared_min,
            yaw_windows=len(yaw.windows),
        )
    if args.json:
        print(json.dumps(result))
        return 0
    for name, fit, keys in (
        ("speed (eq. 22)", speed, ("Kdv", "Kv")),
        ("yaw (eq. 24)", yaw, ("Kdr", "Kw")),
    ):
        if fit is None:
            print(f"# {name}: no data")
            continue
        print(
            f"# {name}: {len(fit.windows)} windows, {keys[0]} {fit.damping:.4f} +- "
            f"{fit.damping_spread:.4f}, {keys[1]} {fit.gain:.4f} +- {fit.gain_spread:.4f}, "
            f"R^2 >= {fit.r_squared_min:.4f}"
        )
    print("[controller.model]")
    for key in ("Kdv", "Kv", "Kdr", "Kw"):
        if key in result:
            print(f"{key} = {result[key]:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
