"""A scenario suite: every scenario of a folder, every controller, several seeds.

One case is (scenario, controller, seed): the scenario with its ``seed``
replaced, run in lockstep; a scenario with faults is run a second time
without them (same controller, same seed, same commands) for the recovery
time (:func:`roverd.sim.runner.recovery_time_s`). Cases run in parallel
processes. The summary pairs the controllers seed by seed (adaptive/fixed
and adaptive/baseline on the tracking errors) and gives each ratio, recovery
time and standstill drift as min / median / max over the seeds.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from statistics import median
from typing import Any

from roverd.config import load_rover_config
from roverd.control.params import GuidanceLaw
from roverd.sim.runner import ControllerKind, recovery_time_s, run_scenario
from roverd.sim.scenario import Scenario, load_scenario

ERROR_KEYS = {"speed": "rms_speed_error_m_s", "heading": "rms_heading_error_rad"}
KEPT_METRICS = (
    "rms_speed_error_m_s",
    "rms_heading_error_rad",
    "rms_yaw_rate_error_rad_s",
    "rms_cross_track_m",
    "max_cross_track_m",
    "converge_s",
    "start_overshoot_m",
    "corner_overshoot_m",
    "speed_sign_reversals",
    "slides",
    "lowest_lateral_accel_m_s2",
    "steering_delay_s",
    "speed_changes",
    "min_speed_m_s",
    "saturation_fraction",
    "throttle_activity",
    "steering_activity",
    "steering_rms_frequency_hz",
    "max_weight_norm",
    "standstill_s",
    "standstill_drift_m",
    "standstill_heading_change_rad",
    "realtime_factor",
    # what the daemon would have reported (roverd.sim.runner.RunReport)
    "controller_active",
    "fallbacks",
    "fallback_reasons",
    "first_fallback_s",
    "uncommanded_motion_s",
    "drift_after_failsafe_m",
)


# the guidance's figures on a path, per controller (start_overshoot_m only from a start
# off the line: NaN, and left out, from one on it)
PATH_KEYS = (
    "rms_cross_track_m",
    "max_cross_track_m",
    "corner_overshoot_m",
    "converge_s",
    "start_overshoot_m",
)
PATH_ROWS = (
    ("rms_cross_track_m", "cross-track rms m", 3),
    ("max_cross_track_m", "cross-track max m", 3),
    ("corner_overshoot_m", "corner overshoot m", 3),
    ("start_overshoot_m", "start overshoot m", 3),
)


@dataclass(frozen=True)
class Case:
    scenario_path: str
    controller: str
    seed: int
    duration_s: float | None = None  # shorten every scenario (for tests)
    config_path: str | None = None  # rover config whose [controller] the scenarios start from
    guidance: str | None = None  # the guidance law for every scenario (else each one's own)


def discover(folder: Path) -> list[Path]:
    """The closed-loop scenarios of ``folder`` (``*.toml``, sorted; open-loop ones left out)."""
    return [p for p in sorted(folder.glob("*.toml")) if not load_scenario(p).open_loop]


def cases(
    paths: Sequence[Path],
    seeds: int,
    duration_s: float | None = None,
    config_path: Path | None = None,
    guidance: str | None = None,
) -> list[Case]:
    """Every controller on every scenario with seeds ``seed, seed + 1, ...`` of each."""
    config = str(config_path) if config_path else None
    out: list[Case] = []
    for path in paths:
        base = load_scenario(path).seed
        for kind in ControllerKind:
            out.extend(
                Case(str(path), kind.value, base + i, duration_s, config, guidance)
                for i in range(seeds)
            )
    return out


def _load(case: Case) -> Scenario:
    scenario = load_scenario(Path(case.scenario_path)).with_seed(case.seed)
    if case.duration_s is not None:
        scenario = scenario.model_copy(update={"duration_s": case.duration_s})
    if case.guidance is not None:
        scenario = with_guidance_law(scenario, case.guidance)
    return scenario


def with_guidance_law(scenario: Scenario, law: str) -> Scenario:
    """``scenario`` driven with guidance law ``law`` (its other [guidance] keys kept)."""
    guidance = scenario.guidance.model_copy(update={"law": GuidanceLaw(law)})
    updated = scenario.model_copy(update={"guidance": guidance})
    # a copy's fields-set is the original's: mark [guidance] as the scenario's own
    updated.model_fields_set.add("guidance")
    return updated


def run_case(case: Case) -> dict[str, Any]:
    """One case's metrics (no traces: they stay in the worker)."""
    rover = load_rover_config(Path(case.config_path)) if case.config_path else None
    scenario = _load(case)
    kind = ControllerKind(case.controller)
    faulted = run_scenario(scenario, kind, rover)
    out: dict[str, Any] = {
        "scenario": scenario.name,
        "path": case.scenario_path,
        "plant": str(scenario.plant.kind),
        "fault_channel": scenario.fault_channel,
        "controller": case.controller,
        "seed": case.seed,
        **{k: faulted.metrics[k] for k in KEPT_METRICS if k in faulted.metrics},
    }
    fired = faulted.metrics.get("uncommanded_motion_s")
    if fired is not None and faulted.metrics["standstill_s"] > 0.0:  # after the path's end
        hold_entry_s = scenario.duration_s - faulted.metrics["standstill_s"]
        out["failsafe_after_hold_s"] = fired - hold_entry_s
    onset = scenario.fault_onset_s
    if onset is not None:
        clean = run_scenario(scenario.without_faults(), kind, rover)
        out["fault_onset_s"] = onset
        for channel, key in ERROR_KEYS.items():
            out[f"unfaulted_{key}"] = clean.metrics[key]
            out[f"recovery_{channel}_s"] = recovery_time_s(
                faulted.trace, clean.trace, onset, channel
            )
    return out


