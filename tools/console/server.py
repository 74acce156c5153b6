"""``roverctl console``: the operator's console, a web page served from the laptop.

aiohttp serves one static page (plain JS and canvas, nothing fetched from the
internet) and a WebSocket at ``/ws``. Everything Zenoh goes through
:class:`roverd.tools.ground.GroundStation`, with roverctl's station identity.

Server -> page (JSON text frames): ``hello``, ``telemetry`` (selected rover,
every sample), ``status`` (every rover), ``rovers`` (the fleet, each second),
``reply`` (a command's answer, refusals with the rover's reason and code, and
the round trip through this server), ``waypoints`` (a loaded file, converted to
the local frame), ``selected``. The path the page draws is the one in the
rover's status, never a copy kept here (a restarted rover holds none).

Page -> server: ``command`` (``id`` and a command body as in docs/protocol.md),
``select`` (another rover), ``load`` (a CSV/GeoJSON file's text).

Safety: no setpoint is ever repeated here. The page streams drive setpoints
only while a key or the gamepad's dead-man is held; when it stops (key up,
page hidden or closed, socket lost) nothing more goes out and the rover's own
command timeout puts it in HOLD. A setpoint that waits behind a slow answer is
replaced by the newer one, and dropped if it is stale, so a backlog never
drives the rover after the operator let go. ESTOP has its own threads, so it
never waits behind other commands, and goes out on the rover's ESTOP key
(``GroundStation.estop``), which needs no control and no reply. Control: the
"take control" button takes it; otherwise the page's first command that needs
it takes it when nobody holds it (never from another station: that refusal,
"controlled by X", is shown like any other). The socket only accepts pages served from
this address (the Origin header is checked), so another web site open in the
same browser cannot drive the rover.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import sys
import threading
import time
import webbrowser
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from aiohttp import WSMsgType, web

from roverd.messages import RefusalCode
from roverd.tools.ground import Answer, GroundError, GroundStation, summarise
from roverd.tools.waypoints import WaypointError
from roverd.tools.waypoints import parse as parse_waypoints

STATIC = Path(__file__).resolve().parent / "static"
SETPOINTS = {"drive", "manual", "heartbeat"}
STALE_SETPOINT_S = 0.3  # a setpoint older than this when its turn comes is dropped
CLIENT_QUEUE = 256  # messages waiting for one slow page before the oldest go
FLEET_PERIOD_S = 1.0
MAX_FILE_CHARS = 2_000_000


@dataclass(eq=False)  # identity: a set of connected pages
class _Client:
    ws: web.WebSocketResponse
    queue: deque[str] = field(default_factory=lambda: deque(maxlen=CLIENT_QUEUE))
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    dropped: int = 0


@dataclass
class _SetpointSlot:
    """Newest-only: at most one setpoint in flight and one waiting, per rover."""

    busy: bool = False
    waiting: tuple[float, dict[str, Any], int, _Client] | None = None


class Console:
    """Holds the stations (one per rover, one Zenoh session) and the connected pages."""

    def __init__(self, gs: GroundStation) -> None:
        self.home = gs
        self.selected = gs.rover
        self.stations: dict[str, GroundStation] = {gs.rover: gs}
        self.status: dict[str, dict[str, Any]] = {}
        self.alive: set[str] = set()
        self.clients: set[_Client] = set()
        self.loop: asyncio.AbstractEventLoop | None = None
        self.commands = ThreadPoolExecutor(4, thread_name_prefix="console-cmd")
        self.estops = ThreadPoolExecutor(2, thread_name_prefix="console-estop")
        self.slots: dict[str, _SetpointSlot] = {}
        self.telemetry_forwarded = 0
        self._lock = threading.Lock()

    # -- Zenoh side: callbacks only hand the message to the event loop ----------------

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self.home.subscribe_fleet("telemetry", self._from_zenoh("telemetry"))
        self.home.subscribe_fleet("status", self._from_zenoh("status"))

    def _from_zenoh(self, kind: str) -> Any:
        def on_message(rover: str, message: dict[str, Any]) -> None:
            loop = self.loop
            if loop is not None and not loop.is_closed():
                with contextlib.suppress(RuntimeError):
                    loop.call_soon_threadsafe(self._on_message, kind, rover, message)

        return on_message

    def _on_message(self, kind: str, rover: str, message: dict[str, Any]) -> None:
        if kind == "status":
            self.status[rover] = message
            self.broadcast({"type": "status", "rover": rover, "data": message})
        elif rover == self.selected:
            self.telemetry_forwarded += 1
            self.broadcast({"type": "telemetry", "rover": rover, "data": message})

    def station(self, rover: str) -> GroundStation:
        with self._lock:
            gs = self.stations.get(rover)
            if gs is None:
                gs = self.stations[rover] = self.home.for_rover(rover)
            return gs

    # -- pages ----------------------------------------------------------------------------

    def broadcast(self, message: dict[str, Any]) -> None:
        text = json.dumps(message)
        for client in self.clients:
            self.send(client, text)

    def send(self, client: _Client, text: str) -> None:
        if len(client.queue) == client.queue.maxlen:
            client.dropped += 1  # a page that cannot keep up loses the oldest, never lags
        client.queue.append(text)
        client.wake.set()

    async def pump(self, client: _Client) -> None:
        while not client.ws.closed:
            await client.wake.wait()
            client.wake.clear()
            while client.queue and not client.ws.closed:
                await client.ws.send_str(client.queue.popleft())

    def fleet_message(self) -> dict[str, Any]:
        names = sorted(self.alive | set(self.status) | {self.selected})
        rovers = []
        for name in names:
            summary = summarise(name, self.status.get(name))
            rovers.append(
                {
                    "name": name,
                    "alive": name in self.alive,
                    "mode": summary.mode,
                    "health": summary.health,
                }
            )
        return {"type": "rovers", "rovers": rovers, "selected": self.selected}

    async def fleet_task(self) -> None:
        assert self.loop is not None
        while True:
            with contextlib.suppress(Exception):
                names = await self.loop.run_in_executor(
                    self.commands, lambda: self.home.rovers(timeout_s=0.5)
                )
                self.alive = set(names)
            self.broadcast(self.fleet_message())
            await asyncio.sleep(FLEET_PERIOD_S)

    # -- commands -------------------------------------------------------------------------

    async def command(self, client: _Client, ident: int, body: dict[str, Any]) -> None:
        rover = self.selected
        kind = str(body.get("type", ""))
        if kind == "estop":
            await self._run(client, ident, rover, body, self.estops)
        elif kind in SETPOINTS:
            self._setpoint(client, ident, rover, body)
        else:
            await self._run(client, ident, rover, body, self.commands)

    def _setpoint(self, client: _Client, ident: int, rover: str, body: dict[str, Any]) -> None:
        slot = self.slots.setdefault(rover, _SetpointSlot())
        if slot.busy:
            slot.waiting = (time.monotonic(), body, ident, client)  # replaces an older one
            return
        slot.busy = True
        assert self.loop is not None
        self.loop.create_task(self._setpoints(slot, client, ident, rover, body))

    async def _setpoints(
        self, slot: _SetpointSlot, client: _Client, ident: int, rover: str, body: dict[str, Any]
    ) -> None:
        try:
            while True:
                await self._run(client, ident, rover, body, self.commands)
                nxt, slot.waiting = slot.waiting, None
                if nxt is None:
                    return
                queued_at, body, ident, client = nxt
                if time.monotonic() - queued_at > STALE_SETPOINT_S:
                    return  # the operator may have let go since: never send it late
        finally:
            slot.busy = False

    async def _run(
        self,
        client: _Client,
        ident: int,
        rover: str,
        body: dict[str, Any],
        pool: ThreadPoolExecutor,
    ) -> None:
        assert self.loop is not None
        gs = self.station(rover)
        started = time.monotonic()
        try:
            answer: Answer = await self.loop.run_in_executor(pool, self._call, gs, body)
            reply = {
                "accepted": answer.accepted,
                "reason": answer.reason,
                "code": answer.code,
                "mode": answer.mode,
            }
        except GroundError as err:
            reply = {"accepted": False, "reason": str(err), "code": None, "mode": ""}
        except Exception as err:  # a bad body from the page: say so, keep serving
            reply = {"accepted": False, "reason": f"console: {err}", "code": None, "mode": ""}
        self.send(
            client,
            json.dumps(
                {
                    "type": "reply",
                    "id": ident,
                    "rover": rover,
                    "command": body.get("type"),
                    "round_trip_ms": round((time.monotonic() - started) * 1000.0, 1),
                    **reply,
                }
            ),
        )

    @staticmethod
    def _call(gs: GroundStation, body: dict[str, Any]) -> Answer:
        """One command, blocking; control is taken first when nobody holds it."""
        kind = body.get("type")
        if kind == "estop":
            return gs.estop()  # its own key, no control needed, never rate-limited
        if kind == "take":
            return gs.take()
        if kind == "release":
            return gs.release()
        answer = gs.send(body)
        if not answer.accepted and answer.code == RefusalCode.NOT_IN_CONTROL:
            # the operator's first command takes control, but never from another station
            taken = gs.take()
            if not taken.accepted:
                return taken
            answer = gs.send(body)
        return answer

    def load(self, client: _Client, ident: int, filename: str, text: str, speed: float) -> None:
        """A waypoint file from the page, in the local frame of the selected rover."""
        origin = (self.status.get(self.selected) or {}).get("origin")
        try:
            if len(text) > MAX_FILE_CHARS:
                raise WaypointError(f"file larger than {MAX_FILE_CHARS} characters")
            waypoints = parse_waypoints(text, filename, speed)
            points = waypoints.local(origin)
            message: dict[str, Any] = {
                "points": points,
                "geographic": waypoints.geographic,
                "error": "",
            }
        except WaypointError as err:
            message = {"points": [], "geographic": False, "error": f"{filename}: {err}"}
        self.send(client, json.dumps({"type": "waypoints", "id": ident, **message}))

    def select(self, rover: str) -> None:
        if rover and rover != self.selected:
            self.selected = rover
            self.broadcast({"type": "selected", "rover": rover})
            if rover in self.status:
                self.broadcast({"type": "status", "rover": rover, "data": self.status[rover]})
            self.broadcast(self.fleet_message())

    async def handle(self, client: _Client, message: dict[str, Any]) -> None:
        kind = message.get("type")
        if kind == "command" and isinstance(message.get("command"), dict):
            await self.command(client, int(message.get("id", 0)), message["command"])
        elif kind == "select":
            self.select(str(message.get("rover", "")))
        elif kind == "load":
            self.load(
                client,
                int(message.get("id", 0)),
                str(message.get("filename", "")),
                str(message.get("text", "")),
                float(message.get("speed_m_s", 1.0)),
            )

    def close(self) -> None:
        self.estops.shutdown(wait=False, cancel_futures=True)
        self.commands.shutdown(wait=False, cancel_futures=True)
        for name, gs in list(self.stations.items()):
            if gs is not self.home:
                gs.close()
            self.stations.pop(name, None)


def same_origin(request: web.Request) -> bool:
    """A browser always sends Origin on a WebSocket: it must be this server's own."""
    origin = request.headers.get("Origin")
    if origin is None:
        return True  # not a browser (a test client, curl): nothing to hijack
    return urlsplit(origin).netloc == request.host


