"""Crossbow/MEMSIC 440-series framing (NAV440, AHRS440), sans-I/O.

``55 55 | type U2 (2 ASCII) | payload length U1 | payload | CRC U2``; the CRC
is CRC-16-CCITT (polynomial 0x1021) over type, length and payload, MSB first,
seeded 0x1D0F with the usual byte-wise implementation (protocols.md section 2;
check: the ping ``55 55 50 4B 00 9E F4``). The 'N0' payload is field for field
the NAV420 'N' payload, so :func:`roverd.drivers.nav420.decode_nav_payload`
serves both. 'N1' (42 bytes) follows the table of the NAV440 User Manual
(7430-0131-01 Rev. F, p. 80; offsets 0-22 as the GNAV540 manual of the same
family prints them), protocols.md section 2:

    0 roll, 2 pitch, 4 yaw (true north)    I2  2*pi/2^16 rad
    6, 8, 10 x, y, z rate (corrected)      I2  7*pi/2^16 rad/s
    12, 14, 16 x, y, z accel               I2  20/2^16 g
    18, 20, 22 north, east, down velocity  I2  512/2^16 m/s
    24 longitude, 28 latitude              I4  2*pi/2^32 rad
    32 altitude                            I2  2^14/2^16 m, shifted (-100..16284 m)
    34 x rate sensor temperature           I2  200/2^16 degC
    36 time of week (ITOW)                 U4  ms
    40 BITstatus                           U2

On a 440-series unit the last word of 'N0' and 'N1' is ``BITstatus``
(:class:`Nav440Status`), not the NAV420's status word: bits 0-3 are the error
flags, bits 8-12 the status flags (manual pp. 93-94). Both packets become a
:class:`NavSample` for the rover (:func:`nav_samples`). Other types are
framed, counted and returned raw.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from dataclasses import dataclass, replace

from roverd.drivers.nav420 import (
    ACCEL_SCALE,
    ANGLE_SCALE,
    FIELD_PACKET_TYPE,
    FIELD_RATE_DIVIDER,
    HEADER,
    POSITION_SCALE,
    RATE_DIVIDERS,
    RATE_SCALE,
    TEMP_SCALE,
    VELOCITY_SCALE,
    HeaderSyncDecoder,
    Nav420Error,
    NavSample,
    PingReply,
    _to_counts,
    _wrap_counts,
    decode_altitude,
    decode_nav_payload,
    encode_altitude,
    encode_nav_payload,
)

# the BITstatus word is defined beside the NAV420's, whose sample type holds either
from roverd.drivers.nav420 import Nav440Status as Nav440Status  # noqa: PLC0414 (re-export)

CRC_SEED = 0x1D0F
N0_SIZE = 32
# roll pitch yaw, 3 rates, 3 accels, vN vE vD (12 x I2), lon lat (2 x I4), altitude U2
# (shifted), rate-sensor temperature I2, ITOW U4, BITstatus U2: 42 bytes (module doc)
N1_PAYLOAD = struct.Struct(">12h2iHhIH")
KNOWN_LENGTHS = {b"N0": N0_SIZE, b"N1": N1_PAYLOAD.size, b"PK": 0}


def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_TABLE = _crc_table()


def crc16_ccitt(data: bytes | bytearray | memoryview, seed: int = CRC_SEED) -> int:
    crc = seed
    for byte in data:
        crc = ((crc << 8) & 0xFFFF) ^ _TABLE[(crc >> 8) ^ byte]
    return crc


@dataclass(frozen=True, slots=True)
class Nav440Raw:
    """A well-framed packet of a type this decoder does not interpret."""

    packet_type: str
    payload: bytes


@dataclass(frozen=True, slots=True)
class Nav440N1:
    roll_rad: float
    pitch_rad: float
    heading_rad: float
    rates_rad_s: tuple[float, float, float]
    accel_g: tuple[float, float, float]
    v_north_m_s: float
    v_east_m_s: float
    v_down_m_s: float
    longitude_rad: float
    latitude_rad: float
    altitude_m: float
    itow_ms: int
    status: Nav440Status
    rate_temperature_c: float = 0.0

    def nav_sample(self) -> NavSample:
        """What the rover uses; the time is ITOW's low 16 bits, as the 'N0' packet carries."""
        roll_rate, pitch_rate, yaw_rate = self.rates_rad_s
        return NavSample(
            self.roll_rad,
            self.pitch_rad,
            self.heading_rad,
            roll_rate,
            pitch_rate,
            yaw_rate,
            self.v_north_m_s,
            self.v_east_m_s,
            self.v_down_m_s,
            self.longitude_rad,
            self.latitude_rad,
            self.altitude_m,
            self.itow_ms & 0xFFFF,
            self.status,
        )