def run_suite(
    all_cases: Sequence[Case],
    jobs: int | None = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Run the cases, in ``jobs`` processes (default: every CPU); results in case order."""
    jobs = jobs or os.cpu_count() or 1
    if jobs == 1 or len(all_cases) == 1:
        results = []
        for case in all_cases:
            results.append(run_case(case))
            if progress:
                progress(results[-1])
        return results
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(run_case, case) for case in all_cases]
        out = []
        for future in futures:
            out.append(future.result())
            if progress:
                progress(out[-1])
        return out


def _spread(values: Iterable[float | None]) -> dict[str, float | None]:
    """min / median / max; a None (never recovered) counts as +inf."""
    vals = [math.inf if v is None else float(v) for v in values]
    vals = [v for v in vals if not math.isnan(v)]
    if not vals:
        return {"min": None, "median": None, "max": None, "n": 0}

    def finite(v: float) -> float | None:
        return None if math.isinf(v) else v  # JSON has no infinity: None is "never"

    stats = (min(vals), median(vals), max(vals))
    return {
        "min": finite(stats[0]),
        "median": finite(stats[1]),
        "max": finite(stats[2]),
        "n": len(vals),
    }


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else math.inf if a > 0 else 1.0


def summarise(results: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per scenario: paired ratios, recovery times and standstill drift, with their spread."""
    by_scenario: dict[str, list[dict[str, Any]]] = {}
    for r in results:
        by_scenario.setdefault(r["scenario"], []).append(r)
    summary: dict[str, dict[str, Any]] = {}
    for name, runs in by_scenario.items():
        runs_by = {(r["controller"], r["seed"]): r for r in runs}
        seeds = sorted({r["seed"] for r in runs})
        first = runs[0]
        entry: dict[str, Any] = {
            "plant": first["plant"],
            "fault_channel": first["fault_channel"],
            "seeds": seeds,
        }
        for channel, key in ERROR_KEYS.items():
            for other in ("fixed", "baseline"):
                pairs = [
                    (runs_by[("adaptive", s)][key], runs_by[(other, s)][key])
                    for s in seeds
                    if ("adaptive", s) in runs_by and (other, s) in runs_by
                ]
                entry[f"{channel}_adaptive_over_{other}"] = _spread(_ratio(a, b) for a, b in pairs)
            for kind in ControllerKind:
                entry[f"{channel}_{kind.value}"] = _spread(
                    r[key] for r in runs if r["controller"] == kind.value
                )
        for kind in ControllerKind:
            mine = [r for r in runs if r["controller"] == kind.value]
            for key in PATH_KEYS:
                values = [r[key] for r in mine if key in r and not math.isnan(r[key])]
                if values:
                    entry[f"{key}_{kind.value}"] = _spread(values)
            entry[f"drift_m_{kind.value}"] = _spread(r["standstill_drift_m"] for r in mine)
            entry[f"drift_deg_{kind.value}"] = _spread(
                math.degrees(r["standstill_heading_change_rad"]) for r in mine
            )
            entry[f"fallbacks_{kind.value}"] = _spread(r.get("fallbacks", 0) for r in mine)
            for key in ("steering_activity", "steering_rms_frequency_hz", "saturation_fraction"):
                entry[f"{key}_{kind.value}"] = _spread(r[key] for r in mine if key in r)
            fired = [r["failsafe_after_hold_s"] for r in mine if "failsafe_after_hold_s" in r]
            if fired:
                entry[f"failsafe_after_hold_s_{kind.value}"] = _spread(fired)
                entry[f"drift_after_failsafe_m_{kind.value}"] = _spread(
                    r["drift_after_failsafe_m"] for r in mine if "failsafe_after_hold_s" in r
                )
                entry[f"failsafe_fired_{kind.value}"] = f"{len(fired)} of {len(mine)}"
            if "fault_onset_s" in first:
                channel = first["fault_channel"] or "speed"
                entry[f"recovery_s_{kind.value}"] = _spread(
                    r[f"recovery_{channel}_s"] for r in mine
                )
        summary[name] = entry
    return summary


def _cell(spread: dict[str, float | None], digits: int = 2) -> str:
    if not spread.get("n"):
        return "-"

    def fmt(v: float | None) -> str:
        if v is None or math.isinf(v):
            return "never"
        return f"{v:.{digits}f}"

    return f"{fmt(spread['median'])} ({fmt(spread['min'])}-{fmt(spread['max'])})"


def table(summary: dict[str, dict[str, Any]]) -> str:
    """One table: a row per scenario and quantity, median (min-max) over the seeds."""
    rows = [("scenario", "plant", "quantity", "median (min-max)")]
    for name, e in summary.items():
        label = f"{name}" + (f" [{e['fault_channel']}]" if e["fault_channel"] else "")
        quantity_rows: list[tuple[str, str]] = []
        for channel in ERROR_KEYS:
            for other in ("fixed", "baseline"):
                quantity_rows.append(
                    (
                        f"{channel} error adaptive/{other}",
                        _cell(e[f"{channel}_adaptive_over_{other}"]),
                    )
                )
        for key, label_text, digits in PATH_ROWS:
            cells = [
                f"{kind.value} {_cell(e[f'{key}_{kind.value}'], digits)}"
                for kind in ControllerKind
                if f"{key}_{kind.value}" in e
            ]
            if cells:
                quantity_rows.append((label_text, "; ".join(cells)))
        onto = [
            f"{kind.value} {_cell(e[f'converge_s_{kind.value}'], 1)}"
            for kind in ControllerKind
            if f"start_overshoot_m_{kind.value}" in e and f"converge_s_{kind.value}" in e
        ]
        if onto:  # a start off the line: how soon the rover is on it
            quantity_rows.append(("onto the line s", "; ".join(onto)))
        for kind in ControllerKind:
            if f"recovery_s_{kind.value}" in e:
                quantity_rows.append(
                    (f"recovery s, {kind.value}", _cell(e[f"recovery_s_{kind.value}"], 1))
                )
        for kind in ControllerKind:
            if f"failsafe_after_hold_s_{kind.value}" in e:
                fired = e[f"failsafe_fired_{kind.value}"]
                quantity_rows.append(
                    (
                        f"uncommanded-motion failsafe s after HOLD ({fired}), {kind.value}",
                        _cell(e[f"failsafe_after_hold_s_{kind.value}"], 1),
                    )
                )
                quantity_rows.append(
                    (
                        f"drift after the failsafe m, {kind.value}",
                        _cell(e[f"drift_after_failsafe_m_{kind.value}"], 3),
                    )
                )
            if (e[f"fallbacks_{kind.value}"].get("max") or 0) > 0:
                quantity_rows.append(
                    (f"fall-backs, {kind.value}", _cell(e[f"fallbacks_{kind.value}"], 0))
                )
        for kind in ControllerKind:
            drift, turn = e[f"drift_m_{kind.value}"], e[f"drift_deg_{kind.value}"]
            if (drift.get("max") or 0.0) > 0.0 or (turn.get("max") or 0.0) > 0.0:
                quantity_rows.append(
                    (
                        f"standstill drift m | deg, {kind.value}",
                        f"{_cell(drift, 3)} | {_cell(turn, 1)}",
                    )
                )
        for i, (quantity, cell) in enumerate(quantity_rows):
            rows.append((label if i == 0 else "", e["plant"] if i == 0 else "", quantity, cell))
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    return "\n".join(
        f"{r[0]:<{widths[0]}}  {r[1]:<{widths[1]}}  {r[2]:<{widths[2]}}  {r[3]}" for r in rows
    )
