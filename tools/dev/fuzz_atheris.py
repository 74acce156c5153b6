"""Coverage-guided fuzzing with atheris (libFuzzer), where it installs (``pip install atheris``).

    python -m tools.dev.fuzz_atheris nav420 -atheris_runs=1000000
    python -m tools.dev.fuzz_atheris command -atheris_runs=100000

Targets: ``nav420`` and ``nav440`` (any exception escaping the decoder is a
crash), ``command`` (the intake must refuse or accept without raising, and a
refused payload must leave the rover as it was).
"""

from __future__ import annotations

import sys
from typing import Any

import atheris

with atheris.instrument_imports():
    import structlog

    from roverd.commands import parse_command
    from roverd.config import RoverConfig
    from roverd.drivers.nav420 import Nav420Decoder
    from roverd.drivers.nav440 import Nav440Decoder
    from roverd.loop.rover import Rover


def _nav420(data: bytes) -> None:
    Nav420Decoder().decode(data)


def _nav440(data: bytes) -> None:
    Nav440Decoder().decode(data)


_ROVER: list[Any] = []


def _command(data: bytes) -> None:
    if not _ROVER:
        from tests.fakes import FakeLink, FakeNav, FakeServo  # noqa: PLC0415

        structlog.configure(logger_factory=structlog.ReturnLoggerFactory())
        cfg = RoverConfig.model_validate({"security": {"mode": "none"}})
        rover = Rover(cfg, FakeNav(), FakeServo(), FakeLink())
        rover.tick(100.0)
        rover.handle_command(b'{"command": {"type": "take"}}', 100.0, "fuzzer")
        _ROVER.append(rover)
    rover = _ROVER[0]
    refused = parse_command(data).request is None
    before = (rover.mode, rover.drive_setpoint, rover.manual_setpoint, rover.path is None)
    reply = rover.handle_command(data, 100.0, "fuzzer")
    if refused:
        after = (rover.mode, rover.drive_setpoint, rover.manual_setpoint, rover.path is None)
        assert not reply.accepted and after == before, "an invalid command changed state"


TARGETS = {"nav420": _nav420, "nav440": _nav440, "command": _command}


def main() -> None:
    target = sys.argv.pop(1) if len(sys.argv) > 1 and sys.argv[1] in TARGETS else "nav420"
    sys.path.insert(0, ".")
    atheris.Setup(sys.argv, TARGETS[target])
    atheris.Fuzz()


if __name__ == "__main__":
    main()
