"""The [loop] process settings: the CPU wake-up latency request (PM QoS), and the status of each."""

from __future__ import annotations

import json
import os
import struct
import sys
import threading
from pathlib import Path

import pytest

from roverd.config import LoopConfig, load_rover_config, parse_rover_config
from roverd.errors import ConfigError
from roverd.loop import realtime
from roverd.loop.realtime import PmQosRequest, prepare_process, sched_fifo, sched_pin
from roverd.tools.roverctl import format_status

from .test_rover import Rig
from .test_schemas import validator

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
    request, reason = PmQosRequest.hold(7, device)
    assert request is not None and reason is None
    held_while_open = request.held
    assert struct.unpack("=i", device.read_bytes()) == (7,)
    # the kernel keeps the bound only while the descriptor is open
    assert len(_open_fds() - before) == 1
    request.close()
    assert (held_while_open, request.held) == (True, False)
    assert _open_fds() == before
    request.close()  # twice is harmless


def test_a_refused_device_is_logged_and_the_daemon_goes_on(tmp_path: Path) -> None:
    request, reason = PmQosRequest.hold(0, tmp_path / "missing" / "cpu_dma_latency")
    assert request is None and reason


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


def test_the_status_says_off_for_each_setting_the_configuration_did_not_ask_for(
    tmp_path: Path,
) -> None:
    settings = prepare_process(
        LoopConfig(**NO_PRIVILEGES, cpu_dma_latency_us=OFF), pm_qos_path=tmp_path / "absent"
    )
    status = settings.status
    every = [status.realtime, status.memory_locked, status.cpu_pinned, status.cpu_latency]
    assert [s.state for s in [*every, status.gc_frozen]] == ["off"] * 5
    assert all(s.requested is None and s.reason is None for s in every)
    assert not any(settings.applied.values())


