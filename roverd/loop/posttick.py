"""Work a tick hands off: run by a thread of its own while the loop waits for the next one.

The tick takes a snapshot of what it reports (immutable values and fresh copies)
and submits a job that builds the messages from it: the telemetry's and the
status's JSON, the flight log's records. :meth:`PostTick.kick` after the tick
(a byte down a pipe) wakes the worker, which then runs while the loop waits on
its sensor, not in the middle of a tick. Measured on this project's 2-vCPU
machine, the same tick took 137 us back to back and 597 us after a 10 ms sleep
(its code and data gone cold): whatever the tick does not touch, it does not
pay for cold.

The worker only encodes and hands over (the Zenoh outbox, the recorder's
memory); nothing in it blocks on the network or the disk. A job that raises is
counted and logged, never passed back to the loop. ``submit`` never blocks:
beyond ``max_pending`` jobs (a worker starved of CPU) a job is dropped and
counted.
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
from collections import deque
from collections.abc import Callable
from typing import Any

import structlog

from roverd.osthread import name_this_thread

log = structlog.get_logger("roverd")
Job = Callable[[Any], None]
Runner = Callable[[Job, Any], None]  # how a job is run: at once, or on the worker (submit)


def run_now(job: Job, arg: Any) -> None:
    """The runner without a worker (tests, tools): the job runs in the caller."""
    job(arg)


def log_now_and_then(event: str, err: Exception, errors: int) -> None:
    """Log the first of a run of failures and every 100th (``errors``: the count so far)."""
    if errors == 1 or errors % 100 == 0:
        log.error(event, error=repr(err), errors=errors)


class PostTick:
    IDLE_TIMEOUT_S = 0.5  # a kick wakes the worker; the timeout is only a fallback

    def __init__(self, max_pending: int = 1024) -> None:
        self.max_pending = max_pending
        self.dropped = 0
        self.errors = 0
        self.done = 0
        self._jobs: deque[tuple[Job, Any]] = deque()
        self._idle_calls: list[Callable[[], None]] = []
        self._stop = False
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        self._thread = threading.Thread(target=self._run, name="post-tick", daemon=True)
        self._thread.start()

    def submit(self, job: Job, arg: Any) -> None:
        """Queue ``job(arg)`` (never blocks; dropped and counted when too many wait)."""
        if len(self._jobs) >= self.max_pending:
            self.dropped += 1
            return
        self._jobs.append((job, arg))  # deque.append is atomic: no lock on the loop's side

    def on_idle(self, call: Callable[[], None]) -> None:
        """Have the worker call ``call()`` when no kick came for ``IDLE_TIMEOUT_S`` (the loop
        stopped ticking: stalled, or stopping), before it runs what is queued."""
        self._idle_calls.append(call)

    def kick(self) -> None:
        """Wake the worker (call from the loop once the tick is done)."""
        with contextlib.suppress(BlockingIOError, OSError):
            os.write(self._wake_w, b"k")

    @property
    def thread_id(self) -> int | None:
        return self._thread.native_id

    @property
    def alive(self) -> bool:
        """The worker runs (False once closed, or if it never stopped within close's wait)."""
        return self._thread.is_alive()

    def _run(self) -> None:
        name_this_thread(self._thread.name)
        while True:
            if select.select([self._wake_r], [], [], self.IDLE_TIMEOUT_S)[0]:
                with contextlib.suppress(BlockingIOError, OSError):
                    os.read(self._wake_r, 4096)
            else:
                self._run_idle_calls()
            self.drain()
            if self._stop:
                # a job submitted just before close set the flag may have come after the
                # drain above found the queue empty: run it too
                self.drain()
                break

    def _run_idle_calls(self) -> None:
        for call in self._idle_calls:
            try:
                call()
            except Exception as err:
                self._count_error("post-tick idle call failed", err)

    def drain(self) -> None:
        """Run every job queued so far, oldest first."""
        jobs = self._jobs
        while jobs:
            job, arg = jobs.popleft()
            try:
                job(arg)
            except Exception as err:
                self._count_error("post-tick job failed", err)
            self.done += 1

    def _count_error(self, event: str, err: Exception) -> None:
        self.errors += 1
        log_now_and_then(event, err, self.errors)

    def close(self, timeout_s: float = 5.0) -> None:
        """Run what is queued, stop the worker."""
        self._stop = True
        self.kick()
        self._thread.join(timeout=timeout_s)
        if not self._thread.is_alive():
            for fd in (self._wake_r, self._wake_w):
                with contextlib.suppress(OSError):
                    os.close(fd)
