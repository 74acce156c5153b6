"""The reporter: the fast telemetry JSON is the Telemetry message; cheap summaries agree."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np

from roverd.loop.timing import RollingStats
from roverd.messages import Mode, Telemetry

from .test_rover import Rig


def _same_as_the_model(rig: Rig, finite: bool = True) -> None:
    reporter = rig.rover.reporter
    fast = reporter.telemetry_json(rig.t)
    model = reporter.telemetry(rig.t)
    if finite:  # (a null does not parse back into a float field, from either writer)
        assert Telemetry.model_validate_json(fast) == model.model_copy(
            update={"seq": model.seq - 1}
        )
    slow = json.loads(model.model_dump_json(by_alias=True))
    parsed = json.loads(fast)
    parsed["seq"] = slow["seq"]
    assert parsed == slow


def test_telemetry_json_is_what_the_model_writes_in_every_mode() -> None:
    rig = Rig()
    _same_as_the_model(rig)  # disarmed
    # moving before arming: a 1 m/s step in one sample is implausible (roverd.loop.navcheck)
    rig.nav.set(v_north_m_s=1.0)
    rig.run(2.0)
    rig.send({"type": "arm"})
    rig.send({"type": "path", "points": [[0.0, 0.0, 1.0], [50.0, 0.0, 1.0]]})
    rig.send({"type": "mode", "mode": "PATH"})
    rig.run(0.5)
    assert rig.rover.mode is Mode.PATH
    _same_as_the_model(rig)
    rig.rover.diagnostics = replace(rig.rover.diagnostics, nn_speed_m_s2=math.nan)
    _same_as_the_model(rig, finite=False)  # non-finite numbers go out as null in both
    rig.nav.silent = True
    rig.run(0.3)
    assert rig.rover.failsafes and rig.rover.state is None
    _same_as_the_model(rig)


def test_telemetry_and_status_are_published_at_their_rates_not_in_the_same_tick() -> None:
    rig = Rig()
    before_t, before_s = len(rig.link.telemetry), len(rig.link.status)
    rig.run(10.0)
    assert len(rig.link.telemetry) - before_t == 500  # 50 Hz
    assert len(rig.link.status) - before_s == 10  # 1 Hz


def test_rolling_percentiles_match_numpy() -> None:
    rng = np.random.default_rng(1)
    for n in (1, 2, 7, 150, 2000, 5000):
        stats = RollingStats(window=2000)
        values = rng.exponential(100.0, n)
        for v in values:
            stats.add(float(v))
        window = values[-2000:]
        p50, p99, mx = stats.summary()
        assert math.isclose(p50, float(np.percentile(window, 50)), rel_tol=1e-12)
        assert math.isclose(p99, float(np.percentile(window, 99)), rel_tol=1e-12)
        assert mx == float(window.max())
