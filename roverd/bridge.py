"""The rover's Zenoh session: key space ``rover/<name>/...``; callbacks never touch state.

- ``rover/<name>/cmd/<station>``: one queryable per operator (a wildcard ``cmd/*``
  with ``security.mode = "none"``), each with its own small ring: a station that
  floods fills only its own. The loop takes a bounded share per tick and
  answers through a per-station reply thread, so a station whose downlink
  never drains blocks only its own replies, never the loop;
- ``rover/<name>/estop/<station>``: a put on it latches ESTOP (no reply, no
  parsing), drained whole every tick;
- ``rover/<name>/telemetry`` and ``.../status``: put from a thread of their own, with congestion
  control DROP (a frozen receiver never blocks the loop);
- ``rover/<name>/alive``: the rover's liveliness token;
- ``station/<station>/alive``: ground stations' tokens, watched with history,
  one ring of one sample per operator (the latest change is what counts).

The access list binds each key to the authenticated name: a station's
certificate common name (or user name) may query only its own ``cmd`` key,
put only on its own ``estop`` key and declare only its own ``alive`` token;
only the rover publishes telemetry and status, declares the queryables and
the rover's token. Through a Zenoh router the same per-station list is the
router's (it alone sees each station's certificate): :func:`router_access_control`.
"""

from __future__ import annotations

import contextlib
import datetime
import json
import queue
import re
import threading
from pathlib import Path
from typing import Any

import zenoh
from cryptography import x509

from roverd.config import SecurityConfig, ZenohConfig
from roverd.errors import ConfigError
from roverd.messages import STATION_NAME
from roverd.ports import Incoming

COMMAND_QUEUE = 8  # per station: queries waiting for the loop (a ring: a flood drops its oldest)
WILDCARD_COMMAND_QUEUE = 64  # security "none": all stations share one ring
ESTOP_QUEUE = 16
REPLY_QUEUE = 8  # per station: answers waiting for that station's reply thread
PRESENCE_CAP = 256  # security "none": presence changes that may wait for the loop
MAX_REPLY_THREADS = 64
# Zenoh's default is 1 GiB: a 300 MB query raised the rover's RSS by 285 MB. A path
# upload is at most roverd.commands.MAX_PATH_BYTES; anything bigger is refused unread.
MAX_MESSAGE_BYTES = 256 * 1024
_STATION = re.compile(STATION_NAME)


def cmd_key(rover: str, station: str) -> str:
    return f"rover/{rover}/cmd/{station}"


def estop_key(rover: str, station: str) -> str:
    return f"rover/{rover}/estop/{station}"


def alive_key(station: str) -> str:
    return f"station/{station}/alive"


def _rule(rule_id: str, messages: list[str], flow: str, keys: list[str]) -> dict[str, Any]:
    return {
        "id": rule_id,
        "messages": messages,
        "flows": [flow],
        "permission": "allow",
        "key_exprs": keys,
    }


def station_rules(rover: str, station: str, operator: bool) -> list[dict[str, Any]]:
    """What the session facing ``station`` lets it do (ingress: from it; egress: to it).

    ``station`` may be ``*`` for a router that carries every station's traffic.
    """
    p = f"rover/{rover}"
    tag = "any" if station == "*" else station
    rules = [
        _rule(f"{tag}-read", ["put"], "egress", [f"{p}/telemetry", f"{p}/status"]),
        _rule(
            f"{tag}-subscribe", ["declare_subscriber"], "ingress", [f"{p}/telemetry", f"{p}/status"]
        ),
        _rule(f"{tag}-see-rover", ["liveliness_token"], "egress", [f"{p}/alive"]),
        # discovery: a station lists the rovers with a liveliness query on rover/*/alive
        _rule(
            f"{tag}-discover",
            ["liveliness_query", "declare_liveliness_subscriber"],
            "ingress",
            ["rover/*/alive"],
        ),
    ]
    if operator:
        rules += [
            _rule(f"{tag}-cmd", ["query"], "ingress", [cmd_key(rover, station)]),
            _rule(f"{tag}-reply", ["reply"], "egress", [cmd_key(rover, station)]),
            _rule(f"{tag}-cmd-route", ["declare_queryable"], "egress", [cmd_key(rover, station)]),
            _rule(f"{tag}-estop", ["put"], "ingress", [estop_key(rover, station)]),
            _rule(f"{tag}-estop-route", ["declare_subscriber"], "egress", [f"{p}/estop/*"]),
            _rule(f"{tag}-token", ["liveliness_token"], "ingress", [alive_key(station)]),
            _rule(
                f"{tag}-watch",
                ["declare_liveliness_subscriber", "liveliness_query"],
                "egress",
                ["station/*/alive"],
            ),
        ]
    return rules


