"""The latency rig's printout: the daemon's figures as a reader wants them, not raw lists."""

from __future__ import annotations

import math

from tools.dev.latency_rig import failsafes_text, loop_lines, quantiles_text, run_maxima_text

STATUS_LOOP = {  # the shape of a status's "loop" section, figures from a HIL run
    "exec_time_us": [520.727, 1214.8704799999998, 1731.46],
    "sample_age_ms": [0.5776974994660122, 1.2595288884404, 1.8005839992838446],
    "sample_ticks": 8999,
    "ticks": 9002,
    "overruns": 0,
    "failsafes_by_reason": {},
    "run_max": {"period_error_us": 3573.942, "exec_time_us": 2435.677, "sample_age_ms": 13.5575},
}


def test_the_rig_prints_the_loop_through_the_formatters() -> None:
    first, second = loop_lines(STATUS_LOOP, 20, old_loop=False)
    assert first == (
        "  loop (sensor-driven, realtime 20): tick execution p50 521, p99 1,215, max 1,731 us; "
        "sample age at actuation p50 0.58, p99 1.26, max 1.80 ms; sample ticks 8999 of 9002, "
        "overruns 0, failsafes none"
    )
    assert second == (
        "  the run's maxima (the daemon's): period error 3.57 ms, tick execution 2.44 ms, "
        "sample age 13.56 ms"
    )
    assert "1214.87" not in first + second  # no raw float reaches the reader
    assert loop_lines({}, 0, old_loop=True)[0].startswith("  loop (own clock, realtime 0)")


def test_a_figure_the_status_lacks_says_so() -> None:
    assert quantiles_text(None, "us", 0) == "not reported"
    assert quantiles_text([1.0, 2.0], "us", 0) == "not reported"
    assert run_maxima_text(None) == "not reported"
    assert run_maxima_text({}) == "not reported"
    assert failsafes_text(None) == "not reported"
    assert "not reported" in loop_lines({}, 0, old_loop=False)[0]


def test_a_figure_that_is_not_one_is_shown_as_unknown_not_a_crash() -> None:
    # the status's JSON writes a NaN as null; a bool or a string is no figure either
    assert quantiles_text([None, 2.0, "3"], "us", 0) == "p50 ?, p99 2, max ? us"
    assert quantiles_text([math.nan, math.inf, True], "ms", 2) == "p50 ?, p99 ?, max ? ms"
    run_max = {"period_error_us": True, "exec_time_us": math.nan, "sample_age_ms": 9}
    assert run_maxima_text(run_max) == "sample age 9.00 ms"


def test_failsafes_by_reason() -> None:
    assert failsafes_text({}) == "none"
    assert failsafes_text({"nav420: stale": 2, "maestro: link down, retrying": 1}) == (
        "nav420: stale x 2; maestro: link down, retrying x 1"
    )
