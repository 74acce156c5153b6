"""Real-time priority, locked memory and garbage-collection settings for the loop."""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import struct
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import structlog

from roverd.config import LoopConfig
from roverd.messages import ProcessSetting, ProcessStatus

log = structlog.get_logger("roverd")
MCL_CURRENT, MCL_FUTURE = 1, 2
CPU_DMA_LATENCY = Path("/dev/cpu_dma_latency")
M_ARENA_MAX = -8  # glibc's mallopt parameter (malloc.h)
# CPython's own thread stack where a platform's default is small (musl): ample for Python
THREAD_STACK_BYTES = 1 << 20
OFF = ProcessSetting(state="off")


def set_realtime_priority(priority: int, thread_id: int = 0) -> bool:
    """SCHED_FIFO for one thread (0: the calling one; after zenoh.open its threads stay normal)."""
    return realtime_priority(priority, thread_id).state == "applied"


def realtime_priority(priority: int, thread_id: int = 0) -> ProcessSetting:
    """:func:`set_realtime_priority` with what took effect, or why not."""
    if priority <= 0:
        log.info("real-time priority off by configuration")
        return OFF
    reason = sched_fifo(priority, thread_id)
    if reason is not None:
        log.info(
            "real-time priority not available; running at normal priority",
            reason=reason,
            hint="raise RLIMIT_RTPRIO to the priority (systemd: LimitRTPRIO=), or CAP_SYS_NICE",
        )
        return refused(priority, reason)
    log.info("real-time priority set", policy="SCHED_FIFO", priority=priority)
    return ProcessSetting(
        state="applied", requested=priority, effective=os.sched_getparam(thread_id).sched_priority
    )