def _mirrored(rules: list[dict[str, Any]], suffix: str) -> list[dict[str, Any]]:
    """The same rules seen from the other end of the link (a router facing the rover)."""
    swap = {"ingress": "egress", "egress": "ingress"}
    return [
        {**r, "id": f"{r['id']}-{suffix}", "flows": [swap[f] for f in r["flows"]]} for r in rules
    ]


def _acl(
    security: SecurityConfig, parties: list[tuple[str, str, list[dict[str, Any]]]]
) -> dict[str, Any]:
    field = "cert_common_names" if security.mode == "mtls" else "usernames"
    rules: list[dict[str, Any]] = []
    subjects, policies = [], []
    for subject_id, name, own in parties:
        rules += own
        subjects.append({"id": subject_id, field: [name]})
        policies.append(
            {"id": subject_id, "subjects": [subject_id], "rules": [r["id"] for r in own]}
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _station_parties(rover: str, security: SecurityConfig) -> list[tuple[str, str, list[Any]]]:
    # revoked names never enter the list (security.revoked)
    parties = [(f"op-{s}", s, station_rules(rover, s, True)) for s in security.active_operators]
    parties += [(f"obs-{s}", s, station_rules(rover, s, False)) for s in security.active_observers]
    return parties


def access_control(rover: str, security: SecurityConfig) -> dict[str, Any]:
    """The rover's own list: default deny; each station its own keys; routers carry them all."""
    parties = _station_parties(rover, security)
    for router in security.routers:
        # a router vouches for the stations behind it: its own list enforces their keys
        parties.append((f"router-{router}", router, station_rules(rover, "*", True)))
    return _acl(security, parties)


def rover_identity(rover: str, security: SecurityConfig) -> str:
    """The name the rover's session authenticates with (certificate CN, or user name)."""
    return rover if security.mode == "mtls" else security.user


def router_access_control(rover: str, security: SecurityConfig) -> dict[str, Any]:
    """The list a Zenoh router between the stations and the rover must enforce.

    Each station gets exactly the rules the rover would give it peer to peer;
    the rover's own session gets their mirror image (it publishes, declares the
    queryables, receives the queries and ESTOP puts of every station).
    """
    parties = _station_parties(rover, security)
    parties.append(
        ("rover", rover_identity(rover, security), _mirrored(station_rules(rover, "*", True), "rv"))
    )
    return _acl(security, parties)


def _require_file(key: str, path: str) -> str:
    if not Path(path).is_file():
        raise ConfigError(f"security.{key}: {path}: no such file")
    return path


def _require_private(key: str, path: str) -> None:
    """A secret readable (or writable) by group or others is refused, not fixed behind the
    operator's back: the key may already have leaked."""
    mode = Path(path).stat().st_mode & 0o777
    if mode & 0o077:
        raise ConfigError(
            f"security.{key}: {path} is accessible by group or others (mode {mode:04o}): "
            f"chmod 600 {path} (and consider it leaked if others could read it)"
        )


def _require_current_certificate(key: str, path: str) -> None:
    try:
        cert = x509.load_pem_x509_certificate(Path(path).read_bytes())
    except ValueError as err:
        raise ConfigError(f"security.{key}: {path}: not a PEM certificate: {err}") from err
    now = datetime.datetime.now(datetime.UTC)
    if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc:
        raise ConfigError(
            f"security.{key}: {path} is valid from {cert.not_valid_before_utc:%Y-%m-%d %H:%M} "
            f"to {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC, not now: renew it "
            "(roverctl certs DIR --rover NAME ...)"
        )


def check_security(cfg: ZenohConfig, security: SecurityConfig) -> None:
    """Start-up checks that name the config key at fault."""
    if security.mode == "none":
        return
    if security.mode == "mtls":
        plain = [e for e in cfg.listen + cfg.connect if not e.startswith("tls/")]
        if plain:
            raise ConfigError(
                f"zenoh.listen/connect: {plain} with security.mode = mtls: "
                "use tls/HOST:PORT endpoints"
            )
        for key in ("ca_certificate", "certificate", "private_key"):
            _require_file(key, getattr(security, key))
        _require_private("private_key", security.private_key)
        _require_current_certificate("certificate", security.certificate)
    else:
        for key in ("password_file", "credentials_file"):
            _require_file(key, getattr(security, key))
            _require_private(key, getattr(security, key))
    if not security.active_operators:
        revoked = " (all revoked)" if security.operators else ""
        raise ConfigError(f"security.operators: empty{revoked}: nobody could drive this rover")


def session_config(
    cfg: ZenohConfig, security: SecurityConfig | None = None, rover: str = ""
) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(cfg.mode))
    conf.insert_json5("listen/endpoints", json.dumps(cfg.listen))
    conf.insert_json5("connect/endpoints", json.dumps(cfg.connect))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    conf.insert_json5("transport/link/tx/lease", json.dumps(round(cfg.lease_s * 1000)))
    conf.insert_json5("transport/link/rx/max_message_size", json.dumps(MAX_MESSAGE_BYTES))
    if security is not None and security.mode != "none":
        check_security(cfg, security)
        if security.mode == "mtls":
            conf.insert_json5(
                "transport/link/tls",
                json.dumps(
                    {
                        "root_ca_certificate": security.ca_certificate,
                        "listen_private_key": security.private_key,
                        "listen_certificate": security.certificate,
                        "connect_private_key": security.private_key,
                        "connect_certificate": security.certificate,
                        "enable_mtls": True,
                        "verify_name_on_connect": False,
                        # a peer whose certificate expires mid-session is cut off then,
                        # not at its next connect (measured: closed within 1 s of expiry)
                        "close_link_on_expiration": True,
                    }
                ),
            )
        else:
            password = Path(security.password_file).read_text().strip()
            conf.insert_json5(
                "transport/auth/usrpwd",
                json.dumps(
                    {
                        "user": security.user,
                        "password": password,
                        "dictionary_file": security.credentials_file,
                    }
                ),
            )
        conf.insert_json5("access_control", json.dumps(access_control(rover, security)))
    for path, value in cfg.json5.items():
        conf.insert_json5(path, json.dumps(value))
    return conf


