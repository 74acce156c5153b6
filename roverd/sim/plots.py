"""PNG figures of lockstep runs, overlaid by controller (matplotlib, no display)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from roverd.sim.runner import RunResult

COLOURS = {"adaptive": "tab:blue", "fixed": "tab:red", "baseline": "tab:green"}


def _colour(name: str) -> str:
    return COLOURS.get(name, "tab:gray")


def plot_runs(results: Sequence[RunResult], out_dir: Path) -> list[Path]:
    """Write path, speed, heading/yaw-rate, inputs and weights figures; return their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    name = results[0].scenario
    written = [
        _speed(results, out_dir / f"{name}-speed.png"),
        _heading(results, out_dir / f"{name}-heading.png"),
        _inputs(results, out_dir / f"{name}-inputs.png"),
        _weights(results, out_dir / f"{name}-weights.png"),
    ]
    if results[0].trace.path_points is not None:
        written.insert(0, _path(results, out_dir / f"{name}-path.png"))
    return written


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _path(results: Sequence[RunResult], path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 5))
    pts = results[0].trace.path_points
    assert pts is not None
    ax.plot(pts[:, 1], pts[:, 0], "k--", lw=1, label="reference path")
    for r in results:
        ax.plot(
            r.trace.east_m, r.trace.north_m, color=_colour(r.controller), lw=1.2, label=r.controller
        )
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal")
    ax.set_title(f"{results[0].scenario}: path (paper Fig. 4)")
    ax.legend()
    return _save(fig, path)


def _speed(results: Sequence[RunResult], path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(10, 4))
    for r in results:
        tr = r.trace
        ax.plot(tr.t_s, tr.speed_m_s, color=_colour(r.controller), lw=1, label=r.controller)
    tr0 = results[0].trace
    ax.plot(tr0.t_s, tr0.speed_ref_m_s, "k--", lw=1, label="reference")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("speed [m/s]")
    ax.set_title(f"{results[0].scenario}: speed tracking (paper Fig. 5)")
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, path)


def _heading(results: Sequence[RunResult], path: Path) -> Path:
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    tr0 = results[0].trace
    for r in results:
        tr = r.trace
        c = _colour(r.controller)
        ax1.plot(tr.t_s, np.degrees(np.unwrap(tr.heading_rad)), color=c, lw=1, label=r.controller)
        ax2.plot(tr.t_s, np.degrees(tr.yaw_rate_rad_s), color=c, lw=1, label=r.controller)
    ax1.plot(tr0.t_s, np.degrees(np.unwrap(tr0.heading_ref_rad)), "k--", lw=1, label="reference")
    ax2.plot(tr0.t_s, np.degrees(tr0.yaw_rate_ref_rad_s), "k--", lw=1, label="reference")
    ax1.set_ylabel("heading [deg]")
    ax2.set_ylabel("yaw rate [deg/s]")
    ax2.set_xlabel("time [s]")
    ax1.set_title(f"{results[0].scenario}: heading and yaw rate (paper Fig. 6)")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right")
    return _save(fig, path)


def _inputs(results: Sequence[RunResult], path: Path) -> Path:
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for r in results:
        tr = r.trace
        c = _colour(r.controller)
        ax1.plot(tr.t_s, tr.throttle, color=c, lw=1, label=r.controller)
        ax2.plot(tr.t_s, np.degrees(tr.outputs[:, 2]), color=c, lw=1, label=f"{r.controller} front")
    ax1.set_ylabel("throttle [-]")
    ax2.set_ylabel("front steering [deg]")
    ax2.set_xlabel("time [s]")
    ax1.set_title(f"{results[0].scenario}: inputs (paper Fig. 7)")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right")
    return _save(fig, path)


def _weights(results: Sequence[RunResult], path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(10, 3.5))
    for r in results:
        tr = r.trace
        c = _colour(r.controller)
        ax.plot(tr.t_s, tr.weight_norm_speed, color=c, lw=1, label=f"{r.controller} |W_V|")
        ax.plot(tr.t_s, tr.weight_norm_yaw, color=c, lw=1, ls=":", label=f"{r.controller} |W_r|")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("weight norm")
    ax.set_title(f"{results[0].scenario}: network weights")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left")
    return _save(fig, path)
