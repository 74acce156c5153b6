"""Every command of the README and of the handbook's Getting started runs as printed.

They run in order, from a folder laid out as a checkout's root (``config/`` and ``.venv``
linked, ``docs/`` copied, so nothing is written into this checkout). A command that needs
root, a second machine, a browser, or more than a minute is listed in ``NOT_RUN_HERE``
with the reason and the test that covers it instead; a new command must be run or listed.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = (ROOT / "README.md", ROOT / "docs/getting-started.md")
TIMEOUT_S = 180  # a loaded 2-core machine; each command takes well under a minute unloaded

NOT_RUN_HERE = {
    "python3 -m venv .venv && .venv/bin/pip install -q -e '.[dev]' && .venv/bin/roverd demo": (
        "the set-up: what CI runs on a fresh machine (the demo: tests/test_daemon_e2e.py)"
    ),
    "python3 -m venv .venv && .venv/bin/pip install -q -e '.[dev]'": "the set-up, as above",
    ".venv/bin/roverd demo": "over a minute: tests/test_daemon_e2e.py runs it for 12 s",
    ".venv/bin/roverd demo --console": "runs until Ctrl-C, for a browser: tests/test_console.py",
    ".venv/bin/roverd demo --port 7447 --seconds 0 --stay &": "stays up for a browser, as above",
    ".venv/bin/roverctl --connect tcp/127.0.0.1:7447 console": "a browser's: tests/test_console.py",
    '.venv/bin/pytest -m "not slow"': "the test suite itself",
}


def _commands(page: Path) -> list[str]:
    blocks = re.findall(r"^```sh\n(.*?)^```", page.read_text(), flags=re.MULTILINE | re.DOTALL)
    return [line.strip() for block in blocks for line in block.splitlines() if line.strip()]


def _is_setup_line(command: str) -> bool:
    return command.startswith("{ [ -x /usr/bin/chromium ]")  # the README's test command


def test_every_command_is_run_or_says_why_not() -> None:
    commands = [c for page in PAGES for c in _commands(page)]
    assert len(commands) >= 8
    unknown = [c for c in commands if not c.startswith(".venv/bin/") and c not in NOT_RUN_HERE]
    assert [c for c in unknown if not _is_setup_line(c)] == []


@pytest.mark.slow
@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_the_pages_commands_run_as_printed(page: Path, tmp_path: Path) -> None:
    (tmp_path / "config").symlink_to(ROOT / "config")
    (tmp_path / ".venv").symlink_to(ROOT / ".venv")
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    ran = 0
    for command in _commands(page):
        if command in NOT_RUN_HERE or _is_setup_line(command):
            continue
        result = subprocess.run(
            command,
            shell=True,
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=TIMEOUT_S,
            env={**os.environ, "MPLBACKEND": "Agg"},
            check=False,
        )
        assert result.returncode == 0, f"{command}\n{result.stdout[-3000:]}{result.stderr[-3000:]}"
        ran += 1
    assert ran >= 3
    assert list((tmp_path / "report").iterdir())  # the report's figures were written
