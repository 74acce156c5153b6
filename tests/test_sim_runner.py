"""The lockstep runner does what the daemon does: HOLD at a path's end, neutral once stopped."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from roverd.control.types import Command, StepResult, VehicleState
from roverd.errors import ScenarioError
from roverd.log.flightlog_reader import load_log
from roverd.replay import replay
from roverd.sim.runner import (
    NOISE_FLOOR,
    ControllerKind,
    Trace,
    build_path,
    make_controller,
    recovery_time_s,
    run_scenario,
)
from roverd.sim.scenario import Scenario, load_scenario, parse_scenario
from roverd.tools import flightlog_fixtures
from roverd.tools.sim_cli import main as sim_main
from tools.dev.bench_sim import LOOP_PIECES, timed_loop

SQUARE = [[0.0, 0.0, 1.0], [8.0, 0.0, 1.0], [8.0, 8.0, 1.0], [0.0, 8.0, 1.0], [0.0, 0.0, 1.0]]


def short_path(duration_s: float = 30.0, **path: Any) -> Scenario:
    data: dict[str, Any] = {
        "name": "short-path",
        "duration_s": duration_s,
        "seed": 5,
        "plant": {"kind": "nonlinear"},
        "path": {"kind": "points", "points": [[0.0, 0.0, 1.0], [10.0, 0.0, 1.0]], **path},
    }
    return parse_scenario(data)


class CountingController:
    """Wraps a real controller and counts its steps."""

    def __init__(self, kind: ControllerKind, scenario: Scenario) -> None:
        self._inner = make_controller(kind, scenario.controller_config())
        self.steps = 0

    def step(self, state: VehicleState, command: Command, dt_s: float) -> StepResult:
        self.steps += 1
        return self._inner.step(state, command, dt_s)


@pytest.mark.parametrize("kind", list(ControllerKind))
def test_path_end_holds_then_writes_neutral_and_stops_stepping(kind: ControllerKind) -> None:
    scenario = short_path()
    ctrl = CountingController(kind, scenario)
    result = run_scenario(scenario, kind, controller=ctrl)
    tr = result.trace
    assert tr.holding[-1] and not tr.holding[0]
    neutral = np.all(tr.outputs == 0.0, axis=1) & tr.holding
    # once neutral, neutral to the end, and the controller was not asked again
    first = int(np.argmax(neutral))
    assert neutral[first:].all()
    assert ctrl.steps == first
    assert abs(tr.speed_m_s[-1]) < 0.02
    m = result.metrics
    assert m["standstill_s"] > 10.0
    assert m["standstill_drift_m"] < 0.15  # it enters HOLD below 0.1 m/s and brakes
    assert m["standstill_heading_change_rad"] < np.radians(0.5)


def test_tracking_errors_leave_the_standstill_out() -> None:
    tr = run_scenario(short_path(), ControllerKind.FIXED).trace
    # corrupt the standstill part: the tracking metrics must not see it
    tr.heading_rad[tr.holding] += np.linspace(0.0, 1.0, int(tr.holding.sum()))
    tr.speed_m_s[tr.holding] -= 1.0
    from roverd.sim.runner import compute_metrics  # noqa: PLC0415

    again = compute_metrics(tr, True, 100.0)
    original = run_scenario(short_path(), ControllerKind.FIXED).metrics
    for key in ("rms_speed_error_m_s", "rms_heading_error_rad", "rms_cross_track_m"):
        assert again[key] == pytest.approx(original[key], rel=1e-12)
    assert again["standstill_heading_change_rad"] == pytest.approx(1.0, abs=0.01)


def test_replay_of_a_log_with_hold_is_bit_exact(tmp_path: Path) -> None:
    scenario = short_path(duration_s=25.0)
    rec = flightlog_fixtures.sim_recorder(tmp_path / "p.mcap", scenario, "adaptive")
    run_scenario(scenario, ControllerKind.ADAPTIVE, recorder=rec)
    rec.close()
    log = load_log(tmp_path / "p.mcap")
    modes = {t["mode"] for t in log.ticks}
    assert modes == {"SIM", "HOLD"}
    assert any(t["hold_stopped"] for t in log.ticks)
    assert replay(log).identical


def test_points_path_laps_are_driven_or_refused() -> None:
    base = {"name": "sq", "duration_s": 10.0, "plant": {"kind": "lowfi"}}
    one = parse_scenario({**base, "path": {"kind": "points", "points": SQUARE}})
    two = parse_scenario({**base, "path": {"kind": "points", "points": SQUARE, "laps": 2}})
    assert one.path is not None and two.path is not None
    assert build_path(two.path).length_m == pytest.approx(2 * build_path(one.path).length_m)
    with pytest.raises(ScenarioError, match="closed"):
        short_path(laps=2)


def _synthetic(err: np.ndarray, dt: float = 0.01) -> Trace:
    tr = Trace.empty(len(err))
    tr.t_s[:] = np.arange(len(err)) * dt
    tr.speed_m_s[:] = err
    return tr


def test_recovery_time_is_where_the_faulted_error_comes_back_for_good() -> None:
    rng = np.random.default_rng(1)
    n = 8000  # 80 s
    unfaulted = 0.05 * rng.standard_normal(n)
    faulted = unfaulted.copy()
    faulted[2000:3500] += 0.5  # fault at 20 s, gone at 35 s
    rec = recovery_time_s(_synthetic(faulted), _synthetic(unfaulted), 20.0, "speed")
    assert rec == pytest.approx(15.0, abs=1.0)
    # an effect below the 1.25x + floor tolerance is no effect
    mild = unfaulted * 1.2 + NOISE_FLOOR["speed"] * 0.5
    assert recovery_time_s(_synthetic(mild), _synthetic(unfaulted), 20.0, "speed") == 0.0
    # never back: None
    stays = unfaulted.copy()
    stays[2000:] += 0.5
    assert recovery_time_s(_synthetic(stays), _synthetic(unfaulted), 20.0, "speed") is None
    # high until the path ends and the rover holds: not recovered (HOLD is not judged)
    held_f, held_u = _synthetic(stays), _synthetic(unfaulted)
    held_f.holding[6000:] = True
    held_u.holding[6000:] = True
    held_f.speed_m_s[6000:] = unfaulted[6000:]
    assert recovery_time_s(held_f, held_u, 20.0, "speed") is None


def test_open_loop_scenario_runs_once_and_log_writes_the_path_given(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scenario = tmp_path / "ol.toml"
    scenario.write_text(
        'name = "ol"\nduration_s = 3.0\n[plant]\nkind = "lowfi"\n'
        "[[manual]]\nat_s = 0.0\nthrottle = 0.3\nsteer = 0.1\n"
    )
    assert sim_main(["run", str(scenario), "--log", str(tmp_path / "x.mcap")]) == 0
    assert sorted(p.name for p in tmp_path.glob("*.mcap")) == ["x.mcap"]
    assert "open-loop" in capsys.readouterr().out
    assert len(load_log(tmp_path / "x.mcap").ticks) == 300


def test_every_trace_column_is_filled_from_the_ticks() -> None:
    """The trace is built from one row a tick at the end: each column has the tick's value."""
    from pathlib import Path  # noqa: PLC0415

    import numpy as np  # noqa: PLC0415

    from roverd.sim.runner import ControllerKind, run_scenario  # noqa: PLC0415
    from roverd.sim.scenario import load_scenario  # noqa: PLC0415

    scenario = load_scenario(
        Path(__file__).resolve().parent.parent / "config/scenarios/nominal.toml"
    ).model_copy(update={"duration_s": 5.0})
    tr = run_scenario(scenario, ControllerKind.FIXED).trace
    n = len(tr.t_s)
    assert n == 500 and np.allclose(np.diff(tr.t_s), 0.01)
    for name in ("north_m", "speed_m_s", "speed_cmd_m_s", "speed_ref_m_s", "throttle"):
        assert np.count_nonzero(getattr(tr, name)) > n // 2, name
    assert np.array_equal(tr.throttle, 0.5 * (tr.outputs[:, 0] + tr.outputs[:, 1]))
    assert np.array_equal(tr.steer_rad, 0.5 * (tr.outputs[:, 2] + tr.outputs[:, 3]))
    assert np.count_nonzero(tr.cross_track_m) > n // 2 and not tr.holding.any()


