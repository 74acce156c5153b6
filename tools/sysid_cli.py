"""roverd-sysid: identify the rover from flight logs, then tune the controller for it.

    roverd-sysid LOG.mcap [LOG2.mcap ...] [--out controller.toml] [--max-speed 2.5] [--json]

Throttle data are the contiguous stretches of MANUAL (or simulated) driving
with the steering at zero and the throttle changing (``roverctl sysid
throttle-steps``); steering data the stretches at throttle 0.35 with the
steering changing (``roverctl sysid steering-steps``). Each stretch is fitted
over several windows with different start and end points (paper section
5.1) by output-error least squares of eq. 22 / eq. 24 behind a first-order
actuator lag (:func:`roverd.sim.sysid.fit_lagged`); the coefficients are
averaged and their spread and the worst R^2 reported. The averaged plant
goes to :func:`roverd.control.tuning.design_controller`, and the complete
``[controller]`` table it returns (model, feedback gains, reference
bandwidths, baseline gains) is printed, with the stability margins at the
speeds the rover drives, from 0.5 m/s to ``--max-speed`` (default: the top
of the adaptation's speed range in the rover config). The INS's white noise
(speed, yaw rate, heading) is measured over every driving sample
(:func:`roverd.sim.sysid.sensor_noise`) and bounds the design's gains.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from roverd.config import RoverConfig, load_rover_config
from roverd.control.tuning import PlantEstimate, Tuning, design_controller
from roverd.errors import ConfigError
from roverd.log.flightlog_reader import load_log
from roverd.sim.sysid import (
    AveragedLaggedFit,
    LaggedFit,
    average_lagged,
    fit_lagged,
    sensor_noise,
    windows,
)
from roverd.tomlwrite import dumps

MIN_WINDOW_S = 15.0
DRIVING_MODES = ("MANUAL", "SIM")
STEERING_THROTTLE = 0.35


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
        "psi": col("heading_rad"),
        "throttle": outputs[:, :2].mean(axis=1),
        "steer": outputs[:, 2:].mean(axis=1),
        "valid": valid,
    }


def _fit_windows(
    run: slice, n_windows: int, min_len: int, x: np.ndarray, w: np.ndarray, dt: float
) -> list[LaggedFit]:
    fits = []
    for win in windows(run.stop - run.start, n_windows, min_len):
        seg = slice(run.start + win.start, run.start + win.stop)
        fits.append(fit_lagged(x[seg], w[seg], dt))
    return fits


@dataclass(frozen=True)
class SensorNoise:
    """The INS's white noise as the logs show it, one deviation a sample (0.0: unknown)."""

    speed_m_s: float = 0.0
    yaw_rate_rad_s: float = 0.0
    heading_rad: float = 0.0


def _noise_of(series: list[dict[str, np.ndarray]]) -> SensorNoise:
    """Each signal's noise over the driving samples of every log (one estimate a log, the
    largest kept: a quiet log must not hide a noisy one)."""
    found: dict[str, list[float]] = {"v": [], "r": [], "psi": []}
    for s in series:
        for key, values in found.items():
            x = np.where(s["valid"], s[key], np.nan)
            values.append(sensor_noise(x, angle=key == "psi"))
    return SensorNoise(*(max(found[k], default=0.0) for k in ("v", "r", "psi")))


def identify_logs(
    paths: Sequence[Path], n_windows: int
) -> tuple[AveragedLaggedFit | None, AveragedLaggedFit | None, float, SensorNoise]:
    """(speed fit, yaw fit, control rate in Hz, sensor noise) from the logs: the fits
    from the identification stretches, the noise from every driving sample."""
    speed_fits: list[LaggedFit] = []
    yaw_fits: list[LaggedFit] = []
    rates = []
    series = []
    for path in paths:
        log = load_log(path)
        if not log.ticks:
            continue
        s = _series(log.ticks)
        series.append(s)
        dt = float(np.median(np.diff(s["t"])))
        rates.append(1.0 / dt)
        min_len = round(MIN_WINDOW_S / dt)
        straight = s["valid"] & (np.abs(s["steer"]) < 1e-6)
        for run in _runs(straight, min_len):
            if np.ptp(s["throttle"][run]) > 0.05:
                speed_fits += _fit_windows(run, n_windows, min_len, s["v"], s["throttle"], dt)
        steady = (
            s["valid"] & (np.abs(s["throttle"] - STEERING_THROTTLE) < 0.01) & (np.abs(s["v"]) > 0.3)
        )
        for run in _runs(steady, min_len):
            if np.ptp(s["steer"][run]) > 0.02:
                yaw_fits += _fit_windows(run, n_windows, min_len, s["r"], s["v"] * s["steer"], dt)
    rate = float(np.median(rates)) if rates else 100.0
    return (
        average_lagged(speed_fits) if speed_fits else None,
        average_lagged(yaw_fits) if yaw_fits else None,
        rate,
        _noise_of(series),
    )


