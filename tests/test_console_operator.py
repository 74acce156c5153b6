"""What an operator sees on the console, in a real browser (Playwright driving Chromium).

Each test is one thing an operator used to a ground station expects: a rover that stops
talking shows as lost, a mission can be followed, one heading convention, a second click
for what stops the rover or gives up control (never for ESTOP), drive keys that work
after AUTO is clicked, and plot marks that stay legible. Same rig as ``test_console.py``:
a HIL rover (roverd and roverd-hil as child processes, Zenoh on loopback) and
``roverctl console`` as its own process.
"""

from __future__ import annotations

import itertools
import math
import os
import re
import signal
import time
from collections.abc import Iterator
from typing import Any

import pytest

from roverd.tools.console.browser import (
    browser_missing,
    click_button,
    click_confirmed,
    last_reply,
    place_waypoints,
    telemetry,
    wait_for,
)
from roverd.tools.demo import FakeRover

from .console_rig import console_page, console_rover, mode_of, wait_mode

pytestmark = pytest.mark.skipif(bool(browser_missing()), reason=browser_missing() or "-")

ALARM_WITHIN_S = 1.0


@pytest.fixture
def rover() -> Iterator[FakeRover]:
    with console_rover() as r:
        yield r


@pytest.fixture
def page(rover: FakeRover) -> Iterator[Any]:
    with console_page(rover) as p:
        wait_for(p, "window.consoleApp.telemetry && window.consoleApp.status", 20.0)
        yield p


def _arm(page: Any) -> None:
    click_button(page, "arm")
    assert "accepted" in last_reply(page, "arm")
    wait_mode(page, "HOLD")


def test_a_rover_that_stops_talking_shows_as_lost_within_a_second(
    page: Any, rover: FakeRover
) -> None:
    wait_for(page, "window.consoleApp.link.rx.length > 20", 10.0)
    assert page.locator("#link").text_content().startswith("rover linked")
    assert page.locator("#stale-alarm").is_hidden()
    os.kill(rover.daemon.pid, signal.SIGSTOP)  # the rover falls silent, its session open
    stopped = time.monotonic()
    try:
        while page.locator("#stale-alarm").is_hidden():
            assert time.monotonic() - stopped < 5.0, "no alarm within 5 s"
            time.sleep(0.02)
        seen_s = time.monotonic() - stopped
        assert seen_s < ALARM_WITHIN_S, seen_s
        assert "NO TELEMETRY" in page.locator("#stale-alarm").text_content()
        assert "ROVER LOST" in page.locator("#link").text_content()
        # the console's own link is fine: that is a separate pill
        assert page.locator("#server").text_content() == "console server: linked"
        wait_for(page, "window.consoleApp.link.beeps >= 2", 3.0)  # audible, every second
        assert "last known" in page.locator("#pose").text_content()
        wait_for(page, "document.querySelector('#status').className.includes('stale')", 5.0)
        wait_for(
            page, "document.querySelector('#rovers li.selected .rmode').textContent === 'LOST'"
        )
        assert "STALE" in page.locator("#linkhealth").text_content()
    finally:
        os.kill(rover.daemon.pid, signal.SIGCONT)
    # heard again: the alarm goes, the header says linked
    wait_for(page, "document.querySelector('#stale-alarm').hidden", 10.0)
    wait_for(page, "document.querySelector('#link').textContent.startsWith('rover linked')")
    gap = page.evaluate("window.consoleApp.link.staleSince - window.consoleApp.link.lastRxBefore")
    print(f"stale alarm {seen_s * 1000:.0f} ms after the stop, {gap:.0f} ms after the last sample")


def test_link_health_shows_rate_loss_round_trip_and_the_rovers_operators(page: Any) -> None:
    _arm(page)  # a command: a round trip to show, and this console among the operators
    wait_for(page, "document.querySelector('#linkhealth').textContent.includes('p50')", 5.0)
    wait_for(
        page, "document.querySelector('#linkhealth').textContent.includes('in controlthis')", 5.0
    )
    time.sleep(2.0)  # a full window of telemetry for the rate
    text = page.locator("#linkhealth").text_content()
    rate = float(re.search(r"telemetry rate([0-9.]+) Hz", text).group(1))  # type: ignore[union-attr]
    assert 20.0 < rate < 60.0, text  # 50 Hz sent; a loaded machine may drop some
    assert re.search(r"telemetry lost\d+ of \d+", text), text
    assert "in controlthis console" in text, text
    assert re.search(r"console \(this console\): present, heard [0-9.]+ s ago", text), text


