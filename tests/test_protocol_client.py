"""A ground station written only against docs/protocol.md drives a HIL rover.

``tests/protocol_client.py`` imports zenoh and json, nothing of roverd; it is run here as
a plain script, in its own process, against a roverd on the HIL rig, and goes through
take, arm, drive, a failsafe, a path, ESTOP, reset and release, matching codes.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

from roverd.tools.demo import LOADED_MACHINE, fake_rover, wait_for_rover

CLIENT = Path(__file__).resolve().parent / "protocol_client.py"


def test_the_client_imports_nothing_of_roverd() -> None:
    imported: set[str] = set()
    for node in ast.walk(ast.parse(CLIENT.read_text())):
        if isinstance(node, ast.Import):
            imported |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            imported.add((node.module or "").split(".")[0])
    assert imported <= {"__future__", "json", "sys", "threading", "time", "typing", "zenoh"}


def test_a_client_from_the_docs_alone_drives_the_rover_by_codes() -> None:
    with fake_rover(LOADED_MACHINE, station="observer", take_control=False) as rover:
        wait_for_rover(rover.gs, 30.0)
        run = subprocess.run(
            [sys.executable, str(CLIENT), f"tcp/127.0.0.1:{rover.port}", "max1", "thirdparty"],
            capture_output=True,
            text=True,
            timeout=180,
            check=False,
        )
    assert run.stdout, run.stderr
    result = json.loads(run.stdout)
    failed = [s for s in result["steps"] if not s["ok"]]
    assert not failed, failed
    assert run.returncode == 0 and result["ok"]
    assert len(result["steps"]) >= 25
