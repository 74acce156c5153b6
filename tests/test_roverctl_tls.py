"""roverctl as docs/operating.md prints it, against a rover with the shipped security (mutual TLS).

The handbook's examples pass ``--tls-dir tls --station NAME --connect tls/HOST:7447``;
these run roverctl's own ``main`` with exactly those options on an mTLS rig on loopback.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from roverd.tools.roverctl import main as roverctl
from tools.dev.security_rig import SecureRig

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SecureRig]:
    with SecureRig(tmp_path_factory.mktemp("roverctl-tls")).running() as running:
        running.wait_healthy(running.station("laptop-1"))
        yield running


def _ctl(rig: SecureRig, station: str, *command: str) -> list[str]:
    base = ["--tls-dir", str(rig.certs), "--station", station, "--timeout", "3"]
    return [*base, "--connect", rig.endpoint(), *command]


def test_an_operator_reads_status_and_arms_with_the_readme_options(
    rig: SecureRig, capsys: pytest.CaptureFixture[str]
) -> None:
    assert roverctl(_ctl(rig, "laptop-1", "status")) == 0
    assert "mode" in capsys.readouterr().out
    assert roverctl(_ctl(rig, "laptop-1", "--take", "arm")) == 0
    assert "arm: accepted" in capsys.readouterr().out
    assert roverctl(_ctl(rig, "laptop-1", "--take", "disarm")) == 0
    assert "disarm: accepted" in capsys.readouterr().out


def test_an_observer_reads_but_cannot_arm(
    rig: SecureRig, capsys: pytest.CaptureFixture[str]
) -> None:
    assert roverctl(_ctl(rig, "watcher", "status")) == 0
    capsys.readouterr()
    # the rover's access list drops an observer's command: roverctl says why that may be
    assert roverctl(_ctl(rig, "watcher", "--take", "arm")) == 1
    err = capsys.readouterr().err
    assert "is up but sent no reply" in err and "not one of its operators" in err, err


def test_a_station_without_the_certificates_gets_nothing(
    rig: SecureRig, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # the handbook's note: tcp/ is for a rover with security.mode = "none"
    plain = ["--station", "laptop-1", "--timeout", "1", "--connect", f"tcp/127.0.0.1:{rig.port}"]
    assert roverctl([*plain, "status"]) == 1
    assert "no such rover" in capsys.readouterr().err
    missing = ["--tls-dir", str(tmp_path), "--station", "laptop-1", "--connect", rig.endpoint()]
    assert roverctl([*missing, "status"]) == 1
    assert "laptop-1.pem" in capsys.readouterr().err


def test_list_shows_each_rovers_status_over_mtls(
    rig: SecureRig, capsys: pytest.CaptureFixture[str]
) -> None:
    """The fleet's status subscription (rover/*/status) is inside the rover's access list:
    outside it, `roverctl list` (and the console) would see every rover with "no status yet"."""
    for station in ("laptop-1", "watcher"):
        assert roverctl(_ctl(rig, station, "list", "--wait", "3")) == 0
        out = capsys.readouterr().out
        assert out.startswith("max1") and "no status yet" not in out, out
