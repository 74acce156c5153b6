"""docs/performance.md from the JSON of one run of ``tools.dev.benchmarks``.

    .venv/bin/python -m tools.dev.performance_page [--json docs/performance.json]
        [--out docs/performance.md]

The page is generated, never edited by hand: ``tests/test_performance_page.py`` renders
the committed JSON again and fails if the page differs, so a figure on the page is always
one that the benchmark command measured, on the machine its header describes.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
JSON = ROOT / "docs/performance.json"
PAGE = ROOT / "docs/performance.md"

SECTIONS = {
    "floor": "The machine's floor",
    "controller": "The controller",
    "simulator": "The simulator",
    "loop": "The loop",
    "latency": "Latency and round trip",
    "recorder": "The flight recorder",
}

INTRO = """\
# Performance

The figures below are one run of the benchmark command on the machine its header
describes, written to `docs/performance.json` and turned into this page by
`tools/dev/performance_page.py`; nothing on the page is typed by hand. Each target is
judged on that run alone. Timings move with the machine's load and with its
price for code that starts cold: a figure that misses on a slow machine is
shown beside that machine's own floor ("The machine's floor" below), not
hidden.

Reproduce them from a checkout, on a quiet machine, with nothing else running (as
root for the shipped priority):

```sh
.venv/bin/python -m tools.dev.benchmarks
.venv/bin/python -m tools.dev.performance_page
```

{duration}Each figure's own command, in the tables, runs that
benchmark alone with more options; its module's docstring gives the method. What the
figures mean, and what bounds the tick's time, is explained in
[The loop and its timing](loop-timing.md).
"""


def _number(value: float, unit: str) -> str:
    if not math.isfinite(value):
        return "not measured"
    if unit == "" and value == int(value):
        text = f"{int(value):,}"  # counts
    elif abs(value) >= 100:
        text = f"{value:,.0f}"
    elif abs(value) >= 10:
        text = f"{value:.1f}"
    else:
        text = f"{value:.2f}"
    return f"{text} {unit}".strip()


def verdict(item: dict[str, Any]) -> str:
    """``met``, ``missed`` or ``reported`` (no target)."""
    target = item.get("target")
    if target is None:
        return "reported"
    value = float(item["value"])
    if not math.isfinite(value):
        return "missed"
    met = value >= target if item.get("better") == "higher" else value <= target
    return "met" if met else "missed"


def _target(item: dict[str, Any]) -> str:
    target = item.get("target")
    if target is None:
        return "-"
    sign = ">=" if item.get("better") == "higher" else "<="
    return f"{sign} {_number(float(target), item['unit'])}"


def _environment(env: dict[str, Any]) -> list[str]:
    priority = env["daemon_realtime_priority"]
    settings = (
        f"SCHED_FIFO {priority}, CPU wake-up request {env['daemon_cpu_dma_latency_us']} us "
        "(as shipped)"
        if priority
        else "normal priority, no CPU wake-up request (not as shipped: the run was not root)"
    )
    load = ", ".join(f"{x:.2f}" for x in env["load_average_at_start"])
    load_end = ", ".join(f"{x:.2f}" for x in env.get("load_average_at_end", []))
    rows = [
        ("CPU", f"{env['cpu_model']}, {env['cores']} cores"),
        ("virtualisation", env["virtualisation"]),
        ("kernel", f"Linux {env['kernel']}, cpuidle driver {env['cpuidle_driver']}"),
        ("Python", f"CPython {env['python']}, numpy {env['numpy']}"),
        ("roverd's hot modules", env["roverd_modules"]),
        ("the daemon's settings", settings),
        ("load average (1, 5, 15 min)", f"{load} at the start; {load_end} at the end"),
        (
            "commit",
            f"`{env['commit'][:12]}`"
            + (" (with uncommitted changes)" if "uncommitted" in env["commit"] else ""),
        ),
    ]
    lines = ["## The machine", "", "| | |", "|---|---|"]
    lines += [f"| {name} | {value} |" for name, value in rows]
    if env.get("quick"):
        lines += ["", "**A quick run (`--quick`): short runs, not figures to quote.**"]
    return lines


def _summary(results: list[dict[str, Any]]) -> list[str]:
    judged = [r for r in results if r.get("target") is not None]
    missed = [r for r in judged if verdict(r) == "missed"]
    line = f"{len(judged) - len(missed)} of {len(judged)} targets met on this run"
    if missed:
        line += "; missed: " + ", ".join(
            f"{r['name']} ({_number(float(r['value']), r['unit'])} against {_target(r)})"
            for r in missed
        )
    lines = [line + ".", "", "| target | measured | verdict |", "|---|---|---|"]
    lines += [
        f"| {r['name']} {_target(r)} | {_number(float(r['value']), r['unit'])} | {verdict(r)} |"
        for r in judged
    ]
    return lines


def _floor_note(results: list[dict[str, Any]]) -> list[str]:
    ratio = next((r for r in results if r["name"].endswith("/ back to back")), None)
    if ratio is None or not math.isfinite(float(ratio["value"])):
        return []
    value = float(ratio["value"])
    slow = value > 2.0
    text = (
        f"Plain Python with no roverd code in it ran {value:.1f} times slower after a 10 ms "
        "sleep than back to back on the machine measured"
    )
    if slow:
        text += (
            ": above 2, a machine that makes cold code dear, so the tick's figures, which are "
            "such code run every 10 ms, are to be read beside this floor"
        )
    return [text + "."]


def _table(items: list[dict[str, Any]]) -> list[str]:
    lines = ["| figure | measured | target | verdict | command |", "|---|---|---|---|---|"]
    noted: set[str] = set()
    for item in items:
        note = item.get("note", "")
        name = item["name"] + (f" ({note})" if note and note not in noted else "")
        noted.add(note)
        lines.append(
            f"| {name} | {_number(float(item['value']), item['unit'])} | {_target(item)} | "
            f"{verdict(item)} | `{item['command']}` |"
        )
    return lines


def render(data: dict[str, Any]) -> str:
    results: list[dict[str, Any]] = data["results"]
    env = data["environment"]
    wall_s = env.get("wall_s")
    duration = (
        f"This run took {wall_s / 60:.0f} min ({wall_s:.0f} s). " if wall_s is not None else ""
    )
    lines = [INTRO.format(duration=duration).rstrip(), "", *_environment(env)]
    lines += ["", "## The targets", ""]
    lines += _summary(results)
    for section, title in SECTIONS.items():
        items = [r for r in results if r["section"] == section]
        if not items:
            continue
        lines += ["", f"## {title}", ""]
        if section == "floor":
            lines += [*_floor_note(results), ""]
            if not any(r["name"].startswith("cyclictest") for r in items):
                lines += ["cyclictest (Debian's `rt-tests`) was not installed: not measured.", ""]
        lines += _table(items)
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", type=Path, default=JSON)
    parser.add_argument("--out", type=Path, default=PAGE)
    args = parser.parse_args(argv)
    args.out.write_text(render(json.loads(args.json.read_text())))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
