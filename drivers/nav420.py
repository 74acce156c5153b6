"""Crossbow NAV420 "400-series" protocol, sans-I/O: bytes in, events out.

Framing (protocols.md section 1): ``55 55 | type (1 ASCII byte) | payload |
checksum U2``, no length byte (the size follows from the type), big-endian,
checksum = 16-bit sum of every byte after the two header bytes. The decoder
resynchronises after garbage, a dropped byte or a bad checksum without
losing the next good packet: on a bad frame it gives up one byte, not the
frame, so a packet that starts inside a corrupt one is still found.

This module does no I/O, reads no clock and logs nothing.
"""

from __future__ import annotations

import math
import struct
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Generic, TypeVar

HEADER = b"\x55\x55"
ANGLE_SCALE = 2.0 * math.pi / 65536.0  # rad per LSB
RATE_SCALE = 7.0 * math.pi / 65536.0  # rad/s per LSB
VELOCITY_SCALE = 512.0 / 65536.0  # m/s per LSB
POSITION_SCALE = 2.0 * math.pi / 4294967296.0  # rad per LSB
ALTITUDE_SCALE = 0.25  # m per LSB
ACCEL_SCALE = 20.0 / 65536.0  # g per LSB
MAG_SCALE = 2.0 / 65536.0  # gauss per LSB
TEMP_SCALE = 200.0 / 65536.0  # degC per LSB
ALTITUDE_WRAP = 65136  # raw >= this is negative: (raw - 65536) * 0.25 m

NAV_PAYLOAD = struct.Struct(">9h2i3H")  # 32 bytes
ANGLE_PAYLOAD = struct.Struct(">12hhHH")  # 30 bytes: att, rates, accel, mag, temp, time, status
# 30 bytes: accel, rates, mag, 3 temperatures, board temperature, time, status
SCALED_PAYLOAD = struct.Struct(">13hHH")
PAYLOAD_SIZES = {b"N"[0]: 32, b"A"[0]: 30, b"S"[0]: 30}
PING_REPLY = b"\x55\x55PK"


class Nav420Error(Exception):
    """An encoder was given values it cannot represent."""


_NAV420_BITS = {
    3: "turn_detected",
    4: "transmit_error",
    6: "gps_invalid",
    8: "algorithm_uninitialised",
    9: "pps_unlocked",
    10: "eeprom_corrupt",
    11: "mag_calibration_invalid",
    12: "receive_error",
}


@dataclass(frozen=True, slots=True)
class Nav420Status:
    """The built-in-test word, bit by bit (bits after protocols.md; unverified on hardware)."""

    raw: int

    @property
    def turn_detected(self) -> bool:
        return bool(self.raw & (1 << 3))

    @property
    def transmit_error(self) -> bool:
        return bool(self.raw & (1 << 4))

    @property
    def gps_invalid(self) -> bool:
        return bool(self.raw & (1 << 6))

    @property
    def algorithm_uninitialised(self) -> bool:
        return bool(self.raw & (1 << 8))

    @property
    def pps_unlocked(self) -> bool:
        return bool(self.raw & (1 << 9))

    @property
    def eeprom_corrupt(self) -> bool:
        return bool(self.raw & (1 << 10))

    @property
    def mag_calibration_invalid(self) -> bool:
        return bool(self.raw & (1 << 11))

    @property
    def receive_error(self) -> bool:
        return bool(self.raw & (1 << 12))

    @property
    def accuracy(self) -> int:
        """0 full GPS/INS, 1 low NAV / high AHRS, 2 low AHRS, 3 AHRS initialising."""
        return (self.raw >> 14) & 0x3

    def set_bits(self, mask: int = 0xFFFF) -> list[str]:
        """Names of the flags set within ``mask`` (the accuracy field is not a flag)."""
        return [name for bit, name in _NAV420_BITS.items() if self.raw & mask & (1 << bit)]

    def flags(self) -> dict[str, bool | int]:
        return {
            "turn_detected": self.turn_detected,
            "transmit_error": self.transmit_error,
            "gps_invalid": self.gps_invalid,
            "algorithm_uninitialised": self.algorithm_uninitialised,
            "pps_unlocked": self.pps_unlocked,
            "eeprom_corrupt": self.eeprom_corrupt,
            "mag_calibration_invalid": self.mag_calibration_invalid,
            "receive_error": self.receive_error,
            "accuracy": self.accuracy,
        }