SCENARIOS = Path(__file__).resolve().parent.parent / "config/scenarios"


@pytest.mark.parametrize(
    "scenario",
    [
        load_scenario(SCENARIOS / "nominal.toml"),
        load_scenario(SCENARIOS / "suite/drive-lost-rear-nonlinear.toml"),  # a fault
        short_path(30.0),  # into HOLD
    ],
    ids=["nominal", "drive-lost-rear", "short-path"],
)
def test_bench_sims_timed_loop_is_the_runners_loop(scenario: Scenario) -> None:
    """bench_sim --loop times a copy of run_scenario's loop: its trace must be the runner's
    (to the bit), through a fault and into HOLD, or its figures time something else."""
    controller = make_controller(ControllerKind.ADAPTIVE, scenario.controller_config())
    pieces, copied = timed_loop(scenario, controller)
    ran = run_scenario(scenario, ControllerKind.ADAPTIVE).trace
    assert set(pieces) == set(LOOP_PIECES) and all(us > 0.0 for us in pieces.values())
    for field in dataclasses.fields(Trace):
        if field.name != "path_points":
            got, want = getattr(copied, field.name), getattr(ran, field.name)
            assert got.tobytes() == want.tobytes(), field.name
    assert ran.holding.any() or scenario.name == "nominal"  # the others end in HOLD
