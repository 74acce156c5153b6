"""The fault-injection suite (tools/dev/fault_suite.py): every case reaches its safe state in time,
and the flight log holds every tick before the fault."""

from __future__ import annotations

import pytest

from tools.dev.fault_suite import run_suite, table

pytestmark = pytest.mark.slow


def test_every_fault_reaches_its_safe_state_in_time_without_losing_log_data() -> None:
    rows = run_suite()
    print("\n" + table(rows))
    failed = [r for r in rows if not r.passed]
    assert not failed, table(failed)
    assert len(rows) >= 17
