"""A fake Pololu Maestro: decodes commands into per-channel pulse widths.

It keeps the error register (cleared by reading it, as the device does),
answers get-position and get-errors, and emulates the serial timeout: when
no valid command arrives within ``serial_timeout_s`` it sets the timeout bit
and sends every channel to its configured home ("on startup or error")
setting, which is the hardware dead-man's switch below the daemon. No I/O,
no clock of its own: the owner passes the bytes and the time.
"""

from __future__ import annotations

from collections.abc import Mapping

from roverd.drivers.maestro import (
    GetErrors,
    GetPosition,
    GoHome,
    MaestroCommandParser,
    MaestroErrors,
    ProtocolViolation,
    SetAcceleration,
    SetMultipleTargets,
    SetSpeed,
    SetTarget,
)

N_CHANNELS = 24


class FakeMaestro:
    def __init__(
        self,
        home_quarter_us: Mapping[int, int] | None = None,
        serial_timeout_s: float | None = 0.5,
        crc: bool = False,
        device_number: int = 12,
    ) -> None:
        """``home_quarter_us``: channel -> home target (0 = pulses off); others go off."""
        self.home = {ch: 0 for ch in range(N_CHANNELS)}
        self.home.update(home_quarter_us or {})
        self.serial_timeout_s = serial_timeout_s
        self.targets = dict(self.home)
        self.speeds = dict.fromkeys(range(N_CHANNELS), 0)
        self.accelerations = dict.fromkeys(range(N_CHANNELS), 0)
        self.errors = MaestroErrors(0)
        self._parser = MaestroCommandParser(crc=crc, device_number=device_number)
        self._last_valid_s: float | None = None
        self.timed_out = False
        self.commands_received = 0

    def pulse_us(self, channel: int) -> float:
        return self.targets[channel] / 4.0

    def receive(self, data: bytes, now_s: float) -> bytes:
        """Act on the host's bytes; return the device's reply bytes."""
        reply = bytearray()
        for item in self._parser.feed(data):
            if isinstance(item, ProtocolViolation):
                self.errors |= item.error
                continue
            self.commands_received += 1
            self._last_valid_s = now_s
            self.timed_out = False
            reply += self._act(item)
        return bytes(reply)

    def _act(self, command: object) -> bytes:
        if isinstance(command, SetTarget):
            self._set(command.channel, command.quarter_us)
        elif isinstance(command, SetMultipleTargets):
            for i, target in enumerate(command.quarter_us):
                self._set(command.first_channel + i, target)
        elif isinstance(command, SetSpeed):
            self.speeds[command.channel] = command.speed
        elif isinstance(command, SetAcceleration):
            self.accelerations[command.channel] = command.acceleration
        elif isinstance(command, GetPosition):
            value = self.targets.get(command.channel, 0)
            return bytes([value & 0xFF, value >> 8])
        elif isinstance(command, GetErrors):
            value = int(self.errors)
            self.errors = MaestroErrors(0)
            return bytes([value & 0xFF, value >> 8])
        elif isinstance(command, GoHome):
            self.targets = dict(self.home)
        return b""

    def _set(self, channel: int, quarter_us: int) -> None:
        if 0 <= channel < N_CHANNELS:
            self.targets[channel] = quarter_us

    def tick(self, now_s: float) -> None:
        """Advance the device's clock: the serial timeout fires here."""
        if self.serial_timeout_s is None or self._last_valid_s is None or self.timed_out:
            return
        if now_s - self._last_valid_s > self.serial_timeout_s:
            self.timed_out = True
            self.errors |= MaestroErrors.SERIAL_TIMEOUT
            self.targets = dict(self.home)
