"""Flight recorder round trip, drop-not-block, rotation; sysid; replay; report."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from roverd.config import RoverConfig, deep_merge, parse_rover_config
from roverd.log.flightlog import FlightRecorder
from roverd.log.flightlog_reader import load_log, read_log
from roverd.log.logformat import TICK_FIELDS
from roverd.replay import replay, summary
from roverd.sim.runner import ControllerKind, run_scenario
from roverd.sim.scenario import load_scenario
from roverd.sim.sysid import fit_first_order, fit_output_error
from roverd.tomlwrite import dumps
from roverd.tools import flightlog_fixtures
from roverd.tools.report import Series, write_report
from roverd.tools.sysid_cli import identify_logs

SCENARIOS = Path(__file__).resolve().parent.parent / "config/scenarios"


def _recorder(path: Path, **kw: Any) -> FlightRecorder:
    return FlightRecorder(
        path,
        {"source": "test", "rate_hz": 100.0},
        dumps(RoverConfig().model_dump(mode="json")),
        **kw,
    )


def test_round_trip_reads_back_equal(tmp_path: Path) -> None:
    rec = _recorder(tmp_path / "a.mcap")
    records: list[dict[str, Any]] = [
        {"t_s": i * 0.01, "tick": i, "x": [i, 0.5, None], "nested": {"ok": True}}
        for i in range(500)
    ]
    for i, r in enumerate(records):
        assert rec.log("/tick", i * 10_000_000, r)
    rec.log("/tick", 10**9 * 6, {"t_s": 6.0, "tick": 600, "bad": math.nan})  # NaN -> null
    rec.close()
    got = [r for topic, _t, r in read_log(tmp_path / "a.mcap") if topic == "/tick"]
    assert got[:500] == records
    assert got[500]["bad"] is None
    meta = next(r for topic, _t, r in read_log(tmp_path / "a.mcap") if topic == "/meta")
    assert meta["source"] == "test" and meta["log_schema"] == 1
    assert rec.stats.dropped == 0 and rec.stats.written == 501


def test_full_queue_drops_and_counts_instead_of_blocking(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from roverd.log import flightlog  # noqa: PLC0415

    original = flightlog._Pending.take

    def stuck_take(self: Any) -> tuple[bytearray, int]:
        time.sleep(0.5)  # a disk that cannot keep up
        return original(self)

    monkeypatch.setattr(flightlog._Pending, "take", stuck_take)
    rec = _recorder(tmp_path / "slow.mcap", queue_size=32)  # 32 kB may wait
    worst = 0.0
    accepted = 0
    for i in range(5000):
        t0 = time.perf_counter()
        accepted += rec.log("/tick", i, {"t_s": i * 0.01, "tick": i, "pad": "x" * 40})
        worst = max(worst, time.perf_counter() - t0)
    rec.close(timeout_s=30)
    assert rec.stats.dropped == 5000 - accepted > 3000
    assert worst < 0.05  # never waited for the writer
    ticks = [r for topic, _t, r in read_log(tmp_path / "slow.mcap") if topic == "/tick"]
    assert len(ticks) == accepted


def test_rotation_makes_self_contained_files(tmp_path: Path) -> None:
    rec = _recorder(tmp_path / "r.mcap", max_bytes=20_000)
    for i in range(3000):
        rec.log("/tick", i * 10_000_000, {"t_s": i / 100, "tick": i, "pad": "x" * 40})
    rec.close()
    assert len(rec.paths) >= 2
    total = 0
    for path in rec.paths:
        log = load_log(path)
        assert log.meta["source"] == "test" and "name" in log.config_toml
        total += len(log.ticks)
    assert total == 3000


def test_tick_records_match_the_published_schema() -> None:
    result = run_scenario(
        load_scenario(SCENARIOS / "nominal.toml").model_copy(update={"duration_s": 0.1})
    )
    assert result.trace.t_s[-1] > 0
    from roverd.control.types import ActuatorOutputs, Command, Diagnostics, StepResult, VehicleState  # noqa: PLC0415
    from roverd.sim.runner import sim_tick_record  # noqa: PLC0415

    record = sim_tick_record(
        0,
        0.0,
        0.01,
        VehicleState(1, 0, 0),
        Command(1, 0),
        StepResult(ActuatorOutputs(), Diagnostics()),
    )
    assert set(record) == set(TICK_FIELDS)


def test_sysid_recovers_eq27_from_the_simulated_manoeuvres(tmp_path: Path) -> None:
    scenario = load_scenario(SCENARIOS / "sysid.toml")
    rec = flightlog_fixtures.sim_recorder(tmp_path / "sysid.mcap", scenario)
    run_scenario(scenario, recorder=rec)
    rec.close()
    speed, yaw, rate, _ = identify_logs([tmp_path / "sysid.mcap"], 5)
    assert speed is not None and yaw is not None
    assert rate == pytest.approx(100.0)
    assert speed.damping == pytest.approx(0.8, rel=0.05)
    assert speed.gain == pytest.approx(2.4, rel=0.05)
    assert yaw.damping == pytest.approx(0.35, rel=0.05)
    assert yaw.gain == pytest.approx(1.6, rel=0.05)
    assert speed.lag_s < 0.01 and yaw.lag_s < 0.01  # the low-fidelity plant has none
    assert len(speed.windows) == 5 and speed.r_squared_min > 0.99


def test_output_error_fit_removes_the_noise_bias() -> None:
    rng = np.random.default_rng(0)
    dt, n = 0.01, 6000
    u = np.repeat(rng.uniform(0.1, 0.7, n // 800 + 1), 800)[:n]
    x = np.zeros(n)
    a, b = math.exp(-0.8 * dt), 2.4 / 0.8 * (1 - math.exp(-0.8 * dt))
    for k in range(n - 1):
        x[k + 1] = a * x[k] + b * u[k]
    noisy = x + rng.normal(0, 0.02, n)
    biased = fit_first_order(noisy, u, dt)
    fixed = fit_output_error(noisy, u, dt)
    assert abs(biased.damping - 0.8) > 0.05  # the equation-error fit is off
    assert fixed.damping == pytest.approx(0.8, rel=0.02)
    assert fixed.gain == pytest.approx(2.4, rel=0.02)


def test_replay_of_a_sim_log_is_bit_exact_and_other_gains_differ(tmp_path: Path) -> None:
    scenario = load_scenario(SCENARIOS / "rear-steer-stuck.toml").model_copy(
        update={"duration_s": 60.0}
    )
    rec = flightlog_fixtures.sim_recorder(tmp_path / "rss.mcap", scenario, "adaptive")
    run_scenario(scenario, ControllerKind.ADAPTIVE, recorder=rec)
    rec.close()
    log = load_log(tmp_path / "rss.mcap")
    same = replay(log)
    assert same.ticks == 6000 and same.identical
    cfg = parse_rover_config(
        deep_merge(
            RoverConfig().model_dump(mode="json"),
            {"controller": {"adaptation": {"gamma_yaw": 2.0}}},
        )
    )
    other = replay(log, cfg)
    assert not other.identical
    assert summary(other, True)["rms_difference"]["steer_front_rad"] > 0


def test_report_writes_its_figures_from_a_short_log(tmp_path: Path) -> None:
    scenario = load_scenario(SCENARIOS / "nominal.toml").model_copy(update={"duration_s": 30.0})
    rec = flightlog_fixtures.sim_recorder(tmp_path / "n.mcap", scenario, "adaptive")
    result = run_scenario(scenario, recorder=rec)
    rec.close()
    written = write_report([[tmp_path / "n.mcap"], [tmp_path / "n.mcap"]], tmp_path / "report")
    names = {p.name for p in written}
    # the report's cross-track is of the logged (measured) position: the true one's
    # within the position noise (0.02 m)
    series = Series(load_log(tmp_path / "n.mcap"), "n")
    assert series.cross_track_m is not None
    judged = series.cross_track_m[np.isfinite(series.cross_track_m)]
    assert len(judged) > 0.9 * len(series.t)
    rms = float(np.sqrt(np.mean(judged**2)))
    assert rms == pytest.approx(result.metrics["rms_cross_track_m"], abs=0.02)
    assert {
        "cross-track.png",
        "fig4-path.png",
        "fig5-speed.png",
        "fig6-heading.png",
        "fig7-inputs.png",
        "fig11-12-first-last.png",
    } <= names
    assert all(p.stat().st_size > 10_000 for p in written)


def test_a_file_cut_short_reads_to_its_last_complete_record(tmp_path: Path) -> None:
    rec = _recorder(tmp_path / "cut.mcap")
    for i in range(50):
        rec.log("/tick", i, {"t_s": i / 100, "tick": i})
    rec.close()
    data = (tmp_path / "cut.mcap").read_bytes()
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(data[:-60])  # as kill -9 leaves it: no footer, no summary
    ticks = [r["tick"] for topic, _t, r in read_log(cut) if topic == "/tick"]
    assert ticks == list(range(len(ticks))) and len(ticks) >= 45


def test_kick_writes_the_records_on_the_calling_thread_there_and_then(tmp_path: Path) -> None:
    """The daemon's post-tick thread kicks after each tick's records: they are in the file
    (the page cache, which a kill -9 does not lose) when kick returns, with no writer wake-up."""
    path = tmp_path / "k.mcap"
    rec = _recorder(path)
    for i in range(20):
        rec.log("/tick", i, {"t_s": i / 100, "tick": i})
        rec.kick()
        ticks = [r["tick"] for topic, _t, r in read_log(path) if topic == "/tick"]
        assert ticks == list(range(i + 1))
    rec.close()
    assert rec.stats.slow_writes == 0 and rec.stats.write_errors == 0
    assert [r["tick"] for _t, _s, r in read_log(path) if _t == "/tick"] == list(range(20))


def test_a_slow_write_hands_the_writing_to_the_writer_thread(tmp_path: Path) -> None:
    """A disk that stalls a write holds the kicking thread up once; then the writer writes."""
    path = tmp_path / "s.mcap"
    rec = _recorder(path, max_bytes=4_000)  # rotations too, so the hand-over crosses files
    rec.SLOW_WRITE_S = -1.0  # every write is "slow": the first one hands over
    for i in range(300):
        rec.log("/tick", i, {"t_s": i / 100, "tick": i, "pad": "x" * 40})
        rec.kick()
    assert rec.stats.slow_writes == 1
    rec.close()
    ticks = [r["tick"] for p in rec.paths for topic, _t, r in read_log(p) if topic == "/tick"]
    assert ticks == list(range(300)) and len(rec.paths) >= 3


def test_a_disk_that_refuses_writes_is_counted_not_raised(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    path.symlink_to("/dev/full")  # every write: ENOSPC
    rec = _recorder(path)
    for i in range(10):
        assert rec.log("/tick", i, {"t_s": i / 100, "tick": i})
        rec.kick()
    rec.close()
    assert rec.stats.write_errors >= 10


def test_the_daemons_flat_tick_record_is_the_composed_one() -> None:
    """Reporter builds /tick as one literal (cheaper cold); the simulator composes it from
    state_fields and diagnostics_fields: the two must be the same record, key for key."""
    from roverd.log.logformat import diagnostics_fields, f32, state_fields  # noqa: PLC0415

    from .test_posttick import _drive  # noqa: PLC0415
    from .test_rover import Rig  # noqa: PLC0415

    rig = Rig()
    _drive(rig)
    reporter = rig.rover.reporter
    for state in (rig.rover.state, None):
        snap = reporter.snapshot(rig.t, 0.01)
        snap.state = state
        snap.nav_raw = b"\x55\x55raw"
        composed = {
            "t_s": snap.t_s,
            "tick": snap.tick,
            "dt_s": snap.dt_s,
            "mode": str(snap.mode),
            "hold_stopped": snap.hold_stopped,
            "failsafes": snap.failsafes,
            "controller_active": snap.controller_active,
            **state_fields(snap.state),
            "speed_cmd_m_s": snap.command.speed_m_s,
            "heading_cmd_rad": snap.command.heading_rad,
            **diagnostics_fields(snap.diagnostics),
            "adapting": snap.adapting,
            "outputs": list(snap.outputs.as_tuple()),
            "pulses_us": list(reporter._pulses_us(snap.targets)),
            "servo_connected": snap.servo_connected,
            "period_error_us": snap.period_error_us,
            "exec_time_us": snap.exec_time_us,
            "by_sample": snap.by_sample,
            # a timing figure, logged at float32 as the diagnostics are
            "sample_age_us": None if snap.sample_age_us is None else f32(snap.sample_age_us),
            "nav420_raw_b64": "VVVyYXc=",
        }
        flat = reporter.log.tick_record(snap)
        assert list(flat) == list(composed) and set(flat) == set(TICK_FIELDS)
        assert flat == composed
        assert flat["state_valid"] is (state is not None)


def test_a_tick_record_says_what_started_the_tick_and_how_old_its_sample_was() -> None:
    """by_sample and sample_age_us: enough to tell, from the log alone, a tick that waited
    for its sample from one whose sample waited for it."""
    from roverd.loop.rover import Rover  # noqa: PLC0415
    from roverd.loop.timing import Scheduler  # noqa: PLC0415

    from .fakes import FakeLink, FakeNav, FakeServo  # noqa: PLC0415

    cfg = RoverConfig.model_validate({"security": {"mode": "none"}})
    nav = FakeNav()
    now = [100.0]
    # the servo write happens 700 us after the tick's start (and the sample's arrival)
    sched = Scheduler(10_000_000, lambda: round(now[0] * 1e9), lambda _s: None)
    rover = Rover(cfg, nav, FakeServo(), FakeLink(), sched, None, lambda: now[0] + 0.0007)
    for by_sample in (True, False, True):
        now[0] += 0.01
        sched.last_by_sample = by_sample
        rover.tick(now[0])
        record = rover.reporter.tick_record(now[0], 0.01)
        assert record["by_sample"] is by_sample
        assert record["sample_age_us"] == pytest.approx(700.0, abs=1.0)
    nav.silent = True
    for _ in range(50):  # until the stale-sensor check drops the state
        now[0] += 0.01
        rover.tick(now[0])
    assert rover.state is None
    record = rover.reporter.tick_record(now[0], 0.01)
    assert record["sample_age_us"] is None  # acted on no sample: none, not a stale figure
    assert set(record) == set(TICK_FIELDS)
