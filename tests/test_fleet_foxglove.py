"""Several rovers (list, estop --all, the console's switch) and the Foxglove bridge, live.

Two HIL rovers at once (each roverd and roverd-hil as child processes, each
on its own loopback port); roverctl and the bridge as an operator runs them.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import NonSeekingReader

from roverd.log.foxglove_schemas import POSE_SCHEMAS
from roverd.log.logformat import SCHEMAS
from roverd.tools.demo import LOADED_MACHINE, FakeRover, fake_rover, free_port, wait_for_rover
from roverd.tools.foxglove_client import collect_sync


@pytest.fixture
def two_rovers() -> Iterator[tuple[FakeRover, FakeRover]]:
    with (
        fake_rover({"name": "max1", **LOADED_MACHINE}, station="test", take_control=False) as a,
        fake_rover({"name": "max2", **LOADED_MACHINE}, station="test", take_control=False) as b,
    ):
        wait_for_rover(a.gs, 30.0)
        wait_for_rover(b.gs, 30.0)
        yield a, b


def roverctl(rovers: list[FakeRover], *args: str, timeout_s: float = 60.0) -> Any:
    connect = [arg for r in rovers for arg in ("--connect", f"tcp/127.0.0.1:{r.port}")]
    return subprocess.run(
        [sys.executable, "-m", "roverd.tools.roverctl", *connect, "--station", "ops", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )


def test_list_and_estop_all_reach_every_rover(two_rovers: tuple[FakeRover, FakeRover]) -> None:
    a, b = two_rovers
    listed = roverctl([a, b], "list", "--json", "--wait", "3")
    assert listed.returncode == 0, listed.stderr
    rows = {r["rover"]: r for r in json.loads(listed.stdout)}
    assert set(rows) == {"max1", "max2"}
    for row in rows.values():
        assert row["mode"] == "DISARMED" and "nav420 ok, maestro ok" in row["health"]
    text = roverctl([a, b], "list")
    assert "max1" in text.stdout and "max2" in text.stdout and "DISARMED" in text.stdout

    assert b.gs.take().accepted  # another station in control of one: ESTOP needs no control
    assert b.gs.send({"type": "arm"}).accepted  # one of them armed, the other not: both stop
    stopped = roverctl([a, b], "estop", "--all")
    assert stopped.returncode == 0, stopped.stdout + stopped.stderr
    assert "max1: ESTOP accepted" in stopped.stdout and "max2: ESTOP accepted" in stopped.stdout
    for r in (a, b):
        t = r.gs.latest("telemetry", 2.0)
        assert t is not None and t["mode"] == "ESTOP"

    # a rover that is named but not there is reported as not answering (exit 1)
    missing = roverctl([a, b], "--rover", "max9", "estop", "--all")
    assert missing.returncode == 1
    assert (
        "max9: ESTOP NOT CONFIRMED" in missing.stderr and "max1: ESTOP accepted" in missing.stdout
    )


def test_the_console_lists_both_rovers_and_switches(
    two_rovers: tuple[FakeRover, FakeRover],
) -> None:
    from roverd.tools.console.browser import (  # noqa: PLC0415
        browser_missing,
        browser_page,
        click_button,
        console_process,
        last_reply,
        wait_for,
    )

    if browser_missing():
        pytest.skip(browser_missing())
    a, b = two_rovers
    port = free_port()
    connect = [f"tcp/127.0.0.1:{a.port}", f"tcp/127.0.0.1:{b.port}"]
    with console_process(connect, "max1", port), browser_page(f"http://127.0.0.1:{port}/") as page:
        wait_for(page, "document.querySelectorAll('#rovers li').length === 2", 15.0)
        wait_for(page, "window.consoleApp.telemetry && window.consoleApp.rover === 'max1'", 10.0)
        page.click("#rovers li[data-rover=max2]")
        wait_for(page, "window.consoleApp.rover === 'max2' && window.consoleApp.telemetry", 10.0)
        assert page.text_content("#rover-name") == "max2"
        assert page.locator("#rovers li.selected").get_attribute("data-rover") == "max2"
        # another station holds control of max2: the page shows the rover's refusal
        assert b.gs.take().accepted
        click_button(page, "arm")
        refused = last_reply(page, "arm")
        assert "REFUSED" in refused and "controlled by test" in refused, refused
        assert b.gs.release().accepted
        page.evaluate("document.querySelector('#log').innerHTML = ''")
        click_button(page, "arm")  # goes to the selected rover only, taking control
        assert "accepted" in last_reply(page, "arm")
        wait_for(page, "window.consoleApp.telemetry.mode === 'HOLD'", 5.0)
        ta, tb = a.gs.latest("telemetry", 2.0), b.gs.latest("telemetry", 2.0)
        assert ta is not None and tb is not None
        assert (ta["mode"], tb["mode"]) == ("DISARMED", "HOLD")


def _log_schemas(paths: list[Path]) -> dict[str, str]:
    """topic -> schema name in a flight log (read while roverd still writes it)."""
    seen: dict[str, str] = {}
    assert paths
    with paths[0].open("rb") as fh, contextlib.suppress(Exception):
        for schema, channel, _m in NonSeekingReader(fh, validate_crcs=False).iter_messages(
            log_time_order=False
        ):
            if schema is not None:
                seen[channel.topic] = schema.name
    return seen


@contextlib.contextmanager
def foxglove_bridge(rover: FakeRover, port: int) -> Iterator[subprocess.Popen[str]]:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "roverd.tools.roverctl",
            "--connect",
            f"tcp/127.0.0.1:{rover.port}",
            "foxglove",
            "--port",
            str(port),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,  # read only if it fails to start (it writes little)
        text=True,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        if not line.startswith("foxglove: ws://127.0.0.1:"):
            proc.kill()
            why = proc.stderr.read() if proc.stderr else ""
            raise AssertionError(f"roverctl foxglove did not start: {line!r} {why}")
        yield proc
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_foxglove_bridge_serves_telemetry_with_well_known_schemas() -> None:
    with fake_rover(LOADED_MACHINE, station="test") as rover:
        wait_for_rover(rover.gs, 30.0)
        assert rover.gs.send({"type": "arm"}).accepted
        assert rover.gs.send({"type": "mode", "mode": "MANUAL"}).accepted
        port = free_port()
        with foxglove_bridge(rover, port):
            topics = ["/telemetry", "/status", "/tf", "/pose", "/fix"]
            end = time.monotonic() + 2.0
            while time.monotonic() < end:  # move the rover, so that the pose changes
                rover.gs.send({"type": "manual", "throttle": 0.4, "steer": 0.2})
                time.sleep(0.1)
            got = collect_sync(
                f"ws://127.0.0.1:{port}",
                topics,
                10.0,
                want={"/telemetry": 20, "/tf": 20, "/status": 1, "/fix": 5},
            )
        seen = _log_schemas(sorted((Path(rover.directory) / "logs").glob("*.mcap")))

    assert got.server_info.get("op") == "serverInfo"
    schemas = {
        t: (c["schemaName"], c["schemaEncoding"], c["encoding"]) for t, c in got.channels.items()
    }
    assert schemas["/tf"] == ("foxglove.FrameTransform", "jsonschema", "json")
    assert schemas["/pose"] == ("foxglove.PoseInFrame", "jsonschema", "json")
    assert schemas["/fix"] == ("foxglove.LocationFix", "jsonschema", "json")
    assert schemas["/telemetry"][0] == SCHEMAS["/telemetry"]["title"]  # as in the flight log
    for topic in ("/telemetry", "/tf", "/status", "/fix"):
        assert got.count(topic) >= 1, (topic, {t: got.count(t) for t in topics})
    # every message has exactly the fields its advertised schema lists
    for topic in topics:
        props = set(json.loads(got.channels[topic]["schema"])["properties"])
        for _t, message in got.messages.get(topic, []):
            assert set(message) <= props, (topic, set(message) - props)
    # the transform is the telemetry's pose (ENU: x east, y north), at the same log time
    telemetry = dict(got.messages["/telemetry"])
    matched = 0
    for log_ns, tf in got.messages["/tf"]:
        t = telemetry.get(log_ns)
        if t is not None:
            assert tf["translation"]["x"] == pytest.approx(t["east_m"])
            assert tf["translation"]["y"] == pytest.approx(t["north_m"])
            assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("map", "base_link")
            matched += 1
    assert matched >= 10
    fix = got.messages["/fix"][-1][1]
    assert fix["latitude"] == pytest.approx(37.41, abs=1e-3)
    assert fix["longitude"] == pytest.approx(-122.06, abs=1e-3)
    # the daemon's flight log carries the same well-known channels
    for topic, schema in POSE_SCHEMAS.items():
        assert seen.get(topic) == schema["title"], (topic, seen)
    assert "/tick" in seen
