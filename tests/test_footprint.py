"""The daemon's memory with its memory locked, against the unit's MemoryMax."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from roverd.tools.demo import fake_rover, wait_for_rover

UNIT = Path(__file__).resolve().parent.parent / "systemd/roverd.service"


def _memory_max_kb() -> int:
    match = re.search(r"^MemoryMax=(\d+)M$", UNIT.read_text(), re.MULTILINE)
    assert match, "the unit sets MemoryMax= in MB"
    return int(match.group(1)) * 1024


def _status_kb(pid: int) -> dict[str, int]:
    fields = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmLck"):
            fields[key] = int(value.split()[0])
    return fields


def test_the_daemon_does_not_import_the_fitting_libraries() -> None:
    # scipy brings a second OpenBLAS (20 MB resident when locked) and its threads
    code = (
        "import sys, roverd.cli, roverd.daemon; "
        "print(sorted(m for m in ('scipy', 'control', 'mujoco', 'matplotlib') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_a_locked_daemon_leaves_half_its_memory_limit_free() -> None:
    with fake_rover({"loop": {"lock_memory": True}}, "footprint") as rover:
        wait_for_rover(rover.gs, 30.0)
        time.sleep(2.0)  # driving-free steady state: threads and sessions all started
        kb = _status_kb(rover.daemon.pid)
    if kb["VmLck"] == 0:
        pytest.skip("mlockall refused here (RLIMIT_MEMLOCK): nothing locked to measure")
    # VmLck is what locking may make resident (the soak's daemon grew to 437 MB resident
    # before limit_footprint, with 977 MB locked); now 187 MB locked and resident
    assert kb["VmLck"] < _memory_max_kb() / 2, kb
    assert kb["VmRSS"] < _memory_max_kb() / 2, kb
