"""Pololu Maestro serial protocol, sans-I/O, and the channel calibration.

Encoders for the host side (compact or Pololu protocol, optional CRC-7) and a
command parser for the device side (the fake Maestro uses it). Targets are in
quarter-microseconds; 0 means "stop sending pulses". Bytes with the top bit
set are commands; data bytes carry 7 bits (protocols.md section 3).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from enum import IntFlag, StrEnum

CMD_SET_TARGET = 0x84
CMD_SET_SPEED = 0x87
CMD_SET_ACCELERATION = 0x89
CMD_GET_POSITION = 0x90
CMD_SET_MULTIPLE = 0x9F
CMD_GET_ERRORS = 0xA1
CMD_GO_HOME = 0xA2
POLOLU_START = 0xAA
CRC7_POLY = 0x91
MAX_TARGET_QUARTER_US = 0x3FFF  # 14 bits


class MaestroError(Exception):
    """A value the protocol cannot carry."""


class MaestroErrors(IntFlag):
    """The error register (``get errors`` reply; reading clears it)."""

    SERIAL_SIGNAL = 1 << 0
    SERIAL_OVERRUN = 1 << 1
    SERIAL_RX_BUFFER_FULL = 1 << 2
    SERIAL_CRC = 1 << 3
    SERIAL_PROTOCOL = 1 << 4
    SERIAL_TIMEOUT = 1 << 5
    SCRIPT_STACK = 1 << 6
    SCRIPT_CALL_STACK = 1 << 7
    SCRIPT_PROGRAM_COUNTER = 1 << 8


class Protocol(StrEnum):
    COMPACT = "compact"
    POLOLU = "pololu"


def crc7(data: bytes | bytearray) -> int:
    """Pololu CRC-7: polynomial 0x91, LSB first, initial 0."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            if crc & 1:
                crc ^= CRC7_POLY
            crc >>= 1
    return crc


def _data14(value: int) -> bytes:
    if not 0 <= value <= MAX_TARGET_QUARTER_US:
        raise MaestroError(f"value {value} outside 0..{MAX_TARGET_QUARTER_US}")
    return bytes([value & 0x7F, (value >> 7) & 0x7F])


def _channel(ch: int) -> int:
    if not 0 <= ch <= 23:
        raise MaestroError(f"channel {ch} outside 0..23")
    return ch


@dataclass(frozen=True, slots=True)
class MaestroEncoder:
    protocol: Protocol = Protocol.COMPACT
    device_number: int = 12
    crc: bool = False

    def _wrap(self, command: int, data: bytes = b"") -> bytes:
        if self.protocol is Protocol.POLOLU:
            msg = bytes([POLOLU_START, self.device_number & 0x7F, command & 0x7F]) + data
        else:
            msg = bytes([command]) + data
        return msg + bytes([crc7(msg)]) if self.crc else msg

    def set_target(self, channel: int, quarter_us: int) -> bytes:
        return self._wrap(CMD_SET_TARGET, bytes([_channel(channel)]) + _data14(quarter_us))

    def set_multiple_targets(self, first_channel: int, quarter_us: Sequence[int]) -> bytes:
        """Mini Maestro only: consecutive channels from ``first_channel``."""
        if not quarter_us or first_channel + len(quarter_us) > 24:
            raise MaestroError("1..24 consecutive channels")
        data = bytes([len(quarter_us), _channel(first_channel)])
        data += b"".join(_data14(t) for t in quarter_us)
        return self._wrap(CMD_SET_MULTIPLE, data)

    def set_speed(self, channel: int, speed: int) -> bytes:
        return self._wrap(CMD_SET_SPEED, bytes([_channel(channel)]) + _data14(speed))

    def set_acceleration(self, channel: int, acceleration: int) -> bytes:
        return self._wrap(CMD_SET_ACCELERATION, bytes([_channel(channel)]) + _data14(acceleration))

    def get_position(self, channel: int) -> bytes:
        return self._wrap(CMD_GET_POSITION, bytes([_channel(channel)]))

    def get_errors(self) -> bytes:
        return self._wrap(CMD_GET_ERRORS)

    def go_home(self) -> bytes:
        return self._wrap(CMD_GO_HOME)


def decode_u16_reply(reply: bytes) -> int:
    """Replies to get-position and get-errors: two bytes, little-endian."""
    if len(reply) != 2:
        raise MaestroError(f"a reply has 2 bytes, got {len(reply)}")
    return reply[0] | (reply[1] << 8)


# -- device side: parse what a host sends ------------------------------------------------


@dataclass(frozen=True, slots=True)
class SetTarget:
    channel: int
    quarter_us: int


@dataclass(frozen=True, slots=True)
class SetMultipleTargets:
    first_channel: int
    quarter_us: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class SetSpeed:
    channel: int
    speed: int


@dataclass(frozen=True, slots=True)
class SetAcceleration:
    channel: int
    acceleration: int


@dataclass(frozen=True, slots=True)
class GetPosition:
    channel: int


@dataclass(frozen=True, slots=True)
class GetErrors:
    pass


@dataclass(frozen=True, slots=True)
class GoHome:
    pass


@dataclass(frozen=True, slots=True)
class ProtocolViolation:
    """Bytes the device would reject; ``error`` is the register bit it sets."""

    error: MaestroErrors


