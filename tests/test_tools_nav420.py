"""roverd-nav420 decode on a capture, and the TOML writer's round trip."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

from roverd.config import RoverConfig, parse_rover_config
from roverd.drivers.nav420 import encode_nav_packet
from roverd.tomlwrite import dumps

from .test_nav420 import sample


def test_decode_prints_packets_then_counters(tmp_path: Path) -> None:
    capture = tmp_path / "capture.bin"
    good = [encode_nav_packet(sample(i)) for i in range(5)]
    corrupt = bytearray(good[2])
    corrupt[5] ^= 0xFF
    capture.write_bytes(b"junk" + good[0] + good[1] + bytes(corrupt) + good[3] + good[4][:10])
    result = subprocess.run(
        [sys.executable, "-m", "roverd.tools.nav420_cli", "decode", str(capture)],
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    )
    lines = [json.loads(line) for line in result.stdout.splitlines()]
    packets, summary = lines[:-1], lines[-1]
    assert [p["gps_time_ms"] for p in packets] == [0, 1000, 3000]
    assert packets[0]["type"] == "NavSample" and "gps_invalid" in packets[0]["status"]
    assert summary["packets"] == 3
    assert summary["checksum_errors"] >= 1
    assert summary["bytes_discarded"] >= 4 + 10


def test_toml_writer_round_trips_the_rover_config() -> None:
    cfg = RoverConfig()
    text = dumps(cfg.model_dump(mode="json"))
    assert parse_rover_config(tomllib.loads(text)) == cfg


def test_toml_writer_quotes_keys_that_are_not_bare() -> None:
    """[zenoh] json5 keys are Zenoh config paths, with slashes."""
    data = {"zenoh": {"json5": {"transport/unicast/accept_pending": 50, "plain": True}}}
    assert tomllib.loads(dumps(data)) == data