_BIT_NAMES = {
    0: "masterFail",
    1: "hardwareError",
    2: "comError",
    3: "softwareError",
    8: "masterStatus",
    9: "hardwareStatus",
    10: "comStatus",
    11: "softwareStatus",
    12: "sensorStatus",
}
# softwareStatus bit 11 is the OR of the software status field under its enable mask
# (field 0x0012): bit 0 algorithmInit, bit 2 attitudeOnlyAlgorithm mean "no navigation"
SOFTWARE_STATUS_ENABLE_FIELD = 0x0012
SOFTWARE_STATUS_NO_NAVIGATION = 0b0101


@dataclass(frozen=True, slots=True)
class Nav440Status:
    """The 440 series' BITstatus word (NAV440 manual pp. 93-94)."""

    raw: int

    def _bit(self, n: int) -> bool:
        return bool(self.raw & (1 << n))

    @property
    def master_fail(self) -> bool:
        """A fatal error: the outputs cannot be trusted."""
        return self._bit(0)

    @property
    def software_error(self) -> bool:
        return self._bit(3)

    @property
    def software_status(self) -> bool:
        """An enabled software alert: algorithm initialising or attitude only (no navigation)."""
        return self._bit(11)

    @property
    def accuracy(self) -> int:
        """The 440 word has no accuracy code (bits 13-15 are reserved): always 0."""
        return 0

    def set_bits(self, mask: int = 0xFFFF) -> list[str]:
        return [name for bit, name in _BIT_NAMES.items() if self.raw & mask & (1 << bit)]

    def flags(self) -> dict[str, bool | int]:
        return {name: self._bit(bit) for bit, name in _BIT_NAMES.items()}


@dataclass(frozen=True, slots=True)
class NavSample:
    """An 'N' packet in SI units. Heading 0 = north, clockwise positive."""

    roll_rad: float
    pitch_rad: float
    heading_rad: float
    roll_rate_rad_s: float
    pitch_rate_rad_s: float
    yaw_rate_rad_s: float
    v_north_m_s: float
    v_east_m_s: float
    v_down_m_s: float
    longitude_rad: float
    latitude_rad: float
    altitude_m: float
    gps_time_ms: int  # low 16 bits of GPS time of week: wraps every 65.536 s
    status: Nav420Status | Nav440Status  # the 440 series sends its BITstatus word here

    @property
    def speed_m_s(self) -> float:
        """Horizontal velocity projected on the heading: negative when reversing."""
        return self.v_north_m_s * math.cos(self.heading_rad) + self.v_east_m_s * math.sin(
            self.heading_rad
        )


@dataclass(frozen=True, slots=True)
class AnglePacket:
    """An 'A' (angle mode) packet: raw counts scaled to SI where the scale is known."""

    roll_rad: float
    pitch_rad: float
    heading_magnetic_rad: float
    rates_rad_s: tuple[float, float, float]
    accel_g: tuple[float, float, float]
    mag_gauss: tuple[float, float, float]
    temperature_c: float
    time_ms: int
    status: Nav420Status


@dataclass(frozen=True, slots=True)
class ScaledPacket:
    """An 'S' (scaled sensors) packet."""

    accel_g: tuple[float, float, float]
    rates_rad_s: tuple[float, float, float]
    mag_gauss: tuple[float, float, float]
    temperatures_c: tuple[float, float, float]
    board_temperature_c: float
    time_ms: int
    status: Nav420Status


