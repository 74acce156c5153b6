"""Short versions of tools/dev/fuzz.py: the decoders and the command intake under random input."""

from __future__ import annotations

import structlog

from tools.dev.fuzz import fuzz_commands, fuzz_decoders


def test_decoders_raise_nothing_on_random_and_mutated_streams() -> None:
    result = fuzz_decoders(300_000, seed=7)
    assert result["exceptions"] == 0
    assert result["nav420_packets"] > 100 and result["nav440_packets"] > 100


def test_invalid_commands_never_change_state() -> None:
    try:
        result = fuzz_commands(3000, seed=7)
    finally:
        structlog.reset_defaults()
    assert result["invalid"] > 2000
    assert result["state_changes"] == 0 and result["exceptions"] == 0
