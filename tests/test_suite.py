"""``roverd-sim suite``: a tiny case runs end to end; the shipped suite is well formed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from roverd.sim import suite
from roverd.sim.scenario import load_scenario
from roverd.tools.sim_cli import main as sim_main

SUITE = Path(__file__).resolve().parent.parent / "config/scenarios/suite"

TINY = """
name = "tiny"
duration_s = 16.0
seed = 3
fault_channel = "speed"
[plant]
kind = "lowfi"
[[faults]]
at_s = 4.0
kind = "param"
param = "Kdv"
value = 0.3
[[commands]]
at_s = 0.0
speed_m_s = 1.0
heading_deg = 0.0
[[commands]]
at_s = 8.0
speed_m_s = 1.5
heading_deg = 20.0
"""


def test_a_tiny_suite_runs_in_processes_and_summarises(tmp_path: Path) -> None:
    (tmp_path / "tiny.toml").write_text(TINY)
    paths = suite.discover(tmp_path)
    results = suite.run_suite(suite.cases(paths, seeds=2), jobs=2)
    assert len(results) == 6  # 3 controllers x 2 seeds
    assert sorted({r["seed"] for r in results}) == [3, 4]
    summary = suite.summarise(results)["tiny"]
    ratio = summary["speed_adaptive_over_fixed"]
    assert ratio["n"] == 2 and ratio["min"] <= ratio["median"] <= ratio["max"]
    # the ratio is the paired one, seed by seed
    by = {(r["controller"], r["seed"]): r["rms_speed_error_m_s"] for r in results}
    expected = sorted(by[("adaptive", s)] / by[("fixed", s)] for s in (3, 4))
    assert (ratio["min"], ratio["max"]) == pytest.approx(expected)
    assert "recovery_s_adaptive" in summary
    text = suite.table(suite.summarise(results))
    assert "speed error adaptive/fixed" in text and "recovery s, baseline" in text


def test_suite_cli_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "tiny.toml").write_text(TINY)
    assert sim_main(["suite", str(tmp_path), "--seeds", "1", "--jobs", "1", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data["summary"]) == {"tiny"}
    assert len(data["runs"]) == 3
    assert all("recovery_speed_s" in r for r in data["runs"])


def test_suite_refuses_an_empty_folder(tmp_path: Path) -> None:
    assert sim_main(["suite", str(tmp_path)]) == 2


def test_the_shipped_suite_covers_every_class_on_both_plants() -> None:
    names = {p.stem for p in SUITE.glob("*.toml")}
    classes = [
        "crisp-nominal",
        "crisp-rear-steer-stuck",
        "noise-x3-gyro-bias",
        "steering-55",
        "drive-lost-rear",
        "mass-doubled",
        "friction-rising",
        "friction-mismatch",
        "rear-steer-stuck",
        "throttle-stuck",
        "steer-delay",
        "grip-loss",
        # the guidance's: the paper's path, a fault on it, a start off the line
        "paper-path",
        "rear-steer-stuck-path",
        "offset-start",
    ]
    for cls in classes:
        for plant in ("nonlinear", "mujoco"):
            assert f"{cls}-{plant}" in names
    # the crisp rover through the identify-then-tune workflow
    assert {"crisp-tuned-nominal-mujoco", "crisp-tuned-rear-steer-stuck-mujoco"} <= names
    for path in SUITE.glob("*.toml"):
        scenario = load_scenario(path)  # every file validates
        assert scenario.fault_channel in ("speed", "heading")
        if scenario.name.startswith("crisp-tuned"):
            assert scenario.controller_file is not None
            assert scenario.controller_config().model.Kdr > 5.0  # identified, not eq. 27's
        if scenario.faults:
            # a fault strikes mid-run, so that recovery can be measured
            assert scenario.fault_onset_s is not None and scenario.fault_onset_s > 0.0


TINY_PATH = """
name = "tiny-path"
duration_s = 20.0
seed = 3
fault_channel = "heading"
[plant]
kind = "lowfi"
[initial]
east_m = 1.0
speed_m_s = 1.0
[path]
kind = "points"
points = [[0.0, 0.0, 1.0], [25.0, 0.0, 1.0]]
"""


def test_the_suite_reports_the_guidance_figures_for_either_law(tmp_path: Path) -> None:
    (tmp_path / "tiny-path.toml").write_text(TINY_PATH)
    paths = suite.discover(tmp_path)
    line_of_sight = suite.run_suite(suite.cases(paths, seeds=1), jobs=1)
    pure = suite.run_suite(suite.cases(paths, seeds=1, guidance="pure-pursuit"), jobs=1)
    text = suite.table(suite.summarise(line_of_sight))
    assert "cross-track rms m" in text and "onto the line s" in text
    assert "start overshoot m" in text
    by_law = {
        law: {r["controller"]: r for r in runs}
        for law, runs in (("los", line_of_sight), ("pp", pure))
    }
    # the law changes the path driven: pure pursuit takes longer onto the line
    for controller in ("adaptive", "fixed", "baseline"):
        los, pp = by_law["los"][controller], by_law["pp"][controller]
        assert los["converge_s"] < pp["converge_s"]
        assert los["start_overshoot_m"] <= 0.1
