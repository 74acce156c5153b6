"""Stretches of a file mapped into memory for writing: a copy into one is in the page cache.

The flight recorder writes each tick's records into such a window instead of
calling ``os.write`` once a tick (``roverd.log.flightlog``): bytes copied into a
shared file mapping are in the kernel's page cache at once, so a process
killed outright loses none of them, and the copy costs no system call.

Everything that can block is done here, by the recorder's own thread, with
the GIL released, before the window is handed to the thread that copies into
it: the file's blocks are allocated (``posix_fallocate``: a full disk is then
an ``OSError`` here, not a ``SIGBUS`` at the copy), the pages are mapped (with
``mlockall(MCL_FUTURE)`` in force, locked as they are mapped), and they are
faulted in writable (``MADV_POPULATE_WRITE``, Linux 5.14), so that the copy
itself takes no page fault while it holds the GIL.

:class:`WindowedFile` is a file written front to back through such windows
(``pwrite`` where none is ready), shared by the thread that writes and the
thread that prepares the windows.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import fcntl
import mmap
import os
import threading
from collections.abc import Callable
from pathlib import Path

MADV_POPULATE_WRITE = 23  # Linux 5.14 (include/uapi/asm-generic/mman-common.h)

_libc_name = ctypes.util.find_library("c")
_libc = ctypes.CDLL(_libc_name, use_errno=True) if _libc_name is not None else None
_madvise = getattr(_libc, "madvise", None)
if _madvise is not None:
    _madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    _madvise.restype = ctypes.c_int


class MappedWindow:
    """The bytes ``[start, end)`` of a file, mapped shared and writable."""

    __slots__ = ("end", "map", "populated", "start")

    def __init__(self, mapped: mmap.mmap, start: int, populated: bool) -> None:
        self.map = mapped
        self.start = start
        self.end = start + len(mapped)
        self.populated = populated  # False: each page's first write faults (an older kernel)

    def close(self) -> None:
        self.map.close()


def map_window(fd: int, start: int, size: int) -> MappedWindow:
    """Allocate ``[start, start + size)`` of the file behind ``fd`` (extending it), map it,
    fault it in writable. Blocks on the disk; raises ``OSError`` where the file system
    refuses (full, no mapping, no allocation)."""
    if start % mmap.ALLOCATIONGRANULARITY or size % mmap.ALLOCATIONGRANULARITY:
        raise ValueError("a window starts and ends on the mapping granularity")
    os.posix_fallocate(fd, start, size)
    mapped = mmap.mmap(fd, size, mmap.MAP_SHARED, mmap.PROT_READ | mmap.PROT_WRITE, offset=start)
    return MappedWindow(mapped, start, populate_write(mapped))


def populate_write(mapped: mmap.mmap) -> bool:
    """Fault every page of ``mapped`` in writable, the GIL released (a ctypes call); False
    where the kernel cannot (before 5.14) or there is no libc to ask."""
    if _madvise is None:
        return False
    anchor = ctypes.c_char.from_buffer(mapped)  # the mapping's address; released below
    try:
        return bool(_madvise(ctypes.addressof(anchor), len(mapped), MADV_POPULATE_WRITE) == 0)
    finally:
        del anchor  # an exported buffer would keep the mapping from closing


class WindowedFile:
    """A file written front to back: copied into mapped windows where one is ready, with
    ``pwrite`` where none is.

    Two threads share it. The writing thread calls :meth:`place` (and copies into
    ``window`` itself where it can: the flight recorder's ``log``) and :meth:`ask`
    for the next window before the current one fills; ``wake`` tells the preparing
    thread, which calls :meth:`prepare` (allocate, map, fault in: the blocking part)
    and :meth:`unmap_retired`. ``next_window`` passes from the one to the other: the
    preparer sets it under the owner's lock, the writer takes it.
    """

    def __init__(self, path: Path, window_bytes: int, wake: Callable[[], None]) -> None:
        self.path = path
        self.window_bytes = window_bytes
        self._wake = wake
        self.fd: int | None = None  # opened by the first write
        self.window: MappedWindow | None = None  # the one being copied into
        self.next_window: MappedWindow | None = None  # the preparer's, ready before needed
        self.retired: list[MappedWindow] = []  # left behind: the preparer unmaps them
        self.asked = False  # the writing thread wants next_window prepared
        self.mappable = True  # False once mapping failed or the owner stopped it
        self.growing = True  # False: its last bytes are coming, no more windows wanted
        self.extended = False  # blocks allocated past the data: cut back when closed

    def open(self) -> int:
        """Create (truncate) the file; raises ``OSError``."""
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
        # held while the file is written, released by its close or the process's death:
        # the compactor (roverd.log.compact) leaves a locked file alone
        with contextlib.suppress(OSError):
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        self.fd = fd
        return fd

    def takes_windows(self) -> bool:
        return self.fd is not None and self.mappable and self.growing

    def ask(self) -> None:
        """The writing thread: have the next window prepared, if it is not already."""
        if not self.asked and self.next_window is None and self.mappable:
            self.asked = True
            self._wake()

    def window_at(self, at: int) -> MappedWindow | None:
        """The mapped window holding file offset ``at``, moving on to the next one when
        ``at`` is in it (the old one is retired); None if none is."""
        window = self.window
        if window is not None and window.start <= at < window.end:
            return window
        ahead = self.next_window
        if ahead is None:
            return None
        if not ahead.start <= at < ahead.end:
            if ahead.end <= at:  # the data went past it meanwhile (with pwrite): map afresh
                self.next_window = None
                self.retired.append(ahead)
                self.ask()
            return None
        self.next_window = None
        if window is not None:
            self.retired.append(window)
        self.window = ahead
        self.ask()
        return ahead

    def place(self, data: bytearray, start: int) -> None:
        """Bytes to the file at ``start``: copied into its mapped windows where they are
        mapped (no system call), the rest with ``pwrite``; raises ``OSError``."""
        end = start + len(data)
        at = start
        view = memoryview(data)
        while at < end:
            window = self.window_at(at) if self.mappable else None
            if window is None:
                break
            upto = min(end, window.end)
            window.map[at - window.start : upto - window.start] = view[at - start : upto - start]
            at = upto
        rest = view[at - start :]
        while rest:
            assert self.fd is not None
            written = os.pwrite(self.fd, rest, at)  # all of it, nearly always (page cache)
            rest = rest[written:]
            at += written

    def stop_mapping(self) -> None:
        """No more copies into a mapping (their windows are unmapped at close)."""
        self.mappable = False
        self.retired += [w for w in (self.window, self.next_window) if w]
        self.window = self.next_window = None

    def unmap_retired(self) -> None:
        while self.retired:
            self.retired.pop(0).close()

    def prepare(self, flushed: Callable[[], int], lock: threading.Lock) -> MappedWindow | None:
        """The preparing thread: map the window asked for (None if none is wanted now).

        ``flushed()``: where the data has reached. The blocking work runs outside
        ``lock`` on a duplicate of the descriptor, which the writer may close
        meanwhile. Raises ``OSError`` or ``ValueError`` where mapping fails (then
        the file is no longer mappable; the owner says so for any other raise)."""
        if not self.asked:
            return None
        self.asked = False  # before the work: an ask during it is not lost
        if self.next_window is not None or not self.mappable:
            return None
        with lock:
            if not self.takes_windows() or self.fd is None:
                return None
            fd = os.dup(self.fd)  # (a failure here raises OSError too)
        # the window after the one in use, or the one the data has reached (pwrite may
        # have taken it past the next while no window was ready)
        reached = flushed()
        start = reached - reached % self.window_bytes
        if self.window is not None:
            start = max(start, self.window.end)
        try:
            self.extended = True  # (before: a refusal may have allocated some)
            ready = map_window(fd, start, self.window_bytes)
        except (OSError, ValueError):
            self.mappable = False
            raise
        finally:
            with contextlib.suppress(OSError):  # a duplicate's close: nothing to lose
                os.close(fd)
        with lock:
            if not self.takes_windows():  # closed or stopped while it mapped
                ready.close()
                return None
            self.next_window = ready
        return ready

    def close(self, data_end: int) -> None:
        """Unmap every window, cut the file back to ``data_end`` if blocks were allocated
        past it, close it (under the owner's lock). Raises ``OSError`` from the cut, the
        file closed all the same."""
        windows = [self.window, self.next_window, *self.retired]
        self.window = self.next_window = None
        self.retired = []
        self.mappable = False
        for window in windows:
            if window is not None:
                window.close()
        fd = self.fd
        if fd is None:
            return
        self.fd = None
        try:
            if self.extended:
                os.ftruncate(fd, data_end)
        finally:
            os.close(fd)
