"""bench_recorder's method: threads are told apart by their OS names, and a recorder made
deliberately dear shows up on the thread that pays for it."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest

from roverd.osthread import name_this_thread
from tools.dev.bench_recorder import (
    cpu_by_group,
    measure,
    process_cpu_s,
    summarise,
    thread_cpu_ns,
)


def _burn(seconds: float) -> None:
    end = time.thread_time() + seconds
    while time.thread_time() < end:
        pass


def _wait_until_the_task_is_gone(pid: int, tid: int, timeout_s: float = 5.0) -> None:
    """Thread.join returns once Python is done with the thread, which can be a moment before
    the kernel drops its task from /proc (CI saw the task still listed after join)."""
    task = Path(f"/proc/{pid}/task/{tid}")
    deadline = time.monotonic() + timeout_s
    while task.exists() and time.monotonic() < deadline:
        time.sleep(0.001)


def test_a_named_thread_shows_its_name_and_its_cpu_in_its_group() -> None:
    pid = os.getpid()
    started = threading.Event()
    go = threading.Event()

    def work() -> None:
        name_this_thread("post-tick")
        started.set()
        go.wait(5.0)
        _burn(0.2)

    thread = threading.Thread(target=work)
    thread.start()
    started.wait(5.0)
    assert thread.native_id is not None
    assert Path(f"/proc/{pid}/task/{thread.native_id}/comm").read_text().strip() == "post-tick"
    before, process0 = thread_cpu_ns(pid), process_cpu_s(pid)
    go.set()
    thread.join(5.0)
    _wait_until_the_task_is_gone(pid, thread.native_id)
    after, process1 = thread_cpu_ns(pid), process_cpu_s(pid)
    # the thread has ended: what it burnt is found as the process's figure less the live threads'
    assert thread.native_id not in after
    cpu = cpu_by_group(pid, before, after, process1 - process0)
    assert 0.15 <= cpu["exited"] <= 0.5
    assert cpu["post-tick"] == 0.0  # an ended thread is not read as a live one


def test_a_live_named_thread_is_counted_in_its_own_group() -> None:
    pid = os.getpid()
    done = threading.Event()
    burnt = threading.Event()

    def work() -> None:
        name_this_thread("flight-recorder")
        _burn(0.2)
        burnt.set()
        done.wait(5.0)

    before = thread_cpu_ns(pid)
    thread = threading.Thread(target=work)
    thread.start()
    burnt.wait(5.0)
    after = thread_cpu_ns(pid)
    done.set()
    thread.join(5.0)
    cpu = cpu_by_group(pid, before, after, process_s=0.0)
    assert 0.18 <= cpu["flight-recorder"] <= 0.5  # it burnt 0.2 s of its own CPU time
    assert cpu["post-tick"] == 0.0


@pytest.mark.slow
def test_a_deliberately_expensive_recorder_shows_on_the_post_tick_thread() -> None:
    """The check that the method can fail: 400 us burnt in every /tick record."""
    summary = summarise(measure(seconds=4.0, repeats=1, burn_us=400.0))
    added = summary.added_us
    # 400 us a tick; margin for a loaded machine. The whole process's figure is not asserted:
    # the loop thread's CPU moves by more than 200 us a tick from run to run here
    assert added["post-tick"] >= 250.0, added