def station_from_key(key: str) -> str:
    """``station/<name>/alive`` or ``rover/<r>/cmd/<name>`` -> name ("" if not a valid name)."""
    parts = key.split("/")
    name = parts[1] if parts[0] == "station" and len(parts) == 3 else parts[-1]
    return name if _STATION.fullmatch(name) else ""


class _ReplyWorker:
    """One station's answers, sent from its own thread: a reply (and the query's final
    message) can block for seconds on a link that does not drain; the loop must not."""

    def __init__(self, key: str) -> None:
        self.key = key
        self.queue: queue.Queue[tuple[Any, bytes] | None] = queue.Queue(REPLY_QUEUE)
        self.errors = 0
        self.thread = threading.Thread(target=self._run, name=f"reply {key}", daemon=True)
        self.thread.start()

    def room(self) -> int:
        return REPLY_QUEUE - self.queue.qsize()

    def hand(self, query: Any, data: bytes) -> None:
        try:
            self.queue.put_nowait((query, data))
        except queue.Full:
            self.errors += 1  # cannot happen: the loop takes no more than room() allows

    def _run(self) -> None:
        while (item := self.queue.get()) is not None:
            query, data = item
            try:
                if data:
                    query.reply(self.key, data)
            except zenoh.ZError:
                self.errors += 1
            finally:
                with contextlib.suppress(zenoh.ZError):
                    query.drop()

    def stop(self) -> None:
        with contextlib.suppress(queue.Full):
            self.queue.put(None, timeout=0.5)


class _Outbox:
    """Telemetry and status, put from a thread of their own: even a DROP put takes Zenoh's
    routing lock, which 20,000 token declarations held for seconds. The newest sample of
    each topic wins; the loop only swaps a reference."""

    def __init__(self) -> None:
        self._latest: dict[str, tuple[Any, bytes]] = {}
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = False
        self.errors = 0
        self.superseded = 0
        self.thread = threading.Thread(target=self._run, name="publish", daemon=True)
        self.thread.start()

    def hand(self, topic: str, publisher: Any, payload: bytes) -> None:
        with self._lock:
            if topic in self._latest:
                self.superseded += 1
            self._latest[topic] = (publisher, payload)
        self._wake.set()

    def _run(self) -> None:
        while not self._stop:
            self._wake.wait(0.5)
            self._wake.clear()
            with self._lock:
                batch, self._latest = self._latest, {}
            for publisher, payload in batch.values():
                try:
                    publisher.put(payload)
                except zenoh.ZError:
                    self.errors += 1

    def stop(self) -> None:
        self._stop = True
        self._wake.set()
        self.thread.join(timeout=1.0)


