"""The rover's Zenoh session: key space ``rover/<name>/...``; callbacks never touch state.

- ``rover/<name>/cmd/<station>``: one queryable per operator (a wildcard ``cmd/*``
  with ``security.mode = "none"``), each with its own small ring: a station that
  floods fills only its own. A thread per queryable takes each query from its
  ring: one over any command's size is refused by its length alone, unread; the
  rest are decoded, checked and parsed there (:class:`_Intake`), so the loop's
  thread gets only small parsed commands. The loop takes a bounded share per
  tick and answers through a per-station reply thread, so a station whose
  downlink never drains blocks only its own replies, never the loop;
- ``rover/<name>/estop/<station>``: a put on it latches ESTOP (no reply, no
  parsing), drained whole every tick;
- ``rover/<name>/telemetry`` and ``.../status``: put from a thread of their own, with congestion
  control DROP (a frozen receiver never blocks the loop);
- ``rover/<name>/alive``: the rover's liveliness token;
- ``station/<station>/alive``: ground stations' tokens, watched with history,
  one ring of one sample per operator (the latest change is what counts).

At the rover's own certificate's ``notAfter`` the link leaves the network: every
present station reads as gone (the rover holds), nothing more is polled or
published, and the session is closed on a thread of its own. Zenoh's
``close_link_on_expiration`` on the stations is not enough alone (a reconnect
inside the expiry second can outlive it: :func:`roverd.link.zenoh_session.certificate_not_after`).

Who may use which key is :mod:`roverd.link.zenoh_access`; the session's settings
and the security start-up checks are :mod:`roverd.link.zenoh_session`.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import structlog
import zenoh

from roverd.codes import Refused
from roverd.commands import (
    MAX_COMMAND_BYTES,
    Parsed,
    TokenBucket,
    parse_command,
    refused_by_length,
    refused_unparsed,
)
from roverd.config import SecurityConfig, ZenohConfig
from roverd.link.zenoh_access import alive_key, cmd_key, estop_key, station_from_key
from roverd.link.zenoh_session import certificate_not_after, session_config
from roverd.loop.ports import Incoming
from roverd.messages import RefusalCode

log = structlog.get_logger("roverd")

COMMAND_QUEUE = 8  # per station: queries waiting for the loop (a ring: a flood drops its oldest)
WILDCARD_COMMAND_QUEUE = 64  # security "none": all stations share one ring
ESTOP_QUEUE = 16
REPLY_QUEUE = 8  # per station: answers waiting for that station's reply thread
PRESENCE_CAP = 256  # security "none": presence changes that may wait for the loop
MAX_REPLY_THREADS = 64
# per station, what the intake thread parses: beyond it a query is refused unparsed. The
# loop's own limit (failsafe.command_rate_limit_hz) is lower; this one only bounds the
# parsing a flood costs (a parse holds the GIL the loop needs). ESTOP is exempt.
INTAKE_RATE_HZ = 200.0
INTAKE_BURST = 50
# commands over MAX_COMMAND_BYTES (paths) a station may have parsed: one 160 kB parse held
# the GIL 1.5 ms, a tick's budget; a path is uploaded once a drive, not many times a second
LARGE_RATE_HZ = 1.0
LARGE_BURST = 2
ESTOP_MAX_BYTES = 256  # an ESTOP request is about 60 bytes ({"schema":1,"seq":N,...})


@dataclass(frozen=True, slots=True)
class _Taken:
    """A query the intake thread has judged: its station, what of it the loop may read."""

    query: Any
    station: str
    payload: bytes  # empty when refused by its length alone
    length: int
    parsed: Parsed


class _ReplyWorker:
    """One station's answers, sent from its own thread: a reply (and the query's final
    message) can block for seconds on a link that does not drain; the loop must not."""

    def __init__(self, key: str, placement: Callable[[], None] | None = None) -> None:
        self.key = key
        self._placement = placement  # applied by the thread to itself, first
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
        if self._placement is not None:
            self._placement()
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


class _Intake:
    """One queryable's commands, taken from its ring by a thread of their own and judged
    there: a payload over the largest command's size is refused by its length alone,
    before a byte of it is copied; a large one that cannot be a path, or more large ones
    or more commands than the station's share, is refused unparsed; the rest are decoded,
    checked and parsed here. The loop takes the judged ones (:meth:`take`), at most
    ``COMMAND_QUEUE`` of them waiting (a flood drops its own oldest).

    Zenoh's thread only fills the ring (in Rust, no Python callback per query); this
    thread blocks on it with the GIL released, and ends when the queryable is undeclared.
    """

    def __init__(
        self,
        name: str,
        queryable: Any,
        capacity: int,
        discard: Callable[[str, Any], None],
        placement: Callable[[], None] | None = None,
        prepare: Callable[[Parsed], Parsed] | None = None,
    ) -> None:
        self.name = name  # the station, or "*" (security "none": the key tells)
        self._prepare = prepare
        # the handler, not the queryable: a thread blocked in the queryable's own recv()
        # holds it, and its undeclare() then failed (the thread outlived the link's close)
        self._ring = queryable.handler
        self._discard = discard  # finish a query unanswered (on that station's reply thread)
        self._placement = placement
        self._ready: deque[_Taken] = deque()
        self._capacity = capacity
        self._lock = threading.Lock()
        self._rates: dict[str, tuple[TokenBucket, TokenBucket]] = {}
        self.refused_unread = 0  # refused by their length alone
        self.dropped = 0  # judged, then pushed out by newer ones before the loop took them
        self.thread = threading.Thread(target=self._run, name=f"intake {name}", daemon=True)
        self.thread.start()

    def take(self, room: Callable[[str], bool]) -> _Taken | None:
        """The oldest judged query whose station's reply thread has ``room``, if any."""
        with self._lock:
            if self._ready and room(self._ready[0].station):
                return self._ready.popleft()
        return None

    def _run(self) -> None:
        if self._placement is not None:
            self._placement()
        while True:
            try:
                query = self._ring.recv()
            except zenoh.ZError:
                return  # undeclared: the link is closing
            self._keep(self._judge(query))

    def _keep(self, taken: _Taken | None) -> None:
        if taken is None:
            return
        with self._lock:
            self._ready.append(taken)
            pushed = self._ready.popleft() if len(self._ready) > self._capacity else None
        if pushed is not None:
            self.dropped += 1
            self._discard(pushed.station, pushed.query)

    def _judge(self, query: Any) -> _Taken | None:
        station = self.name if self.name != "*" else station_from_key(str(query.key_expr))
        if not station:
            self._discard("", query)
            return None
        payload_bytes = query.payload
        length = len(payload_bytes) if payload_bytes is not None else 0
        if reason := refused_by_length(length):
            self.refused_unread += 1
            return _Taken(query, station, b"", length, Parsed(None, reason))
        payload = payload_bytes.to_bytes() if payload_bytes is not None else b""
        parsed = self._prepared(self._parse(station, payload))
        return _Taken(query, station, payload, length, parsed)

    def _prepared(self, parsed: Parsed) -> Parsed:
        """``parsed`` made ready to carry out, where that is work the loop should not do
        (a path's follower); as it was if the preparation fails (the loop prepares it)."""
        if self._prepare is None or parsed.request is None:
            return parsed
        try:
            return self._prepare(parsed)
        except Exception:  # this thread is every command's way in: it must not end
            log.exception("command preparation failed", station=self.name)
            return parsed

    def _parse(self, station: str, payload: bytes) -> Parsed:
        if reason := refused_unparsed(payload):
            return Parsed(None, reason)
        now = time.monotonic()
        rate, large = self._rates.get(station) or self._new_rates(station)
        # ESTOP is never refused for the rate; only a small payload can be one (so junk that
        # merely names it is not parsed beyond the station's share)
        estop = len(payload) <= ESTOP_MAX_BYTES and b'"estop"' in payload
        if not estop and not rate.take(now):
            return Parsed(
                None, Refused(RefusalCode.RATE_LIMITED, "rate limited"), rate_limited=True
            )
        if len(payload) > MAX_COMMAND_BYTES and not large.take(now):
            return Parsed(
                None,
                Refused(
                    RefusalCode.RATE_LIMITED,
                    f"too many large commands: at most {LARGE_RATE_HZ:g} a second parsed",
                ),
            )
        return parse_command(payload)

    def _new_rates(self, station: str) -> tuple[TokenBucket, TokenBucket]:
        if len(self._rates) >= MAX_REPLY_THREADS:
            self._rates.pop(next(iter(self._rates)))  # security "none": forget the oldest
        rates = TokenBucket(INTAKE_RATE_HZ, INTAKE_BURST), TokenBucket(LARGE_RATE_HZ, LARGE_BURST)
        self._rates[station] = rates
        return rates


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
    """Implements :class:`roverd.loop.ports.GroundLink` on a Zenoh session."""

    def __init__(
        self,
        rover_name: str,
        cfg: ZenohConfig,
        security: SecurityConfig | None = None,
        expires_at_s: float | None = None,
        wall_clock: Callable[[], float] = time.time,
        prepare: Callable[[Parsed], Parsed] | None = None,
    ) -> None:
        """``expires_at_s`` (epoch seconds): when the link leaves the network; by default the
        ``notAfter`` of the rover's certificate with mutual TLS, else never. ``prepare``:
        what is done to each parsed command on its intake thread, beyond parsing (the
        daemon's makes a path upload ready to drive: :func:`roverd.commands.prepare_path`)."""
        self.rover = rover_name
        self._prepare = prepare
        self.prefix = f"rover/{rover_name}"
        secured = security is not None and security.mode != "none"
        self._operators = frozenset(security.active_operators) if secured and security else None
        conf = session_config(cfg, security, rover_name)  # the start-up checks come first
        if expires_at_s is None and security is not None and security.mode == "mtls":
            expires_at_s = certificate_not_after(security.certificate).timestamp()
        self._expires_at_s = expires_at_s
        self._wall_clock = wall_clock
        self.offline_reason = ""  # why the link left the network ("" while it is on it)
        self._present: set[str] = set()
        self._close_lock = threading.Lock()
        self._closed = False
        self.session = zenoh.open(conf)
        self._workers: dict[str, _ReplyWorker] = {}
        self._workers_lock = threading.Lock()  # the intake threads may make workers too
        self._intakes: dict[str, _Intake] = {}  # started by the first poll (the placement)
        # run by each reply thread on itself: the loop thread starts them, and they would
        # inherit its priority and CPU (the daemon sets it: realtime.HelperPlacement)
        self.helper_placement: Callable[[], None] | None = None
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

    @property
    def thread_ids(self) -> list[int]:
        """Native ids of the link's Python threads so far (the publisher's, the intakes',
        the repliers')."""
        with self._workers_lock:
            workers = [w.thread for w in self._workers.values()]
        intakes = [i.thread for i in self._intakes.values()]
        threads = [self._outbox.thread, *intakes, *workers]
        return [t.native_id for t in threads if t.native_id is not None]

    @property
    def intake_counts(self) -> dict[str, int]:
        """Queries refused by their length alone, and judged ones a flood pushed out."""
        intakes = self._intakes.values()
        return {
            "refused_unread": sum(i.refused_unread for i in intakes),
            "dropped": sum(i.dropped for i in intakes),
        }

    def poll_presence(self, limit: int) -> list[tuple[str, bool]]:
        """The latest liveliness change of each station, from rings Zenoh fills in Rust.

        Polled first in every drain, so it is where the certificate's expiry is noticed:
        then every station present reads as gone, once."""
        if self.offline_reason:
            return []
        if self._expires_at_s is not None and self._wall_clock() >= self._expires_at_s:
            return self._leave_network()
        events: list[tuple[str, bool]] = []
        for name, subscriber in self._presence_subs.items():
            if len(events) >= limit:
                break
            while len(events) < limit and (sample := subscriber.try_recv()) is not None:
                station = name if name != "*" else station_from_key(str(sample.key_expr))
                if station:
                    alive = sample.kind == zenoh.SampleKind.PUT
                    events.append((station, alive))
                    if alive:
                        self._present.add(station)
                    else:
                        self._present.discard(station)
        return events

    def _leave_network(self) -> list[tuple[str, bool]]:
        """The rover's certificate has expired: off the network, on the loop's own thread's
        word (so no poll races the close), with the close itself on another thread."""
        assert self._expires_at_s is not None
        expired = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(self._expires_at_s))
        self.offline_reason = f"certificate expired at {expired} UTC"
        log.error(
            "the rover's certificate has expired: it leaves the network and holds; renew "
            "security.certificate (roverctl certs DIR --rover NAME ...) and restart roverd",
            expired_utc=expired,
        )
        threading.Thread(target=self.close, name="link close (expired)", daemon=True).start()
        gone = [(station, False) for station in sorted(self._present)]
        self._present.clear()
        return gone

    # -- ESTOP key -------------------------------------------------------------------

    def poll_estops(self) -> list[str]:
        if self.offline_reason:
            return []
        stations = []
        while (sample := self._estops.try_recv()) is not None:
            station = station_from_key(str(sample.key_expr))
            if station and (self._operators is None or station in self._operators):
                stations.append(station)
        return stations

    # -- commands --------------------------------------------------------------------

    def _worker(self, station: str) -> _ReplyWorker | None:
        with self._workers_lock:
            worker = self._workers.get(station)
            if worker is None and len(self._workers) < MAX_REPLY_THREADS and not self._closed:
                worker = self._workers[station] = _ReplyWorker(
                    cmd_key(self.rover, station), self.helper_placement
                )
            return worker

    def _discard(self, station: str, query: Any) -> None:
        """Finish ``query`` unanswered, on its station's reply thread if that has room, else
        on the reaper's (never on the caller's: finishing can block on a stuck link)."""
        worker = self._worker(station) if station else None
        if worker is None or worker.room() <= 0:
            worker = self._worker("_reaper")
        if worker is not None and worker.room() > 0:
            worker.hand(query, b"")
        # else: every reply thread is full or none can be had: the reference is dropped
        # here, and Zenoh finishes a query whose last reference goes

    def _start_intakes(self) -> None:
        capacity = COMMAND_QUEUE if self._operators is not None else WILDCARD_COMMAND_QUEUE
        for name, queryable in self._queryables.items():
            self._intakes[name] = _Intake(
                name, queryable, capacity, self._discard, self.helper_placement, self._prepare
            )

    def poll_commands(self, limit: int, max_bytes: int) -> list[Incoming]:
        """Round robin over the stations' intakes: at most one command each per round."""
        if self.offline_reason:
            return []
        if not self._intakes:
            self._start_intakes()
        out: list[Incoming] = []
        used = 0
        names = list(self._intakes)
        self._turn = (self._turn + 1) % len(names)
        order = names[self._turn :] + names[: self._turn]
        busy: set[str] = set()
        progress = True
        while progress and len(out) < limit and used < max_bytes:
            progress = False
            for name in order:
                if len(out) >= limit or used >= max_bytes or name in busy:
                    continue
                incoming = self._take(self._intakes[name])
                if incoming is None:
                    busy.add(name)
                    continue
                progress = True
                used += len(incoming.payload)
                if incoming.station:
                    out.append(incoming)
        return out

    def _room(self, station: str) -> bool:
        """Whether ``station``'s reply thread can take one more answer (no thread to be
        had: the query is taken and finished on the reaper's)."""
        worker = self._worker(station)
        return worker is None or worker.room() > 0

    def _take(self, intake: _Intake) -> Incoming | None:
        """The next judged command of ``intake``, if its reply thread has room for the answer."""
        taken = intake.take(self._room)
        if taken is None:
            return None
        worker = self._worker(taken.station)
        if worker is None:
            self._discard(taken.station, taken.query)  # security "none": too many stations
            return Incoming(b"", "", lambda _data: None)
        query = taken.query
        return Incoming(
            taken.payload,
            taken.station,
            lambda data: worker.hand(query, data),
            taken.parsed,
            taken.length,
        )

    # -- outputs ---------------------------------------------------------------------

    def publish_telemetry(self, payload: bytes) -> None:
        if not self.offline_reason:
            self._outbox.hand("telemetry", self._telemetry, payload)

    def publish_status(self, payload: bytes) -> None:
        if not self.offline_reason:
            self._outbox.hand("status", self._status, payload)

    def close(self) -> None:
        """Idempotent: the expiry's thread and the daemon's shutdown may both call it."""
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
            self._close()

    def _close(self) -> None:
        self._outbox.stop()
        with self._workers_lock:
            workers = list(self._workers.values())
        for worker in workers:
            worker.stop()
        entities: list[Any] = [self._estops, self._telemetry, self._status, self._token]
        for entity in [*entities, *self._presence_subs.values(), *self._queryables.values()]:
            with contextlib.suppress(Exception):
                entity.undeclare()
        for thread in [*(i.thread for i in self._intakes.values()), *(w.thread for w in workers)]:
            thread.join(timeout=1.0)  # an intake ends when its queryable is undeclared
        self.session.close()
