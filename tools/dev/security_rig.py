"""An mTLS rig on loopback for the security tests and the flood benchmark.

A real roverd on the HIL rig (pseudo-terminals, fake NAV420 and Maestro),
mutual TLS with a fresh CA, two operators (``laptop-1``, ``laptop-2``) and an
observer (``watcher``), all on ``tls/127.0.0.1``. With ``router=True`` a Python
Zenoh session in mode "router" sits between the stations and the rover and
enforces :func:`roverd.link.zenoh_access.router_access_control`; the rover then connects
to it as a client and trusts only the router's certificate.

Also here: :class:`FreezingProxy`, a TCP relay that can stop passing the
rover's bytes to a station (a downlink that never drains), and the per-tick
timing figures read back from the flight log.
"""

from __future__ import annotations

import contextlib
import json
import socket
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from roverd.config import SecurityConfig, deep_merge
from roverd.link.zenoh_access import router_access_control
from roverd.link.zenoh_session import MAX_MESSAGE_BYTES
from roverd.log.flightlog_reader import read_log
from roverd.tomlwrite import dumps
from roverd.tools.certs import make_ca, make_leaf
from roverd.tools.demo import free_port, stop
from roverd.tools.ground import Credentials, GroundStation, client_config
from roverd.tools.hil import HilRig

OPERATORS = ["laptop-1", "laptop-2"]
OBSERVERS = ["watcher"]
ROUTER = "zrouter"


def make_certificates(directory: Path) -> Path:
    """CA, the rover (max1), the router and the three stations (client-only certificates)."""
    ca = make_ca(directory, 30)
    # the rover connects out to the router in the routed rig: it needs clientAuth too
    make_leaf(directory, "max1", ca, ["127.0.0.1"], 30, role="rover", also_client=True)
    make_leaf(directory, ROUTER, ca, ["127.0.0.1"], 30, role="rover")
    for name in [*OPERATORS, *OBSERVERS]:
        make_leaf(directory, name, ca, [], 30, role="station")
    return directory


def tls_credentials(directory: Path, name: str) -> Credentials:
    return Credentials(
        str(directory / "ca.pem"), str(directory / f"{name}.pem"), str(directory / f"{name}.key")
    )


