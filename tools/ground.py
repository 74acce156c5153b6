"""A ground-station session: commands as queries, telemetry and status subscriptions.

Used by ``roverctl``, by ``roverd demo`` and by the end-to-end tests; anyone
writing their own ground station can read it with ``docs/protocol.md``.

Client API (stable: the browser console builds on it): ``GroundStation(rover,
connect, station, timeout_s, config)``, ``send(command) -> Answer``,
``send_raw(payload)``, ``subscribe(what, callback)``, ``latest(what)``,
``rovers()``, ``rover_alive()``, ``close()``. Security:

- a command goes on ``rover/<rover>/cmd/<station>``; the rover takes the
  sender from that key (bound to this session's certificate or user name by
  its access list), so ``station`` must be the name the credentials carry;
  the JSON does not name the station;
- one station is in control at a time: ``take()`` first, ``release()`` at the
  end (``Answer.controller`` says who holds it); other operators are refused
  "controlled by X";
- ``estop()`` puts on ``rover/<rover>/estop/<station>`` (needs no reply, never
  rate-limited) and then asks for an answer as well;
- with mutual TLS the client checks the rover's certificate: it must be for
  the host in the endpoint and allowed to act as a server (only the rover's
  certificate is; a station's is client-only);
- a station whose own certificate (``connect_certificate`` in its config)
  expires closes its session then, and every call after raises GroundError
  saying so (Zenoh's check on the rover alone can miss a reconnect inside the
  expiry second: :func:`roverd.link.zenoh_session.certificate_not_after`).
"""

from __future__ import annotations

import contextlib
import json
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from roverd.errors import ConfigError
from roverd.link.zenoh_session import (  # the station's limit is the rover's
    MAX_MESSAGE_BYTES,
    certificate_not_after,
)
from roverd.messages import SCHEMA_VERSION


class GroundError(Exception):
    """No such rover, no answer, or a refused command (the message says which, and why)."""


@dataclass(frozen=True)
class Answer:
    accepted: bool
    reason: str
    mode: str
    controller: str | None = None  # the station in control after the command
    code: str | None = None  # the refusal's stable code (docs/protocol.md); None: accepted


def default_station_name() -> str:
    host = "".join(c if c.isalnum() or c in "-_." else "-" for c in socket.gethostname())
    return (host or "station")[:48]


@dataclass(frozen=True)
class Credentials:
    """How this ground station proves who it is (none, mutual TLS, or user/password)."""

    ca_certificate: str | None = None
    certificate: str | None = None
    private_key: str | None = None
    user: str | None = None
    password: str | None = None


def client_config(
    connect: list[str],
    listen: list[str] | None = None,
    mode: str = "peer",
    credentials: Credentials | None = None,
) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("listen/endpoints", json.dumps(listen or []))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/link/tx/lease", "2500")
    conf.insert_json5("transport/link/rx/max_message_size", str(MAX_MESSAGE_BYTES))
    c = credentials or Credentials()
    if c.certificate and c.private_key and c.ca_certificate:
        conf.insert_json5(
            "transport/link/tls",
            json.dumps(
                {
                    "root_ca_certificate": c.ca_certificate,
                    "connect_certificate": c.certificate,
                    "connect_private_key": c.private_key,
                    "enable_mtls": True,
                    # the rover's certificate names its host and is the only server one
                    "verify_name_on_connect": True,
                    # and a rover whose certificate expires is cut off then
                    "close_link_on_expiration": True,
                }
            ),
        )
    if c.user and c.password is not None:
        conf.insert_json5(
            "transport/auth/usrpwd", json.dumps({"user": c.user, "password": c.password})
        )
    return conf


class _OwnCertificate:
    """When this station's certificate expires, and whether it has."""

    def __init__(self, path: str, station: str) -> None:
        try:
            self.not_after_s = certificate_not_after(path, "connect_certificate").timestamp()
        except (ConfigError, OSError) as err:
            raise GroundError(f"this station's certificate: {err}") from err
        self.path = path
        self.station = station
        self.expired = threading.Event()

    def require_current(self) -> None:
        if self.expired.is_set():
            at = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(self.not_after_s))
            raise GroundError(
                f"this station's certificate {self.path} expired at {at} UTC (the station is "
                f"off the network): renew it (roverctl certs add-station DIR --station "
                f"{self.station})"
            )


def _own_certificate(conf: zenoh.Config, station: str) -> _OwnCertificate | None:
    path = json.loads(conf.get_json("transport/link/tls/connect_certificate"))
    return _OwnCertificate(path, station) if isinstance(path, str) and path else None


