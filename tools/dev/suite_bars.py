"""The suite's bars, judged on a ``roverd-sim suite ... --json`` output: one Markdown table.

    .venv/bin/python tools/dev/suite_bars.py suite.json

Which bar a scenario is held to comes from its name, as in docs/tuning.md (the scenario suite):
``crisp-tuned-*`` at most 1.0 x the baseline on both channels, its steering
activity at most 1.5 x the baseline's (no chatter); the other ``crisp-*`` (the
paper's model on the crisp rover, no tuning) and the guidance's fault-free
``paper-path-*`` and ``offset-start-*`` "no harm": at most 1.0 x fixed plus the
floor; ``noise-*`` and the fault-free ``cruise-*`` ("adaptation never adds
noise") at most 1.0 x fixed on both channels, no floor, and on an actuator
limit at most 2 points more often than fixed; every other scenario
is a fault: at most 0.5 x fixed and 0.7 x the baseline on the fault's channel.
Every scenario: the other channel at most 1.1 x the better of fixed and
baseline plus the floor, and, with a mid-run fault, recovery within 30 s.
Ratios are medians of the seed-paired ratios (worst seed in brackets); "plus the
floor" bars compare median errors.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

FLOOR = {"speed": 0.01, "heading": 0.002}
NO_FAULT = ("paper-path", "offset-start")  # the guidance's scenarios: no fault, "no harm"
NEVER_WORSE = ("noise-", "cruise-")  # no fault: adaptation must not add noise, no floor
RECOVERY_BAR_S = 30.0
CHATTER_BAR = 1.5  # a tuned crisp rover's steering activity, at most this x the baseline's
SATURATION_POINTS = 0.02  # noise and cruise rows: on an actuator limit at most this over fixed


def _med(spread: dict[str, Any]) -> float | None:
    v = spread.get("median")
    return None if v is None else float(v)


def _fmt(v: float | None, digits: int = 2) -> str:
    return "never" if v is None else f"{v:.{digits}f}"


def judge(name: str, e: dict[str, Any]) -> tuple[list[str], list[str]]:
    """Cells of the row and the list of missed bars."""
    channel = e["fault_channel"] or "heading"
    other = "speed" if channel == "heading" else "heading"
    misses: list[str] = []
    a = _med(e[f"{channel}_adaptive"]) or 0.0
    f = _med(e[f"{channel}_fixed"]) or 0.0
    b = _med(e[f"{channel}_baseline"]) or 0.0
    r_f, r_b = e[f"{channel}_adaptive_over_fixed"], e[f"{channel}_adaptive_over_baseline"]
    cell_f = f"{_fmt(_med(r_f))} ({_fmt(r_f.get('max'))}); {a:.4f} vs {f:.4f}"
    cell_b = f"{_fmt(_med(r_b))} ({_fmt(r_b.get('max'))}); vs {b:.4f}"
    if name.startswith("crisp-tuned"):
        bar_f, bar_b = "-", "<= 1.0 both channels"
        a_o, b_o = _med(e[f"{other}_adaptive"]) or 0.0, _med(e[f"{other}_baseline"]) or 0.0
        if a > b:
            misses.append(f"{channel} {a / b:.2f} x baseline")
        if a_o > b_o:
            misses.append(f"{other} {a_o / b_o:.2f} x baseline")
        steer_a = _med(e.get("steering_activity_adaptive", {}))
        steer_b = _med(e.get("steering_activity_baseline", {}))
        if steer_a is not None and steer_b and steer_a > CHATTER_BAR * steer_b:
            miss = f"steering activity {steer_a / steer_b:.2f} x baseline"
            freq_a = _med(e.get("steering_rms_frequency_hz_adaptive", {}))
            freq_b = _med(e.get("steering_rms_frequency_hz_baseline", {}))
            if freq_a is not None and freq_b:
                # beside it, how fast the steering moves for its size: an axle doing
                # two axles' work raises the activity and not this; chatter raises both
                miss += f" (its RMS frequency {freq_a / freq_b:.2f} x)"
            misses.append(miss)
    elif name.startswith(("crisp-", *NO_FAULT)):
        bar_f, bar_b = "<= 1.0 + floor (no harm)", "-"
        if a > f + FLOOR[channel]:
            misses.append("worse than fixed")
    elif name.startswith(NEVER_WORSE):
        bar_f, bar_b = "<= 1.0 both channels, saturation + 2 points", "-"
        for ch in (channel, other):
            a_ch, f_ch = _med(e[f"{ch}_adaptive"]) or 0.0, _med(e[f"{ch}_fixed"]) or 0.0
            if a_ch > f_ch:
                misses.append(f"{ch} {a_ch / f_ch:.2f} x fixed")
        sat_a = _med(e.get("saturation_fraction_adaptive", {}))
        sat_f = _med(e.get("saturation_fraction_fixed", {}))
        if sat_a is not None and sat_f is not None and sat_a > sat_f + SATURATION_POINTS:
            misses.append(f"saturated {100 * sat_a:.1f}% against {100 * sat_f:.1f}%")
    else:
        bar_f, bar_b = "<= 0.5", "<= 0.7"
        if (_med(r_f) or 0.0) > 0.5:
            misses.append(f"{_med(r_f):.2f} x fixed")
        if (_med(r_b) or 0.0) > 0.7:
            misses.append(f"{_med(r_b):.2f} x baseline")
    a_o = _med(e[f"{other}_adaptive"]) or 0.0
    best_o = min(_med(e[f"{other}_fixed"]) or 0.0, _med(e[f"{other}_baseline"]) or 0.0)
    other_ok = a_o <= 1.1 * best_o + FLOOR[other]
    if not other_ok:
        misses.append(f"other channel {a_o:.4f} vs {best_o:.4f}")
    rec = e.get("recovery_s_adaptive")
    rec_cell = "-"
    if rec is not None:
        rec_cell = f"{_fmt(_med(rec), 0)} ({_fmt(rec.get('max'), 0)})"
        m = _med(rec)
        if m is None or m > RECOVERY_BAR_S:
            misses.append("recovery")
    cells = [
        name,
        e["plant"],
        channel,
        f"{cell_f} ({bar_f})" if bar_f != "-" else cell_f,
        f"{cell_b} ({bar_b})" if bar_b != "-" else cell_b,
        f"{a_o:.4f} vs {best_o:.4f}: {'ok' if other_ok else 'MISS'}",
        rec_cell,
        "MISS: " + ", ".join(misses) if misses else "ok",
    ]
    return cells, misses


def main(argv: list[str]) -> int:
    data = json.loads(Path(argv[1]).read_text())
    head = [
        "scenario",
        "plant",
        "fault on",
        "adaptive / fixed, median (worst seed); median errors (bar)",
        "adaptive / baseline (bar)",
        "other channel: adaptive vs better of fixed, baseline (bar 1.1x + floor)",
        "recovery s, adaptive, median (worst) (bar 30)",
        "verdict",
    ]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for name, e in sorted(data["summary"].items()):
        cells, _ = judge(name, e)
        print("| " + " | ".join(cells) + " |")
    seeds = {len(e["seeds"]) for e in data["summary"].values()}
    print(f"\nseeds per scenario: {sorted(seeds)}; wall {data.get('wall_s', 0):.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