@dataclass(frozen=True, slots=True)
class PingReply:
    """The unit answered a ping."""


Nav420Event = NavSample | AnglePacket | ScaledPacket | PingReply
E = TypeVar("E")


def checksum16(data: bytes | bytearray | memoryview) -> int:
    return sum(data) & 0xFFFF


def decode_altitude(raw: int) -> float:
    return (raw - 65536 if raw >= ALTITUDE_WRAP else raw) * ALTITUDE_SCALE


def decode_nav_payload(payload: bytes | bytearray | memoryview, offset: int = 0) -> NavSample:
    """The 32-byte navigation payload shared by the NAV420 'N' and NAV440 'N0' packets."""
    (roll, pitch, yaw, p, q, r, vn, ve, vd, lon, lat, alt, gps_time, status) = (
        NAV_PAYLOAD.unpack_from(payload, offset)
    )
    return NavSample(
        roll * ANGLE_SCALE,
        pitch * ANGLE_SCALE,
        yaw * ANGLE_SCALE,
        p * RATE_SCALE,
        q * RATE_SCALE,
        r * RATE_SCALE,
        vn * VELOCITY_SCALE,
        ve * VELOCITY_SCALE,
        vd * VELOCITY_SCALE,
        lon * POSITION_SCALE,
        lat * POSITION_SCALE,
        decode_altitude(alt),
        gps_time,
        Nav420Status(status),
    )


def _decode_angle(payload: memoryview) -> AnglePacket:
    v = ANGLE_PAYLOAD.unpack_from(payload)
    return AnglePacket(
        v[0] * ANGLE_SCALE,
        v[1] * ANGLE_SCALE,
        v[2] * ANGLE_SCALE,
        (v[3] * RATE_SCALE, v[4] * RATE_SCALE, v[5] * RATE_SCALE),
        (v[6] * ACCEL_SCALE, v[7] * ACCEL_SCALE, v[8] * ACCEL_SCALE),
        (v[9] * MAG_SCALE, v[10] * MAG_SCALE, v[11] * MAG_SCALE),
        v[12] * TEMP_SCALE,
        v[13],
        Nav420Status(v[14]),
    )


def _decode_scaled(payload: memoryview) -> ScaledPacket:
    v = SCALED_PAYLOAD.unpack_from(payload)
    return ScaledPacket(
        (v[0] * ACCEL_SCALE, v[1] * ACCEL_SCALE, v[2] * ACCEL_SCALE),
        (v[3] * RATE_SCALE, v[4] * RATE_SCALE, v[5] * RATE_SCALE),
        (v[6] * MAG_SCALE, v[7] * MAG_SCALE, v[8] * MAG_SCALE),
        (v[9] * TEMP_SCALE, v[10] * TEMP_SCALE, v[11] * TEMP_SCALE),
        v[12] * TEMP_SCALE,
        v[13],
        Nav420Status(v[14]),
    )


_DECODERS: dict[int, Callable[[memoryview], Nav420Event]] = {
    b"N"[0]: decode_nav_payload,
    b"A"[0]: _decode_angle,
    b"S"[0]: _decode_scaled,
}
_PING_TYPE = b"P"[0]
_PING_SECOND = b"K"[0]