Nav440Event = NavSample | Nav440N1 | PingReply | Nav440Raw


def frame440(packet_type: bytes, payload: bytes) -> bytes:
    if len(packet_type) != 2 or len(payload) > 255:
        raise ValueError("a 440 frame has a 2-byte type and at most 255 payload bytes")
    body = packet_type + bytes([len(payload)]) + payload
    return HEADER + body + crc16_ccitt(body).to_bytes(2, "big")


def encode_ping440() -> bytes:
    return frame440(b"PK", b"")


def encode_poll440(packet_type: bytes = b"N0") -> bytes:
    """``GP``: ask for one packet of ``packet_type`` (its two ASCII bytes are the payload)."""
    if len(packet_type) != 2:
        raise Nav420Error(f"packet type {packet_type!r}: two ASCII bytes, e.g. b'N0'")
    return frame440(b"GP", packet_type)


def encode_set_fields440(fields: Iterable[tuple[int, int]], *, permanent: bool = False) -> bytes:
    """``SF`` (RAM) or ``WF`` (EEPROM): the 400-series payload (count U1, then id U2,
    value U2 pairs) in the 440 framing (length byte, CRC-16)."""
    pairs = list(fields)
    if not 1 <= len(pairs) <= 63:  # 1 + 4 n payload bytes must fit the length byte
        raise Nav420Error("between 1 and 63 fields per 440-series command")
    payload = bytearray([len(pairs)])
    for field_id, value in pairs:
        if not (0 <= field_id <= 0xFFFF and 0 <= value <= 0xFFFF):
            raise Nav420Error(f"field {field_id:#x} value {value}: both must fit in U2")
        payload += field_id.to_bytes(2, "big") + value.to_bytes(2, "big")
    return frame440(b"WF" if permanent else b"SF", bytes(payload))


def encode_configure440(divider: int, packet_type: bytes = b"N0") -> bytes:
    """The start-up sequence of the 400-series driver in 440 bytes: quiet, two polls
    (the first answer is discarded), the continuous packet type, then the rate."""
    if divider not in RATE_DIVIDERS:
        raise Nav420Error(f"rate divider {divider}: one of {sorted(RATE_DIVIDERS)}")
    type_value = int.from_bytes(packet_type, "big")
    return (
        encode_set_fields440([(FIELD_RATE_DIVIDER, 0)])
        + encode_poll440(packet_type)
        + encode_poll440(packet_type)
        + encode_set_fields440([(FIELD_PACKET_TYPE, type_value)])
        + encode_set_fields440([(FIELD_RATE_DIVIDER, divider)])
    )


def encode_n0_packet(sample: NavSample) -> bytes:
    return frame440(b"N0", encode_nav_payload(sample))


def nav_samples(events: Iterable[object]) -> list[NavSample]:
    """The navigation samples among decoded events, 'N1' packets included."""
    out = []
    for event in events:
        if isinstance(event, Nav440N1):
            out.append(event.nav_sample())
        elif isinstance(event, NavSample):
            out.append(event)
    return out


