"""The rover's install: ``pip install roverd`` alone, into a fresh environment, runs the daemon.

The package is built from a copy of the tracked files (as a clean clone has them, and so
that the build writes nothing into this checkout), installed without extras, and then
``roverd check-config`` and the daemon itself run from that environment against the HIL
rig of this test. The installed size and the list of packages are printed.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from roverd import native
from roverd.tools.ground import GroundStation, client_config

from .daemons import hil_daemon

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
# what the base install must not bring: the simulator's, the ground station's, the tests'
EXTRAS_ONLY = {
    "mujoco", "scipy", "control", "matplotlib", "aiohttp", "foxglove-sdk", "pytest",
    "hypothesis", "playwright", "jsonschema", "sphinx", "mypy", "ruff",
}  # fmt: skip
# the daemon's own dependencies, as pyproject.toml names them
DAEMON_NEEDS = {
    "numpy", "pydantic", "structlog", "pyserial", "eclipse-zenoh", "mcap", "orjson",
    "cryptography",
}  # fmt: skip
MAX_SITE_PACKAGES_MB = 250  # measured 167 MB without pip and setuptools; see docs/install.md


def _tracked_copy(destination: Path) -> Path:
    listed = subprocess.run(
        ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True
    ).stdout.decode()
    for name in filter(None, listed.split("\0")):
        source = ROOT / name
        if source.is_file() or source.is_symlink():
            target = destination / name
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target, follow_symlinks=False)
    return destination


def _site_packages(python: Path) -> Path:
    out = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
    )
    return Path(out.stdout.strip())


def _size_mb(folder: Path, skip: set[str]) -> float:
    total = 0
    for path in folder.rglob("*"):
        relative = path.relative_to(folder).parts
        if path.is_file() and not path.is_symlink() and relative[0].split("-")[0] not in skip:
            total += path.stat().st_size
    return total / 1e6


@pytest.fixture(scope="module")
def base_install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    work = tmp_path_factory.mktemp("base-install")
    source = _tracked_copy(work / "src")
    venv = work / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    result = subprocess.run(
        [str(venv / "bin/pip"), "install", "--quiet", str(source)],
        capture_output=True,
        text=True,
        timeout=1200,
        check=False,
    )
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-4000:]
    return venv


def _installed(venv: Path) -> dict[str, str]:
    out = subprocess.run(
        [str(venv / "bin/pip"), "list", "--format", "json"],
        capture_output=True,
        text=True,
        check=True,
    )
    return {row["name"].lower(): row["version"] for row in json.loads(out.stdout)}


def test_the_base_install_brings_the_daemons_packages_only(
    base_install: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    installed = _installed(base_install)
    assert set(installed) >= DAEMON_NEEDS
    assert sorted(EXTRAS_ONLY & set(installed)) == []
    site = _site_packages(base_install / "bin/python")
    size_mb = _size_mb(site, {"pip", "setuptools", "_distutils_hack", "pkg_resources"})
    with capsys.disabled():
        listing = ", ".join(f"{n} {v}" for n, v in sorted(installed.items()))
        print(f"\nbase install: {size_mb:.0f} MB in site-packages (without pip); {listing}")
    assert size_mb < MAX_SITE_PACKAGES_MB
    # the shipped programs are there, the development tools (tools/dev) are not
    assert (site / "roverd/tools/roverctl.py").is_file()
    assert not (site / "roverd/tools/dev").exists()
    assert not (site / "tools").exists() and not (site / "drivers").exists()


@pytest.mark.parametrize(
    ("command", "extra"),
    [
        (["roverd", "demo", "--seconds", "1"], "sim"),
        (["roverd-sim", "run", str(ROOT / "config/scenarios/nominal.toml")], "sim"),
        (["roverd-report", "nowhere.mcap"], "sim"),
        (["roverctl", "--connect", "tcp/127.0.0.1:9", "console"], "ground"),
    ],
    ids=lambda c: c[0] if isinstance(c, list) else c,
)
def test_the_base_install_says_which_extra_a_program_needs(
    base_install: Path, tmp_path: Path, command: list[str], extra: str
) -> None:
    result = subprocess.run(
        [str(base_install / "bin" / command[0]), *command[1:]],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
        check=False,
    )
    assert result.returncode == 2, result.stdout + result.stderr
    assert f"pip install '.[{extra}]' in a checkout" in result.stderr
    assert "Traceback" not in result.stderr


def test_the_base_install_checks_a_config_and_runs_the_daemon(
    base_install: Path, tmp_path: Path
) -> None:
    roverd = base_install / "bin/roverd"
    with hil_daemon(tmp_path, daemon_command=[str(roverd)]) as hil:
        checked = subprocess.run(
            [str(roverd), "check-config", str(hil.config)],
            capture_output=True,
            text=True,
            cwd=tmp_path,  # not the checkout: its roverd/ must not be what is imported
            timeout=120,
            check=False,
        )
        assert checked.returncode == 0, checked.stderr
        assert "config OK: rover 'max1'" in checked.stdout
        with GroundStation(
            "max1",
            [],
            "install-test",
            config=client_config([f"tcp/127.0.0.1:{hil.port}"]),
            take_control=True,
        ) as gs:
            status = None
            deadline = time.monotonic() + 30
            while status is None or status["nav420"].get("packets", 0) == 0:
                assert hil.daemon.poll() is None, hil.log()
                assert time.monotonic() < deadline, f"no status with NAV420 packets: {status}"
                status = gs.latest("status", 1.0)
            assert gs.send({"type": "arm"}).accepted
            assert gs.send({"type": "mode", "mode": "MANUAL"}).accepted
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                assert gs.send({"type": "manual", "throttle": 0.4, "steer": 0.0}).accepted
                time.sleep(0.1)
            assert hil.rig.fake_maestro.pulse_us(0) > 1600  # the installed daemon drove it
            # and it is the installed roverd that runs, not this checkout's: its compiled
            # modules are mapped (where the build can compile, as this checkout's could)
            if native.mode().startswith("compiled"):
                site = _site_packages(base_install / "bin/python")
                maps = Path(f"/proc/{hil.daemon.pid}/maps").read_text()
                assert f"{site}/roverd/control/adaptive." in maps
