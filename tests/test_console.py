"""The operator's console in a real browser (Playwright driving Debian's Chromium, headless).

Against a HIL rover (roverd and roverd-hil as child processes, Zenoh on
loopback) and ``roverctl console`` as its own process, as an operator runs
them. Skipped only where Chromium or Playwright is absent; ``.ci/run`` installs
both, so CI runs these.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from roverd.tools.console.browser import (
    browser_missing,
    click_button,
    click_confirmed,
    click_map,
    last_reply,
    place_waypoints,
    telemetry,
    wait_for,
)
from roverd.tools.demo import FakeRover

from .console_rig import console_page, console_rover, mode_of, wait_mode

pytestmark = pytest.mark.skipif(bool(browser_missing()), reason=browser_missing() or "-")


@pytest.fixture
def rover() -> Iterator[FakeRover]:
    with console_rover() as r:
        yield r


@pytest.fixture
def page(rover: FakeRover) -> Iterator[Any]:
    with console_page(rover) as p:
        yield p


def _near(track: list[list[float]], point: list[float]) -> float:
    return min(math.hypot(n - point[0], e - point[1]) for n, e in track)


def test_drive_from_the_page_refusals_path_and_estop(page: Any, tmp_path: Path) -> None:
    # live telemetry on the page, status with the origin and how it was chosen
    wait_for(page, "window.consoleApp.telemetry && window.consoleApp.stats.received > 20", 15.0)
    wait_for(page, "document.querySelector('#status').textContent.includes('(config)')", 5.0)
    assert mode_of(page) == "DISARMED"
    # the process settings as roverctl status words them (the test daemon requests none)
    status_text = page.locator("#status").text_content()
    assert "processSCHED_FIFO off, memory lock off, CPU pin off" in status_text, status_text

    # a refused command shows the rover's reason
    click_button(page, "AUTO")
    refused = last_reply(page, "mode")
    assert "REFUSED" in refused and "arm" in refused.lower(), refused
    assert page.locator("#refusal").is_visible()
    assert "refused" in page.locator("#refusal").text_content()

    # arm (which takes control: nobody holds it), AUTO, hold the up key: the speed rises
    click_button(page, "arm")
    assert "accepted" in last_reply(page, "arm")
    wait_for(page, "document.querySelector('#control').textContent.includes('this console')", 5)
    click_button(page, "AUTO")
    wait_mode(page, "AUTO")
    page.keyboard.down("ArrowUp")
    try:
        wait_for(page, "window.consoleApp.telemetry.speed_m_s > 0.5", 10.0)
    finally:
        page.keyboard.up("ArrowUp")
    sent = page.evaluate("window.consoleApp.stats.setpointsSent")
    # releasing the key ends the drive stream: the page keeps AUTO alive at speed 0
    wait_for(page, "window.consoleApp.telemetry.speed_m_s < 0.2", 15.0)
    assert mode_of(page) == "AUTO"
    assert page.evaluate("window.consoleApp.stats.setpointsSent") == sent
    assert page.evaluate("window.consoleApp.keepalives") > 0

    # waypoints placed by clicks on the map upload, and PATH follows them
    t = telemetry(page)
    assert t is not None
    n0, e0 = t["north_m"], t["east_m"]
    points = [[n0 + 1.0, e0, 1.0], [n0 + 7.0, e0 + 1.0, 1.0], [n0 + 9.0, e0 + 6.0, 1.0]]
    place_waypoints(page, points)
    draft = page.evaluate("window.consoleApp.draft")
    assert len(draft) == 3
    for got, want in zip(draft, points, strict=True):  # a click lands within a pixel or two
        assert math.hypot(got[0] - want[0], got[1] - want[1]) < 0.3, (got, want)
    page.click("#wp-upload")
    assert "accepted" in last_reply(page, "path")
    click_button(page, "PATH")
    wait_mode(page, "PATH")
    wait_for(page, "window.consoleApp.telemetry.target_m !== null", 5.0)
    # done: PATH ends in HOLD, stopped, having passed every waypoint
    wait_for(
        page,
        "window.consoleApp.telemetry.mode === 'HOLD' && window.consoleApp.telemetry.hold_stopped",
        60.0,
    )
    # the status (1 Hz) catches up with the telemetry within a couple of periods
    wait_for(
        page,
        "window.consoleApp.status && "
        "String(window.consoleApp.status.last_transition).includes('PATH -> HOLD')",
        5.0,
    )
    track = page.evaluate("window.consoleApp.track")
    transition = page.evaluate(
        "window.consoleApp.status && window.consoleApp.status.last_transition"
    )
    events = page.evaluate("window.consoleApp.events.map(e => e.label)")
    assert "PATH -> HOLD" in str(transition) and "failsafe" not in str(transition), (
        transition,
        events,
    )
    for point in draft[1:]:
        assert _near(track, point) < 1.5, (point, _near(track, point))
    assert len(page.evaluate("window.consoleApp.path.points")) == 3  # drawn as uploaded

    # the ESTOP button reaches ESTOP, and the space bar too (after a reset)
    page.click("#estop")
    wait_mode(page, "ESTOP", 3.0)
    assert page.evaluate("window.consoleApp.stats.estopLatencyMs.length") == 1
    click_confirmed(page, "reset")
    wait_mode(page, "DISARMED")
    page.keyboard.press("Space")
    wait_mode(page, "ESTOP", 3.0)
    wait_for(page, "document.querySelector('#status').textContent.includes('ESTOP latched')", 5)

    shot = tmp_path / "console.png"
    page.screenshot(path=str(shot), full_page=True)
    assert shot.stat().st_size > 20_000
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_losing_the_page_while_driving_brings_hold(page: Any, rover: FakeRover) -> None:
    wait_for(page, "window.consoleApp.telemetry", 15.0)
    click_button(page, "arm")
    assert "accepted" in last_reply(page, "arm")
    click_button(page, "MANUAL")
    wait_mode(page, "MANUAL")
    page.keyboard.down("ArrowUp")
    wait_for(page, "window.consoleApp.telemetry.speed_m_s > 0.3", 10.0)
    page.close()  # the key is still down: only the page going away stops the stream
    end = time.monotonic() + 5.0
    mode = ""
    while time.monotonic() < end and mode != "HOLD":
        status = rover.gs.latest("telemetry", 1.0)
        mode = status["mode"] if status else ""
    assert mode == "HOLD"


def test_a_click_on_the_map_adds_a_waypoint_where_it_was_clicked(page: Any) -> None:
    wait_for(page, "window.consoleApp.telemetry", 15.0)
    page.click("#fit")
    page.fill("#wp-speed", "0.7")
    click_map(page, 3.0, -2.0)
    draft = page.evaluate("window.consoleApp.draft")
    assert len(draft) == 1
    assert math.hypot(draft[0][0] - 3.0, draft[0][1] + 2.0) < 0.2 and draft[0][2] == 0.7
    # the speed is editable in the table
    page.fill("#wp-table input.wp-speed", "1.3")
    page.keyboard.press("Tab")
    assert page.evaluate("window.consoleApp.draft[0][2]") == 1.3


def test_a_geojson_file_loads_in_the_local_frame(page: Any, tmp_path: Path) -> None:
    wait_for(page, "document.querySelector('#status').textContent.includes('(config)')", 15.0)
    # 10 m north of the HIL origin (37.41, -122.06), then 10 m east of that
    dlat = math.degrees(10.0 / 6_378_137.0)
    dlon = math.degrees(10.0 / (6_378_137.0 * math.cos(math.radians(37.41))))
    geo = tmp_path / "route.geojson"
    geo.write_text(
        '{"type": "Feature", "properties": {"speed_m_s": 0.9}, "geometry": {"type": '
        f'"LineString", "coordinates": [[-122.06, {37.41 + dlat}], '
        f"[{-122.06 + dlon}, {37.41 + dlat}]]}}}}"
    )
    page.set_input_files("#wp-file", str(geo))
    wait_for(page, "window.consoleApp.draft.length === 2", 5.0)
    draft = page.evaluate("window.consoleApp.draft")
    assert draft[0] == pytest.approx([10.0, 0.0, 0.9], abs=1e-3)
    assert draft[1] == pytest.approx([10.0, 10.0, 0.9], abs=1e-3)
    # a broken file is refused with the reason shown
    bad = tmp_path / "bad.csv"
    bad.write_text("lat,lon,speed\n91,0,1\n")
    page.set_input_files("#wp-file", str(bad))
    assert "out of range" in last_reply(page, "load")


def test_gamepad_drives_while_its_dead_man_is_held(page: Any) -> None:
    # a gamepad as the Gamepad API reports one: left stick forward, a shoulder button held
    page.evaluate(
        """() => {
        window.fakePad = {id: 'test pad', axes: [0, -1, 0, 0],
          buttons: Array.from({length: 16}, () => ({pressed: false, value: 0}))};
        window.fakePad.buttons[5] = {pressed: true, value: 1};
        navigator.getGamepads = () => [window.fakePad];
    }"""
    )
    wait_for(page, "window.consoleApp.telemetry", 15.0)
    click_button(page, "arm")
    assert "accepted" in last_reply(page, "arm")
    click_button(page, "MANUAL")
    wait_mode(page, "MANUAL")
    wait_for(page, "window.consoleApp.telemetry.speed_m_s > 0.3", 10.0)
    assert "dead-man held" in page.text_content("#gamepad")
    page.evaluate("window.fakePad.buttons[5] = {pressed: false, value: 0}")  # let go
    # the stick stays forward, but without the dead-man the page sends only neutral
    wait_for(page, "window.consoleApp.telemetry.throttle[0] === 0", 5.0)
    assert mode_of(page) == "MANUAL" and page.evaluate("window.consoleApp.keepalives") > 0
