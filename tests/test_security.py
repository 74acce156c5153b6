"""Who may drive: mutual TLS and user/password, roles enforced by the rover's own session."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from roverd.tools.certs import make_all, write_secret
from roverd.tools.ground import Credentials, GroundError, GroundStation, client_config
from roverd.tools.hil import HilRig
from roverd.tools.roverctl import main as roverctl
from tools.dev.security_rig import mtls_security

from .daemons import hil_daemon

pytestmark = pytest.mark.slow


def start_daemon(
    tmp_path: Path, security: dict[str, Any], scheme: str
) -> Iterator[tuple[int, subprocess.Popen[bytes], HilRig]]:
    with hil_daemon(tmp_path, {"security": security}, scheme=scheme) as running:
        yield running.port, running.daemon, running.rig


def station(port: int, scheme: str, name: str, creds: Credentials) -> GroundStation:
    config = client_config([f"{scheme}/127.0.0.1:{port}"], credentials=creds)
    return GroundStation("max1", [], name, timeout_s=1.0, config=config)


def wait_healthy(gs: GroundStation, daemon: subprocess.Popen[bytes], log: Path) -> None:
    end = time.monotonic() + 20
    while time.monotonic() < end:
        assert daemon.poll() is None, log.read_text()
        status = gs.latest("status", 1.0)
        if status and not any(f.startswith("nav420") for f in status["failsafes"]):
            return
    raise AssertionError("rover did not come up")


def cannot_command(gs: GroundStation) -> bool:
    for command in ({"type": "arm"}, {"type": "mode", "mode": "MANUAL"}):
        try:
            answer = gs.send(command)
        except GroundError:
            continue
        if answer.accepted:
            return False
    return True


@pytest.fixture
def mtls(tmp_path: Path) -> Iterator[tuple[int, Path, Path, HilRig, subprocess.Popen[bytes]]]:
    certs, rogue = tmp_path / "certs", tmp_path / "rogue"
    make_all(certs, "max1", ["laptop-1", "laptop-2"], [])
    make_all(rogue, "max1", ["laptop-1"], [])
    security = mtls_security(certs, ["laptop-1"], observers=["laptop-2"])
    for port, daemon, rig in start_daemon(tmp_path, security, "tls"):
        yield port, certs, rogue, rig, daemon


def tls_creds(directory: Path, name: str) -> Credentials:
    return Credentials(
        str(directory / "ca.pem"), str(directory / f"{name}.pem"), str(directory / f"{name}.key")
    )


def test_only_the_operator_can_arm_and_drive_over_mtls(mtls: Any) -> None:
    port, certs, rogue, rig, daemon = mtls
    operator = station(port, "tls", "laptop-1", tls_creds(certs, "laptop-1"))
    observer = station(port, "tls", "laptop-2", tls_creds(certs, "laptop-2"))
    # a rogue CA's certificate for the operator's name, presented to the real rover
    impostor = station(port, "tls", "laptop-1", tls_creds(rogue, "laptop-1"))
    anonymous = GroundStation("max1", [f"tcp/127.0.0.1:{port}"], "anon", timeout_s=1.0)
    try:
        wait_healthy(operator, daemon, rig.directory / "roverd.log")
        # the observer reads telemetry and status ...
        assert observer.latest("telemetry", 3.0) is not None
        assert observer.latest("status", 3.0) is not None
        # ... but neither it, nor a rogue certificate, nor a client without one can command
        for outsider in (observer, impostor, anonymous):
            assert cannot_command(outsider)
        assert impostor.latest("telemetry", 1.0) is None
        assert anonymous.latest("status", 1.0) is None
        status = operator.latest("status", 3.0)
        assert status is not None and status["mode"] == "DISARMED"
        # the operator can, once in control
        assert operator.take().accepted
        assert operator.send({"type": "arm"}).accepted
        assert operator.send({"type": "mode", "mode": "MANUAL"}).accepted
        assert operator.send({"type": "manual", "throttle": 0.3, "steer": 0.0}).accepted
        time.sleep(0.3)
        assert rig.fake_maestro.pulse_us(0) > 1500.0
    finally:
        for gs in (operator, observer, impostor, anonymous):
            gs.close()


def test_user_password_roles(tmp_path: Path) -> None:
    # secrets 0600 from the start: roverd refuses group/world-readable ones
    write_secret(tmp_path / "rover.password", b"rover-secret\n")
    write_secret(tmp_path / "credentials", b"op:op-secret\nwatcher:watch-secret\n")
    security = {
        "mode": "usrpwd",
        "user": "rover",
        "password_file": str(tmp_path / "rover.password"),
        "credentials_file": str(tmp_path / "credentials"),
        "operators": ["op"],
        "observers": ["watcher"],
    }
    for port, daemon, rig in start_daemon(tmp_path, security, "tcp"):
        operator = station(port, "tcp", "op", Credentials(user="op", password="op-secret"))
        watcher = station(
            port, "tcp", "watcher", Credentials(user="watcher", password="watch-secret")
        )
        guesser = station(port, "tcp", "op", Credentials(user="op", password="wrong"))
        try:
            wait_healthy(operator, daemon, rig.directory / "roverd.log")
            assert watcher.latest("telemetry", 3.0) is not None
            assert cannot_command(watcher)
            assert cannot_command(guesser)
            assert guesser.latest("telemetry", 1.0) is None
            assert operator.take().accepted
            assert operator.send({"type": "arm"}).accepted
            assert operator.release().accepted
            # roverctl as docs/security-guide.md prints it, without --station: it is the user
            password = tmp_path / "op.password"
            write_secret(password, b"op-secret\n")
            cli = ["--user", "op", "--password-file", str(password), "--timeout", "3"]
            assert roverctl([*cli, "--connect", f"tcp/127.0.0.1:{port}", "--take", "disarm"]) == 0
        finally:
            for gs in (operator, watcher, guesser):
                gs.close()


def test_missing_certificate_is_a_startup_error_naming_the_key(tmp_path: Path) -> None:
    config = tmp_path / "bad.toml"
    config.write_text(
        '[security]\nmode = "mtls"\nca_certificate = "/nonexistent/ca.pem"\n'
        'operators = ["laptop-1"]\n'
    )
    result = subprocess.run(
        [sys.executable, "-m", "roverd.cli", "--config", str(config)],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert result.returncode == 2
    assert "security.ca_certificate" in result.stderr