MaestroCommand = (
    SetTarget | SetMultipleTargets | SetSpeed | SetAcceleration | GetPosition | GetErrors | GoHome
)
_DATA_LENGTHS = {
    CMD_SET_TARGET: 3,
    CMD_SET_SPEED: 3,
    CMD_SET_ACCELERATION: 3,
    CMD_GET_POSITION: 1,
    CMD_GET_ERRORS: 0,
    CMD_GO_HOME: 0,
}


class MaestroCommandParser:
    """What a Maestro makes of the bytes it receives (compact and Pololu forms)."""

    def __init__(self, crc: bool = False, device_number: int = 12) -> None:
        self._crc = crc
        self._device = device_number
        self._buf = bytearray()

    def feed(self, data: bytes) -> Iterator[MaestroCommand | ProtocolViolation]:
        self._buf += data
        while (item := self._next()) is not None:
            yield item

    def _next(self) -> MaestroCommand | ProtocolViolation | None:
        buf = self._buf
        while True:
            if not buf:
                return None
            if not buf[0] & 0x80:
                del buf[0]  # a data byte where a command byte belongs
                return ProtocolViolation(MaestroErrors.SERIAL_PROTOCOL)
            pololu = buf[0] == POLOLU_START
            head = 3 if pololu else 1
            if len(buf) < head:
                return None
            command = (buf[2] | 0x80) if pololu else buf[0]
            data_len = self._data_length(command, buf, head)
            if data_len is None:
                del buf[:1]
                return ProtocolViolation(MaestroErrors.SERIAL_PROTOCOL)
            if data_len < 0:
                return None  # the count byte of set-multiple has not arrived
            total = head + data_len + (1 if self._crc else 0)
            data_end = min(len(buf), head + data_len)
            interrupted = next((i for i in range(head, data_end) if buf[i] & 0x80), None)
            if interrupted is not None:
                del buf[:interrupted]  # a command byte cut this one short: start over there
                return ProtocolViolation(MaestroErrors.SERIAL_PROTOCOL)
            if len(buf) < total:
                return None
            message = bytes(buf[:total])
            del buf[:total]
            if pololu and message[1] != self._device:
                continue  # addressed to another device on the same line
            if self._crc and crc7(message[:-1]) != message[-1]:
                return ProtocolViolation(MaestroErrors.SERIAL_CRC)
            return _build(command, message[head : head + data_len])

    @staticmethod
    def _data_length(command: int, buf: bytearray, head: int) -> int | None:
        if command == CMD_SET_MULTIPLE:
            if len(buf) < head + 1:
                return -1
            return 2 + 2 * buf[head]
        return _DATA_LENGTHS.get(command)


def _build(command: int, data: bytes) -> MaestroCommand:
    if command == CMD_SET_TARGET:
        return SetTarget(data[0], data[1] | (data[2] << 7))
    if command == CMD_SET_SPEED:
        return SetSpeed(data[0], data[1] | (data[2] << 7))
    if command == CMD_SET_ACCELERATION:
        return SetAcceleration(data[0], data[1] | (data[2] << 7))
    if command == CMD_GET_POSITION:
        return GetPosition(data[0])
    if command == CMD_GET_ERRORS:
        return GetErrors()
    if command == CMD_GO_HOME:
        return GoHome()
    count, first = data[0], data[1]
    targets = tuple(data[2 + 2 * i] | (data[3 + 2 * i] << 7) for i in range(count))
    return SetMultipleTargets(first, targets)


# -- calibration -------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ChannelCalibration:
    """Pulse widths of one channel: ``min_us <= neutral_us <= max_us``.

    For a steering channel, ``full_scale`` is the road-wheel angle [rad] at
    ``max_us`` (and minus it at ``min_us``); for a throttle it is 1.
    """

    channel: int
    min_us: float = 1000.0
    neutral_us: float = 1500.0
    max_us: float = 2000.0
    reversed: bool = False
    full_scale: float = 1.0

    def __post_init__(self) -> None:
        if not 400.0 <= self.min_us <= self.neutral_us <= self.max_us <= 3000.0:
            raise MaestroError(
                f"channel {self.channel}: need 400 <= min_us <= neutral_us <= max_us <= 3000"
            )
        if not self.full_scale > 0.0:
            raise MaestroError(f"channel {self.channel}: full_scale must be positive")

    def to_us(self, value: float) -> float:
        """Map ``value`` (throttle in [-1, 1], or an angle in rad) to a clamped pulse width."""
        if not math.isfinite(value):
            return self.neutral_us
        x = max(-1.0, min(1.0, value / self.full_scale))
        if self.reversed:
            x = -x
        span = (self.max_us - self.neutral_us) if x >= 0.0 else (self.neutral_us - self.min_us)
        return self.neutral_us + x * span

    def to_quarter_us(self, value: float) -> int:
        return round(self.to_us(value) * 4.0)

    def from_us(self, pulse_us: float) -> float:
        """The inverse of :meth:`to_us` (the fake Maestro's view of what was commanded)."""
        if pulse_us >= self.neutral_us:
            span = self.max_us - self.neutral_us
            x = 0.0 if span == 0 else (pulse_us - self.neutral_us) / span
        else:
            span = self.neutral_us - self.min_us
            x = 0.0 if span == 0 else (pulse_us - self.neutral_us) / span
        if self.reversed:
            x = -x
        return max(-1.0, min(1.0, x)) * self.full_scale
