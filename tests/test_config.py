"""Configuration: the shipped files load; errors name the key and the range."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import pytest
from pydantic import BaseModel

from roverd.config import RoverConfig, load_rover_config, parse_rover_config
from roverd.errors import ConfigError, ScenarioError
from roverd.sim.runner import run_scenario
from roverd.sim.scenario import load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parent.parent


def test_shipped_rover_config_documents_exactly_the_defaults() -> None:
    assert load_rover_config(ROOT / "config/rover.toml") == RoverConfig()


def _keys_missing(model: BaseModel, table: dict[str, Any], text: str, prefix: str) -> list[str]:
    missing = []
    for name in type(model).model_fields:
        value = getattr(model, name)
        if isinstance(value, BaseModel):
            missing += _keys_missing(value, table.get(name, {}), text, f"{prefix}{name}.")
        elif name not in table and f"# {name} =" not in text:  # unset keys are shown commented
            missing.append(prefix + name)
    return missing


def test_shipped_rover_config_names_every_key() -> None:
    """A key left out still loads its default, so the test above cannot see it missing."""
    text = (ROOT / "config/rover.toml").read_text()
    assert _keys_missing(RoverConfig(), tomllib.loads(text), text, "") == []


@pytest.mark.parametrize("path", sorted((ROOT / "config/scenarios").glob("*.toml")))
def test_shipped_scenarios_load(path: Path) -> None:
    scenario = load_scenario(path)
    assert scenario.duration_s > 0
    scenario.controller_config()


def test_unknown_key_is_named() -> None:
    with pytest.raises(ConfigError, match=r"controller\.feedback\.Kp_sped: Extra inputs"):
        parse_rover_config({"controller": {"feedback": {"Kp_sped": 1.0}}})


def test_out_of_range_value_names_key_and_range() -> None:
    with pytest.raises(
        ConfigError, match=r"controller\.actuators\.steer_limit_rad: .*less than or equal to 1\.2"
    ):
        parse_rover_config({"controller": {"actuators": {"steer_limit_rad": 2.0}}})
    with pytest.raises(ConfigError, match=r"controller\.reference\.speed_tau_s: .*greater than 0"):
        parse_rover_config({"controller": {"reference": {"speed_tau_s": -1.0}}})


def test_non_finite_value_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"controller\.model\.Kv"):
        parse_rover_config({"controller": {"model": {"Kv": float("nan")}}})


def test_inverted_range_is_refused() -> None:
    with pytest.raises(ConfigError, match="speed_range_m_s"):
        parse_rover_config({"controller": {"adaptation": {"speed_range_m_s": [2.0, 1.0]}}})


def test_bad_toml_and_missing_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_rover_config(bad)
    with pytest.raises(ConfigError, match="no such file"):
        load_rover_config(tmp_path / "missing.toml")


def test_config_is_frozen() -> None:
    cfg = RoverConfig()
    with pytest.raises(Exception, match="frozen"):
        cfg.rate_hz = 5.0  # type: ignore[misc]


def _scenario(**extra: object) -> dict[str, object]:
    base: dict[str, object] = {
        "name": "t",
        "duration_s": 1.0,
        "commands": [{"at_s": 0.0, "speed_m_s": 1.0, "heading_deg": 0.0}],
    }
    base.update(extra)
    return base


def test_scenario_errors_name_the_key() -> None:
    with pytest.raises(ScenarioError, match=r"faults\.0: .*channel"):
        parse_scenario(_scenario(faults=[{"kind": "stuck", "channel": "steer_middle", "value": 0}]))
    with pytest.raises(ScenarioError, match=r"controller.*model\.Kv"):
        parse_scenario(_scenario(controller={"model": {"Kv": -1}}))
    with pytest.raises(ScenarioError, match="exactly one of"):
        parse_scenario(_scenario(path={"kind": "rounded-rectangle"}))
    with pytest.raises(ScenarioError, match="plnt"):
        parse_scenario(_scenario(plnt={}))


def test_unknown_plant_parameter_is_named() -> None:
    scenario = parse_scenario(_scenario(plant={"kind": "nonlinear", "params": {"mass": 3.0}}))
    with pytest.raises(ScenarioError, match="mass"):
        run_scenario(scenario)


@pytest.mark.parametrize("path", sorted((ROOT / "config/examples").glob("*.toml")))
def test_example_configs_validate(path: Path) -> None:
    cfg = load_rover_config(path)
    assert cfg.security.operators and cfg.security.observers