def _fit_json(fit: AveragedLaggedFit, names: tuple[str, str, str]) -> dict[str, Any]:
    d, k, lag = names
    return {
        d: fit.damping,
        k: fit.gain,
        lag: fit.lag_s,
        f"{d}_spread": fit.damping_spread,
        f"{k}_spread": fit.gain_spread,
        f"{lag}_spread": fit.lag_spread,
        f"{lag.replace('_lag_', '_delay_')}": fit.delay_s,
        f"{lag.replace('_lag_', '_delay_')}_spread": fit.delay_spread,
        "r_squared_min": fit.r_squared_min,
        "windows": len(fit.windows),
    }


def identify_and_tune(
    paths: Sequence[Path], n_windows: int, max_speed_m_s: float
) -> tuple[dict[str, Any], Tuning | None]:
    """What was identified (a JSON-ready dict) and, when both channels were, the tuning."""
    speed, yaw, rate, noise = identify_logs(paths, n_windows)
    result: dict[str, Any] = {
        "rate_hz": rate,
        "max_speed_m_s": max_speed_m_s,
        "noise": asdict(noise),
    }
    if speed:
        result["speed"] = _fit_json(speed, ("Kdv", "Kv", "throttle_lag_s"))
    if yaw:
        result["yaw"] = _fit_json(yaw, ("Kdr", "Kw", "steer_lag_s"))
    if speed is None or yaw is None:
        return result, None
    plant = PlantEstimate(
        kdv=speed.damping,
        kv=speed.gain,
        kdr=yaw.damping,
        kw=yaw.gain,
        throttle_lag_s=speed.lag_s,
        steer_lag_s=yaw.lag_s,
        throttle_delay_s=speed.delay_s,
        steer_delay_s=yaw.delay_s,
        speed_noise_m_s=noise.speed_m_s,
        yaw_rate_noise_rad_s=noise.yaw_rate_rad_s,
        heading_noise_rad=noise.heading_rad,
    )
    tuning = design_controller(plant, max_speed_m_s, rate)
    result["plant"] = asdict(plant)
    result["controller"] = tuning.controller
    result["margins"] = [asdict(m) for m in tuning.margins]
    return result, tuning


def render_toml(result: dict[str, Any], tuning: Tuning, sources: Sequence[Path]) -> str:
    """The [controller] table, headed by comments that say where it came from."""
    lines = [f"# roverd-sysid {' '.join(str(p) for p in sources)}"]
    for channel, keys in (
        ("speed", ("Kdv", "Kv", "throttle_lag_s", "throttle_delay_s")),
        ("yaw", ("Kdr", "Kw", "steer_lag_s", "steer_delay_s")),
    ):
        fit = result[channel]
        cells = ", ".join(f"{k} {fit[k]:.4g} +- {fit[k + '_spread']:.2g}" for k in keys)
        lines.append(
            f"# {channel}: {fit['windows']} windows, {cells}, R^2 >= {fit['r_squared_min']:.4f}"
        )
    noise = result["noise"]
    lines.append(
        f"# sensor noise (one sample, 1 sigma): speed {noise['speed_m_s']:.3g} m/s, yaw rate "
        f"{noise['yaw_rate_rad_s']:.3g} rad/s, heading {noise['heading_rad']:.3g} rad"
    )
    lines.append(
        f"# stability margins at {result['rate_hz']:.0f} Hz (gain dB, phase deg, crossover rad/s):"
    )
    for m in tuning.margins:
        lines.append(
            f"#   {m.channel:<14} {m.speed_m_s:4.2f} m/s: GM {m.gain_margin_db:6.1f} dB, "
            f"PM {m.phase_margin_deg:5.1f} deg, wc {m.crossover_rad_s:5.2f}"
        )
    return "\n".join(lines) + "\n" + dumps({"controller": tuning.controller})


def _max_speed(args: argparse.Namespace) -> float:
    if args.max_speed is not None:
        return float(args.max_speed)
    rover = load_rover_config(args.config) if args.config else RoverConfig()
    return float(rover.controller.adaptation.speed_range_m_s[1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="roverd-sysid", description=__doc__.split("\n")[0])
    parser.add_argument("logs", type=Path, nargs="+")
    parser.add_argument("--windows", type=int, default=5, help="fit windows per stretch")
    parser.add_argument("--out", type=Path, help="write the [controller] TOML to this file")
    parser.add_argument(
        "--max-speed",
        type=float,
        help="top speed for the margins [m/s] (default: the config's adaptation speed range)",
    )
    parser.add_argument("--config", type=Path, help="rover config (for the default top speed)")
    parser.add_argument("--json", action="store_true", help="print everything as JSON")
    args = parser.parse_args(argv)
    try:
        max_speed = _max_speed(args)
    except ConfigError as err:
        print(f"roverd-sysid: {err}", file=sys.stderr)
        return 2
    result, tuning = identify_and_tune(args.logs, args.windows, max_speed)
    if args.json:
        print(json.dumps(result))
    if tuning is None:
        missing = [c for c in ("speed", "yaw") if c not in result]
        print(
            f"roverd-sysid: no {' or '.join(missing)} identification data in these logs "
            "(run roverctl sysid throttle-steps and steering-steps in MANUAL)",
            file=sys.stderr,
        )
        return 1
    text = render_toml(result, tuning, args.logs)
    if args.out:
        args.out.write_text(text)
        print(f"wrote {args.out}", file=sys.stderr)
    if not args.json:
        print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