def encode_n1_payload(n1: Nav440N1) -> bytes:
    """The 42-byte 'N1' payload after the manual's table (for the fakes and the tests)."""
    return N1_PAYLOAD.pack(
        _wrap_counts(n1.roll_rad, ANGLE_SCALE, 16, "roll"),
        _wrap_counts(n1.pitch_rad, ANGLE_SCALE, 16, "pitch"),
        _wrap_counts(n1.heading_rad, ANGLE_SCALE, 16, "heading"),
        *(_to_counts(r, RATE_SCALE, 16, "rate") for r in n1.rates_rad_s),
        *(_to_counts(a, ACCEL_SCALE, 16, "accel") for a in n1.accel_g),
        _to_counts(n1.v_north_m_s, VELOCITY_SCALE, 16, "v north"),
        _to_counts(n1.v_east_m_s, VELOCITY_SCALE, 16, "v east"),
        _to_counts(n1.v_down_m_s, VELOCITY_SCALE, 16, "v down"),
        _wrap_counts(n1.longitude_rad, POSITION_SCALE, 32, "longitude"),
        _wrap_counts(n1.latitude_rad, POSITION_SCALE, 32, "latitude"),
        encode_altitude(n1.altitude_m),
        _to_counts(n1.rate_temperature_c, TEMP_SCALE, 16, "temperature"),
        n1.itow_ms & 0xFFFFFFFF,
        n1.status.raw & 0xFFFF,
    )


def _decode_n1(payload: bytes | memoryview) -> Nav440N1:
    v = N1_PAYLOAD.unpack_from(payload)
    return Nav440N1(
        v[0] * ANGLE_SCALE,
        v[1] * ANGLE_SCALE,
        v[2] * ANGLE_SCALE,
        (v[3] * RATE_SCALE, v[4] * RATE_SCALE, v[5] * RATE_SCALE),
        (v[6] * ACCEL_SCALE, v[7] * ACCEL_SCALE, v[8] * ACCEL_SCALE),
        v[9] * VELOCITY_SCALE,
        v[10] * VELOCITY_SCALE,
        v[11] * VELOCITY_SCALE,
        v[12] * POSITION_SCALE,
        v[13] * POSITION_SCALE,
        decode_altitude(v[14]),
        v[16],
        Nav440Status(v[17]),
        v[15] * TEMP_SCALE,
    )


class Nav440Decoder(HeaderSyncDecoder[Nav440Event]):
    """Same contract and counters as :class:`roverd.drivers.nav420.Nav420Decoder`."""

    def next_event(self) -> Nav440Event | None:
        buf = self._buf
        while True:
            if not self._at_header(5):
                return None
            length = buf[4]
            expected = KNOWN_LENGTHS.get(bytes(buf[2:4]))
            if expected is not None and length != expected:
                self._discard(1)  # a known type with the wrong length: a false header
                continue
            total = 5 + length + 2
            if len(buf) < total:
                # A false header can claim up to 255 bytes and so hold back real
                # packets behind it: if a complete valid frame starts further on,
                # the one we wait for was not real.
                later = self._complete_frame_after(1)
                if later < 0:
                    return None
                self._discard(later)
                continue
            if not self._crc_ok(0, total):
                self.checksum_errors += 1
                self._discard(1)
                continue
            body = bytes(buf[2 : total - 2])
            del buf[:total]
            return self._interpret(body[:2], body[3:])

    def _crc_ok(self, start: int, total: int) -> bool:
        buf = self._buf
        body = memoryview(buf)[start + 2 : start + total - 2]
        try:
            return crc16_ccitt(body) == int.from_bytes(
                buf[start + total - 2 : start + total], "big"
            )
        finally:
            body.release()

    def _complete_frame_after(self, offset: int) -> int:
        """Index of the first header at or after ``offset`` with a complete valid frame, or -1."""
        buf = self._buf
        j = buf.find(HEADER, offset)
        while j >= 0 and j + 5 <= len(buf):
            total = 5 + buf[j + 4] + 2
            if j + total <= len(buf) and self._crc_ok(j, total):
                return j
            j = buf.find(HEADER, j + 1)
        return -1

    def _interpret(self, packet_type: bytes, payload: bytes) -> Nav440Event:
        name = packet_type.decode("latin-1")
        self.packets[name] += 1
        if packet_type == b"N0" and len(payload) == N0_SIZE:
            sample = decode_nav_payload(payload)
            return replace(sample, status=Nav440Status(sample.status.raw))
        if packet_type == b"N1" and len(payload) == N1_PAYLOAD.size:
            return _decode_n1(payload)
        if packet_type == b"PK":
            return PingReply()
        return Nav440Raw(name, payload)