def make_app(console: Console) -> web.Application:
    app = web.Application()

    async def index(_request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def socket(request: web.Request) -> web.StreamResponse:
        if not same_origin(request):
            return web.Response(status=403, text="cross-origin WebSocket refused")
        ws = web.WebSocketResponse(heartbeat=5.0, max_msg_size=4 * MAX_FILE_CHARS)
        await ws.prepare(request)
        client = _Client(ws)
        console.clients.add(client)
        pump = asyncio.get_running_loop().create_task(console.pump(client))
        console.send(
            client,
            json.dumps(
                {"type": "hello", "station": console.home.station, "rover": console.selected}
            ),
        )
        console.send(client, json.dumps(console.fleet_message()))
        if console.selected in console.status:
            data = console.status[console.selected]
            console.send(
                client, json.dumps({"type": "status", "rover": console.selected, "data": data})
            )
        try:
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                with contextlib.suppress(ValueError, TypeError):
                    data = json.loads(msg.data)
                    if isinstance(data, dict):
                        await console.handle(client, data)
        finally:
            console.clients.discard(client)
            client.wake.set()
            pump.cancel()
        return ws

    async def no_icon(_request: web.Request) -> web.StreamResponse:
        return web.Response(status=204)

    app.router.add_get("/", index)
    app.router.add_get("/favicon.ico", no_icon)
    app.router.add_get("/ws", socket)
    app.router.add_static("/static/", STATIC, append_version=False)
    return app


async def run_console(
    gs: GroundStation,
    host: str,
    port: int,
    stop: asyncio.Event | None = None,
    ready: Any = None,
) -> None:
    console = Console(gs)
    console.start(asyncio.get_running_loop())
    runner = web.AppRunner(make_app(console), handle_signals=False)
    await runner.setup()
    site = web.TCPSite(runner, host, port)
    await site.start()
    fleet = asyncio.get_running_loop().create_task(console.fleet_task())
    url = f"http://{host}:{port}/"
    print(f"console: {url} (station {gs.station}, rover {gs.rover}); Ctrl-C ends it", flush=True)
    if ready is not None:
        ready(url)
    try:
        await (stop or asyncio.Event()).wait()
    finally:
        fleet.cancel()
        for client in list(console.clients):
            with contextlib.suppress(Exception):
                await client.ws.close()
        await runner.cleanup()
        console.close()


def serve(gs: GroundStation, host: str, port: int, *, open_browser: bool = False) -> int:
    """Run until SIGINT/SIGTERM; 0 on a clean stop, 2 if the port is taken."""
    import signal  # noqa: PLC0415

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await run_console(gs, host, port, stop, ready=webbrowser.open if open_browser else None)

    try:
        asyncio.run(main())
    except OSError as err:
        print(f"roverctl console: cannot serve on {host}:{port}: {err}", file=sys.stderr)
        return 2
    return 0