class GroundStation:
    def __init__(
        self,
        rover: str,
        connect: list[str],
        station: str | None = None,
        timeout_s: float = 2.0,
        config: zenoh.Config | None = None,
        take_control: bool = False,
        session: zenoh.Session | None = None,
    ) -> None:
        """``take_control``: send ``take`` once connected (raises GroundError if refused)."""
        self.rover = rover
        self.station = station or default_station_name()
        self.timeout_s = timeout_s
        # a sibling (see for_rover) shares its parent's session, presence token and
        # certificate, and takes them from it
        self._owns_session = session is None
        self._closed = False
        self._close_lock = threading.Lock()
        self._own: _OwnCertificate | None = None
        self._expiry: threading.Timer | None = None
        if session is None:
            conf = config or client_config(connect)
            self._own = _own_certificate(conf, self.station)
            if self._own is not None and self._own.not_after_s <= time.time():
                self._own.expired.set()
                self._own.require_current()  # raises: no session for an expired certificate
            self.session = zenoh.open(conf)
        else:
            self.session = session
        self._token = (
            self.session.liveliness().declare_token(f"station/{self.station}/alive")
            if self._owns_session
            else None
        )
        self._seq = 0
        self._subscribers: list[Any] = []
        if self._own is not None:
            delay = min(max(0.0, self._own.not_after_s - time.time()), threading.TIMEOUT_MAX)
            self._expiry = threading.Timer(delay, self._certificate_expired)
            self._expiry.daemon = True
            self._expiry.start()
        if take_control:
            self._take_when_up()

    def _take_when_up(self) -> None:
        end = time.monotonic() + max(self.timeout_s, 20.0)  # the rover may be starting
        while True:
            try:
                answer = self.take()
            except GroundError:
                if time.monotonic() > end:
                    self.close()
                    raise
                time.sleep(0.2)
                continue
            if not answer.accepted:
                self.close()
                raise GroundError(f"take: refused: {answer.reason}")
            return

    def _certificate_expired(self) -> None:
        """At this station's certificate's notAfter: off the network, whatever Zenoh did."""
        assert self._own is not None
        self._own.expired.set()
        self.close()

    def _require_current(self) -> None:
        if self._own is not None:
            self._own.require_current()

    def for_rover(self, rover: str) -> GroundStation:
        """A station for another rover on the same session (close it before this one)."""
        sibling = GroundStation(rover, [], self.station, self.timeout_s, session=self.session)
        sibling._own = self._own
        return sibling

    def rover_alive(self, timeout_s: float | None = None) -> bool:
        self._require_current()
        replies = self.session.liveliness().get(
            f"rover/{self.rover}/alive", timeout=timeout_s or self.timeout_s
        )
        return any(r.ok is not None for r in replies)

    def rovers(self, timeout_s: float = 1.0) -> list[str]:
        self._require_current()
        replies = self.session.liveliness().get("rover/*/alive", timeout=timeout_s)
        return sorted(str(r.ok.key_expr).split("/")[1] for r in replies if r.ok is not None)

    def send(self, command: dict[str, Any]) -> Answer:
        """One command as a query; raises GroundError when nobody answers."""
        self._seq += 1
        payload = json.dumps({"schema": SCHEMA_VERSION, "seq": self._seq, "command": command})
        return self.send_raw(payload.encode())

    def take(self) -> Answer:
        """Take control (refused while another station holds it)."""
        return self.send({"type": "take"})

    def release(self) -> Answer:
        """Give control back; a driving rover goes to HOLD."""
        return self.send({"type": "release"})

    def estop(self) -> Answer:
        """ESTOP on the put key first (no reply needed), then as a command for an answer."""
        self._require_current()
        self.session.put(
            f"rover/{self.rover}/estop/{self.station}",
            b"estop",
            priority=zenoh.Priority.REAL_TIME,
            express=True,
            congestion_control=zenoh.CongestionControl.BLOCK,  # never dropped on this side
        )
        return self.send({"type": "estop"})

    def send_raw(self, payload: bytes) -> Answer:
        self._require_current()
        asked = time.monotonic()
        replies = list(
            self.session.get(
                f"rover/{self.rover}/cmd/{self.station}",
                payload=payload,
                timeout=self.timeout_s,
                # the reply takes the query's: a congested station never holds the rover's
                # reply up; a dropped query times out here and is the station's to resend
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.INTERACTIVE_HIGH,
            )
        )
        for reply in replies:
            if reply.ok is not None:
                body = json.loads(reply.ok.payload.to_bytes())
                controller = body.get("controller")
                code = body.get("code")
                return Answer(
                    bool(body["accepted"]),
                    str(body.get("reason", "")),
                    str(body.get("mode", "")),
                    None if controller is None else str(controller),
                    None if code is None else str(code),
                )
        # a rover that is up and silent has most often dropped the command: with security
        # on, its access list drops, without a reply, what it does not allow
        if not self.rover_alive(max(0.5, self.timeout_s / 2)):
            raise GroundError(
                f"no such rover: nothing answers as rover/{self.rover} (is roverd running, is "
                f"--connect right, and, with security on, is this station ({self.station}) "
                "among its operators or observers?)"
            )
        # a query the access list drops ends early, with no reply: say when, not the timeout
        waited = time.monotonic() - asked
        raise GroundError(
            f"rover/{self.rover} is up but sent no reply (the query ended after {waited:.1f} "
            f"of {self.timeout_s} s): with security on, the rover drops commands from a station "
            f"that is not one of its operators, or whose station name ({self.station}) is not "
            "its certificate's or user's name; or the rover is overloaded"
        )

    def subscribe(self, what: str, callback: Callable[[dict[str, Any]], None]) -> None:
        """``what`` is "telemetry" or "status"; the callback gets the decoded message."""
        self._require_current()

        def on_sample(sample: zenoh.Sample) -> None:
            with contextlib.suppress(ValueError, KeyError):
                callback(json.loads(sample.payload.to_bytes()))

        self._subscribers.append(
            self.session.declare_subscriber(f"rover/{self.rover}/{what}", on_sample)
        )

    def subscribe_fleet(self, what: str, callback: Callable[[str, dict[str, Any]], None]) -> None:
        """``what`` ("telemetry" or "status") of every rover: ``callback(rover, message)``."""
        self._require_current()

        def on_sample(sample: zenoh.Sample) -> None:
            with contextlib.suppress(ValueError, KeyError, IndexError):
                callback(str(sample.key_expr).split("/")[1], json.loads(sample.payload.to_bytes()))

        self._subscribers.append(self.session.declare_subscriber(f"rover/*/{what}", on_sample))

    def latest(self, what: str, timeout_s: float = 3.0) -> dict[str, Any] | None:
        """The next message on ``what`` within ``timeout_s`` (None if none came)."""
        self._require_current()
        sub = self.session.declare_subscriber(
            f"rover/{self.rover}/{what}", zenoh.handlers.FifoChannel(16)
        )
        try:
            sample = None
            end = time.monotonic() + timeout_s
            while sample is None and time.monotonic() < end:
                sample = sub.try_recv()
                if sample is None:
                    time.sleep(0.02)
            return None if sample is None else json.loads(sample.payload.to_bytes())
        finally:
            sub.undeclare()

    def close(self) -> None:
        """Idempotent: the certificate's expiry may have closed the station already."""
        expiry = self._expiry
        if expiry is not None and threading.current_thread() is not expiry:
            expiry.cancel()
            # an expiry closing the session right now: wait for it, or the interpreter may
            # exit with a thread inside Zenoh's close (glibc: "exception not rethrown")
            expiry.join(timeout=10.0)
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        for sub in self._subscribers:
            with contextlib.suppress(zenoh.ZError):
                sub.undeclare()
        self._subscribers.clear()
        if self._owns_session:
            if self._token is not None:
                with contextlib.suppress(zenoh.ZError):
                    self._token.undeclare()
            self.session.close()

    def __enter__(self) -> GroundStation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class RoverSummary:
    """One line of ``roverctl list``: a rover seen alive and its latest status (if any came)."""

    name: str
    mode: str
    failsafes: list[str]
    nav420_ok: bool | None
    maestro_ok: bool | None
    status: dict[str, Any] | None

    @property
    def health(self) -> str:
        if self.status is None:
            return "no status yet"
        parts = [
            "nav420 " + ("ok" if self.nav420_ok else "DOWN"),
            "maestro " + ("ok" if self.maestro_ok else "DOWN"),
        ]
        return ", ".join(parts) + (
            f"; failsafes: {'; '.join(self.failsafes)}" if self.failsafes else ""
        )


