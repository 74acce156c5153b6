"""The serial link on a real pseudo-terminal: straight to the descriptor, never spinning."""

from __future__ import annotations

import os
import time
import tty

from roverd.drivers.serial_link import ReconnectingSerial


def _pty() -> tuple[int, str]:
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    name = os.ttyname(slave)
    os.close(slave)
    return master, name


def test_reads_and_writes_on_the_descriptor() -> None:
    master, name = _pty()
    link = ReconnectingSerial(name, 115200)
    try:
        assert link.ensure_open(0.0) and link._fd is not None
        assert link.read_available(0.0) == b""  # nothing there: no data, still connected
        assert link.connected
        os.write(master, b"\x55\x55abc")
        time.sleep(0.05)
        assert link.read_available(0.0) == b"\x55\x55abc"
        assert link.write(b"\x9f\x04", 0.0) == 2
        time.sleep(0.05)
        assert os.read(master, 16) == b"\x9f\x04"
    finally:
        link.close()
        os.close(master)


def test_a_full_output_buffer_drops_bytes_instead_of_spinning() -> None:
    master, name = _pty()
    link = ReconnectingSerial(name, 115200)
    try:
        assert link.ensure_open(0.0)
        chunk = bytes(4096)
        start = time.monotonic()
        written = [link.write(chunk, 0.0) for _ in range(64)]  # 256 kB; nobody reads
        assert time.monotonic() - start < 5.0  # a spin would never return
        assert 0 in written  # the pty's buffer filled up
        assert link.counters.bytes_dropped_out > 0 and link.connected
    finally:
        link.close()
        os.close(master)


def test_the_other_end_closing_is_a_disconnect() -> None:
    master, name = _pty()
    link = ReconnectingSerial(name, 115200)
    try:
        assert link.ensure_open(0.0)
        os.close(master)
        for _ in range(3):
            link.read_available(0.0)
            link.write(b"x", 0.0)
        assert not link.connected and link.counters.disconnects == 1
    finally:
        link.close()
