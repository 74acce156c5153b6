"""Flight-log size and read time over an hour at 100 Hz (a benchmark: it prints figures).

Method. An hour of log is made from a real daemon log (``--source``, by default a fresh
``roverd demo`` drive): its records are repeated end to end, each repeat with its ticks
numbered and its times shifted on, until exactly an hour of log time is written, through
``FlightRecorder`` as the daemon writes it (live segments of ``--segment-s``). A chunk
(1 MiB, about 7 s) is shorter than the source, so no chunk sees a repeat. Printed:

- bytes an hour as the live segments are written (unchunked, as roverd wrote every file
  before compaction) and after compaction, with the compaction's CPU time;
- the index records the ``mcap`` library finds in one closed segment;
- the time to load the hour for ``roverd-report`` and ``roverd-replay``
  (``load_log``), from the unchunked and from the compacted segments;
- the time to read ten seconds from the middle of the hour (``read_log`` with a window);
- the time ``roverd-report`` takes to draw the hour, from either form.

Each time is the median of ``--repeats`` runs, in a fresh process each.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from roverd.log.flightlog import FlightRecorder
from roverd.log.flightlog_reader import read_log

ROOT = Path(__file__).resolve().parents[2]
HOUR_NS = 3600 * 10**9


def demo_log(folder: Path) -> Path:
    """A daemon log from the demo's drive round the paper's path."""
    subprocess.run(
        [sys.executable, "-m", "roverd.cli", "demo", "--log-dir", str(folder), "--seconds", "70"],
        check=True,
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
    )
    return max(folder.glob("*.mcap"), key=lambda p: p.stat().st_size)


def write_hour(source: Path, out: Path, segment_s: float, compact: str) -> FlightRecorder:
    records = list(read_log(source))
    header = [r for r in records if r[0] in ("/meta", "/config")]
    body = [r for r in records if r[0] not in ("/meta", "/config")]
    ticks = [r[2]["tick"] for r in body if r[0] == "/tick"]
    t0 = min(t for _topic, t, _r in body)
    span_ns = max(t for _topic, t, _r in body) - t0 + 10_000_000
    meta = header[0][2] if header else {}
    config = header[1][2]["toml"] if len(header) > 1 else ""
    recorder = FlightRecorder(
        out,
        meta,
        config,
        segment_s=segment_s,
        epoch_offset_ns=0,
        clock_ns=lambda: t0,
        compact=compact,
        queue_size=1_000_000,
    )
    repeat = 0
    while repeat * span_ns < HOUR_NS:
        shift_ns = repeat * span_ns
        shift_ticks = repeat * (max(ticks) + 1)
        for topic, t, record in body:
            if t - t0 + shift_ns >= HOUR_NS:
                break
            moved = dict(record)
            if "tick" in moved:
                moved["tick"] = moved["tick"] + shift_ticks
            if "t_s" in moved:
                moved["t_s"] = moved["t_s"] + shift_ns * 1e-9
            recorder.log(topic, t + shift_ns, moved)
        recorder.kick()
        repeat += 1
    return recorder


def _timed(code: str, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        done = subprocess.run(
            [sys.executable, "-c", code], check=True, cwd=ROOT, capture_output=True, text=True
        )
        times.append(float(done.stdout.strip().splitlines()[-1]))
    return statistics.median(times)


def load_seconds(paths: list[Path], repeats: int) -> float:
    code = (
        "import time; from pathlib import Path; from roverd.log.flightlog_reader import load_log\n"
        f"paths = [Path(p) for p in {[str(p) for p in paths]!r}]\n"
        "t = time.perf_counter(); log = load_log(*paths); print(len(log.ticks))\n"
        "print(time.perf_counter() - t)"
    )
    return _timed(code, repeats)


def seek_seconds(paths: list[Path], start_ns: int, repeats: int) -> float:
    code = (
        "import time; from pathlib import Path; from roverd.log.flightlog_reader import read_log\n"
        f"paths = [Path(p) for p in {[str(p) for p in paths]!r}]\n"
        f"lo, hi = {start_ns}, {start_ns + 10**10}\n"
        "t = time.perf_counter()\n"
        "n = sum(1 for p in paths for _ in read_log(p, ['/tick'], lo, hi))\n"
        "print(n); print(time.perf_counter() - t)"
    )
    return _timed(code, repeats)


def report_seconds(paths: list[Path], out: Path, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "roverd.tools.report", *map(str, paths), "--out", str(out)],
            check=True,
            cwd=ROOT,
            capture_output=True,
        )
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def index_records(path: Path) -> dict[str, Any]:
    with path.open("rb") as fh:
        summary = make_reader(fh, validate_crcs=True).get_summary()
    assert summary is not None and summary.statistics is not None
    chunk = summary.chunk_indexes[0]
    return {
        "chunk_indexes": len(summary.chunk_indexes),
        "compression": chunk.compression,
        "message_indexes_per_chunk": len(chunk.message_index_offsets),
        "statistics_messages": summary.statistics.message_count,
        "channels": len(summary.channels),
        "schemas": len(summary.schemas),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", type=Path, help="a daemon log (default: a demo drive's)")
    parser.add_argument("--segment-s", type=float, default=600.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--keep", type=Path, help="keep the hour's logs in this folder")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="roverd-bench-log-"))
    try:
        source = args.source or demo_log(work / "demo")
        raw_dir, compact_dir = work / "raw", work / "compact"
        raw = write_hour(source, raw_dir / "hour.mcap", args.segment_s, "off")
        raw.close()
        cpu0 = time.process_time()
        packed = write_hour(source, compact_dir / "hour.mcap", args.segment_s, "thread")
        packed.close()
        # (the compaction ran on this process's writer thread; its own time is timed alone)
        cpu = time.process_time() - cpu0
        compact_cpu = sum(r.seconds for r in packed.compacted)
        raw_bytes = sum(p.stat().st_size for p in raw.paths)
        packed_bytes = sum(p.stat().st_size for p in packed.paths)
        middle_ns = min(t for _topic, t, _r in read_log(packed.paths[0])) + HOUR_NS // 2
        figures = {
            "source": str(source),
            "segments": len(packed.paths),
            "messages": packed.stats.written,
            "bytes_per_hour_unchunked": raw_bytes,
            "bytes_per_hour_compacted": packed_bytes,
            "ratio": round(raw_bytes / packed_bytes, 2),
            "compaction_s_per_hour": round(compact_cpu, 2),
            "writing_cpu_s": round(cpu, 2),
            "index_records": index_records(packed.paths[0]),
            "load_s_unchunked": round(load_seconds(raw.paths, args.repeats), 2),
            "load_s_compacted": round(load_seconds(packed.paths, args.repeats), 2),
            "seek_10s_s_unchunked": round(seek_seconds(raw.paths, middle_ns, args.repeats), 3),
            "seek_10s_s_compacted": round(seek_seconds(packed.paths, middle_ns, args.repeats), 3),
            "report_s_unchunked": round(report_seconds(raw.paths, work / "r1", args.repeats), 1),
            "report_s_compacted": round(report_seconds(packed.paths, work / "r2", args.repeats), 1),
        }
        if args.keep:
            shutil.copytree(work, args.keep, dirs_exist_ok=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if args.json:
        print(json.dumps(figures, indent=2))
        return
    for key, value in figures.items():
        print(f"{key:28} {value}")


if __name__ == "__main__":
    main()
