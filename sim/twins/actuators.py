"""Twins of the thruster and azimuth outputs: what the output drivers write, the plant reads.

:class:`PwmSysfsTwin` is a ``/sys/class/pwm`` tree in a directory that reacts to ``export``
like the kernel and reads back period, duty and enable; :class:`MaestroTwin` is a Pololu
Maestro on a pseudo-terminal that parses the compact protocol and answers its queries. Both
give the pulse widths they see and the (throttle, azimuth) those command.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from drivers.actuators import ActuatorCalibration
from sim.twins.pty_device import PtyDevice


@dataclass(frozen=True)
class ActuatorInputs:
    """The plant's inputs as the outputs command them."""

    throttle: float
    azimuth_rad: float


def _inputs(calibration: ActuatorCalibration, pulses: dict[int, float]) -> ActuatorInputs | None:
    if calibration.throttle_channel not in pulses or calibration.azimuth_channel not in pulses:
        return None
    return ActuatorInputs(*calibration.commanded(pulses))


HISTORY_KEPT = 10_000
"""Pulse changes a twin keeps at least (the newest; a few minutes of flight at 50 Hz)."""


class PwmSysfsTwin:
    """A PWM chip's sysfs directory: ``npwm``, ``export``, ``unexport`` and ``pwmM/`` files.

    Writing M to ``export`` creates ``pwmM/{period,duty_cycle,enable,polarity}`` (zero,
    disabled). A duty above the period, which the kernel refuses with EINVAL, is logged in
    :attr:`violations` and ignored. Polled every ``poll_s``.
    """

    def __init__(
        self,
        root: str | os.PathLike[str],
        calibration: ActuatorCalibration,
        *,
        chip: int = 0,
        npwm: int = 2,
        poll_s: float = 0.002,
    ) -> None:
        self.root = Path(root)
        self.chip_dir = self.root / f"pwmchip{chip}"
        self.calibration = calibration
        self._npwm = npwm
        self._poll_s = poll_s
        self._accepted: dict[int, tuple[int, int, bool]] = {}  # period, duty, enabled
        self.violations: list[str] = []
        self.history: list[tuple[int, dict[int, float]]] = []
        self.chip_dir.mkdir(parents=True, exist_ok=True)
        (self.chip_dir / "npwm").write_text(f"{npwm}\n")
        for name in ("export", "unexport"):
            (self.chip_dir / name).write_text("")

    def pulses_us(self) -> dict[int, float]:
        """Pulse width in microseconds of each enabled channel with a period."""
        return {
            ch: duty / 1000.0
            for ch, (period, duty, enabled) in self._accepted.items()
            if enabled and period > 0
        }

    def inputs(self) -> ActuatorInputs | None:
        """Throttle and azimuth the pulses command; None until both channels pulse."""
        return _inputs(self.calibration, self.pulses_us())

    def remove_channel(self, channel: int) -> None:
        """Make ``pwmM`` vanish (as when the PWM driver is unbound): its writes now fail."""
        shutil.rmtree(self.chip_dir / f"pwm{channel}", ignore_errors=True)
        self._accepted.pop(channel, None)

    async def run(self) -> None:
        """Poll the tree until cancelled."""
        while True:
            self.poll()
            await asyncio.sleep(self._poll_s)

    def poll(self) -> None:
        """Handle exports and unexports and read every channel once."""
        for name, action in (("export", self._export), ("unexport", self._unexport)):
            path = self.chip_dir / name
            requests = path.read_text().split()
            if requests:
                path.write_text("")  # emptied before acting, so the next request is not lost
            for request in requests:
                if request.isdigit() and int(request) < self._npwm:
                    action(int(request))
                else:
                    self.violations.append(f"{name} {request!r}: no such channel")
        before = self.pulses_us()
        for channel in list(self._accepted):
            self._read_channel(channel)
        after = self.pulses_us()
        if after != before:
            self.history.append((time.monotonic_ns(), after))
            if len(self.history) > 2 * HISTORY_KEPT:  # a soak's grew 1 MB a minute
                del self.history[:-HISTORY_KEPT]

    def _export(self, channel: int) -> None:
        final = self.chip_dir / f"pwm{channel}"
        if final.exists():
            self.violations.append(f"export {channel}: already exported (EBUSY)")
            return
        staging = self.chip_dir / f".pwm{channel}.new"
        staging.mkdir()
        for name, value in (("period", "0"), ("duty_cycle", "0"), ("enable", "0")):
            (staging / name).write_text(value + "\n")
        (staging / "polarity").write_text("normal\n")
        staging.rename(final)  # the directory appears with its files, as sysfs does
        self._accepted[channel] = (0, 0, False)

    def _unexport(self, channel: int) -> None:
        self.remove_channel(channel)

    def _read_channel(self, channel: int) -> None:
        pwm = self.chip_dir / f"pwm{channel}"
        try:
            period, duty, enable = (
                (pwm / name).read_text().strip() for name in ("period", "duty_cycle", "enable")
            )
            values = (int(period), int(duty), enable == "1")
        except (OSError, ValueError):
            return  # mid-write (truncated, not yet written) or gone: keep the last good values
        if values == self._accepted[channel]:
            return
        if values[1] > values[0]:
            message = f"pwm{channel}: duty {values[1]} ns above period {values[0]} ns"
            if not self.violations or self.violations[-1] != message:
                self.violations.append(message)
            return
        self._accepted[channel] = values


