"""A virtual serial device: a raw pseudo-terminal pair behind a stable symlink.

The device side (the fake) holds the master; the driver opens the stable
``link`` path, as it would open ``/dev/serial/by-id/...`` on a rover.
``unplug()`` closes the master (the driver then sees EIO) and removes the link, as
udev removes ``/dev/serial/by-id/...`` with the adapter: a driver that tries to reopen
finds nothing, rather than the pseudo-terminal that the kernel may give the freed
``/dev/pts/<n>`` to next. ``replug()`` makes a new pair and points the link at it, as a
USB adapter gets a new ``/dev/ttyUSB<n>`` when it comes back.
"""

from __future__ import annotations

import contextlib
import os
import tty
from pathlib import Path


class PtyDevice:
    def __init__(self, link: Path) -> None:
        self.link = link
        self.master_fd: int | None = None
        self._slave_fd: int | None = None
        self.slave_name = ""
        self.plug()

    def plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # a new pty is in cooked mode: echo, newline translation
        tty.setraw(master)
        os.set_blocking(master, False)
        self.master_fd, self._slave_fd = master, slave
        self.slave_name = os.ttyname(slave)
        tmp = self.link.with_name(self.link.name + ".new")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        tmp.symlink_to(self.slave_name)
        os.replace(tmp, self.link)

    def unplug(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.link.unlink()
        for fd in (self.master_fd, self._slave_fd):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self.master_fd = self._slave_fd = None

    def replug(self) -> None:
        self.unplug()
        self.plug()

    @property
    def plugged(self) -> bool:
        return self.master_fd is not None

    def read(self) -> bytes:
        if self.master_fd is None:
            return b""
        chunks = []
        while True:
            try:
                chunk = os.read(self.master_fd, 4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # EIO: nobody has the slave open right now
                break
            if not chunk:
                break
            chunks.append(chunk)
        return b"".join(chunks)

    def write(self, data: bytes) -> int:
        if self.master_fd is None or not data:
            return 0
        try:
            return os.write(self.master_fd, data)
        except (BlockingIOError, InterruptedError):
            return 0
        except OSError:
            return 0

    def close(self) -> None:
        self.unplug()