class HeaderSyncDecoder(ABC, Generic[E]):
    """What every 0x55 0x55 framing shares: the buffer, the counters, the resync.

    Subclasses implement :meth:`next_event`, calling :meth:`_at_header` first.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.packets: Counter[str] = Counter()
        self.checksum_errors = 0
        self.bytes_discarded = 0

    @property
    def buffered(self) -> int:
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview) -> None:
        self._buf += data

    def events(self) -> Iterator[E]:
        """Yield every complete event in the buffer; keep a partial frame for later."""
        while (event := self.next_event()) is not None:
            yield event

    def decode(self, data: bytes | bytearray | memoryview) -> list[E]:
        """Feed ``data`` and return all events now complete."""
        self.feed(data)
        return list(self.events())

    @abstractmethod
    def next_event(self) -> E | None:
        """The next complete event, or None when more bytes are needed."""

    def _discard(self, n: int) -> None:
        del self._buf[:n]
        self.bytes_discarded += n

    def _at_header(self, min_bytes: int) -> bool:
        """Drop bytes up to the next header; True when ``min_bytes`` are there from it."""
        buf = self._buf
        start = buf.find(HEADER)
        if start < 0:
            # keep a trailing 0x55: it may be the first header byte
            self._discard(len(buf) - (1 if buf.endswith(b"\x55") else 0))
            return False
        if start:
            self._discard(start)
        return len(buf) >= min_bytes


class Nav420Decoder(HeaderSyncDecoder[Nav420Event]):
    """Feed bytes with :meth:`feed`; take events with :meth:`events`.

    Counters: ``packets`` (by type letter), ``checksum_errors``,
    ``bytes_discarded`` (bytes given up while resynchronising).
    """

    MAX_BUFFER = 4096  # bytes kept while waiting for the rest of a frame

    def next_event(self) -> Nav420Event | None:
        buf = self._buf
        while True:
            if not self._at_header(3):
                return None
            kind = buf[2]
            size = PAYLOAD_SIZES.get(kind)
            if size is None:
                if kind == _PING_TYPE:
                    if len(buf) < 4:
                        return None
                    if buf[3] == _PING_SECOND:
                        del buf[:4]
                        self.packets["P"] += 1
                        return PingReply()
                self._discard(1)
                continue
            total = 3 + size + 2
            if len(buf) < total:
                if len(buf) > self.MAX_BUFFER:
                    self._discard(1)
                    continue
                return None
            view = memoryview(buf)
            try:
                expected = (buf[total - 2] << 8) | buf[total - 1]
                if checksum16(view[2 : total - 2]) != expected:
                    self.checksum_errors += 1
                    view.release()
                    self._discard(1)
                    continue
                event = _DECODERS[kind](view[3 : 3 + size])
            finally:
                view.release()
            del buf[:total]
            self.packets[chr(kind)] += 1
            return event


# -- encoders ---------------------------------------------------------------------------


def frame(kind: bytes, payload: bytes) -> bytes:
    """A 400-series frame: header, type byte(s), payload, 16-bit sum checksum."""
    body = kind + payload
    return HEADER + body + checksum16(body).to_bytes(2, "big")


def _to_counts(value: float, scale: float, bits: int, name: str) -> int:
    if not math.isfinite(value):
        raise Nav420Error(f"{name}: not a finite number")
    counts = round(value / scale)
    lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    if not lo <= counts <= hi:
        raise Nav420Error(f"{name}: {value} outside the field's range")
    return counts


def _wrap_counts(angle_rad: float, scale: float, bits: int, name: str) -> int:
    """Angles wrap: encode the equivalent angle in [-pi, pi)."""
    if not math.isfinite(angle_rad):
        raise Nav420Error(f"{name}: not a finite number")
    full = 1 << bits
    counts = round(angle_rad / scale) % full
    return counts - full if counts >= full // 2 else counts


def encode_altitude(altitude_m: float) -> int:
    if not -100.0 <= altitude_m <= 16284.0:
        raise Nav420Error(f"altitude {altitude_m} m outside -100 .. 16284 m")
    raw = round(altitude_m / ALTITUDE_SCALE)
    return raw + 65536 if raw < 0 else raw


def encode_nav_payload(sample: NavSample) -> bytes:
    s = sample
    return NAV_PAYLOAD.pack(
        _wrap_counts(s.roll_rad, ANGLE_SCALE, 16, "roll"),
        _wrap_counts(s.pitch_rad, ANGLE_SCALE, 16, "pitch"),
        _wrap_counts(s.heading_rad, ANGLE_SCALE, 16, "heading"),
        _to_counts(s.roll_rate_rad_s, RATE_SCALE, 16, "roll rate"),
        _to_counts(s.pitch_rate_rad_s, RATE_SCALE, 16, "pitch rate"),
        _to_counts(s.yaw_rate_rad_s, RATE_SCALE, 16, "yaw rate"),
        _to_counts(s.v_north_m_s, VELOCITY_SCALE, 16, "v north"),
        _to_counts(s.v_east_m_s, VELOCITY_SCALE, 16, "v east"),
        _to_counts(s.v_down_m_s, VELOCITY_SCALE, 16, "v down"),
        _wrap_counts(s.longitude_rad, POSITION_SCALE, 32, "longitude"),
        _wrap_counts(s.latitude_rad, POSITION_SCALE, 32, "latitude"),
        encode_altitude(s.altitude_m),
        s.gps_time_ms & 0xFFFF,
        s.status.raw & 0xFFFF,
    )


def encode_nav_packet(sample: NavSample) -> bytes:
    """A complete 'N' packet (37 bytes), as the unit sends it."""
    return frame(b"N", encode_nav_payload(sample))


# field ids of set/write-field commands
FIELD_RATE_DIVIDER = 0x0001
FIELD_BAUD = 0x0002
FIELD_PACKET_TYPE = 0x0003
RATE_DIVIDERS = {0: 0.0, 1: 100.0, 2: 50.0, 4: 25.0, 5: 20.0, 10: 10.0, 50: 2.0}
BAUD_CODES = {9600: 0, 19200: 1, 38400: 2, 57600: 3}


def encode_ping() -> bytes:
    """Ping has no checksum; the unit answers ``55 55 'P' 'K'``."""
    return HEADER + b"PK"


def encode_poll(packet_type: str = "N") -> bytes:
    return frame(b"GP", _packet_type_byte(packet_type))


def _packet_type_byte(packet_type: str) -> bytes:
    if packet_type not in ("N", "A", "S"):
        raise Nav420Error(f"packet type {packet_type!r}: one of N, A, S")
    return packet_type.encode()


def encode_set_fields(fields: Iterable[tuple[int, int]], *, permanent: bool = False) -> bytes:
    """Set (RAM, ``SF``) or write (EEPROM, ``WF``) fields: ``(field id, U2 value)`` pairs."""
    pairs = list(fields)
    if not 1 <= len(pairs) <= 255:
        raise Nav420Error("between 1 and 255 fields per command")
    payload = bytes([len(pairs)])
    for field_id, value in pairs:
        if not (0 <= field_id <= 0xFFFF and 0 <= value <= 0xFFFF):
            raise Nav420Error(f"field {field_id:#x} value {value}: both must fit in U2")
        payload += field_id.to_bytes(2, "big") + value.to_bytes(2, "big")
    return frame(b"WF" if permanent else b"SF", payload)


def encode_set_rate(divider: int, *, permanent: bool = False) -> bytes:
    if divider not in RATE_DIVIDERS:
        raise Nav420Error(f"rate divider {divider}: one of {sorted(RATE_DIVIDERS)}")
    return encode_set_fields([(FIELD_RATE_DIVIDER, divider)], permanent=permanent)


def encode_set_packet_type(packet_type: str, *, permanent: bool = False) -> bytes:
    value = _packet_type_byte(packet_type)[0]
    return encode_set_fields([(FIELD_PACKET_TYPE, value)], permanent=permanent)


def encode_set_baud(baud: int, *, permanent: bool = False) -> bytes:
    if baud not in BAUD_CODES:
        raise Nav420Error(f"baud {baud}: one of {sorted(BAUD_CODES)}")
    return encode_set_fields([(FIELD_BAUD, BAUD_CODES[baud])], permanent=permanent)


def divider_for_rate(rate_hz: float) -> int:
    for divider, rate in RATE_DIVIDERS.items():
        if rate == rate_hz:
            return divider
    raise Nav420Error(f"rate {rate_hz} Hz: one of {sorted(r for r in RATE_DIVIDERS.values() if r)}")