def test_a_refused_setting_reads_as_refused_with_the_systems_reason(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_permission(*_args: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    # the tests run as root here: the scheduler call is refused by a stand-in, not applied
    monkeypatch.setattr(os, "sched_setscheduler", no_permission)
    absent_cpu = 1023
    assert absent_cpu not in os.sched_getaffinity(0)
    before = os.sched_getaffinity(0)
    settings = prepare_process(
        LoopConfig(
            realtime_priority=30,
            lock_memory=False,
            gc_freeze=False,
            cpu=absent_cpu,
            cpu_dma_latency_us=5,
        ),
        pm_qos_path=tmp_path / "missing" / "cpu_dma_latency",
    )
    status = settings.status
    assert (status.realtime.state, status.realtime.requested) == ("refused", 30)
    assert status.realtime.reason is not None and "not permitted" in status.realtime.reason
    assert (status.cpu_pinned.state, status.cpu_pinned.requested) == ("refused", absent_cpu)
    assert status.cpu_pinned.reason is not None and "no CPU 1023" in status.cpu_pinned.reason
    assert (status.cpu_latency.state, status.cpu_latency.requested) == ("refused", 5)
    assert status.cpu_latency.reason is not None and "No such file" in status.cpu_latency.reason
    assert all(
        s.effective is None for s in (status.realtime, status.cpu_pinned, status.cpu_latency)
    )
    assert settings.pm_qos is None and os.sched_getaffinity(0) == before
    assert settings.applied == dict.fromkeys(settings.applied, False)


def test_a_held_request_reads_as_applied_with_the_value_written(tmp_path: Path) -> None:
    device = tmp_path / "cpu_dma_latency"
    device.write_bytes(b"")
    settings = prepare_process(
        LoopConfig(**NO_PRIVILEGES, cpu_dma_latency_us=3), pm_qos_path=device
    )
    try:
        latency = settings.status.cpu_latency
        assert (latency.state, latency.requested, latency.effective) == ("applied", 3, 3)
        assert latency.reason is None and settings.applied["cpu_latency_bounded"]
    finally:
        settings.release()


def test_the_status_message_carries_what_the_daemon_set_and_roverctl_shows_it(
    tmp_path: Path,
) -> None:
    rig = Rig()
    rig.run(1.1)
    assert json.loads(rig.link.status[-1])["process"] is None  # no runner set it
    settings = prepare_process(
        LoopConfig(**NO_PRIVILEGES, cpu_dma_latency_us=0),
        pm_qos_path=tmp_path / "missing" / "cpu_dma_latency",
    )
    rig.rover.reporter.process = settings.status
    rig.run(1.1)
    status = json.loads(rig.link.status[-1])
    validator("status").validate(status)
    assert status["process"]["cpu_latency"]["state"] == "refused"
    assert status["process"]["realtime"] == {
        "state": "off",
        "requested": None,
        "effective": None,
        "reason": None,
    }
    shown = format_status(status).splitlines()
    process = next(line for line in shown if line.startswith("  process:"))
    assert "SCHED_FIFO off" in process and "wake-up latency 0 us refused" in process
    refused = next(line for line in shown if line.startswith("  refused:"))
    assert refused.startswith("  refused: wake-up latency: ") and "No such file" in refused
    assert "  process: not reported" in format_status({})


class RecordingLog:
    """Stands in for the module's logger: each call as (level, event, fields)."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, str, dict[str, object]]] = []

    def info(self, event: str, **fields: object) -> None:
        self.calls.append(("info", event, fields))

    def warning(self, event: str, **fields: object) -> None:
        self.calls.append(("warning", event, fields))


def test_the_scheduling_cores_return_the_refusal_unlogged_and_the_daemons_helpers_log_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The rigs call sched_fifo and sched_pin (their stdout is their caller's); the daemon's
    realtime_priority and cpu_pinning log the same refusal with the same reason."""
    recorded = RecordingLog()
    monkeypatch.setattr(realtime, "log", recorded)

    def no_permission(*_args: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    # the tests run as root here: the scheduler call is refused by a stand-in, not applied
    monkeypatch.setattr(os, "sched_setscheduler", no_permission)
    reason = sched_fifo(30)
    assert reason is not None and "not permitted" in reason and recorded.calls == []
    setting = realtime.realtime_priority(30)
    assert (setting.state, setting.reason) == ("refused", reason)
    [(level, event, fields)] = recorded.calls
    assert (level, event) == (
        "info",
        "real-time priority not available; running at normal priority",
    )
    assert fields["reason"] == reason and "RLIMIT_RTPRIO" in str(fields["hint"])

    recorded.calls.clear()
    absent_cpu = 1023
    before = os.sched_getaffinity(0)
    pin_reason = sched_pin(absent_cpu)
    assert pin_reason == f"no CPU 1023 here (allowed: {sorted(before)})"
    assert recorded.calls == [] and os.sched_getaffinity(0) == before
    pinned = realtime.cpu_pinning(absent_cpu)
    assert (pinned.state, pinned.requested, pinned.reason) == ("refused", absent_cpu, pin_reason)
    assert recorded.calls == [
        (
            "warning",
            "loop.cpu not pinned",
            {"cpu": absent_cpu, "allowed": sorted(before), "reason": pin_reason},
        )
    ]
    assert os.sched_getaffinity(0) == before


def test_sched_pin_refuses_what_the_kernel_refuses(monkeypatch: pytest.MonkeyPatch) -> None:
    """A CPU allowed when asked but refused when set (its cpuset changed meanwhile) is a
    refusal with the kernel's reason, never an exception out of the rig or the daemon."""

    def refuse(_pid: int, _cpus: object) -> None:
        raise OSError(22, "Invalid argument")

    monkeypatch.setattr(os, "sched_setaffinity", refuse)
    assert sched_pin(min(os.sched_getaffinity(0))) == "[Errno 22] Invalid argument"


def test_sched_pin_pins_the_calling_thread_only() -> None:
    cpu = max(os.sched_getaffinity(0))
    seen: dict[str, object] = {}

    def in_a_thread() -> None:  # affinity is per thread: keep the test process's own
        seen["reason"] = sched_pin(cpu)
        seen["after"] = os.sched_getaffinity(0)

    before = os.sched_getaffinity(0)
    thread = threading.Thread(target=in_a_thread)
    thread.start()
    thread.join()
    assert seen == {"reason": None, "after": {cpu}}
    assert os.sched_getaffinity(0) == before


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_a_thread_the_pinned_loop_starts_goes_back_to_the_processs_cpus() -> None:
    """prepare_process pins the loop thread; a thread that thread starts later (a station's
    reply thread) inherits the pin, and HelperPlacement.apply undoes it on itself."""
    from roverd.loop.realtime import HelperPlacement  # noqa: PLC0415

    cpus = os.sched_getaffinity(0)
    loop_cpu = max(cpus)
    seen: dict[str, object] = {}

    def helper(placement: HelperPlacement) -> None:
        seen["inherited"] = os.sched_getaffinity(0)
        placement.apply()
        seen["placed"] = os.sched_getaffinity(0)

    def loop() -> None:  # a thread of its own: the test process keeps its CPUs
        cfg = LoopConfig(
            cpu=loop_cpu,
            realtime_priority=0,
            lock_memory=False,
            gc_freeze=False,
            cpu_dma_latency_us=-1,
            switch_interval_s=sys.getswitchinterval(),
        )
        settings = prepare_process(cfg)
        seen["helpers"] = settings.helpers
        started = threading.Thread(target=helper, args=(settings.helpers,))
        started.start()
        started.join()

    thread = threading.Thread(target=loop)
    thread.start()
    thread.join()
    assert seen["helpers"] == HelperPlacement(0, frozenset(cpus))  # normal priority: no FIFO
    assert seen["inherited"] == {loop_cpu}
    assert seen["placed"] == cpus
    assert HelperPlacement().cpus is None  # not pinned: nothing to undo
