"""The benchmarks' in-place timers (``tools.dev.timed_calls``), in a child process."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tools.dev import bench_recorder, tick_sections
from tools.dev.timed_calls import Timed, daemon_rows, timed_calls

TARGET = """\
import time


class Box:
    def outer(self):
        self.inner("/tick")
        self.inner("/other")

    def inner(self, topic):
        time.sleep(0.002)
"""


def _child(code: str) -> None:
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )
    assert result.returncode == 0, result.stderr
    assert "not installed" not in result.stderr, result.stderr


def test_a_child_process_times_the_named_calls_only_inside_the_gate(tmp_path: Path) -> None:
    (tmp_path / "timed_target.py").write_text(TARGET)
    parts = [
        Timed("inner", "timed_target", "Box", "inner"),
        Timed("inner, /tick only", "timed_target", "Box", "inner", "/tick"),
    ]
    gate = Timed("outer", "timed_target", "Box", "outer")
    old_pythonpath = os.environ.get("PYTHONPATH")
    with timed_calls(parts, gate) as out:
        os.environ["PYTHONPATH"] += os.pathsep + str(tmp_path)
        # once outside the gate (not counted), then three times inside it
        _child(
            "import timed_target as t; b = t.Box(); b.inner('/tick')\nfor _ in range(3): b.outer()"
        )
        _child("pass")  # a process that times nothing writes nothing
        assert len(list(out.glob("calls-*.json"))) == 1
        rows = daemon_rows(out)
    assert rows is not None
    assert {k: len(v) for k, v in rows.items()} == {"inner": 6, "inner, /tick only": 3, "outer": 3}
    # nanoseconds: each inner call sleeps 2 ms, each outer call holds two of them
    assert min(rows["inner"]) >= 2_000_000 and min(rows["outer"]) >= 4_000_000
    assert not (out / "sitecustomize.py").exists()  # gone, and the environment restored
    assert "ROVERD_TIMED_CALLS_DIR" not in os.environ
    assert os.environ.get("PYTHONPATH") == old_pythonpath


def test_no_timed_process_is_none() -> None:
    with timed_calls([Timed("x", "json", "JSONEncoder", "encode")]) as out:
        _child("pass")
        assert daemon_rows(out) is None


@pytest.mark.parametrize(
    "part",
    [
        *bench_recorder.PARTS,
        *tick_sections.PARTS,
        *tick_sections.SUBPARTS,
        tick_sections.WHOLE_TICK,
    ],
    ids=lambda p: p.name.strip(),
)
def test_every_part_the_benchmarks_time_exists(part: Timed) -> None:
    # a renamed method would leave a benchmark with nothing timed, found only when run
    assert callable(getattr(getattr(importlib.import_module(part.module), part.cls), part.method))
