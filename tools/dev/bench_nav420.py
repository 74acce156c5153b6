"""Benchmark: NAV420 decoder throughput, pseudo-terminal latency, and a 10 MB fuzz run.

Method:
- throughput: 100,000 'N' packets, fed to a fresh decoder in 4 KiB chunks;
  packets per second over the whole run, median of ``--repeats`` runs;
- latency: a writer *process* (so the two sides do not share a GIL) owns a
  pseudo-terminal, writes a packet's first 36 bytes, then its last byte, and
  sends the monotonic time just after that last write through a pipe; the
  reader waits on the port with ``select.poll`` and stamps the moment
  :class:`Nav420Link` hands out the decoded sample (same clock,
  ``CLOCK_MONOTONIC``). 100 Hz for ``--seconds``; p50, p99, max;
- fuzz: 10 MB of random bytes into the NAV420 and NAV440 decoders in random
  chunk sizes; any exception escaping counts.

    python -m tools.dev.bench_nav420 [--repeats 5] [--seconds 10]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import random
import select
import statistics
import tempfile
import time
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

from roverd.drivers.nav420 import Nav420Decoder, Nav420Status, NavSample, encode_nav_packet
from roverd.drivers.nav420_link import Nav420Link
from roverd.drivers.nav440 import Nav440Decoder


def _sample(i: int) -> NavSample:
    return NavSample(
        0.0, 0.0, 0.5, 0.0, 0.0, 0.1, 1.0, 0.2, 0.0, -2.13, 0.65, 10.0, i & 0xFFFF, Nav420Status(0)
    )


def throughput(repeats: int, n: int = 100_000) -> float:
    stream = b"".join(encode_nav_packet(_sample(i)) for i in range(n))
    rates = []
    for _ in range(repeats):
        dec = Nav420Decoder()
        t0 = time.perf_counter()
        count = 0
        for i in range(0, len(stream), 4096):
            count += len(dec.decode(stream[i : i + 4096]))
        rates.append(count / (time.perf_counter() - t0))
        assert count == n
    return statistics.median(rates)


def _writer(conn: Connection, link: str, count: int) -> None:
    from roverd.tools.pty_device import PtyDevice  # noqa: PLC0415 (child process)

    device = PtyDevice(Path(link))
    conn.send("ready")
    conn.recv()  # the reader has opened the port
    next_s = time.monotonic()
    for i in range(count):
        packet = encode_nav_packet(_sample(i))
        device.write(packet[:-1])
        time.sleep(0.0005)
        device.write(packet[-1:])
        conn.send((i & 0xFFFF, time.monotonic_ns()))
        next_s += 0.01
        time.sleep(max(0.0, next_s - time.monotonic()))
    conn.send(None)
    time.sleep(0.2)
    device.close()


def latency(seconds: float) -> tuple[float, float, float, int]:
    count = int(seconds * 100)
    with tempfile.TemporaryDirectory() as tmp:
        link_path = os.path.join(tmp, "nav420")
        parent, child = mp.get_context("spawn").Pipe()
        proc = mp.get_context("spawn").Process(target=_writer, args=(child, link_path, count))
        proc.start()
        assert parent.recv() == "ready"
        link = Nav420Link(link_path, configure=False)
        link.poll(time.monotonic())
        fd = link.fileno()
        assert fd is not None
        poller = select.poll()
        poller.register(fd, select.POLLIN)
        parent.send("go")
        decoded: dict[int, int] = {}
        written: dict[int, int] = {}
        done = False
        while not done:
            poller.poll(50)
            for sample in link.poll(time.monotonic()):
                decoded.setdefault(sample.gps_time_ms, time.monotonic_ns())
            while parent.poll():
                item = parent.recv()
                if item is None:
                    done = True
                    break
                written[item[0]] = item[1]
        link.close()
        proc.join(timeout=5)
    lat = np.array([(decoded[k] - written[k]) / 1e6 for k in written if k in decoded])
    p50, p99 = np.percentile(lat, [50, 99])
    return float(p50), float(p99), float(lat.max()), count - len(lat)


def fuzz(megabytes: int = 10) -> tuple[int, int]:
    rng = random.Random(7)
    errors = 0
    total = 0
    decoders: list[Nav420Decoder | Nav440Decoder] = [Nav420Decoder(), Nav440Decoder()]
    while total < megabytes * 1_000_000:
        chunk = rng.randbytes(rng.randint(1, 8192))
        total += len(chunk)
        for dec in decoders:
            try:
                dec.decode(chunk)
            except Exception:
                errors += 1
    return total, errors


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args()
    print(f"decoder throughput: {throughput(args.repeats):,.0f} 'N' packets/s (median)")
    p50, p99, worst, lost = latency(args.seconds)
    print(
        f"pty latency, last byte written -> sample decoded: p50 {p50:.3f} ms, "
        f"p99 {p99:.3f} ms, max {worst:.3f} ms, lost {lost}"
    )
    total, errors = fuzz()
    print(f"fuzz: {total:,} random bytes through both decoders, {errors} exceptions")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
