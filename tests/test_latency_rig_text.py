"""The latency rig's printout: the daemon's figures as a reader wants them, not raw lists."""

from __future__ import annotations

from roverd.tools.latency_rig import failsafes_text, quantiles_text, run_maxima_text


def test_quantiles_are_rounded_and_named() -> None:
    text = quantiles_text([520.727, 1214.8704799999998, 1731.46], "us", 0)
    assert text == "p50 521, p99 1,215, max 1,731 us"
    assert quantiles_text([0.5776974994660122, 1.2595, 1.8005], "ms", 2) == (
        "p50 0.58, p99 1.26, max 1.80 ms"
    )


def test_a_figure_the_status_lacks_says_so() -> None:
    assert quantiles_text(None, "us", 0) == "not reported"
    assert quantiles_text([1.0, 2.0], "us", 0) == "not reported"
    assert run_maxima_text(None) == "not reported"
    assert run_maxima_text({}) == "not reported"
    assert failsafes_text(None) == "not reported"


def test_run_maxima_in_milliseconds_and_partial() -> None:
    run_max = {"period_error_us": 3573.942, "exec_time_us": 2435.677, "sample_age_ms": 13.5575}
    assert run_maxima_text(run_max) == (
        "period error 3.57 ms, tick execution 2.44 ms, sample age 13.56 ms"
    )
    assert run_maxima_text({"sample_age_ms": 9.0, "exec_time_us": None}) == "sample age 9.00 ms"


def test_failsafes_by_reason() -> None:
    assert failsafes_text({}) == "none"
    assert failsafes_text({"nav420: stale": 2, "ground station lost": 1}) == (
        "nav420: stale x 2, ground station lost x 1"
    )