def router_config(
    security: SecurityConfig, certs: Path, port: int, rover: str = "max1"
) -> zenoh.Config:
    """What a zenohd between the stations and the rover needs (here: a Python router)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    conf.insert_json5("connect/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/link/rx/max_message_size", str(MAX_MESSAGE_BYTES))
    conf.insert_json5(
        "transport/link/tls",
        json.dumps(
            {
                "root_ca_certificate": str(certs / "ca.pem"),
                "listen_certificate": str(certs / f"{ROUTER}.pem"),
                "listen_private_key": str(certs / f"{ROUTER}.key"),
                "enable_mtls": True,
            }
        ),
    )
    conf.insert_json5("access_control", json.dumps(router_access_control(rover, security)))
    return conf


def mtls_security(tls: Path, operators: list[str], **more: Any) -> dict[str, Any]:
    """roverd's [security] for mutual TLS with the rover "max1"'s files in ``tls``."""
    return {
        "mode": "mtls",
        "ca_certificate": str(tls / "ca.pem"),
        "certificate": str(tls / "max1.pem"),
        "private_key": str(tls / "max1.key"),
        "operators": operators,
        **more,
    }


@dataclass
class SecureRig:
    directory: Path
    router: bool = False
    overrides: dict[str, Any] = field(default_factory=dict)
    certs: Path = field(init=False)
    port: int = field(init=False)

    def __post_init__(self) -> None:
        self.certs = make_certificates(self.directory / "certs")
        self.port = free_port()
        self._router_session: Any = None
        self._stations: list[GroundStation] = []
        self.daemon: subprocess.Popen[bytes] | None = None

    def security(self) -> dict[str, Any]:
        return mtls_security(
            self.certs,
            OPERATORS,
            observers=OBSERVERS,
            routers=[ROUTER] if self.router else [],
        )

    @contextlib.contextmanager
    def running(self) -> Iterator[SecureRig]:
        rig = HilRig(self.directory)
        self.hil = rig
        stop_flag = [False]
        thread = threading.Thread(target=rig.run, args=(None, stop_flag), daemon=True)
        thread.start()
        security = self.security()
        if self.router:
            conf = router_config(SecurityConfig.model_validate(security), self.certs, self.port)
            self._router_session = zenoh.open(conf)
            zenoh_table = {
                "mode": "client",
                "listen": [],
                "connect": [f"tls/127.0.0.1:{self.port}"],
            }
        else:
            zenoh_table = {"listen": [f"tls/127.0.0.1:{self.port}"], "connect": []}
        data = deep_merge(
            tomllib.loads(rig.config_path.read_text()),
            deep_merge(
                {
                    "zenoh": zenoh_table,
                    "loop": {"realtime_priority": 0, "lock_memory": False},
                    "security": security,
                },
                self.overrides,
            ),
        )
        config = self.directory / "daemon.toml"
        config.write_text(dumps(data))
        self.log_path = self.directory / "roverd.log"
        log = self.log_path.open("wb")
        self.daemon = subprocess.Popen(
            [sys.executable, "-m", "roverd.cli", "--config", str(config)], stdout=log, stderr=log
        )
        try:
            yield self
        finally:
            for gs in self._stations:
                with contextlib.suppress(Exception):
                    gs.close()
            stop(self.daemon)
            log.close()
            if self._router_session is not None:
                self._router_session.close()
            stop_flag[0] = True
            thread.join(timeout=5)
            rig.close()

    def endpoint(self, port: int | None = None) -> str:
        return f"tls/127.0.0.1:{port or self.port}"

    def station_config(self, name: str, port: int | None = None, **extra: Any) -> zenoh.Config:
        conf = client_config([self.endpoint(port)], credentials=tls_credentials(self.certs, name))
        for path, value in extra.items():
            conf.insert_json5(path, json.dumps(value))
        return conf

    def station(
        self, name: str, port: int | None = None, take: bool = False, timeout_s: float = 1.0
    ) -> GroundStation:
        gs = GroundStation(
            "max1",
            [],
            name,
            timeout_s=timeout_s,
            config=self.station_config(name, port),
            take_control=take,
        )
        self._stations.append(gs)
        return gs

    def wait_healthy(self, gs: GroundStation, timeout_s: float = 30.0) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            assert self.daemon is not None and self.daemon.poll() is None, self.log_text()
            status = gs.latest("status", 1.0)
            if status and not any(f.startswith("nav420") for f in status["failsafes"]):
                return
        raise AssertionError("rover did not come up:\n" + self.log_text())

    def log_text(self) -> str:
        return self.log_path.read_text() if self.log_path.exists() else ""

    def flight_log_ticks(self) -> list[dict[str, Any]]:
        """Every tick record of the flight log (read after the daemon stopped)."""
        ticks = []
        for path in sorted((self.hil.directory / "logs").glob("*.mcap")):
            ticks += [rec for _topic, _t, rec in read_log(path, ["/tick"])]
        return ticks


def tick_figures(ticks: list[dict[str, Any]], t0: float, t1: float) -> dict[str, float]:
    """Tick execution and start lateness in [t0, t1) (rover monotonic time = ours)."""
    window = [r for r in ticks if t0 <= r["t_s"] < t1]
    if not window:
        return {"ticks": 0, "exec_p99_us": 0.0, "exec_max_us": 0.0, "late_p99_us": 0.0}
    exec_us = np.array([r["exec_time_us"] for r in window])
    late_us = np.array([r["period_error_us"] for r in window])
    span = max(t1 - t0, 1e-9)
    return {
        "ticks": len(window),
        "expected_ticks": round(span * 100),
        "exec_p50_us": float(np.percentile(exec_us, 50)),
        "exec_p99_us": float(np.percentile(exec_us, 99)),
        "exec_max_us": float(exec_us.max()),
        "late_p99_us": float(np.percentile(late_us, 99)),
        "late_max_us": float(late_us.max()),
        "longest_gap_s": float(np.max(np.diff([r["t_s"] for r in window]), initial=0.0)),
    }


class FreezingProxy:
    """A loopback TCP relay station <-> rover; ``freeze()`` stops reading the rover's side.

    The station's bytes keep flowing to the rover; the rover's bytes pile up in
    its socket buffer, then in Zenoh's queue: a downlink that never drains.
    """

    def __init__(self, target_port: int) -> None:
        self.target_port = target_port
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind(("127.0.0.1", 0))
        self.listener.listen(8)
        self.port = int(self.listener.getsockname()[1])
        self.frozen = threading.Event()
        self.closed = threading.Event()
        self._sockets: list[socket.socket] = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while not self.closed.is_set():
            try:
                client, _ = self.listener.accept()
            except OSError:
                return
            upstream = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            # a small receive window: the rover's send side fills in seconds, not minutes
            upstream.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            upstream.connect(("127.0.0.1", self.target_port))
            self._sockets += [client, upstream]
            threading.Thread(target=self._pump, args=(client, upstream, False), daemon=True).start()
            threading.Thread(target=self._pump, args=(upstream, client, True), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket, downlink: bool) -> None:
        with contextlib.suppress(OSError):
            while not self.closed.is_set():
                if downlink and self.frozen.is_set():
                    time.sleep(0.05)  # read nothing: the rover's bytes stay where they are
                    continue
                data = src.recv(65536)
                if not data:
                    break
                dst.sendall(data)

    def freeze(self) -> None:
        self.frozen.set()

    def close(self) -> None:
        self.closed.set()
        for sock in [self.listener, *self._sockets]:
            with contextlib.suppress(OSError):
                sock.close()
