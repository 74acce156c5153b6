"""roverd-nav420: capture raw bytes from a NAV420, and decode a capture.

    roverd-nav420 record PORT FILE [--baud 57600] [--seconds N] [--configure]
    roverd-nav420 decode FILE [--framing nav420|nav440]

``decode`` prints one JSON object per decoded packet, then a last line
``{"packets": N, "checksum_errors": N, "bytes_discarded": N}``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any

from roverd.drivers.nav420 import (
    Nav420Decoder,
    Nav420Status,
    divider_for_rate,
    encode_set_packet_type,
    encode_set_rate,
)
from roverd.drivers.nav440 import Nav440Decoder
from roverd.drivers.serial_link import open_serial


def _jsonable(event: object) -> dict[str, Any]:
    out: dict[str, Any] = {"type": type(event).__name__}
    if is_dataclass(event) and not isinstance(event, type):
        for key, value in asdict(event).items():
            finite = not (isinstance(value, float) and not math.isfinite(value))
            out[key] = value if finite else None
        status = getattr(event, "status", None)
        if isinstance(status, Nav420Status):
            out["status"] = {"raw": status.raw, **status.flags()}
    return out


def decode_file(path: Path, framing: str) -> int:
    decoder: Nav420Decoder | Nav440Decoder = (
        Nav440Decoder() if framing == "nav440" else Nav420Decoder()
    )
    with path.open("rb") as fh:
        while chunk := fh.read(65536):
            for event in decoder.decode(chunk):
                print(json.dumps(_jsonable(event)))
    print(
        json.dumps(
            {
                "packets": sum(decoder.packets.values()),
                "checksum_errors": decoder.checksum_errors,
                "bytes_discarded": decoder.bytes_discarded + decoder.buffered,
            }
        )
    )
    return 0


def record(port: str, path: Path, baud: int, seconds: float | None, configure: bool) -> int:
    handle = open_serial(port, baud)
    if configure:
        handle.write(encode_set_packet_type("N") + encode_set_rate(divider_for_rate(100.0)))
    total = 0
    start = time.monotonic()
    try:
        with path.open("wb") as out:
            while seconds is None or time.monotonic() - start < seconds:
                waiting = handle.in_waiting
                data = handle.read(waiting) if waiting else b""
                if data:
                    out.write(data)
                    total += len(data)
                else:
                    time.sleep(0.005)
    except KeyboardInterrupt:
        pass
    finally:
        handle.close()
    print(f"recorded {total} bytes from {port} to {path}", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="roverd-nav420", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record", help="write the raw bytes from PORT into FILE (Ctrl-C stops)")
    rec.add_argument("port")
    rec.add_argument("file", type=Path)
    rec.add_argument("--baud", type=int, default=57600)
    rec.add_argument("--seconds", type=float)
    rec.add_argument("--configure", action="store_true", help="ask for 'N' packets at 100 Hz first")
    dec = sub.add_parser("decode", help="decode a capture: JSON lines, then the counters")
    dec.add_argument("file", type=Path)
    dec.add_argument("--framing", choices=["nav420", "nav440"], default="nav420")
    args = parser.parse_args(argv)
    try:
        if args.command == "decode":
            return decode_file(args.file, args.framing)
        return record(args.port, args.file, args.baud, args.seconds, args.configure)
    except OSError as err:
        print(f"roverd-nav420: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