class ZenohLink:
    """Implements :class:`roverd.ports.GroundLink` on a Zenoh session."""

    def __init__(
        self, rover_name: str, cfg: ZenohConfig, security: SecurityConfig | None = None
    ) -> None:
        self.rover = rover_name
        self.prefix = f"rover/{rover_name}"
        secured = security is not None and security.mode != "none"
        self._operators = frozenset(security.active_operators) if secured and security else None
        self.session = zenoh.open(session_config(cfg, security, rover_name))
        self._workers: dict[str, _ReplyWorker] = {}
        self._outbox = _Outbox()
        self._turn = 0
        try:
            names = sorted(self._operators) if self._operators is not None else ["*"]
            ring = COMMAND_QUEUE if self._operators is not None else WILDCARD_COMMAND_QUEUE
            self._queryables = {
                name: self.session.declare_queryable(
                    cmd_key(rover_name, name), zenoh.handlers.RingChannel(ring)
                )
                for name in names
            }
            self._estops = self.session.declare_subscriber(
                estop_key(rover_name, "*"), zenoh.handlers.RingChannel(ESTOP_QUEUE)
            )
            drop = zenoh.CongestionControl.DROP
            self._telemetry = self.session.declare_publisher(
                f"{self.prefix}/telemetry", congestion_control=drop, express=True
            )
            self._status = self.session.declare_publisher(
                f"{self.prefix}/status", congestion_control=drop
            )
            self._token = self.session.liveliness().declare_token(f"{self.prefix}/alive")
            # one ring of one per operator: only the latest change counts, and no Python
            # callback runs per token (20,000 tokens from a station were 20,000 GIL grabs)
            self._presence_subs = {
                name: self.session.liveliness().declare_subscriber(
                    alive_key(name),
                    zenoh.handlers.RingChannel(1 if name != "*" else PRESENCE_CAP),
                    history=True,
                )
                for name in names
            }
        except Exception:
            self._outbox.stop()
            self.session.close()
            raise

    # -- presence ----------------------------------------------------------------------

    def poll_presence(self, limit: int) -> list[tuple[str, bool]]:
        """The latest liveliness change of each station, from rings Zenoh fills in Rust."""
        events: list[tuple[str, bool]] = []
        for name, subscriber in self._presence_subs.items():
            if len(events) >= limit:
                break
            while len(events) < limit and (sample := subscriber.try_recv()) is not None:
                station = name if name != "*" else station_from_key(str(sample.key_expr))
                if station:
                    events.append((station, sample.kind == zenoh.SampleKind.PUT))
        return events

    # -- ESTOP key -------------------------------------------------------------------

    def poll_estops(self) -> list[str]:
        stations = []
        while (sample := self._estops.try_recv()) is not None:
            station = station_from_key(str(sample.key_expr))
            if station and (self._operators is None or station in self._operators):
                stations.append(station)
        return stations

    # -- commands --------------------------------------------------------------------

    def _worker(self, station: str) -> _ReplyWorker | None:
        worker = self._workers.get(station)
        if worker is None and len(self._workers) < MAX_REPLY_THREADS:
            worker = self._workers[station] = _ReplyWorker(cmd_key(self.rover, station))
        return worker

    def poll_commands(self, limit: int, max_bytes: int) -> list[Incoming]:
        """Round robin over the stations' rings: at most one command each per round."""
        out: list[Incoming] = []
        used = 0
        names = list(self._queryables)
        self._turn = (self._turn + 1) % len(names)
        order = names[self._turn :] + names[: self._turn]
        busy: set[str] = set()
        progress = True
        while progress and len(out) < limit and used < max_bytes:
            progress = False
            for name in order:
                if len(out) >= limit or used >= max_bytes or name in busy:
                    continue
                incoming = self._take(name)
                if incoming is None:
                    busy.add(name)
                    continue
                progress = True
                used += len(incoming.payload)
                if incoming.station:
                    out.append(incoming)
        return out

    def _take(self, name: str) -> Incoming | None:
        """The next command of ``name``'s ring, if its reply thread has room for the answer."""
        if name != "*":
            worker = self._worker(name)
            if worker is None or worker.room() <= 0:
                return None
        query = self._queryables[name].try_recv()
        if query is None:
            return None
        station = name if name != "*" else station_from_key(str(query.key_expr))
        worker = self._worker(station) if station else None
        if worker is None or worker.room() <= 0:
            # security "none" only: a bad key, or that station's answers are stuck; the
            # query is finished on the reaper's thread, never here
            reaper = self._worker("_reaper")
            if reaper is not None and reaper.room() > 0:
                reaper.hand(query, b"")
            return Incoming(b"", "", lambda _data: None)
        payload = query.payload.to_bytes() if query.payload is not None else b""
        return Incoming(payload, station, lambda data: worker.hand(query, data))

    # -- outputs ---------------------------------------------------------------------

    def publish_telemetry(self, payload: bytes) -> None:
        self._outbox.hand("telemetry", self._telemetry, payload)

    def publish_status(self, payload: bytes) -> None:
        self._outbox.hand("status", self._status, payload)

    @property
    def publish_errors(self) -> int:
        return self._outbox.errors

    @property
    def reply_errors(self) -> int:
        return sum(w.errors for w in self._workers.values())

    def close(self) -> None:
        self._outbox.stop()
        for worker in self._workers.values():
            worker.stop()
        entities: list[Any] = [self._estops, self._telemetry, self._status, self._token]
        for entity in [*entities, *self._presence_subs.values(), *self._queryables.values()]:
            with contextlib.suppress(Exception):
                entity.undeclare()
        for worker in self._workers.values():
            worker.thread.join(timeout=1.0)
        self.session.close()
