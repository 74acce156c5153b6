"""Identification with the actuator lag, then tuning: known plants are recovered.

Tolerances: 5% on gains, dampings and lags of plants whose structure is the
model's (a first-order lag ahead of eq. 22 / 24); on the MuJoCo rover, whose
yaw is a rigid body on tyres behind the servo, the static gain within 5% of
the kinematic 2 / L, one pole within 15% of the servo's 0.1 s, and the sum of
the two time constants within 10% of the first-order fit's 1 / Kdr.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from roverd.config import ControllerConfig
from roverd.control.tuning import PlantEstimate, design_controller
from roverd.log.flightlog_reader import load_log
from roverd.sim.runner import run_scenario
from roverd.sim.scenario import Scenario, load_scenario, parse_scenario
from roverd.sim.sysid import (
    MANOEUVRES,
    AveragedLaggedFit,
    _delayed,
    fit_lagged,
    manoeuvre_duration,
    sensor_noise,
    simulate_lagged,
)
from roverd.tools import flightlog_fixtures
from roverd.tools.sim_cli import main as sim_main
from roverd.tools.sysid_cli import SensorNoise, identify_logs
from roverd.tools.sysid_cli import main as sysid_main

SCENARIOS = Path(__file__).resolve().parent.parent / "config/scenarios"
DT = 0.01
# three times the NAV420 model's noise: what a noisier INS would give
NOISY_SENSOR = {
    "velocity_noise_m_s": 0.06,
    "yaw_rate_noise_rad_s": 0.015,
    "heading_noise_rad": 0.006,
}


def _continuous(kd: float, k: float, lag: float, w: np.ndarray, sub: int = 200) -> np.ndarray:
    """The cascade integrated by RK4 with fine substeps, the input held over each sample."""
    x, wa = 0.0, float(w[0])
    out = []
    h = DT / sub

    def f(s: np.ndarray, u: float) -> np.ndarray:
        return np.array([(u - s[0]) / lag, -kd * s[1] + k * s[0]])

    s = np.array([wa, x])
    for u in w:
        out.append(s[1])
        for _ in range(sub):
            k1 = f(s, u)
            k2 = f(s + h / 2 * k1, u)
            k3 = f(s + h / 2 * k2, u)
            k4 = f(s + h * k3, u)
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.array(out)


@pytest.mark.parametrize(("kd", "k", "lag"), [(0.8, 2.4, 0.1), (10.0, 40.0, 0.1), (0.0, 2.0, 0.05)])
def test_the_discretisation_is_exact_for_a_held_input(kd: float, k: float, lag: float) -> None:
    rng = np.random.default_rng(2)
    w = np.repeat(rng.uniform(-0.5, 0.5, 20), 25)
    exact = _continuous(kd, k, lag, w)
    assert np.max(np.abs(simulate_lagged(kd, k, lag, 0.0, w, DT) - exact)) < 1e-9


@pytest.mark.parametrize(("kd", "k", "lag"), [(0.8, 2.4, 0.1), (7.6, 33.9, 0.1), (0.35, 1.6, 0.3)])
def test_fit_lagged_recovers_the_plant_through_noise(kd: float, k: float, lag: float) -> None:
    rng = np.random.default_rng(3)
    w = np.repeat(rng.uniform(0.1, 0.7, 60), 100)
    x = simulate_lagged(kd, k, lag, 0.0, w, DT) + rng.normal(0.0, 0.01, len(w))
    fit = fit_lagged(x, w, DT)
    assert fit.damping == pytest.approx(kd, rel=0.05)
    assert fit.gain == pytest.approx(k, rel=0.05)
    assert fit.lag_s == pytest.approx(lag, rel=0.05)
    assert fit.r_squared > 0.99


@pytest.mark.parametrize(
    ("kd", "k", "lag", "delay"),
    [(7.6, 33.9, 0.05, 0.08), (25.2, 113.0, 0.05, 0.15), (0.35, 1.6, 0.3, 0.2)],
)
def test_fit_lagged_finds_a_transport_delay(kd: float, k: float, lag: float, delay: float) -> None:
    rng = np.random.default_rng(5)
    w = np.repeat(rng.uniform(0.1, 0.7, 60), 100)
    late = _delayed(w, round(delay / DT))
    x = simulate_lagged(kd, k, lag, 0.0, late, DT) + rng.normal(0.0, 0.01, len(w))
    fit = fit_lagged(x, w, DT)
    assert fit.delay_s == pytest.approx(delay, abs=DT)
    assert fit.lag_s == pytest.approx(lag, rel=0.25)
    assert fit.r_squared > 0.99
    # and none where there is none
    clean = simulate_lagged(kd, k, lag, 0.0, w, DT) + rng.normal(0.0, 0.01, len(w))
    assert fit_lagged(clean, w, DT).delay_s == 0.0


def test_sensor_noise_sees_the_noise_and_not_the_motion() -> None:
    rng = np.random.default_rng(7)
    t = np.arange(0.0, 60.0, DT)
    # throttle-step-like motion: a speed with corners, and a heading turning through +-pi
    speed = np.clip(np.cumsum(np.where((t // 5) % 2 == 0, 0.7, -0.7)) * DT, 0.0, None)
    heading = np.angle(np.exp(1j * 0.8 * t))
    assert sensor_noise(speed) < 1e-3
    assert sensor_noise(heading, angle=True) < 1e-6
    for sigma in (0.005, 0.02, 0.06):
        noisy = speed + rng.normal(0.0, sigma, len(t))
        assert sensor_noise(noisy) == pytest.approx(sigma, rel=0.05)
        turning = np.angle(np.exp(1j * (0.8 * t + rng.normal(0.0, sigma, len(t)))))
        assert sensor_noise(turning, angle=True) == pytest.approx(sigma, rel=0.05)
    gaps = speed + rng.normal(0.0, 0.02, len(t))
    gaps[::50] = np.nan  # samples missing (not driving): skipped, not counted
    assert sensor_noise(gaps) == pytest.approx(0.02, rel=0.05)
    assert sensor_noise(np.array([1.0, 2.0, 3.0])) == 0.0


def test_a_delay_lowers_the_designed_crossover_and_keeps_the_margins() -> None:
    crisp = PlantEstimate(
        kdv=0.97, kv=2.73, kdr=25.2, kw=113.0, throttle_lag_s=0.1, steer_lag_s=0.04
    )
    late = PlantEstimate(**{**crisp.__dict__, "steer_delay_s": 0.1})
    fast, slow = design_controller(crisp, 2.5), design_controller(late, 2.5)
    kp = [t.controller["feedback"]["Kp_yaw_rate"] for t in (fast, slow)]
    # the feedback beyond the damping the inversion cancels (Kdr 25.2): 26.3 -> about 8
    assert kp[1] - crisp.kdr < 0.5 * (kp[0] - crisp.kdr)
    yaw = [m for m in slow.margins if m.channel == "yaw"]
    # the margins are computed with the delay in the loop: still the design's
    assert min(m.phase_margin_deg for m in yaw) >= 45.0 - 1e-6
    assert min(m.gain_margin_db for m in yaw) >= 6.0 - 1e-6


def _identify(
    tmp_path: Path, plant: dict[str, object], sensor: dict[str, float] | None = None
) -> tuple[AveragedLaggedFit, AveragedLaggedFit, SensorNoise]:
    scenario: Scenario = parse_scenario(
        {
            "name": "sysid-test",
            "seed": 4,
            "duration_s": sum(manoeuvre_duration(m) for m in MANOEUVRES),
            "manoeuvres": list(MANOEUVRES),
            "plant": plant,
            "sensor": sensor or {},
        }
    )
    rec = flightlog_fixtures.sim_recorder(tmp_path / "id.mcap", scenario)
    run_scenario(scenario, recorder=rec)
    rec.close()
    speed, yaw, _, noise = identify_logs([tmp_path / "id.mcap"], 3)
    assert speed is not None and yaw is not None
    return speed, yaw, noise


@pytest.mark.slow
def test_the_nonlinear_plant_is_identified_with_its_lags(tmp_path: Path) -> None:
    """No Coulomb friction and no servo rate limit: the plant is then the model's structure."""
    yaw_lag, servo_lag, wheelbase = 0.5, 0.1, 0.44
    speed, yaw, _ = _identify(
        tmp_path,
        {
            "kind": "nonlinear",
            "params": {
                "mu": 0.0,
                "yaw_lag_s": yaw_lag,
                "steer_servo_lag_s": servo_lag,
                "steer_rate_limit_rad_s": 10.0,
            },
        },
    )
    assert speed.damping == pytest.approx(14.0 / 20.0, rel=0.05)
    assert speed.gain == pytest.approx(48.0 / 20.0, rel=0.05)
    assert speed.lag_s == pytest.approx(0.1, rel=0.05)
    assert yaw.damping == pytest.approx(1.0 / yaw_lag, rel=0.05)
    assert yaw.gain == pytest.approx(2.0 / (wheelbase * yaw_lag), rel=0.05)
    assert yaw.lag_s == pytest.approx(servo_lag, rel=0.05)


