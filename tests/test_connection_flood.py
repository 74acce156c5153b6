"""Operators can reconnect under a connection flood, with the shipped firewall rules.

Each case runs ``tools.dev.bench_network`` in a network namespace of its own (as
root, with ``unshare`` and ``nft``; skipped elsewhere, saying so): the mTLS rig and
the daemon on 127.0.0.1, the attacker on 127.0.0.2, ``systemd/roverd.nft``
loaded there. A listed operator then opens a new session and sends ESTOP, five
times: each within 2 s. Without the rules the same churn keeps the operator out
(Zenoh 1.10.2's listener sleeps 100 ms after each failed handshake), which is what
makes the firewall the defence and this test able to fail.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parent.parent
RULES = ROOT / "systemd" / "roverd.nft"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        os.geteuid() != 0 or not all(shutil.which(t) for t in ("unshare", "nft", "ip")),
        reason="needs root, unshare, nft and ip (a network namespace of its own)",
    ),
]


def flood(attack: str, *extra: str, firewall: bool = True) -> dict[str, Any]:
    command = [sys.executable, "-m", "tools.dev.bench_network", "--netns", "--attack", attack]
    command += [*extra, *(["--firewall", str(RULES)] if firewall else [])]
    done = subprocess.run(
        command, cwd=ROOT, capture_output=True, text=True, timeout=300, check=False
    )
    lines = [line for line in done.stdout.splitlines() if line.startswith('{"attack"')]
    assert done.returncode == 0 and lines, done.stderr[-3000:]
    return dict(json.loads(lines[-1]))


def test_an_operator_gets_a_session_and_estop_during_300_idle_sockets() -> None:
    result = flood("idle", "--sockets", "300", "--trials", "5")
    assert result["held"] <= 4  # the rest refused by the rules
    assert result["during"]["failed"] == 0, result
    assert result["after"]["failed"] == 0, result


def test_an_operator_gets_a_session_and_estop_during_20_connects_a_second() -> None:
    result = flood("connects", "--rate", "20", "--trials", "5")
    assert result["failed"] == 0, result


def test_an_operator_gets_a_session_and_estop_during_half_open_tls() -> None:
    result = flood("halfopen", "--rate", "20", "--trials", "5")
    assert result["failed"] == 0, result


def test_without_the_rules_the_churn_keeps_the_operator_out() -> None:
    result = flood("connects", "--rate", "20", "--trials", "3", firewall=False)
    assert result["failed"] >= 2, result
