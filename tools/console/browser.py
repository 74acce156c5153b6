"""Driving the console in a real browser (Playwright + Debian's Chromium), for tests and figures.

Shared by the browser tests (``tests/test_console*.py``) and ``python -m
roverd.tools.console.bench`` (the handbook's figures and the README's picture),
so the picture and the figures come from the code the tests run. Playwright is
in the ``dev`` extras. Playwright's own browser download cannot work on these machines: it is
pointed at the system's Chromium (``apt-get install chromium``).
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

CHROMIUM = Path(os.environ.get("ROVERD_CHROMIUM", "/usr/bin/chromium"))
LAUNCH_ARGS = [
    "--no-sandbox",  # CI runs as root
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
VIEWPORT_W, VIEWPORT_H = 1500, 1250


def browser_missing() -> str:
    """Why a browser test cannot run here ("" when it can)."""
    if not CHROMIUM.exists():
        return f"no Chromium at {CHROMIUM} (apt-get install chromium; .ci/run does)"
    try:
        import playwright.sync_api  # noqa: F401, PLC0415
    except ImportError:
        return "playwright is not installed (pip install -e '.[dev]')"
    return ""


@contextlib.contextmanager
def console_process(
    connect: str | list[str], rover: str, port: int, station: str = "console", log: Any = None
) -> Iterator[subprocess.Popen[str]]:
    """``roverctl console`` as a child process, until it prints its address; stopped after."""
    endpoints = [connect] if isinstance(connect, str) else connect
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "roverd.tools.roverctl",
            *[arg for e in endpoints for arg in ("--connect", e)],
            "--rover",
            rover,
            "--station",
            station,
            "console",
            "--port",
            str(port),
        ],
        stdout=subprocess.PIPE,
        stderr=log if log is not None else subprocess.DEVNULL,
        text=True,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        if not line.startswith("console:"):
            raise RuntimeError(f"roverctl console did not start: {line!r}")
        yield proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@contextlib.contextmanager
def browser_page(url: str) -> Iterator[Any]:
    """A headless Chromium page on ``url``; closed after."""
    from playwright.sync_api import sync_playwright  # noqa: PLC0415

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=LAUNCH_ARGS)
        try:
            page = browser.new_page(viewport={"width": VIEWPORT_W, "height": VIEWPORT_H})
            page.goto(url)
            yield page
        finally:
            browser.close()


def wait_for(page: Any, expression: str, timeout_s: float = 10.0) -> Any:
    """Poll a JS expression until truthy; its value (raises TimeoutError with the expression)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = page.evaluate(expression)
        if value:
            return value
        time.sleep(0.05)
    raise TimeoutError(f"not true within {timeout_s} s: {expression}")


def telemetry(page: Any) -> dict[str, Any] | None:
    result: dict[str, Any] | None = page.evaluate("window.consoleApp.telemetry")
    return result


def click_button(page: Any, label: str) -> None:
    page.locator(f"button:text-is('{label}')").first.click()


def click_confirmed(page: Any, label: str) -> None:
    """A button that asks for a second click (disarm, reset, release): click, then confirm."""
    click_button(page, label)
    page.locator(f"button:text-is('confirm {label}?')").first.click()


def last_reply(page: Any, command: str, timeout_s: float = 5.0) -> str:
    """The newest line in the replies list for ``command`` (waits for one)."""
    expr = (
        "Array.from(document.querySelectorAll('#log li')).map(li => li.textContent)"
        f".find(t => t.includes(' {command}: ')) || ''"
    )
    return str(wait_for(page, expr, timeout_s))


def click_map(page: Any, north_m: float, east_m: float) -> None:
    x, y = page.evaluate(f"window.consoleApp.toPixel({north_m}, {east_m})")
    page.mouse.click(x, y)


def place_waypoints(page: Any, points: list[list[float]]) -> None:
    """Click each point on the map (fitting the view to them first), then set their speeds."""
    page.evaluate(
        "pts => { const a = window.consoleApp; a.draft = pts.map(p => [p[0], p[1], p[2]]);"
        " a.dirty = true; }",
        [[p[0], p[1], p[2]] for p in points],
    )
    page.click("#fit")  # a view that holds them all, then start the draft again by clicks
    page.click("#wp-clear")
    for north, east, speed in points:
        page.fill("#wp-speed", f"{speed}")
        click_map(page, north, east)
