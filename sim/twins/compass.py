"""TCM2.6 twin: the compass's bytes, from the plant's true heading, into a pseudo-terminal.

It writes output words at the device's rate (8 Hz by default, ``sp=`` changes it), answers the
start-up commands as the manual describes (``:`` for a valid setting, ``:E<code>`` otherwise),
and can be told to go silent, raise fault flags, or ignore commands, for fault tests.
"""

from __future__ import annotations

import asyncio
import math
import os
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drivers.tcm2 import CompassReading, HeadingFrame, Tcm2Fault, encode_hdm, encode_word
from sim.twins.pty_device import PtyDevice

HORIZONTAL_FIELD_UT = 20.0
VERTICAL_FIELD_UT = -45.0


@dataclass(frozen=True)
class CompassTruth:
    """The true attitude the compass should report (radians, project frame)."""

    psi: float
    pitch: float = 0.0
    roll: float = 0.0


class CompassTwin:
    """A TCM2.6 on a pseudo-terminal: run :meth:`run` as a task, open :attr:`path` as the port."""

    def __init__(
        self,
        truth: Callable[[], CompassTruth],
        *,
        frame: HeadingFrame | None = None,
        heading_noise_deg: float = 0.0,
        tilt_noise_deg: float = 0.0,
        rate_hz: float = 8.0,
        continuous: bool = True,
        link_path: str | os.PathLike[str] | None = None,
        seed: int | None = None,
    ) -> None:
        self.truth = truth
        self.frame = frame or HeadingFrame()
        self.heading_noise_deg = heading_noise_deg
        self.tilt_noise_deg = tilt_noise_deg
        self.rate_hz = rate_hz
        self.continuous = continuous
        self.nmea = False
        self.faults = Tcm2Fault.NONE
        self.silent = False  # powered but sending nothing (a stalled stream)
        self.answers_commands = True
        self.device = PtyDevice(link_path)
        self.sent: deque[CompassReading] = deque(maxlen=10_000)
        self.commands: list[str] = []
        self._rng = np.random.default_rng(seed)

    @property
    def path(self) -> str:
        """The port the driver opens (plugged on first access)."""
        return self.device.ensure_plugged()

    async def run(self) -> None:
        """Emit words and answer commands until cancelled."""
        self.device.ensure_plugged()
        async with asyncio.TaskGroup() as group:
            group.create_task(self._emit())
            group.create_task(self._answer())

    def reading(self) -> CompassReading:
        """One noisy reading of the current truth, rounded as the device prints it."""
        truth = self.truth()
        noise = self._rng.normal(0.0, 1.0, 3) * [
            self.heading_noise_deg,
            self.tilt_noise_deg,
            self.tilt_noise_deg,
        ]
        heading = round((self.frame.compass_deg(truth.psi) + noise[0]) % 360.0, 1)
        if self.nmea:
            return CompassReading(heading_deg=heading)
        bearing = math.radians(heading)
        return CompassReading(
            heading_deg=heading,
            pitch_deg=round(math.degrees(truth.pitch) + noise[1], 1),
            roll_deg=round(math.degrees(truth.roll) + noise[2], 1),
            field_ut=(
                round(HORIZONTAL_FIELD_UT * math.cos(bearing), 2),
                round(-HORIZONTAL_FIELD_UT * math.sin(bearing), 2),
                VERTICAL_FIELD_UT,
            ),
            temperature_c=20.0,
            faults=self.faults,
        )

    def _send_reading(self) -> None:
        reading = self.reading()
        heading = reading.heading_deg
        assert heading is not None
        self.device.send(encode_hdm(heading) if self.nmea else encode_word(reading))
        self.sent.append(reading)

    async def _emit(self) -> None:
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            next_t += 1.0 / self.rate_hz
            await asyncio.sleep(max(0.0, next_t - loop.time()))
            if self.continuous and not self.silent and self.device.plugged:
                self._send_reading()

    async def _answer(self) -> None:
        pending = b""
        while True:
            pending += await self.device.receive()
            *lines, pending = pending.replace(b"\n", b"").split(b"\r")
            for line in lines:
                command = line.decode("ascii", "replace")
                self.commands.append(command)
                if self.answers_commands:
                    self._execute(command)

    def _execute(self, command: str) -> None:
        if command == "h":
            self.continuous = False
            self.device.send(b":\r\n")
        elif command == "go":
            self.continuous = True
        elif command == "s?":
            self._send_reading()
        elif command.startswith("sp="):
            value = command[3:]
            if value.isdigit() and 1 <= int(value) <= 8:
                self.rate_hz = float(value)
                self.device.send(b":\r\n")
            else:
                self.device.send(b":E040\r\n")
        elif command in ("sdo=t", "sdo=n"):
            self.nmea = command == "sdo=n"
            self.device.send(b":\r\n")
        else:
            self.device.send(b":E010\r\n")
