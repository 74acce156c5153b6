"""Crossbow/MEMSIC 440-series framing (NAV440, AHRS440), sans-I/O.

``55 55 | type U2 (2 ASCII) | payload length U1 | payload | CRC U2``; the CRC
is CRC-16-CCITT (polynomial 0x1021) over type, length and payload, MSB first,
seeded 0x1D0F with the usual byte-wise implementation (protocols.md section 2;
check: the ping ``55 55 50 4B 00 9E F4``). The 'N0' payload is field for field
the NAV420 'N' payload, so :func:`roverd.drivers.nav420.decode_nav_payload`
serves both. 'N1' is decoded after the NAV440 manual's table as remembered
(attitude, corrected rates, accelerations, NED velocity, GPS lon/lat/alt, rate
temperature, ITOW U4, BIT status): treat its layout as unverified until a
capture from a unit confirms it. Other types are framed, counted and returned
raw.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from roverd.drivers.nav420 import (
    ACCEL_SCALE,
    ANGLE_SCALE,
    HEADER,
    POSITION_SCALE,
    RATE_SCALE,
    VELOCITY_SCALE,
    HeaderSyncDecoder,
    Nav420Status,
    NavSample,
    PingReply,
    decode_altitude,
    decode_nav_payload,
    encode_nav_payload,
)

CRC_SEED = 0x1D0F
N0_SIZE = 32
N1_PAYLOAD = struct.Struct(">12h2ihhIH")  # 42 bytes (layout unverified, see module doc)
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
    status: Nav420Status


Nav440Event = NavSample | Nav440N1 | PingReply | Nav440Raw


def frame440(packet_type: bytes, payload: bytes) -> bytes:
    if len(packet_type) != 2 or len(payload) > 255:
        raise ValueError("a 440 frame has a 2-byte type and at most 255 payload bytes")
    body = packet_type + bytes([len(payload)]) + payload
    return HEADER + body + crc16_ccitt(body).to_bytes(2, "big")


def encode_ping440() -> bytes:
    return frame440(b"PK", b"")


def encode_n0_packet(sample: NavSample) -> bytes:
    return frame440(b"N0", encode_nav_payload(sample))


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
        decode_altitude(v[14] & 0xFFFF),
        v[16],
        Nav420Status(v[17]),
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
            return decode_nav_payload(payload)
        if packet_type == b"N1" and len(payload) == N1_PAYLOAD.size:
            return _decode_n1(payload)
        if packet_type == b"PK":
            return PingReply()
        return Nav440Raw(name, payload)
