"""Real-time priority, locked memory and garbage-collection settings for the loop."""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import sys
from collections.abc import Sequence

import structlog

from roverd.config import LoopConfig

log = structlog.get_logger("roverd")
MCL_CURRENT, MCL_FUTURE = 1, 2


def set_realtime_priority(priority: int, thread_id: int = 0) -> bool:
    """SCHED_FIFO for one thread (0: the calling one; after zenoh.open its threads stay normal)."""
    if priority <= 0:
        log.info("real-time priority off by configuration")
        return False
    try:
        os.sched_setscheduler(thread_id, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as err:
        log.info(
            "real-time priority not available; running at normal priority",
            reason=str(err),
            hint="raise RLIMIT_RTPRIO to the priority (systemd: LimitRTPRIO=), or CAP_SYS_NICE",
        )
        return False
    log.info("real-time priority set", policy="SCHED_FIFO", priority=priority)
    return True


def pin_to_cpu(cpu: int) -> bool:
    """Run the calling thread on ``cpu`` only; False (logged) where this machine lacks it."""
    allowed = os.sched_getaffinity(0)
    if cpu not in allowed:
        log.warning("loop.cpu not pinned: no such CPU here", cpu=cpu, allowed=sorted(allowed))
        return False
    os.sched_setaffinity(0, {cpu})
    log.info("loop thread pinned", cpu=cpu)
    return True


def lock_memory() -> bool:
    libc_name = ctypes.util.find_library("c")
    if libc_name is None:
        log.info("memory not locked: no libc found")
        return False
    libc = ctypes.CDLL(libc_name, use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        errno = ctypes.get_errno()
        log.info(
            "memory not locked",
            reason=os.strerror(errno),
            hint="raise RLIMIT_MEMLOCK (systemd: LimitMEMLOCK=infinity) or grant CAP_IPC_LOCK",
        )
        return False
    log.info("memory locked (mlockall)")
    return True


def prepare_process(cfg: LoopConfig, helper_threads: Sequence[int] = ()) -> dict[str, bool]:
    """Apply the [loop] settings; return what took effect (for the status message).

    ``helper_threads`` (native ids) get the priority below the loop's: a Python thread
    that takes the GIL (the flight recorder's writer) must not be preempted by the
    machine's other work while it holds it, or the real-time loop waits behind it
    (the GIL has no priority inheritance).
    """
    sys.setswitchinterval(cfg.switch_interval_s)
    realtime = set_realtime_priority(cfg.realtime_priority)
    if realtime:
        for thread_id in helper_threads:
            set_realtime_priority(max(1, cfg.realtime_priority - 1), thread_id)
    applied = {
        "cpu_pinned": pin_to_cpu(cfg.cpu) if cfg.cpu is not None else False,
        "realtime": realtime,
        "memory_locked": lock_memory() if cfg.lock_memory else False,
        "gc_frozen": False,
    }
    if cfg.gc_freeze:
        # everything allocated at start-up is moved out of the collector's sight, so a
        # collection during a tick walks only what the loop itself allocates
        gc.collect()
        gc.freeze()
        applied["gc_frozen"] = True
    return applied
