"""The loop hands answers and publications to threads; a peer that blocks them never
blocks the hand-over (what froze the loop for 5 s: a reply sent from the loop thread)."""

from __future__ import annotations

import threading
import time

from roverd.link.bridge import REPLY_QUEUE, _Outbox, _ReplyWorker


class BlockingQuery:
    """A query whose reply blocks as Zenoh's does towards a downlink that never drains."""

    def __init__(self, release: threading.Event) -> None:
        self.release = release
        self.replied: list[bytes] = []
        self.dropped = False

    def reply(self, key: str, data: bytes) -> None:
        self.release.wait(10.0)
        self.replied.append(data)

    def drop(self) -> None:
        self.dropped = True


class BlockingPublisher:
    def __init__(self, release: threading.Event) -> None:
        self.release = release
        self.sent: list[bytes] = []

    def put(self, payload: bytes) -> None:
        self.release.wait(10.0)
        self.sent.append(payload)


def test_a_blocked_reply_blocks_only_its_own_thread() -> None:
    release = threading.Event()
    worker = _ReplyWorker("rover/max1/cmd/laptop-2")
    queries = [BlockingQuery(release) for _ in range(REPLY_QUEUE + 1)]
    start = time.perf_counter()
    for q in queries:
        if worker.room() > 0:  # what ZenohLink._take checks before taking a query
            worker.hand(q, b"answer")
    handed_s = time.perf_counter() - start
    assert handed_s < 0.1  # the replies themselves would take 10 s each
    assert worker.room() == 0 and worker.errors == 0  # full: the link takes no more
    release.set()
    worker.thread.join(timeout=0.1)
    deadline = time.monotonic() + 5.0
    while not all(q.dropped for q in queries[:REPLY_QUEUE]) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert all(q.replied == [b"answer"] and q.dropped for q in queries[:REPLY_QUEUE])
    worker.stop()


def test_a_blocked_publication_never_blocks_the_loop_and_the_newest_wins() -> None:
    release = threading.Event()
    outbox = _Outbox()
    publisher = BlockingPublisher(release)
    start = time.perf_counter()
    for i in range(1000):
        outbox.hand("telemetry", publisher, str(i).encode())
    assert time.perf_counter() - start < 0.1
    release.set()
    deadline = time.monotonic() + 5.0
    while b"999" not in publisher.sent and time.monotonic() < deadline:
        time.sleep(0.01)
    assert publisher.sent[-1] == b"999" and len(publisher.sent) < 10
    assert outbox.superseded > 900
    outbox.stop()


def test_a_reply_thread_places_itself_before_it_replies() -> None:
    """The loop thread starts each station's reply thread: the placement (the helpers'
    priority and CPUs, roverd.loop.realtime.HelperPlacement) runs on that thread, first."""
    calls: list[tuple[int, int]] = []
    release = threading.Event()
    release.set()

    query = BlockingQuery(release)

    def placement() -> None:
        calls.append((threading.get_native_id(), len(query.replied)))

    worker = _ReplyWorker("rover/max1/cmd/laptop-2", placement)
    worker.hand(query, b"answer")
    deadline = time.monotonic() + 5.0
    while not query.dropped and time.monotonic() < deadline:
        time.sleep(0.01)
    worker.stop()
    worker.thread.join(timeout=5.0)
    assert query.replied == [b"answer"]
    assert calls == [(worker.thread.native_id, 0)]  # once, on its own thread, before replying