@pytest.mark.slow
def test_the_crisp_mujoco_rover_is_identified(tmp_path: Path) -> None:
    speed, yaw, noise = _identify(
        tmp_path, {"kind": "mujoco", "params": {"steer_servo_lag_s": 0.1}}, NOISY_SENSOR
    )
    kdr, kw, lag = yaw.damping, yaw.gain, yaw.lag_s
    assert kw / kdr == pytest.approx(2.0 / 0.44, rel=0.05)  # kinematic yaw rate per V d
    poles = sorted([1.0 / kdr, lag])
    assert poles[1] == pytest.approx(0.1, rel=0.15)  # the servo
    assert poles[0] + poles[1] == pytest.approx(1.0 / 7.6, rel=0.10)  # a 1st-order fit's lag
    assert speed.lag_s == pytest.approx(0.1, rel=0.15)  # the ESC
    # the INS's noise, from the same log, through the rover's own motion
    assert noise.speed_m_s == pytest.approx(NOISY_SENSOR["velocity_noise_m_s"], rel=0.15)
    assert noise.yaw_rate_rad_s == pytest.approx(NOISY_SENSOR["yaw_rate_noise_rad_s"], rel=0.15)
    assert noise.heading_rad == pytest.approx(NOISY_SENSOR["heading_noise_rad"], rel=0.15)


