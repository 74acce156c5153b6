"""A serial port that never blocks its caller and reopens itself after an unplug.

Reads take what is there (``timeout=0``); writes write what the OS accepts at
once (``write_timeout=0``) and count the rest as dropped. An exception, EOF
or EIO (an unplugged USB adapter, a closed pseudo-terminal) closes the port
and schedules a reopen with exponential backoff; the caller keeps ticking.
Use a stable name (``/dev/serial/by-id/...`` on a rover) so the reopen finds
the device again.

On a pyserial POSIX port (opened ``O_NONBLOCK`` by pyserial) reads and
writes go straight to its descriptor: ``in_waiting`` and one ``os.read``, one ``os.write``.
pyserial's own non-blocking ``write`` retries ``EAGAIN`` in a loop until the
OS takes the bytes, so a device that stops draining its output (a full tty
buffer) would spin the caller; here the bytes the OS does not take are
dropped and counted. Its ``read`` added a ``select`` to each read.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, cast

import serial
import serial.serialposix


class Port(Protocol):
    """The part of a pyserial port this module uses."""

    @property
    def in_waiting(self) -> int: ...

    def read(self, size: int = 1) -> bytes: ...

    def write(self, data: bytes, /) -> int | None: ...

    def fileno(self) -> int: ...

    def close(self) -> None: ...


Opener = Callable[[str, int], Port]


def open_serial(port: str, baud: int) -> Port:
    handle = serial.serial_for_url(port, baudrate=baud, timeout=0, write_timeout=0)
    # FTDI latency timer; raises on a pty
    with contextlib.suppress(AttributeError, OSError, ValueError, serial.SerialException):
        handle.set_low_latency_mode(True)
    return cast(Port, handle)


@dataclass
class SerialCounters:
    opens: int = 0
    open_failures: int = 0
    disconnects: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    bytes_dropped_out: int = 0
    last_error: str = ""


class ReconnectingSerial:
    def __init__(
        self,
        port: str,
        baud: int,
        *,
        backoff_initial_s: float = 0.2,
        backoff_max_s: float = 5.0,
        opener: Opener = open_serial,
    ) -> None:
        self.port = port
        self.baud = baud
        self._opener = opener
        self._handle: Port | None = None
        self._fd: int | None = None  # a pyserial POSIX port's non-blocking descriptor
        self._backoff_initial_s = backoff_initial_s
        self._backoff_max_s = backoff_max_s
        self._backoff_s = backoff_initial_s
        self._next_attempt_s = 0.0
        self.counters = SerialCounters()

    @property
    def connected(self) -> bool:
        return self._handle is not None

    def fileno(self) -> int | None:
        """The descriptor to wait on with select/poll, when there is one."""
        if self._handle is None:
            return None
        try:
            return int(self._handle.fileno())
        except (AttributeError, OSError, ValueError, serial.SerialException):
            return None

    def ensure_open(self, now_s: float) -> bool:
        """Try to (re)open when due; return True when the port has just been opened."""
        if self._handle is not None or now_s < self._next_attempt_s:
            return False
        try:
            self._handle = self._opener(self.port, self.baud)
        except (OSError, ValueError, serial.SerialException) as err:
            self.counters.open_failures += 1
            self.counters.last_error = f"open {self.port}: {err}"
            self._next_attempt_s = now_s + self._backoff_s
            self._backoff_s = min(self._backoff_s * 2.0, self._backoff_max_s)
            return False
        self.counters.opens += 1
        self._backoff_s = self._backoff_initial_s
        self._fd = _nonblocking_fd(self._handle)
        return True

    def _lost(self, now_s: float, err: BaseException | str) -> None:
        self.counters.disconnects += 1
        self.counters.last_error = f"{self.port}: {err}"
        self.close()
        self._next_attempt_s = now_s + self._backoff_s

    def read_available(self, now_s: float) -> bytes:
        handle = self._handle
        if handle is None:
            return b""
        if self._fd is not None:
            return self._read_fd(handle, self._fd, now_s)
        try:
            waiting = handle.in_waiting
            data = handle.read(waiting) if waiting else b""
        except (OSError, serial.SerialException) as err:
            self._lost(now_s, err)
            return b""
        self.counters.bytes_in += len(data)
        return bytes(data)

    def _read_fd(self, handle: Port, fd: int, now_s: float) -> bytes:
        # in_waiting first: its ioctl raises EIO once the device is gone, where a read of
        # a port with VMIN 0 (pyserial's) returns b"" both for no data and for a hang-up
        try:
            waiting = handle.in_waiting
            data = os.read(fd, waiting) if waiting else b""
        except BlockingIOError:
            data = b""
        except (OSError, serial.SerialException) as err:
            self._lost(now_s, err)
            return b""
        self.counters.bytes_in += len(data)
        return data

    def write(self, data: bytes, now_s: float) -> int:
        """Write without blocking; return how many bytes the OS took."""
        handle = self._handle
        if handle is None:
            self.counters.bytes_dropped_out += len(data)
            return 0
        try:
            if self._fd is not None:
                try:
                    written = os.write(self._fd, data)
                except BlockingIOError:
                    written = 0  # the OS buffer is full: dropped (counted below)
            else:
                written = handle.write(data)  # type: ignore[assignment]
        except serial.SerialTimeoutException:
            written = 0
        except (OSError, serial.SerialException) as err:
            self._lost(now_s, err)
            self.counters.bytes_dropped_out += len(data)
            return 0
        written = len(data) if written is None else int(written)
        self.counters.bytes_out += written
        self.counters.bytes_dropped_out += len(data) - written
        return written

    def close(self) -> None:
        handle, self._handle = self._handle, None
        self._fd = None
        if handle is not None:
            with contextlib.suppress(OSError, serial.SerialException):
                handle.close()


def _nonblocking_fd(handle: Port) -> int | None:
    """The descriptor of a pyserial POSIX port (always ``O_NONBLOCK``), else None."""
    if not isinstance(handle, serial.serialposix.Serial):
        return None
    try:
        fd = handle.fileno()
    except (AttributeError, OSError, ValueError, serial.SerialException):
        return None
    return fd if isinstance(fd, int) and not os.get_blocking(fd) else None