def test_mission_progress_advances_through_a_path_run(page: Any) -> None:
    _arm(page)
    t = telemetry(page)
    assert t is not None
    n0, e0 = t["north_m"], t["east_m"]
    points = [[n0, e0, 1.0], [n0 + 6.0, e0, 1.0], [n0 + 6.0, e0 + 5.0, 1.0]]
    place_waypoints(page, points)
    assert page.locator("#mission").get_attribute("data-state") == "draft"
    page.click("#wp-upload")
    assert "accepted" in last_reply(page, "path")
    # the rover's status now holds it: drawn and listed from there
    wait_for(page, "document.querySelector('#mission').dataset.state === 'uploaded'", 5.0)
    drawn = page.evaluate("window.consoleApp.path.points")
    assert len(drawn) == 3 and page.evaluate("window.consoleApp.draft.length") == 0
    for got, want in zip(drawn, points, strict=True):
        assert math.hypot(got[0] - want[0], got[1] - want[1]) < 0.3
    assert "on the rover" in page.locator("#wp-count").text_content()

    click_button(page, "PATH")
    wait_mode(page, "PATH")
    samples = []
    end = time.monotonic() + 60.0
    while time.monotonic() < end:
        state = page.locator("#mission").get_attribute("data-state")
        if state == "done":
            break
        progress = page.evaluate("window.consoleApp.telemetry.path")
        if state == "running" and progress:
            samples.append((progress, page.locator("#mission").text_content()))
        time.sleep(0.25)
    assert page.locator("#mission").get_attribute("data-state") == "done"
    assert "completed" in page.locator("#mission").text_content()
    assert len(samples) > 10
    to_go = [p["to_go_m"] for p, _ in samples]
    segments = [p["segment"] for p, _ in samples]
    assert to_go[0] > 8.0 and to_go[-1] < 3.0  # 11 m along the path at the start
    assert segments[0] == 0 and max(segments) == 1
    assert all(b <= a + 0.3 for a, b in itertools.pairwise(to_go))  # it advances
    assert all(p["eta_s"] is not None for p, _ in samples)
    text = samples[len(samples) // 2][1]
    assert "segment" in text and "m to go" in text and "ETA" in text and "cross-track" in text
    # no slide on this path: the line says nothing of grip
    assert all(p["slides"] == 0 for p, _ in samples) and "slid" not in text


def test_a_refused_upload_shows_as_refused(page: Any) -> None:
    _arm(page)
    place_waypoints(page, [[0.0, 0.0, 1.0], [0.1, 0.0, 1.0]])  # shorter than 0.5 m
    page.click("#wp-upload")
    assert "invalid_path" in last_reply(page, "path")
    assert page.locator("#mission").get_attribute("data-state") == "refused"
    assert "refused" in page.locator("#mission").text_content()


def test_one_heading_convention_on_the_page(page: Any) -> None:
    _arm(page)
    click_button(page, "AUTO")
    wait_mode(page, "AUTO")
    # turn left from north: the rover's heading goes negative in radians
    page.keyboard.down("ArrowUp")
    page.keyboard.down("ArrowLeft")
    try:
        wait_for(page, "window.consoleApp.telemetry.heading_rad < -0.3", 15.0)
        drive_line = page.locator("#drive-state").text_content()
    finally:
        page.keyboard.up("ArrowLeft")
        page.keyboard.up("ArrowUp")
    shown = re.search(r"heading (\d{3}) deg", drive_line)
    assert shown and 180 < int(shown.group(1)) < 360, drive_line
    pose = page.locator("#pose").text_content()
    t = telemetry(page)
    assert t is not None
    pose_deg = int(re.search(r"heading (\d{3}) deg", pose).group(1))  # type: ignore[union-attr]
    want = math.degrees(t["heading_rad"]) % 360.0
    assert abs((pose_deg - want + 180) % 360 - 180) < 10, (pose, want)
    # the heading plot keeps its 0-360 scale whatever the wrap
    title = page.locator("h2", has_text="Plots").text_content()
    assert "0-360, north 0, clockwise" in title


def test_latitude_longitude_of_the_rover_and_the_cursor_and_the_gps_fix(page: Any) -> None:
    wait_for(page, "document.querySelector('#pose').textContent.includes(', 37.')", 5.0)
    page.click("#fit")
    x, y = page.evaluate("window.consoleApp.toPixel(10, 5)")
    page.mouse.move(x, y)
    cursor = page.locator("#cursor").text_content()
    lat, lon = page.evaluate("window.consoleApp.latLon(10, 5)")
    shown = re.search(r"(-?\d+\.\d{7}), (-?\d+\.\d{7})", cursor)
    assert shown, cursor
    # within a pixel of the point (about 0.05 m here; 1e-6 deg is 0.1 m)
    assert float(shown.group(1)) == pytest.approx(lat, abs=1e-6)
    assert float(shown.group(2)) == pytest.approx(lon, abs=1.5e-6)
    # 10 m north of the HIL origin (37.41, -122.06), as roverd/geodesy.py has it
    assert lat == pytest.approx(37.41 + math.degrees(10.0 / 6_378_137.0), abs=1e-6)
    assert "N 10.0 m, E 5.0 m" in cursor
    assert "GPS fixok" in page.locator("#status").text_content()


def test_disarm_reset_and_release_ask_twice_estop_never(page: Any) -> None:
    _arm(page)
    click_button(page, "disarm")  # once: asks, sends nothing
    assert page.locator("button:text-is('confirm disarm?')").is_visible()
    time.sleep(0.5)
    assert mode_of(page) == "HOLD"
    # the question lapses after 3 s
    wait_for(page, "!document.querySelector('button.confirm')", 5.0)
    click_button(page, "disarm")
    time.sleep(3.5)
    click_button(page, "disarm")  # a click after the lapse asks again
    assert mode_of(page) == "HOLD"
    page.locator("button:text-is('confirm disarm?')").click()
    wait_mode(page, "DISARMED")
    # ESTOP: one click, never a question
    page.click("#estop")
    wait_mode(page, "ESTOP", 3.0)
    assert page.locator("button.confirm").count() == 0
    click_confirmed(page, "reset")
    wait_mode(page, "DISARMED")
    assert "this console" in page.locator("#control").text_content()
    click_button(page, "release")
    time.sleep(0.3)
    assert "this console" in page.locator("#control").text_content()
    page.locator("button:text-is('confirm release?')").click()
    wait_for(page, "document.querySelector('#control').textContent.includes('nobody')", 5.0)


def test_drive_keys_work_after_auto_is_clicked(page: Any) -> None:
    _arm(page)
    click_button(page, "AUTO")
    wait_mode(page, "AUTO")
    time.sleep(1.5)  # three times the rover's command timeout
    assert mode_of(page) == "AUTO"  # kept alive by the page
    assert "kept alive" in page.locator("#drive-state").text_content()
    page.keyboard.down("ArrowUp")
    try:
        wait_for(page, "window.consoleApp.telemetry.speed_m_s > 0.3", 10.0)
    finally:
        page.keyboard.up("ArrowUp")
    # the page hidden from the operator: nothing more goes out, the rover holds
    page.evaluate("window.dispatchEvent(new Event('blur'))")
    wait_mode(page, "HOLD", 5.0)


def test_mode_marks_on_the_plots_stay_legible(page: Any) -> None:
    _arm(page)
    for _ in range(6):  # repeated changes within a second or two
        click_button(page, "AUTO")
        wait_mode(page, "AUTO")
        click_button(page, "HOLD")
        wait_mode(page, "HOLD")
    wait_for(page, "window.consoleApp.events.length >= 12", 5.0)
    time.sleep(0.3)
    labels = page.evaluate("window.consoleApp.plotLabels['plot-speed']")
    assert labels, "no label drawn"
    for i, a in enumerate(labels):
        for b in labels[i + 1 :]:
            if a["row"] == b["row"]:
                assert a["x"] + a["w"] <= b["x"] or b["x"] + b["w"] <= a["x"], (a, b)
    events = page.evaluate("window.consoleApp.events.length")
    assert len(labels) <= events  # a mark without room for its label is a line only
    width = page.evaluate("document.querySelector('#plot-speed').width")
    assert all(a["x"] >= 0 and a["x"] + a["w"] <= width for a in labels)
