"""The browser tests' rig: a HIL rover, ``roverctl console`` on it and a page open on that.

``tests/test_console.py`` and ``tests/test_console_operator.py`` make their fixtures of
these; the page's script errors fail the test that had the page.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from roverd.tools.console.browser import browser_page, console_process, telemetry, wait_for
from roverd.tools.demo import LOADED_MACHINE, FakeRover, fake_rover, free_port, wait_for_rover


@contextmanager
def console_rover() -> Iterator[FakeRover]:
    """A HIL rover nobody controls yet, ready to answer."""
    with fake_rover(LOADED_MACHINE, station="test", take_control=False) as rover:
        wait_for_rover(rover.gs, 30.0)
        yield rover


@contextmanager
def console_page(rover: FakeRover) -> Iterator[Any]:
    """The console's page on ``rover``; a script error on it fails the test at the end."""
    port = free_port()
    with (
        console_process(f"tcp/127.0.0.1:{rover.port}", "max1", port),
        browser_page(f"http://127.0.0.1:{port}/") as page,
    ):
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        yield page
        assert not errors, f"the page's script failed: {errors}"


def mode_of(page: Any) -> str:
    t = telemetry(page)
    return "" if t is None else str(t["mode"])


def wait_mode(page: Any, mode: str, timeout_s: float = 5.0) -> None:
    wait_for(
        page,
        f"window.consoleApp.telemetry && window.consoleApp.telemetry.mode === '{mode}'",
        timeout_s,
    )