def sched_fifo(priority: int, thread_id: int = 0) -> str | None:
    """SCHED_FIFO at ``priority`` (above 0) for one thread (0: the calling one); None, or
    why it was refused (not logged: the rigs report it on stderr, their stdout being
    their caller's)."""
    try:
        os.sched_setscheduler(thread_id, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as err:
        return str(err)
    return None


def sched_normal(thread_id: int = 0) -> str | None:
    """Back to normal scheduling (SCHED_OTHER) for one thread (0: the calling one); None,
    or why it was refused (not logged, as ``sched_fifo``)."""
    try:
        os.sched_setscheduler(thread_id, os.SCHED_OTHER, os.sched_param(0))
    except (PermissionError, OSError, AttributeError) as err:
        return str(err)
    return None


def cpu_pinning(cpu: int) -> ProcessSetting:
    """Run the calling thread on ``cpu`` only: what took effect, or why not (logged; a
    machine without that CPU refuses it)."""
    reason = sched_pin(cpu)
    if reason is not None:
        allowed = sorted(os.sched_getaffinity(0))  # a refusal left it as it was
        log.warning("loop.cpu not pinned", cpu=cpu, allowed=allowed, reason=reason)
        return refused(cpu, reason)
    log.info("loop thread pinned", cpu=cpu)
    now = sorted(os.sched_getaffinity(0))
    return ProcessSetting(
        state="applied", requested=cpu, effective=now[0] if len(now) == 1 else None
    )


def sched_pin(cpu: int) -> str | None:
    """Run the calling thread on ``cpu`` only; None, or why not (a machine without that
    CPU refuses it; not logged, as :func:`sched_fifo`)."""
    allowed = os.sched_getaffinity(0)
    if cpu not in allowed:
        return f"no CPU {cpu} here (allowed: {sorted(allowed)})"
    try:
        os.sched_setaffinity(0, {cpu})
    except OSError as err:  # the cpuset changed under us: refused, never a crash
        return str(err)
    return None


def mlockall() -> str | None:
    """Lock the process's memory, now and to come; None, or why it was refused (not
    logged: the fake rover reports it on stderr, its stdout being its caller's)."""
    libc_name = ctypes.util.find_library("c")
    if libc_name is None:
        return "no libc found"
    libc = ctypes.CDLL(libc_name, use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        return os.strerror(ctypes.get_errno())
    return None


def lock_memory() -> bool:
    return memory_lock().state == "applied"


def memory_lock() -> ProcessSetting:
    """:func:`lock_memory` with why not, where it was refused."""
    reason = mlockall()
    if reason is not None:
        log.info(
            "memory not locked",
            reason=reason,
            hint="raise RLIMIT_MEMLOCK (systemd: LimitMEMLOCK=infinity) or grant CAP_IPC_LOCK",
        )
        return refused(None, reason)
    log.info("memory locked (mlockall)")
    return ProcessSetting(state="applied")


def refused(requested: int | None, reason: str) -> ProcessSetting:
    return ProcessSetting(state="refused", requested=requested, reason=reason)


def limit_footprint(arenas: int = 1, stack_bytes: int = THREAD_STACK_BYTES) -> dict[str, bool]:
    """Before the daemon starts any thread: fewer malloc arenas, smaller thread stacks.

    With ``lock_memory`` every mapping is made resident, and two glibc defaults then
    cost real memory: an arena of 64 MB for each thread that allocates while another
    holds the main one, and an 8 MB stack (``ulimit -s``) for each Python thread.
    Measured with memory locked (the HIL daemon, ``/proc/<pid>/smaps``): 437 MB
    resident, of them two 64 MB arenas and six 8 MB stacks, against the unit's
    ``MemoryMax=512M``. The loop's threads take turns on the GIL, so one arena
    costs them no contention worth having; Zenoh's Rust threads allocate too and
    share it. numpy's OpenBLAS starts a pool of threads (one per further CPU, each with
    an 8 MB stack and its own buffers) that the loop's 3x3 algebra never needs: it is
    held to the calling thread, if numpy is not imported yet.
    """
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    threading.stack_size(stack_bytes)
    libc_name = ctypes.util.find_library("c")
    arenas_set = False
    if libc_name is not None:
        libc = ctypes.CDLL(libc_name, use_errno=True)
        mallopt = getattr(libc, "mallopt", None)  # glibc's; absent from musl
        arenas_set = bool(mallopt is not None and mallopt(M_ARENA_MAX, arenas) == 1)
    return {"malloc_arenas_limited": arenas_set, "thread_stack_limited": True}


class PmQosRequest:
    """A CPU wake-up latency bound held for as long as its descriptor is open (PM QoS).

    The kernel keeps every CPU out of idle states whose exit latency exceeds the
    smallest value any process holds open on ``/dev/cpu_dma_latency`` (a 32-bit
    integer, microseconds; Documentation/power/pm_qos_interface.rst); 0 leaves only
    polling. Measured here (``bench_tick --sleep-ms 10``): a tick that waited 10 ms
    in the halted idle state ran at 304-359 us p50, with the request held at 0 at
    99-176 us, since the halted vCPU loses its caches to whatever the host runs
    meanwhile. The price is a CPU that never sleeps: power, and on a shared host
    its whole time. The request ends when the descriptor closes, so a crashed
    daemon leaves nothing behind.
    """

    def __init__(self, fd: int, latency_us: int) -> None:
        self._fd: int | None = fd
        self.latency_us = latency_us

    @classmethod
    def hold(
        cls, latency_us: int, path: Path = CPU_DMA_LATENCY
    ) -> tuple[PmQosRequest | None, str | None]:
        """Open and write the request: (it, None), or (None, the refusal's reason), logged
        with the way to allow it."""
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CLOEXEC)
        except OSError as err:
            log.info(
                "CPU wake-up latency not bounded (loop.cpu_dma_latency_us)",
                reason=str(err),
                hint="let the daemon's group write /dev/cpu_dma_latency "
                "(systemd/60-roverd-cpu-dma-latency.rules) or run it with CAP_DAC_OVERRIDE",
            )
            return None, str(err)
        try:
            os.write(fd, struct.pack("=i", latency_us))
        except OSError as err:
            os.close(fd)
            log.info("CPU wake-up latency not bounded", reason=str(err), path=str(path))
            return None, str(err)
        log.info("CPU wake-up latency bounded (PM QoS)", latency_us=latency_us, path=str(path))
        return cls(fd, latency_us), None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


@dataclass(frozen=True)
class HelperPlacement:
    """Where a thread that can hold the GIL runs: one priority below the loop's, on the
    CPUs the process had before the loop thread was pinned. A thread the loop thread
    starts (a station's reply thread) inherits the loop's priority and its CPU: there it
    waits out the loop, and the loop waits out it (same priority, and the GIL)."""

    priority: int = 0  # SCHED_FIFO priority; 0: leave the thread's scheduling as it is
    cpus: frozenset[int] | None = None  # None: leave its CPUs as they are

    def apply(self) -> None:
        """For the calling thread; a refusal leaves it as it was (logged once, here)."""
        reasons = []
        if self.priority > 0 and (reason := sched_fifo(self.priority)) is not None:
            reasons.append(reason)
        if self.cpus:
            try:
                os.sched_setaffinity(0, self.cpus)
            except OSError as err:
                reasons.append(str(err))
        if reasons:
            log.warning(
                "helper thread not placed", thread=threading.current_thread().name, reasons=reasons
            )


@dataclass
class ProcessSettings:
    """What :func:`prepare_process` made take effect, and the request it holds."""

    status: ProcessStatus = field(
        default_factory=lambda: ProcessStatus(
            realtime=OFF, memory_locked=OFF, cpu_pinned=OFF, cpu_latency=OFF, gc_frozen=OFF
        )
    )
    pm_qos: PmQosRequest | None = None
    helpers: HelperPlacement = field(default_factory=HelperPlacement)  # threads started later

    @property
    def applied(self) -> dict[str, bool]:
        """Each setting: did it take effect (for the start-up log line)."""
        return {
            "cpu_pinned": self.status.cpu_pinned.state == "applied",
            "realtime": self.status.realtime.state == "applied",
            "memory_locked": self.status.memory_locked.state == "applied",
            "gc_frozen": self.status.gc_frozen.state == "applied",
            "cpu_latency_bounded": self.status.cpu_latency.state == "applied",
        }

    def release(self) -> None:
        if self.pm_qos is not None:
            self.pm_qos.close()


def prepare_process(
    cfg: LoopConfig, helper_threads: Sequence[int] = (), pm_qos_path: Path = CPU_DMA_LATENCY
) -> ProcessSettings:
    """Apply the [loop] settings; return what took effect (for the status message).

    ``helper_threads`` (native ids) get the priority below the loop's: a Python thread
    that takes the GIL (the flight recorder's writer) must not be preempted by the
    machine's other work while it holds it, or the real-time loop waits behind it
    (the GIL has no priority inheritance).
    """
    sys.setswitchinterval(cfg.switch_interval_s)
    realtime = realtime_priority(cfg.realtime_priority)
    helper_priority = max(1, cfg.realtime_priority - 1) if realtime.state == "applied" else 0
    if helper_priority:
        for thread_id in helper_threads:
            set_realtime_priority(helper_priority, thread_id)
    cpus_before = frozenset(os.sched_getaffinity(0))
    pinned = cpu_pinning(cfg.cpu) if cfg.cpu is not None else OFF
    locked = memory_lock() if cfg.lock_memory else OFF
    pm_qos, latency = _cpu_latency(cfg.cpu_dma_latency_us, pm_qos_path)
    frozen = OFF
    if cfg.gc_freeze:
        # everything allocated at start-up is moved out of the collector's sight, so a
        # collection during a tick walks only what the loop itself allocates
        gc.collect()
        gc.freeze()
        frozen = ProcessSetting(state="applied")
    status = ProcessStatus(
        realtime=realtime,
        memory_locked=locked,
        cpu_pinned=pinned,
        cpu_latency=latency,
        gc_frozen=frozen,
    )
    helpers = HelperPlacement(helper_priority, cpus_before if pinned.state == "applied" else None)
    return ProcessSettings(status, pm_qos, helpers)


def _cpu_latency(latency_us: int, path: Path) -> tuple[PmQosRequest | None, ProcessSetting]:
    if latency_us < 0:
        return None, OFF
    pm_qos, reason = PmQosRequest.hold(latency_us, path)
    if pm_qos is None:
        return None, refused(latency_us, reason or "refused")
    return pm_qos, ProcessSetting(state="applied", requested=latency_us, effective=latency_us)
