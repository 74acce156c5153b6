"""The HIL rig: real drivers against the simulated rover over pseudo-terminals."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

from roverd.config import parse_rover_config
from roverd.control.types import ActuatorOutputs
from roverd.drivers.maestro_link import MaestroLink
from roverd.drivers.nav420 import NavSample
from roverd.drivers.nav420_link import Nav420Link
from roverd.loop.devices import calibrations, pulse_targets
from roverd.tools.hil import HilRig


def test_open_loop_throttle_moves_the_simulated_rover(tmp_path: Path) -> None:
    rig = HilRig(tmp_path)
    cfg = parse_rover_config(tomllib.loads(rig.config_path.read_text()))
    nav = Nav420Link(cfg.nav420.port, cfg.nav420.baud, rate_hz=cfg.nav420.rate_hz)
    servo = MaestroLink(cfg.maestro.port)
    cals = calibrations(cfg.maestro)
    targets = pulse_targets(ActuatorOutputs(0.5, 0.5, 0.1, 0.1), cals)
    last: NavSample | None = None
    count = 0
    try:
        end = time.monotonic() + 4.0
        while (now := time.monotonic()) < end:
            rig.step(now)
            for s in nav.poll(now):
                last, count = s, count + 1
            servo.write_targets(targets, now)
            servo.service(now)
            time.sleep(0.002)
        assert count > 150
        assert last is not None
        # throttle 0.5 on the nominal plant: about 1.5 m/s after a few seconds, turning right
        assert 0.8 < last.speed_m_s < 1.7
        assert last.yaw_rate_rad_s > 0.05
        assert rig.fake_maestro.pulse_us(0) == 1750.0
    finally:
        nav.close()
        servo.close()
        rig.close()
    assert not (tmp_path / "nav420").exists()
    assert not rig.config_path.exists()


def test_cli_prints_paths_writes_config_and_leaves_nothing_on_sigterm(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "roverd.tools.hil", "--dir", str(tmp_path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        info = json.loads(proc.stdout.readline())
        assert Path(info["nav420"]).is_symlink()
        assert os.path.exists(os.path.realpath(info["maestro"]))
        config = parse_rover_config(tomllib.loads(Path(info["config"]).read_text()))
        assert config.nav420.port == info["nav420"]
        assert math.isclose(config.nav420.origin_lat_deg or 0.0, 37.41)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert list(tmp_path.iterdir()) == []


def _hil_lines(tmp_path: Path, *args: str) -> tuple[dict[str, Any], dict[str, Any], str]:
    """roverd-hil's JSON line, the config it wrote (read while it runs) and its stderr."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "roverd.tools.hil", "--dir", str(tmp_path), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        info = json.loads(proc.stdout.readline())
        config = tomllib.loads(Path(info["config"]).read_text())
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10)
    return info, config, err


def test_the_rig_picks_a_free_port_and_prints_the_lines_to_paste(tmp_path: Path) -> None:
    info, config, err = _hil_lines(tmp_path / "a")
    port = info["port"]
    assert isinstance(port, int) and port > 0
    assert config["zenoh"]["listen"] == [f"tcp/127.0.0.1:{port}"]
    assert info["roverd"] == f"{Path(sys.executable).parent}/roverd --config {info['config']}"
    assert info["roverctl"].endswith(f"roverctl --connect tcp/127.0.0.1:{port} status")
    assert info["roverd"] in err and info["roverctl"] in err  # for a person, on stderr
    # and a port of one's own
    info, config, _ = _hil_lines(tmp_path / "b", "--port", "47123")
    assert info["port"] == 47123
    assert config["zenoh"]["listen"] == ["tcp/127.0.0.1:47123"]