# Compact-protocol commands: data bytes after the command byte (0x9F is variable).
_SET_TARGET, _SET_SPEED, _SET_ACCELERATION = 0x84, 0x87, 0x89
_GET_POSITION, _GET_MOVING_STATE, _GET_ERRORS, _GO_HOME = 0x90, 0x93, 0xA1, 0xA2
_SET_MULTIPLE_TARGETS, _BAUD_INDICATION = 0x9F, 0xAA
_DATA_BYTES = {
    _SET_TARGET: 3,
    _SET_SPEED: 3,
    _SET_ACCELERATION: 3,
    _GET_POSITION: 1,
    _GET_MOVING_STATE: 0,
    _GET_ERRORS: 0,
    _GO_HOME: 0,
}
PROTOCOL_ERROR_BIT = 1 << 4


@dataclass(frozen=True)
class MaestroCommand:
    """One parsed command: its compact command byte, channel and 14-bit value where it has them."""

    code: int
    channel: int | None = None
    value: int | None = None


class MaestroParser:
    """The Maestro's reading of its serial input, compact protocol: never raises.

    A data byte where a command byte was due, an unknown command byte, a packet cut short by
    the next command byte, or a channel the device does not have sets the serial protocol
    error bit in :attr:`errors` (as the Maestro does) and the packet is ignored.
    """

    def __init__(self, channels: int = 6) -> None:
        self._channels = channels
        self._packet = bytearray()
        self._needed = 0
        self.errors = 0
        self.protocol_errors = 0

    def feed(self, data: bytes) -> list[MaestroCommand]:
        """Parse ``data`` and return the commands it completes."""
        commands: list[MaestroCommand] = []
        for byte in data:
            if byte & 0x80:
                if self._packet:
                    self._protocol_error()  # the previous packet was cut short
                self._start(byte, commands)
            elif not self._packet:
                self._protocol_error()
            else:
                self._packet.append(byte)
                if self._packet[0] == _SET_MULTIPLE_TARGETS and len(self._packet) == 2:
                    self._needed = 2 + 2 * byte
                if len(self._packet) - 1 == self._needed:
                    commands.extend(self._complete())
        return commands

    def _start(self, byte: int, commands: list[MaestroCommand]) -> None:
        if byte == _BAUD_INDICATION:
            return  # only meaningful in baud-detect mode; the Pololu protocol is not emulated
        if byte == _SET_MULTIPLE_TARGETS:
            self._packet = bytearray([byte])
            self._needed = 2  # count and first channel; the targets follow once count is known
        elif byte in _DATA_BYTES:
            self._packet = bytearray([byte])
            self._needed = _DATA_BYTES[byte]
            if self._needed == 0:
                commands.extend(self._complete())
        else:
            self._protocol_error()

    def _complete(self) -> list[MaestroCommand]:
        packet, self._packet = bytes(self._packet), bytearray()
        code, data = packet[0], packet[1:]
        if code == _SET_MULTIPLE_TARGETS:
            count, first = data[0], data[1]
            if count == 0 or first + count > self._channels:
                self._protocol_error()
                return []
            return [
                MaestroCommand(_SET_TARGET, first + i, data[2 + 2 * i] | data[3 + 2 * i] << 7)
                for i in range(count)
            ]
        if not data:
            return [MaestroCommand(code)]
        if data[0] >= self._channels:
            self._protocol_error()
            return []
        value = data[1] | data[2] << 7 if len(data) == 3 else None
        return [MaestroCommand(code, data[0], value)]

    def _protocol_error(self) -> None:
        self._packet = bytearray()
        self.errors |= PROTOCOL_ERROR_BIT
        self.protocol_errors += 1


