"""OS names for the daemon's Python threads, so per-thread tools can tell them apart.

CPython before 3.14 keeps ``threading.Thread(name=...)`` to itself: every thread it
starts shows the interpreter's name in ``/proc/<pid>/task/<tid>/comm`` (and in
``top -H``, ``ps -L``, py-spy's thread list). ``prctl(PR_SET_NAME)`` gives the
calling thread a name of its own there (Linux keeps 15 bytes of it).
``tools.dev.bench_recorder`` reads the daemon's CPU per thread by these names.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

PR_SET_NAME = 15
OS_NAME_BYTES = 15  # the kernel's TASK_COMM_LEN (16) less the terminating NUL


def _libc() -> ctypes.CDLL | None:
    if not sys.platform.startswith("linux"):
        return None
    name = ctypes.util.find_library("c")
    try:
        return ctypes.CDLL(name, use_errno=True)
    except OSError:
        return None


_LIBC = _libc()


def name_this_thread(name: str) -> bool:
    """Name the calling thread for the OS (cut to 15 bytes); False where it cannot be done.

    Call it first thing in the thread's target: only a thread can name itself this way.
    """
    if _LIBC is None:
        return False
    encoded = name.encode("utf-8", "replace")[:OS_NAME_BYTES]
    return int(_LIBC.prctl(PR_SET_NAME, ctypes.c_char_p(encoded), 0, 0, 0)) == 0
