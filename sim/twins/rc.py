"""Twins of the RC receiver: an SBUS receiver and a PPM capture device on pseudo-terminals.

Both send the pilot's settable sticks and switch (:class:`PilotInputs`) at the device's frame
rate, paced here since a pty has no baud timing, and can fall silent, send failsafe frames,
glitch a channel, burst garbage, or be unplugged and re-plugged.
"""

from __future__ import annotations

import abc
import asyncio
import os
from dataclasses import dataclass, replace

from drivers.rc import (
    SBUS_CHANNELS,
    RcConfig,
    SbusFrame,
    SwitchPosition,
    encode_ppm_line,
    encode_sbus_frame,
    sbus_us_to_raw,
)
from sim.twins.pty_device import PtyDevice

#: Pulse widths the transmitter's three-position switch sends.
SWITCH_WIDTHS_US = {
    SwitchPosition.LOW: 1000.0,
    SwitchPosition.MIDDLE: 1500.0,
    SwitchPosition.HIGH: 2000.0,
}


@dataclass(frozen=True)
class PilotInputs:
    """What the pilot holds: sticks in -1..1 and the mode switch."""

    throttle: float = 0.0
    azimuth: float = 0.0
    switch: SwitchPosition = SwitchPosition.LOW


class _RcTwin(abc.ABC):
    """Frame pacing, pilot state and faults shared by both receivers."""

    def __init__(
        self, link_path: str | os.PathLike[str], config: RcConfig, channels: int, period_s: float
    ) -> None:
        self.config = config
        self.period_s = period_s
        self.pilot = PilotInputs()
        self.sending = True
        self.frames_sent = 0
        self._channels = channels
        self._overrides: dict[int, float] = {}
        self.device = PtyDevice(link_path)
        self.device.plug()

    @property
    def path(self) -> str:
        """The serial port the driver opens."""
        return self.device.path

    def set(self, **changes: float | SwitchPosition) -> None:
        """Move sticks or the switch: ``set(throttle=0.5, switch=SwitchPosition.HIGH)``."""
        self.pilot = replace(self.pilot, **changes)  # type: ignore[arg-type]

    def set_width(self, channel: int, width_us: float | None) -> None:
        """Force a channel (1-based) to a width, e.g. out of range; None stops forcing it."""
        if width_us is None:
            self._overrides.pop(channel, None)
        else:
            self._overrides[channel] = width_us

    def widths_us(self) -> list[float]:
        """The width on each channel (index 0 is channel 1) for the current pilot inputs."""
        widths = [1500.0] * self._channels
        c = self.config
        widths[c.throttle_channel - 1] = c.throttle.width_us(self.pilot.throttle)
        widths[c.azimuth_channel - 1] = c.azimuth.width_us(self.pilot.azimuth)
        widths[c.mode_channel - 1] = SWITCH_WIDTHS_US[self.pilot.switch]
        for channel, width in self._overrides.items():
            widths[channel - 1] = width
        return widths

    def send_garbage(self, data: bytes) -> None:
        """Put bytes on the line between frames."""
        self.device.send(data)

    def unplug(self) -> None:
        """Pull the cable: the pty closes."""
        self.device.unplug()

    def plug(self) -> None:
        """Plug it back in (a fresh pty behind the same path)."""
        self.device.plug()

    @abc.abstractmethod
    def frame(self) -> bytes:
        """The bytes of one frame for the current state."""

    async def run(self) -> None:
        """Send a frame every ``period_s`` while :attr:`sending`, until cancelled."""
        loop = asyncio.get_running_loop()
        deadline = loop.time()
        while True:
            if self.sending and self.device.plugged:
                self.device.send(self.frame())
                self.frames_sent += 1
            deadline = max(deadline + self.period_s, loop.time())
            await asyncio.sleep(deadline - loop.time())


class SbusTwin(_RcTwin):
    """An SBUS receiver: a 25-byte frame every 14 ms (7 ms in high-speed mode)."""

    def __init__(
        self,
        link_path: str | os.PathLike[str],
        config: RcConfig,
        *,
        period_s: float = 0.014,
        end_byte: int = 0x00,
    ) -> None:
        super().__init__(link_path, config, SBUS_CHANNELS, period_s)
        self.end_byte = end_byte
        self.failsafe = False
        self.frame_lost = False

    def frame(self) -> bytes:
        """One SBUS frame with the failsafe and frame-lost flags as set."""
        raw = tuple(sbus_us_to_raw(w) for w in self.widths_us())
        sbus = SbusFrame(raw, frame_lost=self.frame_lost, failsafe=self.failsafe)
        return encode_sbus_frame(sbus, self.end_byte)


class PpmCaptureTwin(_RcTwin):
    """A PPM capture device: one line of widths per PPM frame (22.5 ms), for a 6-channel set.

    A PPM receiver has no failsafe flag; when it loses the transmitter the capture device
    falls silent (:attr:`sending` False) or sees noise (:meth:`set_width`).
    """

    def __init__(
        self,
        link_path: str | os.PathLike[str],
        config: RcConfig,
        *,
        channels: int = 6,
        period_s: float = 0.0225,
    ) -> None:
        super().__init__(link_path, config, channels, period_s)

    def frame(self) -> bytes:
        """One capture line."""
        return encode_ppm_line(self.widths_us())