class MaestroTwin:
    """A Maestro on a pseudo-terminal: follows Set Target and answers its queries.

    Targets take effect at once (no speed or acceleration limit is emulated); a target of 0
    stops the pulses on that channel, as on the device.
    """

    def __init__(
        self,
        link_path: str | os.PathLike[str],
        calibration: ActuatorCalibration,
        *,
        channels: int = 6,
    ) -> None:
        self.calibration = calibration
        self.device = PtyDevice(link_path)
        self.parser = MaestroParser(channels)
        self._home = {
            ch: round(us * 4) for ch, us in calibration.neutral_pulses().items() if ch < channels
        }
        self._targets: dict[int, int] = {}
        self.history: list[tuple[int, dict[int, float]]] = []
        self.device.plug()

    @property
    def path(self) -> str:
        """The serial port the driver opens."""
        return self.device.path

    def pulses_us(self) -> dict[int, float]:
        """Pulse width in microseconds of each channel the Maestro is pulsing."""
        return {ch: target / 4.0 for ch, target in self._targets.items() if target > 0}

    def inputs(self) -> ActuatorInputs | None:
        """Throttle and azimuth the pulses command; None until both channels pulse."""
        return _inputs(self.calibration, self.pulses_us())

    def unplug(self) -> None:
        """Pull the USB cable: the pty closes and the Maestro, unpowered, stops pulsing."""
        self.device.unplug()
        self._targets.clear()

    def plug(self) -> None:
        """Plug it back in (a fresh pty behind the same path)."""
        self.device.plug()

    async def run(self) -> None:
        """Serve the port until cancelled."""
        with contextlib.suppress(OSError):  # a write after unplug: the cable is out
            while True:
                self.apply(self.parser.feed(await self.device.receive()))

    def apply(self, commands: list[MaestroCommand]) -> None:
        """Carry out parsed commands, answering queries on the port."""
        for command in commands:
            before = self.pulses_us()
            if command.code == _SET_TARGET and command.channel is not None:
                self._targets[command.channel] = command.value or 0
            elif command.code == _GO_HOME:
                self._targets.update(self._home)
            elif command.code == _GET_POSITION and command.channel is not None:
                self._reply(self._targets.get(command.channel, 0))
            elif command.code == _GET_ERRORS:
                self._reply(self.parser.errors)
                self.parser.errors = 0
            elif command.code == _GET_MOVING_STATE:
                self.device.send(b"\x00")
            after = self.pulses_us()
            if after != before:
                self.history.append((time.monotonic_ns(), after))

    def _reply(self, word: int) -> None:
        self.device.send(word.to_bytes(2, "little"))