def test_the_readme_sysid_commands_run_and_print_a_loadable_controller(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log, out = tmp_path / "sysid.mcap", tmp_path / "controller.toml"
    assert sim_main(["run", str(SCENARIOS / "sysid.toml"), "--log", str(log)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sysid.mcap"]
    assert load_log(log).meta["controller"] == "open-loop"  # for replay and roverd-report
    assert sysid_main([str(log), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "PM" in printed and "[controller.model]" in printed
    table = tomllib.loads(out.read_text())["controller"]
    cfg = ControllerConfig.model_validate(table)  # a complete, valid [controller] table
    assert cfg.model.Kdv == pytest.approx(0.8, rel=0.05)
    assert cfg.model.Kw == pytest.approx(1.6, rel=0.05)
    # margins at every 0.5 m/s from 0.5 to the default top speed, on both channels
    speeds = {
        float(line.split()[2]) for line in printed.splitlines() if line.startswith("#   yaw ")
    }
    assert speeds == {0.5, 1.0, 1.5, 2.0, 2.5}
    assert not math.isnan(cfg.feedback.Kp_yaw_rate)


def test_sysid_says_what_is_missing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = load_scenario(SCENARIOS / "sysid.toml").model_copy(
        update={"manoeuvres": ["throttle-steps"], "duration_s": 72.0}
    )
    rec = flightlog_fixtures.sim_recorder(tmp_path / "t.mcap", scenario)
    run_scenario(scenario, recorder=rec)
    rec.close()
    assert sysid_main([str(tmp_path / "t.mcap")]) == 1
    assert "no yaw identification data" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize(
    ("sysid", "controller"),
    [
        ("crisp-sysid-mujoco", "crisp-mujoco"),
        ("crisp-sysid-lag-0.02-mujoco", "crisp-lag-0.02-mujoco"),
        ("crisp-sysid-lag-0.05-mujoco", "crisp-lag-0.05-mujoco"),
        ("crisp-sysid-lag-0.2-mujoco", "crisp-lag-0.2-mujoco"),
    ],
)
def test_the_committed_crisp_controller_is_what_the_workflow_generates(
    tmp_path: Path, sysid: str, controller: str
) -> None:
    """The two commands in each config/scenarios/crisp-sysid-*mujoco.toml, run again."""
    log, out = tmp_path / "crisp-sysid.mcap", tmp_path / f"{controller}.toml"
    scenario = SCENARIOS / f"{sysid}.toml"
    assert sim_main(["run", str(scenario), "--log", str(log)]) == 0
    assert sysid_main([str(log), "--out", str(out)]) == 0
    committed = SCENARIOS.parent / f"controllers/{controller}.toml"
    regenerated = tomllib.loads(out.read_text())["controller"]
    assert regenerated == tomllib.loads(committed.read_text())["controller"]
