"""Profile: where the daemon's tick spends its time, sampled by py-spy on the HIL rig.

Method: ``roverd-hil`` and ``roverd`` as in ``roverd demo`` (flight recorder on,
telemetry at 50 Hz), the rover following a straight path in PATH mode;
``py-spy record --nonblocking`` samples the daemon at ``--rate`` Hz for
``--seconds`` (py-spy is not a dependency: ``pip install py-spy``). Each
sample's stack is folded at ``Rover.tick``: the share of the tick's samples
under each of its callees (and one level further), and the share of the loop's
samples in the tick and in the wait. Shares, not times: a sample is a sample
wherever the machine's load put it.

The compiled modules (``roverd.native``) are one opaque frame each to py-spy:
run with ``ROVERD_NATIVE=0`` in the environment to see inside the controller
and the path follower (the shares then are the source's, not the build's).

    python -m tools.dev.profile_loop [--seconds 20] [--rate 500] [--realtime 0]
"""

from __future__ import annotations

import argparse
import collections
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from roverd.tools.demo import fake_rover, wait_for_rover


def fold(raw: str, root: str, depth: int) -> tuple[int, collections.Counter[str]]:
    """Samples under ``root`` and their split by the next ``depth`` frames."""
    shares: collections.Counter[str] = collections.Counter()
    total = 0
    for line in raw.splitlines():
        if not line.strip():
            continue
        stack, count = line.rsplit(" ", 1)
        frames = [re.sub(r":\d+\)", ")", f) for f in stack.split(";")]
        at = next((i for i, f in enumerate(frames) if f.startswith(root + " (")), None)
        if at is None:
            continue
        total += int(count)
        shares[" > ".join(f.split(" (")[0] for f in frames[at + 1 : at + 1 + depth]) or "self"] += (
            int(count)
        )
    return total, shares


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--rate", type=int, default=500)
    parser.add_argument("--realtime", type=int, default=0)
    args = parser.parse_args()
    spy = shutil.which("py-spy") or str(Path(sys.executable).parent / "py-spy")
    if not Path(spy).exists():
        print("py-spy not found: pip install py-spy", file=sys.stderr)
        return 2
    overrides = {"log": {"enabled": True}, "loop": {"realtime_priority": args.realtime}}
    with tempfile.TemporaryDirectory() as tmp, fake_rover(overrides, "profile") as rover:
        gs = rover.gs
        wait_for_rover(gs, 20.0)
        for cmd in (
            {"type": "arm"},
            {"type": "path", "points": [[0.0, 0.0, 1.0], [300.0, 0.0, 1.0]]},
            {"type": "mode", "mode": "PATH"},
        ):
            answer = gs.send(cmd)
            if not answer.accepted:
                print(f"{cmd['type']}: refused: {answer.reason}", file=sys.stderr)
                return 1
        time.sleep(2.0)
        out = Path(tmp) / "profile.txt"
        proc = subprocess.Popen(
            [
                *(spy, "record", "-p", str(rover.daemon.pid), "-r", str(args.rate)),
                *("-d", str(round(args.seconds)), "-f", "raw", "-o", str(out), "--nonblocking"),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        end = time.monotonic() + args.seconds + 3.0
        while time.monotonic() < end and proc.poll() is None:
            gs.send({"type": "heartbeat"})
            time.sleep(0.3)
        proc.wait(timeout=30)
        status = gs.latest("status", 3.0) or {}
        raw = out.read_text() if out.exists() else ""
    loop_total, loop = fold(raw, "Daemon._loop", 1)
    tick_total, tick = fold(raw, "Rover.tick", 1)
    _, deeper = fold(raw, "Rover.tick", 2)
    print(
        f"{loop_total} samples in the loop at {args.rate} Hz over {args.seconds:.0f} s; mode "
        f"{status.get('mode')}, tick execution p50/p99/max "
        f"{status.get('loop', {}).get('exec_time_us')} us"
    )
    for name, n in loop.most_common(4):
        print(f"  {n / max(1, loop_total) * 100:5.1f}% of the loop in {name}")
    print(f"the tick ({tick_total} samples), by callee:")
    for name, n in tick.most_common(10):
        print(f"  {n / max(1, tick_total) * 100:5.1f}% {name}")
    print("one level further:")
    for name, n in deeper.most_common(12):
        if " > " in name:
            print(f"  {n / max(1, tick_total) * 100:5.1f}% {name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
