"""Fuzzing: the NAV420 and NAV440 decoders, and the command intake.

    python -m tools.dev.fuzz [--bytes 10000000] [--payloads 100000] [--seed 1]

- decoders: random bytes, and valid packet streams mutated (bit flips,
  dropped, duplicated and inserted bytes, truncations), fed in random chunk
  sizes; any exception escaping a decoder is counted (the decoders raise
  none of their own on input);
- commands: payloads mutated from valid requests (bytes flipped, JSON fields
  deleted, retyped, out of range, non-finite, huge) and random JSON values,
  each handled by a rover with fake devices; for every payload the intake
  refuses, the rover's state (mode, setpoints, path, adaptation, weights,
  counters other than the refusal counter) must not change.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sys
import time
from pathlib import Path
from typing import Any

import structlog

from roverd.commands import parse_command
from roverd.config import RoverConfig
from roverd.drivers.nav420 import Nav420Decoder, Nav420Status, NavSample, encode_nav_packet
from roverd.drivers.nav440 import Nav440Decoder, encode_n0_packet
from roverd.loop.rover import Rover

VALID_COMMANDS: list[dict[str, Any]] = [
    {"type": "arm"},
    {"type": "disarm"},
    {"type": "estop"},
    {"type": "reset"},
    {"type": "mode", "mode": "AUTO"},
    {"type": "drive", "speed_m_s": 1.0, "heading_rad": 0.5},
    {"type": "manual", "throttle": 0.2, "steer": -0.1},
    {"type": "adapt", "action": "reset"},
    {"type": "path", "points": [[0, 0, 1], [10, 0, 1], [10, 5, 0]]},
    {"type": "heartbeat"},
    {"type": "sysid", "manoeuvre": "throttle-steps"},
    {"type": "take"},
    {"type": "release"},
]
WEIRD: list[Any] = [
    None,
    True,
    -1,
    1e308,
    -1e308,
    float("nan"),
    float("inf"),
    "",
    "x" * 5000,
    [],
    {},
    [1] * 3000,
    "AUTO\u0000",
    2**70,
    -0.0,
]


def _sample(i: int) -> NavSample:
    return NavSample(
        0.1,
        -0.1,
        (i % 600) * 0.01,
        0.0,
        0.0,
        0.2,
        1.0,
        -0.5,
        0.0,
        -2.13,
        0.65,
        12.0,
        i & 0xFFFF,
        Nav420Status(i & 0xFFFF),
    )


def _mutate_bytes(rng: random.Random, data: bytearray) -> bytearray:
    for _ in range(rng.randint(1, 8)):
        if not data:
            break
        op = rng.random()
        i = rng.randrange(len(data))
        if op < 0.4:
            data[i] ^= 1 << rng.randrange(8)
        elif op < 0.6:
            del data[i]
        elif op < 0.8:
            data.insert(i, rng.getrandbits(8))
        else:
            data[i:i] = data[i : i + rng.randint(1, 40)]
    return data


def fuzz_decoders(total_bytes: int, seed: int) -> dict[str, int]:
    rng = random.Random(seed)
    decoders: list[Nav420Decoder | Nav440Decoder] = [Nav420Decoder(), Nav440Decoder()]
    exceptions = 0
    fed = 0
    i = 0
    while fed < total_bytes:
        if rng.random() < 0.5:
            chunk = bytearray(rng.randbytes(rng.randint(1, 4096)))
        else:
            stream = bytearray()
            for _ in range(rng.randint(1, 20)):
                i += 1
                stream += (
                    encode_nav_packet(_sample(i))
                    if rng.random() < 0.5
                    else encode_n0_packet(_sample(i))
                )
            chunk = _mutate_bytes(rng, stream)
        fed += len(chunk)
        view = bytes(chunk)
        pos = 0
        while pos < len(view):
            step = rng.randint(1, 512)
            for dec in decoders:
                try:
                    dec.decode(view[pos : pos + step])
                except Exception:
                    exceptions += 1
            pos += step
    return {
        "bytes": fed,
        "exceptions": exceptions,
        "nav420_packets": sum(decoders[0].packets.values()),
        "nav440_packets": sum(decoders[1].packets.values()),
    }


def _mutate_command(rng: random.Random) -> bytes:
    request: dict[str, Any] = {
        "schema": 1,
        "seq": rng.randint(0, 10**6),
        "command": json.loads(json.dumps(rng.choice(VALID_COMMANDS))),
    }
    for _ in range(rng.randint(1, 3)):
        target = request if rng.random() < 0.3 else request.get("command")
        if not isinstance(target, dict) or not target:
            break
        key = rng.choice(list(target))
        op = rng.random()
        if op < 0.3:
            target[key] = rng.choice(WEIRD)
        elif op < 0.45:
            del target[key]
        elif op < 0.6:
            target[rng.choice(["extra", "typ", "Type", "speed"])] = rng.choice(WEIRD)
        elif (
            op < 0.8 and isinstance(target[key], int | float) and not isinstance(target[key], bool)
        ):
            target[key] = target[key] * rng.choice([-1, 10, 1e6, math.nan])
        else:
            target[key] = str(target[key])
    text = json.dumps(request, allow_nan=True).encode()
    if rng.random() < 0.25:
        text = bytes(_mutate_bytes(rng, bytearray(text)))
    return text


def _random_json(rng: random.Random, depth: int = 0) -> Any:
    kind = rng.randrange(6 if depth < 3 else 4)
    if kind == 0:
        return rng.choice(WEIRD)
    if kind == 1:
        return rng.uniform(-1e6, 1e6)
    if kind == 2:
        return "".join(chr(rng.randint(0, 0x2FF)) for _ in range(rng.randint(0, 20)))
    if kind == 3:
        return rng.randint(-(2**40), 2**40)
    if kind == 4:
        return [_random_json(rng, depth + 1) for _ in range(rng.randint(0, 5))]
    return {
        str(_random_json(rng, depth + 1))[:20]: _random_json(rng, depth + 1)
        for _ in range(rng.randint(0, 5))
    }


def _fingerprint(rover: Rover) -> tuple[Any, ...]:
    c = rover.counters
    return (
        rover.mode,
        rover.drive_setpoint,
        rover.manual_setpoint,
        rover.manoeuvre,
        rover.path is None,
        rover.controller.adaptation_enabled,
        rover.controller.adaptation_fault,
        tuple(rover.controller.nn_speed.weights),
        tuple(rover.controller.nn_yaw.weights),
        rover.last_operator_s,
        c.commands_accepted,
        c.commands_refused,
        c.failsafes,
    )


def fuzz_commands(count: int, seed: int) -> dict[str, int]:
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    from tests.fakes import FakeLink, FakeNav, FakeServo  # noqa: PLC0415

    structlog.configure(logger_factory=structlog.ReturnLoggerFactory())  # quiet: 10^5 refusals
    rng = random.Random(seed)
    rover = Rover(
        RoverConfig.model_validate({"security": {"mode": "none"}}),
        FakeNav(),
        FakeServo(),
        FakeLink(),
    )
    rover.tick(100.0)
    for command in ({"type": "take"}, {"type": "arm"}):
        rover.handle_command(json.dumps({"command": command}).encode(), 100.0, "fuzzer")
    invalid = changed = exceptions = 0
    for k in range(count):
        payload = _mutate_command(rng) if k % 4 else json.dumps(_random_json(rng)).encode()
        if parse_command(payload).request is not None:
            continue  # a valid command may change state: not what this checks
        invalid += 1
        before = _fingerprint(rover)
        try:
            reply = rover.handle_command(payload, 100.0 + k * 1e-3, "fuzzer")
        except Exception:
            exceptions += 1
            continue
        if reply.accepted or _fingerprint(rover) != before:
            changed += 1
    return {
        "payloads": count,
        "invalid": invalid,
        "state_changes": changed,
        "exceptions": exceptions,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--bytes", type=int, default=10_000_000)
    parser.add_argument("--payloads", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    t0 = time.perf_counter()
    dec = fuzz_decoders(args.bytes, args.seed)
    t1 = time.perf_counter()
    cmd = fuzz_commands(args.payloads, args.seed)
    t2 = time.perf_counter()
    print(
        f"decoders: {dec['bytes']:,} bytes (random and mutated packet streams), "
        f"{dec['exceptions']} exceptions, {dec['nav420_packets']:,} + {dec['nav440_packets']:,} "
        f"packets decoded ({t1 - t0:.0f} s)"
    )
    print(
        f"commands: {cmd['payloads']:,} payloads, {cmd['invalid']:,} refused as invalid, "
        f"{cmd['state_changes']} state changes, {cmd['exceptions']} exceptions ({t2 - t1:.0f} s)"
    )
    return (
        0 if dec["exceptions"] == 0 and cmd["state_changes"] == 0 and cmd["exceptions"] == 0 else 1
    )


if __name__ == "__main__":
    sys.exit(main())
