"""Memory stays within its budget whatever sessions come and go and send.

On the mTLS rig, 100 sessions one after another: operator B's, each sending three
1 MB messages on its own command and ESTOP keys and on keys it may not use, then
closing; and as many of a station on no list. Before, every session of a peer on
the same host mapped a 16 MiB shared-memory segment into the rover that outlived
it (30 such sessions: +490 MB, past the unit's MemoryMax of 512 MB).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tools.dev.bench_network import STRANGER, churn
from tools.dev.security_rig import SecureRig

pytestmark = pytest.mark.slow

BUDGET_MB = 30.0  # growth over the churn (measured: +10 MB for 100 sessions of 3 x 5 MB)


@pytest.mark.parametrize("station", ["laptop-2", STRANGER])
def test_a_churn_of_100_sessions_with_junk_stays_within_budget(
    tmp_path: Path, station: str
) -> None:
    with SecureRig(tmp_path).running() as rig:
        gs = rig.station("laptop-1")
        rig.wait_healthy(gs)
        gs.close()
        result = churn(rig, 100, 3, 1_000_000, station)
        assert rig.daemon is not None and rig.daemon.poll() is None, rig.log_text()
    grown = result["rss_after_3s_mb"] - result["rss_before_mb"]
    assert grown < BUDGET_MB, result
    # and it levels off: the second half of the churn adds little to the first
    samples = result["rss_every_10_mb"]
    assert samples[-1] - samples[4] < BUDGET_MB / 2, result