def summarise(name: str, status: dict[str, Any] | None) -> RoverSummary:
    if status is None:
        return RoverSummary(name, "?", [], None, None, None)
    return RoverSummary(
        name,
        str(status.get("mode", "?")),
        [str(f) for f in status.get("failsafes", [])],
        bool(status.get("nav420", {}).get("connected")),
        bool(status.get("maestro", {}).get("connected")),
        status,
    )


def fleet(gs: GroundStation, wait_s: float = 1.5) -> list[RoverSummary]:
    """Every rover alive on the network, with the status it published within ``wait_s``."""
    seen: dict[str, dict[str, Any]] = {}
    gs.subscribe_fleet("status", seen.__setitem__)  # status comes at 1 Hz
    names = set(gs.rovers(timeout_s=min(1.0, wait_s)))
    end = time.monotonic() + wait_s
    while time.monotonic() < end and not names <= set(seen):
        time.sleep(0.05)
    names |= set(seen)
    return [summarise(name, seen.get(name)) for name in sorted(names)]


def estop_all(gs: GroundStation, names: list[str]) -> dict[str, Answer | GroundError]:
    """ESTOP to every rover in ``names`` at once (one thread each); who answered, and how."""
    results: dict[str, Answer | GroundError] = {}

    def one(name: str) -> None:
        station = gs.for_rover(name)
        try:
            results[name] = station.estop()
        except GroundError as err:
            results[name] = err
        finally:
            station.close()

    threads = [threading.Thread(target=one, args=(n,), name=f"estop-{n}") for n in names]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return {name: results[name] for name in names}
