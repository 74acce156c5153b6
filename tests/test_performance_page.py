"""docs/performance.md is what tools/dev/performance_page.py makes of docs/performance.json,
and the verdicts it prints follow the figures."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest

from tools.dev import benchmarks, performance_page

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def data() -> dict[str, Any]:
    loaded: dict[str, Any] = json.loads((ROOT / "docs/performance.json").read_text())
    return loaded


def test_the_page_is_generated_from_the_committed_json(data: dict[str, Any]) -> None:
    assert (ROOT / "docs/performance.md").read_text() == performance_page.render(data)


def test_the_json_has_the_environment_header_and_every_section(data: dict[str, Any]) -> None:
    env = data["environment"]
    for key in ("cpu_model", "cores", "kernel", "python", "daemon_realtime_priority",
                "load_average_at_start", "commit"):  # fmt: skip
        assert env[key] not in ("", None), key
    assert not env["quick"]  # the page shows a full run, not a try of the command
    sections = {r["section"] for r in data["results"]}
    assert sections == set(performance_page.SECTIONS)


def _one(name: str, value: float, target: float | None, better: str = "lower") -> dict[str, Any]:
    return {"section": "loop", **benchmarks.figure(name, value, "us", command="c",
                                                   target=target, better=better)}  # fmt: skip


@pytest.mark.parametrize(
    ("value", "target", "better", "expected"),
    [
        (200.0, 250.0, "lower", "met"),
        (250.0, 250.0, "lower", "met"),
        (251.0, 250.0, "lower", "missed"),
        (float("nan"), 250.0, "lower", "missed"),
        (346.0, 200.0, "higher", "met"),
        (150.0, 200.0, "higher", "missed"),
        (5.0, None, "lower", "reported"),
    ],
)
def test_the_verdict_follows_the_figure(
    value: float, target: float | None, better: str, expected: str
) -> None:
    assert performance_page.verdict(_one("x", value, target, better)) == expected


def test_a_missed_target_is_named_in_the_summary(data: dict[str, Any]) -> None:
    worse = copy.deepcopy(data)
    worse["results"].append(_one("tick execution, p99, made up", 900.0, 600.0))
    page = performance_page.render(worse)
    assert "missed: " in page and "tick execution, p99, made up (900 us against <= 600 us)" in page
