"""Stretches of a file mapped into memory for writing: a copy into one is in the page cache.

The flight recorder writes each tick's records into such a window instead of
calling ``os.write`` once a tick (``roverd.flightlog``): bytes copied into a
shared file mapping are in the kernel's page cache at once, so a process
killed outright loses none of them, and the copy costs no system call.

Everything that can block is done here, by the recorder's own thread, with
the GIL released, before the window is handed to the thread that copies into
it: the file's blocks are allocated (``posix_fallocate``: a full disk is then
an ``OSError`` here, not a ``SIGBUS`` at the copy), the pages are mapped (with
``mlockall(MCL_FUTURE)`` in force, locked as they are mapped), and they are
faulted in writable (``MADV_POPULATE_WRITE``, Linux 5.14), so that the copy
itself takes no page fault while it holds the GIL.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import mmap
import os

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
