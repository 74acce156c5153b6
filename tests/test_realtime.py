"""The [loop] process settings: the CPU wake-up latency request (PM QoS)."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import pytest

from roverd.config import LoopConfig, load_rover_config, parse_rover_config
from roverd.errors import ConfigError
from roverd.realtime import PmQosRequest, prepare_process

NO_PRIVILEGES = {"realtime_priority": 0, "lock_memory": False, "gc_freeze": False}
OFF = -1  # the machine's own idle states


def _open_fds() -> set[int]:
    return {int(name) for name in os.listdir("/proc/self/fd")}


def test_request_writes_the_latency_as_a_32_bit_integer_and_holds_it_open(
    tmp_path: Path,
) -> None:
    device = tmp_path / "cpu_dma_latency"
    device.write_bytes(b"")
    before = _open_fds()
    request = PmQosRequest.hold(7, device)
    assert request is not None
    held_while_open = request.held
    assert struct.unpack("=i", device.read_bytes()) == (7,)
    # the kernel keeps the bound only while the descriptor is open
    assert len(_open_fds() - before) == 1
    request.close()
    assert (held_while_open, request.held) == (True, False)
    assert _open_fds() == before
    request.close()  # twice is harmless


def test_a_refused_device_is_logged_and_the_daemon_goes_on(tmp_path: Path) -> None:
    assert PmQosRequest.hold(0, tmp_path / "missing" / "cpu_dma_latency") is None


def test_prepare_process_holds_the_request_only_when_configured(tmp_path: Path) -> None:
    device = tmp_path / "cpu_dma_latency"
    device.write_bytes(b"")
    off = prepare_process(LoopConfig(**NO_PRIVILEGES, cpu_dma_latency_us=OFF), pm_qos_path=device)
    assert off.pm_qos is None and off.applied["cpu_latency_bounded"] is False
    assert device.read_bytes() == b""
    on = prepare_process(LoopConfig(**NO_PRIVILEGES, cpu_dma_latency_us=0), pm_qos_path=device)
    try:
        assert on.applied["cpu_latency_bounded"] is True
        assert on.pm_qos is not None
        assert on.pm_qos.held
        assert struct.unpack("=i", device.read_bytes()) == (0,)
    finally:
        on.release()
    assert on.pm_qos is not None and not on.pm_qos.held


def test_a_negative_latency_is_a_start_up_error_naming_the_key() -> None:
    with pytest.raises(ConfigError, match="cpu_dma_latency_us"):
        parse_rover_config({"loop": {"cpu_dma_latency_us": -2}}, "<test>")


def test_the_shipped_config_keeps_idle_cpus_polling() -> None:
    shipped = load_rover_config(Path(__file__).resolve().parent.parent / "config/rover.toml")
    assert shipped.loop.cpu_dma_latency_us == 0
