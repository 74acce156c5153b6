"""One way to start a real roverd process on the HIL rig, for every end-to-end test.

The rig (pseudo-terminals, simulated rover) runs in a thread of the test; the
daemon is a subprocess reading a config built from the rig's own plus the
test's overrides, listening on a free loopback port. Whatever happens in the
test, the daemon is killed and the rig closed: a test never leaves a process
running.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import tomllib
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from roverd.config import deep_merge
from roverd.sim.scenario import Scenario
from roverd.tomlwrite import dumps
from roverd.tools.demo import free_port
from roverd.tools.hil import HilRig

__all__ = ["HilDaemon", "hil_daemon"]


@dataclass
class HilDaemon:
    rig: HilRig
    daemon: subprocess.Popen[bytes]
    port: int
    config: Path
    log_path: Path

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")


@contextmanager
def hil_daemon(
    tmp_path: Path,
    overrides: dict[str, Any] | None = None,
    *,
    scheme: str = "tcp",
    wrapper: Sequence[str] = (),
    maestro_timeout_s: float | None = None,
    daemon_command: Sequence[str] = (sys.executable, "-m", "roverd.cli"),
    scenario: Scenario | None = None,
) -> Iterator[HilDaemon]:
    """The daemon on the rig, listening on ``scheme/127.0.0.1:<free port>``.

    ``overrides`` is merged over the rig's config (after the loopback
    endpoint and the no-real-time loop settings, so a test may change those
    too); ``wrapper`` is a command the daemon runs under (the sandbox);
    ``daemon_command`` starts roverd (another installation's ``bin/roverd``);
    ``scenario``: the fake rover's plant and faults.
    """
    rig = (
        HilRig(tmp_path, scenario)
        if maestro_timeout_s is None
        else HilRig(tmp_path, scenario, maestro_timeout_s=maestro_timeout_s)
    )
    stop = [False]
    thread = threading.Thread(target=rig.run, args=(None, stop), daemon=True)
    thread.start()
    port = free_port()
    data = deep_merge(
        tomllib.loads(rig.config_path.read_text()),
        {
            "zenoh": {"listen": [f"{scheme}/127.0.0.1:{port}"], "connect": []},
            "loop": {"realtime_priority": 0, "lock_memory": False, "cpu_dma_latency_us": -1},
        },
    )
    config = tmp_path / "daemon.toml"
    config.write_text(dumps(deep_merge(data, overrides or {})))
    log_path = tmp_path / "roverd.log"
    command = [*wrapper, *daemon_command, "--config", str(config)]
    with log_path.open("wb") as log:
        daemon = subprocess.Popen(command, stdout=log, stderr=log)
        try:
            yield HilDaemon(rig, daemon, port, config, log_path)
        finally:
            if daemon.poll() is None:
                daemon.terminate()
                try:
                    daemon.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    daemon.kill()
            daemon.wait()
            stop[0] = True
            thread.join(timeout=5)
            rig.close()
