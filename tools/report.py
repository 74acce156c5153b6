"""roverd-report: the paper's figures from flight logs, as PNGs a person reads at a glance.

    roverd-report LOG.mcap [--compare OTHER.mcap] [--out report/]

Path against reference (Fig. 4), speed tracking (Fig. 5), heading and yaw
rate (Fig. 6), throttle and steering (Fig. 7), identification data (Figs.
9-10, when the log has MANUAL driving), first against last 100 s of heading
and yaw-rate tracking (Figs. 11-12), and the cross-track error along the path
(the guidance's, when the log has a path). With ``--compare`` the second log is
overlaid (with and without adaptation, say).
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from roverd.config import RoverConfig, parse_rover_config
from roverd.control.guidance import Path as GuidancePath
from roverd.control.guidance import PathFollower, fillet_corners
from roverd.control.params import GuidanceLaw
from roverd.errors import ConfigError
from roverd.log.flightlog_reader import LoadedLog, load_log
from roverd.replay import ReplayResult

COLOURS = ("tab:blue", "tab:red", "tab:green")


class Series:
    def __init__(self, log: LoadedLog, label: str) -> None:
        self.label = label
        ticks = log.ticks

        def col(key: str) -> np.ndarray:
            return np.array([np.nan if t.get(key) is None else t[key] for t in ticks], dtype=float)

        self.t = col("t_s") - (ticks[0]["t_s"] if ticks else 0.0)
        self.speed_m_s = col("speed_m_s")
        self.speed_ref_m_s = col("speed_ref_m_s")
        self.heading_rad = col("heading_rad")
        self.heading_ref_rad = col("heading_ref_rad")
        self.yaw_rate_rad_s = col("yaw_rate_rad_s")
        self.yaw_rate_ref_rad_s = col("yaw_rate_ref_rad_s")
        self.north_m = col("north_m")
        self.east_m = col("east_m")
        outputs = np.array([t["outputs"] for t in ticks], dtype=float).reshape(-1, 4)
        self.throttle = outputs[:, :2].mean(axis=1)
        self.steer = outputs[:, 2:].mean(axis=1)
        open_loop = log.meta.get("controller") == "open-loop"
        self.manual = np.array(
            [t["mode"] == "MANUAL" or (open_loop and t["mode"] == "SIM") for t in ticks]
        )
        self.path = _path_points(log)
        self.following = np.array([t["mode"] in ("PATH", "SIM") for t in ticks])
        self.cross_track_m = _cross_track(self) if self.path is not None else None


def _cross_track(run: Series) -> np.ndarray:
    """The cross-track of each tick that followed the path (NaN for the others), from its
    logged position, measured as the rover's follower does (progress kept, so that a
    path that crosses itself is judged where the rover is on it); a follower a stretch."""
    assert run.path is not None
    path = GuidancePath(run.path, np.ones(len(run.path) - 1))
    out = np.full(len(run.t), np.nan)
    follower: PathFollower | None = None
    for k in range(len(out)):
        if not run.following[k] or not np.isfinite(run.north_m[k]):
            follower = None
            continue
        follower = follower or PathFollower(path)
        follower.update(float(run.north_m[k]), float(run.east_m[k]))
        out[k] = follower.cross_track_m
    return out


def _driven_path(points: np.ndarray, log: LoadedLog) -> np.ndarray:
    """The uploaded waypoints as the rover drove them: filleted as its [guidance] says."""
    try:
        cfg: RoverConfig = parse_rover_config(tomllib.loads(log.config_toml), "log /config")
    except (ConfigError, ValueError):
        return points
    guidance = cfg.guidance
    if guidance.law is not GuidanceLaw.LINE_OF_SIGHT or len(points) < 3:
        return points
    rounded = fillet_corners(
        GuidancePath(points, np.ones(len(points) - 1)), guidance.corner_radius_m
    )
    return rounded.points


def _path_points(log: LoadedLog) -> np.ndarray | None:
    if "path" in log.meta:
        return np.array(log.meta["path"], dtype=float)
    for records in log.commands.values():
        for rec in records:
            try:
                command = json.loads(rec["payload"])["command"]
            except (ValueError, KeyError, TypeError):
                continue
            if command.get("type") == "path" and json.loads(rec["reply"]).get("accepted"):
                return _driven_path(np.array(command["points"], dtype=float)[:, :2], log)
    return None


def _unwrap_deg(x: np.ndarray) -> np.ndarray:
    good = np.isfinite(x)
    out = np.full_like(x, np.nan)
    out[good] = np.degrees(np.unwrap(x[good]))
    return out


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _legend(ax: Axes) -> None:
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)


def fig_path(runs: list[Series], out: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 5.5))
    if runs[0].path is not None:
        ax.plot(runs[0].path[:, 1], runs[0].path[:, 0], "k--", lw=1, label="reference path")
    for c, r in zip(COLOURS, runs, strict=False):
        ax.plot(r.east_m, r.north_m, color=c, lw=1.2, label=r.label)
    ax.set(xlabel="east [m]", ylabel="north [m]", title="Path (paper Fig. 4)")
    ax.set_aspect("equal", adjustable="datalim")
    _legend(ax)
    return _save(fig, out / "fig4-path.png")


def fig_speed(runs: list[Series], out: Path) -> Path:
    fig, ax = plt.subplots(figsize=(10, 4))
    ax.plot(runs[0].t, runs[0].speed_ref_m_s, "k--", lw=1, label="reference")
    for c, r in zip(COLOURS, runs, strict=False):
        ax.plot(r.t, r.speed_m_s, color=c, lw=1, label=r.label)
    ax.set(xlabel="time [s]", ylabel="speed [m/s]", title="Speed tracking (paper Fig. 5)")
    _legend(ax)
    return _save(fig, out / "fig5-speed.png")


def fig_heading(runs: list[Series], out: Path) -> Path:
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    a1.plot(runs[0].t, _unwrap_deg(runs[0].heading_ref_rad), "k--", lw=1, label="reference")
    a2.plot(runs[0].t, np.degrees(runs[0].yaw_rate_ref_rad_s), "k--", lw=1, label="reference")
    for c, r in zip(COLOURS, runs, strict=False):
        a1.plot(r.t, _unwrap_deg(r.heading_rad), color=c, lw=1, label=r.label)
        a2.plot(r.t, np.degrees(r.yaw_rate_rad_s), color=c, lw=1, label=r.label)
    a1.set(ylabel="heading [deg]", title="Heading and yaw rate (paper Fig. 6)")
    a2.set(xlabel="time [s]", ylabel="yaw rate [deg/s]")
    _legend(a1)
    _legend(a2)
    return _save(fig, out / "fig6-heading.png")


def fig_inputs(runs: list[Series], out: Path) -> Path:
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for c, r in zip(COLOURS, runs, strict=False):
        a1.plot(r.t, r.throttle, color=c, lw=1, label=r.label)
        a2.plot(r.t, np.degrees(r.steer), color=c, lw=1, label=r.label)
    a1.set(ylabel="throttle [-]", title="Throttle and steering (paper Fig. 7)")
    a2.set(xlabel="time [s]", ylabel="steering [deg]")
    _legend(a1)
    _legend(a2)
    return _save(fig, out / "fig7-inputs.png")


def fig_cross_track(runs: list[Series], out: Path) -> Path:
    fig, ax = plt.subplots(figsize=(10, 3.5))
    for c, r in zip(COLOURS, runs, strict=False):
        if r.cross_track_m is None:
            continue
        e = r.cross_track_m
        judged = e[np.isfinite(e)]
        rms = float(np.sqrt(np.mean(judged**2))) if len(judged) else float("nan")
        worst = float(np.max(np.abs(judged))) if len(judged) else float("nan")
        label = f"{r.label}: rms {rms:.3f} m, max {worst:.3f} m"
        ax.plot(r.t, e, color=c, lw=1, label=label)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set(
        xlabel="time [s]",
        ylabel="cross-track [m] (right +)",
        title="Cross-track error on the path (logged position)",
    )
    _legend(ax)
    return _save(fig, out / "cross-track.png")


def fig_sysid(run: Series, out: Path) -> list[Path]:
    m = run.manual
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    a1.plot(run.t[m], run.throttle[m], lw=1)
    a2.plot(run.t[m], run.speed_m_s[m], lw=1)
    a1.set(ylabel="throttle [-]", title="Identifying the velocity dynamics (paper Fig. 9)")
    a2.set(xlabel="time [s]", ylabel="speed [m/s]")
    paths = [_save(fig, out / "fig9-sysid-speed.png")]
    fig, (b1, b2, b3) = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    b1.plot(run.t[m], np.degrees(run.steer[m]), lw=1)
    b2.plot(run.t[m], np.degrees(run.yaw_rate_rad_s[m]), lw=1)
    b3.plot(run.t[m], run.speed_m_s[m], lw=1)
    b1.set(ylabel="wheel angle [deg]", title="Identifying the yaw-rate dynamics (paper Fig. 10)")
    b2.set(ylabel="yaw rate [deg/s]")
    b3.set(xlabel="time [s]", ylabel="speed [m/s]")
    paths.append(_save(fig, out / "fig10-sysid-yaw.png"))
    return paths


def fig_first_last(run: Series, out: Path, span_s: float = 100.0) -> Path:
    fig, axes = plt.subplots(2, 2, figsize=(12, 6.5))
    end = float(np.nanmax(run.t))
    for col, (t0, t1, name) in enumerate(((0.0, span_s, "first"), (end - span_s, end, "last"))):
        sel = (run.t >= t0) & (run.t <= t1)
        ax_h, ax_r = axes[0][col], axes[1][col]
        ax_h.plot(
            run.t[sel], _unwrap_deg(run.heading_ref_rad[sel]), color="tab:blue", label="reference"
        )
        ax_h.plot(run.t[sel], _unwrap_deg(run.heading_rad[sel]), color="tab:red", label="actual")
        ax_r.plot(
            run.t[sel], np.degrees(run.yaw_rate_ref_rad_s[sel]), color="tab:blue", label="reference"
        )
        ax_r.plot(run.t[sel], np.degrees(run.yaw_rate_rad_s[sel]), color="tab:red", label="actual")
        ax_h.set(title=f"heading, {name} {span_s:.0f} s (Fig. 11)", ylabel="deg")
        ax_r.set(
            title=f"yaw rate, {name} {span_s:.0f} s (Fig. 12)", xlabel="time [s]", ylabel="deg/s"
        )
        _legend(ax_h)
        _legend(ax_r)
    return _save(fig, out / "fig11-12-first-last.png")


def write_report(logs: list[list[Path]], out: Path) -> list[Path]:
    """The figures for the first run, with the others overlaid (a run: a log's segments)."""
    out.mkdir(parents=True, exist_ok=True)
    runs = []
    for paths in logs:
        log = load_log(*paths)
        if not log.ticks:
            raise ValueError(f"{paths[0]}: no tick records")
        label = str(log.meta.get("controller") or paths[0].stem)
        runs.append(Series(log, label))
    written = [
        fig_path(runs, out),
        fig_speed(runs, out),
        fig_heading(runs, out),
        fig_inputs(runs, out),
    ]
    if runs[0].cross_track_m is not None and runs[0].following.any():
        written.append(fig_cross_track(runs, out))
    if runs[0].manual.any():
        written += fig_sysid(runs[0], out)
    if float(np.nanmax(runs[0].t)) >= 20.0:
        span = min(100.0, float(np.nanmax(runs[0].t)) / 2)
        written.append(fig_first_last(runs[0], out, span))
    return written


def plot_replay(result: ReplayResult, out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(4, 1, figsize=(10, 8), sharex=True)
    t = result.t_s - result.t_s[0]
    names = ("throttle front", "throttle rear", "steer front [rad]", "steer rear [rad]")
    for i, ax in enumerate(axes):
        ax.plot(t, result.logged[:, i], color="k", lw=1, label="logged")
        ax.plot(t, result.replayed[:, i], color="tab:orange", lw=1, ls="--", label="replayed")
        ax.set(ylabel=names[i])
        _legend(ax)
    axes[-1].set(xlabel="time [s]")
    return _save(fig, out / "replay.png")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="roverd-report", description=__doc__.split("\n")[0])
    parser.add_argument("log", type=Path, nargs="+", help="a flight log, or a run's segments")
    parser.add_argument(
        "--compare", type=Path, nargs="+", help="a second log (or its segments) to overlay"
    )
    parser.add_argument("--out", type=Path, default=Path("report"))
    args = parser.parse_args(argv)
    logs: list[list[Path]] = [args.log] + ([args.compare] if args.compare else [])
    try:
        written = write_report(logs, args.out)
    except (OSError, ValueError) as err:
        print(f"roverd-report: {err}", file=sys.stderr)
        return 1
    for path in written:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
