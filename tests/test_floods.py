"""Nothing on the network stalls the loop: six floods on the mTLS rig.

A real roverd, operator A driving in MANUAL; operator B's downlink that never
drains, 20,000 liveliness tokens, 100 MB payloads, 156 kB of JSON at 100/s,
1 MB at 20/s, and all of it combined with ESTOP puts (``tools.dev.bench_floods``,
which prints the same figures with longer phases). Undefended: 5.0 s with the
throttle pulse frozen, one tick of 3.4 s, +285 MB of RSS. The bar is tick p99
within 1.5x of quiet; on a loaded 2-core machine the test
allows 2x plus 3 ms, and no tick gap near what the attacks caused.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tools.dev import bench_floods
from tools.dev.bench_floods import PHASES, run

pytestmark = pytest.mark.slow


def test_floods_do_not_stall_the_loop(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # 20,000 tokens on B's own key; the observer's 20,000 on foreign keys take its own
    # session over a minute to declare: 2,000 here, the full count in the benchmark
    monkeypatch.setattr(bench_floods, "FOREIGN_TOKENS", [2_000])
    loop = {"loop": {"realtime_priority": 20, "lock_memory": False}}  # where permitted
    result = run(3.0, tmp_path, overrides=loop)
    phases = result["phases"]
    for name in PHASES:
        flood, quiet = phases[name], phases[f"quiet before {name}"]
        assert flood["exec_p99_us"] <= 2.0 * quiet["exec_p99_us"] + 3000.0, (name, flood, quiet)
        # was one tick of 5.0 s (downlink) and 3.4 s (tokens); margins for a loaded machine
        assert flood["exec_max_us"] < 500_000, (name, flood)
        assert flood["longest_gap_s"] < 2.5, (name, flood)
    big = phases["100 MB payloads"]
    assert big["rss_after_100mb_mb"] - big["rss_before_mb"] < 50.0  # was +285 MB for 300 MB
    assert big["flight_log_growth_mb"] < 5.0  # 150 kB commands at 100/s: cut to 256 B each
    # A's setpoints were answered throughout and never refused for control or rate
    assert result["driver_answers"] > 100
    assert not [r for r in result["driver_refusals"] if "controlled" in r or "rate" in r]
