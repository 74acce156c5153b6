"""Reasons that carry their stable code: a failsafe's or a refusal's text and its code, made
together where the reason is made.

Each is a ``str`` (the human-readable reason, with its figures), so that everything that
logs, joins or compares reasons keeps working; the code rides along and is what goes out
beside the text (``failsafe_codes`` in telemetry and status, ``code`` in a command's reply).
The codes themselves are the enums of :mod:`roverd.messages`, published in the schemas and
tabled in ``docs/protocol.md``.
"""

from __future__ import annotations

from roverd.messages import FailsafeCode, RefusalCode


class Failsafe(str):
    """A failsafe's reason and its code; ``held``: its cause has gone, and it is kept because
    it sent the rover to the HOLD it is in."""

    code: FailsafeCode
    held: bool

    def __new__(cls, code: FailsafeCode, text: str, held: bool = False) -> Failsafe:
        obj = super().__new__(cls, text)
        obj.code = code
        obj.held = held
        return obj


class Refused(str):
    """A refusal's reason and its code."""

    code: RefusalCode

    def __new__(cls, code: RefusalCode, text: str) -> Refused:
        obj = super().__new__(cls, text)
        obj.code = code
        return obj


def failsafe_code(reason: str) -> FailsafeCode:
    """The code a failsafe reason carries; a reason made without one is a bug (raises)."""
    if isinstance(reason, Failsafe):
        return reason.code
    raise TypeError(f"failsafe reason without a code: {reason!r}")


def refusal_code(reason: str) -> RefusalCode:
    """The code a refusal carries; a refusal made without one is a bug (raises)."""
    if isinstance(reason, Refused):
        return reason.code
    raise TypeError(f"refusal without a code: {reason!r}")
