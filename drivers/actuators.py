"""Thruster (ESC) and azimuth servo outputs: calibrated servo pulses on sysfs PWM or a Maestro.

Both devices take standard servo pulses (50 Hz, 1000-2000 us). The pure part maps a command
(throttle -1..1 for the reversible ESC, azimuth in radians within the servo's sweep) to pulse
widths and limits the azimuth's slew (thesis A.2.2: 95 deg/s). Two backends behind
:class:`PulseOutput` write the pulses: the Linux kernel PWM class (:class:`SysfsPwmOutput`) and
a Pololu Maestro on its compact serial protocol (:class:`MaestroOutput`). :class:`ActuatorDriver`
is the asyncio task: neutral at start, on a stale command and on any error.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from algorithms.allocation import slew_azimuth
from algorithms.model import ActuatorLimits
from drivers.common import LINK_STATES, CodecError, DriverHealth, RateMeter, record_good_sample
from drivers.serial_link import SerialLink

SERVO_PERIOD_NS = 20_000_000  # 50 Hz

MAESTRO_SET_TARGET = 0x84
MAESTRO_GET_POSITION = 0x90
MAESTRO_GET_ERRORS = 0xA1
MAESTRO_CHANNELS = 24  # the largest Maestro (Mini Maestro 24)
MAESTRO_TARGET_MAX = 0x3FFF  # 14 bits of quarter-microseconds
#: Bits of the Maestro's error register (Get Errors), from the user's guide.
MAESTRO_ERRORS = (
    "serial signal",
    "serial overrun",
    "serial buffer full",
    "serial CRC",
    "serial protocol",
    "serial timeout",
    "script stack",
    "script call stack",
    "script program counter",
)


class ActuatorError(CodecError):
    """A pulse that cannot be encoded for the device, or a device reply that does not decode."""


# --- The pure part: calibration, mapping, slew --------------------------------------------


@dataclass(frozen=True)
class ThrottleCalibration:
    """A reversible ESC: neutral pulse, the full-forward and full-reverse pulses, its deadband.

    ``deadband_us`` is the ESC's dead zone either side of neutral; any non-zero throttle is
    placed beyond it, so thrust is proportional to throttle. Swap the ends to reverse.
    """

    neutral_us: float = 1500.0
    forward_us: float = 2000.0
    reverse_us: float = 1000.0
    deadband_us: float = 25.0

    def __post_init__(self) -> None:
        lo, hi = sorted((self.forward_us, self.reverse_us))
        if not lo < self.neutral_us < hi:
            raise ValueError(
                f"throttle neutral {self.neutral_us} us must lie between the ends {lo} and {hi} us"
            )
        half_span = min(self.neutral_us - lo, hi - self.neutral_us)
        if not 0 <= self.deadband_us < half_span:
            raise ValueError(
                f"throttle deadband must be in 0..{half_span} us, got {self.deadband_us}"
            )

    def to_us(self, throttle: float) -> float:
        """Pulse width of a throttle in -1..1 (clipped)."""
        t = min(max(throttle, -1.0), 1.0)
        if t == 0.0:
            return self.neutral_us
        end = self.forward_us if t > 0 else self.reverse_us
        direction = math.copysign(1.0, end - self.neutral_us)
        start = self.neutral_us + direction * self.deadband_us
        return start + abs(t) * (end - start)

    def from_us(self, width_us: float) -> float:
        """Throttle in -1..1 that a pulse width commands (the ESC's reading of it)."""
        offset = width_us - self.neutral_us
        if abs(offset) <= self.deadband_us:
            return 0.0
        forward = (offset > 0) == (self.forward_us > self.neutral_us)
        end = self.forward_us if forward else self.reverse_us
        value = (abs(offset) - self.deadband_us) / (abs(end - self.neutral_us) - self.deadband_us)
        return math.copysign(min(value, 1.0), 1.0 if forward else -1.0)


@dataclass(frozen=True)
class AzimuthCalibration:
    """The azimuth servo: centre pulse, microseconds per degree (sign sets the sense), limits."""

    centre_us: float = 1500.0
    us_per_deg: float = 500.0 / 180.0
    max_rad: float = math.pi
    min_us: float = 1000.0
    max_us: float = 2000.0

    def __post_init__(self) -> None:
        if self.us_per_deg == 0 or not math.isfinite(self.us_per_deg):
            raise ValueError(
                f"azimuth us_per_deg must be finite and non-zero, got {self.us_per_deg}"
            )
        if not self.min_us < self.centre_us < self.max_us:
            raise ValueError(
                f"azimuth needs min < centre < max, got {self.min_us}, {self.centre_us}, "
                f"{self.max_us} us"
            )
        if not 0 < self.max_rad <= math.pi:
            raise ValueError(f"azimuth limit must be in (0, pi] rad, got {self.max_rad}")

    def clip(self, angle_rad: float) -> float:
        """The angle limited to the servo's sweep."""
        return min(max(angle_rad, -self.max_rad), self.max_rad)

    def to_us(self, angle_rad: float) -> float:
        """Pulse width of an azimuth angle (clipped to the sweep and the pulse limits)."""
        width = self.centre_us + math.degrees(self.clip(angle_rad)) * self.us_per_deg
        return min(max(width, self.min_us), self.max_us)

    def from_us(self, width_us: float) -> float:
        """Azimuth angle in radians that a pulse width commands."""
        return math.radians((width_us - self.centre_us) / self.us_per_deg)


@dataclass(frozen=True)
class ActuatorCalibration:
    """Both outputs: their calibrations, output channel numbers and the azimuth slew rate."""

    throttle: ThrottleCalibration = field(default_factory=ThrottleCalibration)
    azimuth: AzimuthCalibration = field(default_factory=AzimuthCalibration)
    throttle_channel: int = 0
    azimuth_channel: int = 1
    rate_rad_s: float = math.radians(95.0)

    def __post_init__(self) -> None:
        if self.throttle_channel == self.azimuth_channel:
            raise ValueError(f"throttle and azimuth share output channel {self.throttle_channel}")
        if not self.rate_rad_s > 0:
            raise ValueError(f"azimuth slew rate must be positive, got {self.rate_rad_s} rad/s")

    @classmethod
    def from_limits(
        cls,
        limits: ActuatorLimits,
        *,
        throttle: ThrottleCalibration | None = None,
        azimuth: AzimuthCalibration | None = None,
        throttle_channel: int = 0,
        azimuth_channel: int = 1,
    ) -> ActuatorCalibration:
        """Calibration whose azimuth sweep and slew rate are the vessel model's limits."""
        return cls(
            throttle=throttle or ThrottleCalibration(),
            azimuth=dataclasses.replace(
                azimuth or AzimuthCalibration(), max_rad=float(limits.azimuth_max_rad)
            ),
            throttle_channel=throttle_channel,
            azimuth_channel=azimuth_channel,
            rate_rad_s=float(limits.azimuth_rate_rad_s),
        )

    def pulses(self, throttle: float, azimuth_rad: float) -> dict[int, float]:
        """Pulse widths (us) by output channel for a throttle and an azimuth."""
        return {
            self.throttle_channel: self.throttle.to_us(throttle),
            self.azimuth_channel: self.azimuth.to_us(azimuth_rad),
        }

    def neutral_pulses(self) -> dict[int, float]:
        """The safe output: ESC at neutral, servo at centre."""
        return {
            self.throttle_channel: self.throttle.neutral_us,
            self.azimuth_channel: self.azimuth.centre_us,
        }

    def commanded(self, pulses_us: Mapping[int, float]) -> tuple[float, float]:
        """(throttle, azimuth rad) that the pulse widths on the two channels command."""
        return (
            self.throttle.from_us(pulses_us[self.throttle_channel]),
            self.azimuth.from_us(pulses_us[self.azimuth_channel]),
        )


# --- Backends --------------------------------------------------------------------------------


class PulseOutput(Protocol):
    """Where the pulses go. Methods raise ``OSError`` (or :class:`ActuatorError`) on failure."""

    async def open(self) -> None:
        """Prepare the outputs and set them to neutral."""

    async def set_pulses(self, pulses_us: Mapping[int, float]) -> None:
        """Set each channel's pulse width in microseconds."""

    async def neutral(self) -> None:
        """Set every channel to its neutral pulse, as far as the device allows."""

    async def check(self) -> str:
        """A description of any fault the device reports; empty when there is none."""

    async def close(self) -> None:
        """Leave the outputs at neutral and release the device."""


class SysfsPwmOutput:
    """Kernel PWM channels of one chip (``<root>/pwmchipN``), one channel per output.

    Open exports each channel (if not yet exported) and writes period, then the neutral duty,
    then enable; the duty is never above the period. Writes run in a worker thread, since a
    PWM chip behind I2C may sleep.
    """

    def __init__(
        self,
        neutral_us: Mapping[int, float],
        *,
        health: DriverHealth,
        chip: int = 0,
        root: str | os.PathLike[str] = "/sys/class/pwm",
        period_ns: int = SERVO_PERIOD_NS,
        export_timeout_s: float = 1.0,
    ) -> None:
        if not neutral_us:
            raise ValueError("sysfs PWM output needs at least one channel")
        self._chip_dir = Path(root) / f"pwmchip{chip}"
        self._period_ns = period_ns
        self._neutral = dict(neutral_us)
        for width in self._neutral.values():
            self._duty_ns(width)
        self._export_timeout_s = export_timeout_s
        self.health = health
        self._written: dict[int, int] = {}
        self._opened_before = False

    async def open(self) -> None:
        """Export, set period, neutral duty and enable on every channel."""
        try:
            await asyncio.to_thread(self._open_blocking)
        except OSError:
            self.health.connected = False
            raise
        if self._opened_before:
            self.health.reconnects += 1
        self._opened_before = True
        self.health.connected = True

    async def set_pulses(self, pulses_us: Mapping[int, float]) -> None:
        """Write the duty of each channel."""
        duties = {}
        for channel, width in pulses_us.items():
            if channel not in self._neutral:
                raise ActuatorError(f"PWM channel {channel} is not one of {sorted(self._neutral)}")
            duties[channel] = self._duty_ns(width)
        await self._write_duties(duties)

    async def neutral(self) -> None:
        """Write every channel's neutral duty, trying all before raising the first error."""
        await self._write_duties({ch: self._duty_ns(w) for ch, w in self._neutral.items()})

    async def check(self) -> str:
        """Reads back each channel: a fault if it is disabled or its duty is not ours."""
        return await asyncio.to_thread(self._check_blocking)

    async def close(self) -> None:
        """Leave the channels enabled at neutral (an ESC without pulses may beep or arm)."""
        await self.neutral()

    def _duty_ns(self, width_us: float) -> int:
        duty = round(width_us * 1000.0)
        if not 0 < duty <= self._period_ns:
            raise ActuatorError(
                f"pulse {width_us} us does not fit the PWM period {self._period_ns} ns"
            )
        return duty

    def _channel_dir(self, channel: int) -> Path:
        return self._chip_dir / f"pwm{channel}"

    def _open_blocking(self) -> None:
        if not self._chip_dir.is_dir():
            raise FileNotFoundError(f"no PWM chip at {self._chip_dir}")
        for channel, width in self._neutral.items():
            pwm = self._channel_dir(channel)
            if not (pwm / "enable").exists():
                _write_attr(self._chip_dir / "export", channel)
                self._wait_for_export(pwm)
            duty = self._duty_ns(width)
            if _read_attr(pwm / "duty_cycle") > self._period_ns:
                _write_attr(pwm / "duty_cycle", duty)  # a shorter period would be refused
            _write_attr(pwm / "period", self._period_ns)
            _write_attr(pwm / "duty_cycle", duty)
            _write_attr(pwm / "enable", 1)
            self._written[channel] = duty

    def _wait_for_export(self, pwm: Path) -> None:
        deadline = time.monotonic() + self._export_timeout_s
        while not all((pwm / name).exists() for name in ("period", "duty_cycle", "enable")):
            if time.monotonic() > deadline:
                raise TimeoutError(f"{pwm} did not appear within {self._export_timeout_s} s")
            time.sleep(0.002)

    async def _write_duties(self, duties: Mapping[int, int]) -> None:
        try:
            await asyncio.to_thread(self._write_duties_blocking, duties)
        except OSError:
            self.health.connected = False
            raise

    def _write_duties_blocking(self, duties: Mapping[int, int]) -> None:
        first_error: OSError | None = None
        for channel, duty in duties.items():
            try:
                _write_attr(self._channel_dir(channel) / "duty_cycle", duty)
                self._written[channel] = duty
            except OSError as exc:
                first_error = first_error or exc
        if first_error is not None:
            raise first_error

    def _check_blocking(self) -> str:
        faults = []
        for channel in self._neutral:
            pwm = self._channel_dir(channel)
            try:
                enabled = _read_attr(pwm / "enable")
                duty = _read_attr(pwm / "duty_cycle")
            except OSError as exc:
                faults.append(f"pwm{channel}: {exc}")
                continue
            if not enabled:
                faults.append(f"pwm{channel} is disabled")
            elif channel in self._written and duty != self._written[channel]:
                faults.append(f"pwm{channel} duty is {duty} ns, wrote {self._written[channel]}")
        return "; ".join(faults)


def _write_attr(path: Path, value: int) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_TRUNC)
    try:
        os.write(fd, f"{value}\n".encode())
    finally:
        os.close(fd)


def _read_attr(path: Path) -> int:
    text = path.read_text().strip()
    try:
        return int(text) if text else 0
    except ValueError:
        raise OSError(f"{path} holds {text[:20]!r}, not a number") from None


def encode_set_target(channel: int, width_us: float) -> bytes:
    """Maestro compact Set Target: 0x84, channel, target bits 0-6, bits 7-13 (quarter-us)."""
    if not 0 <= channel < MAESTRO_CHANNELS:
        raise ActuatorError(f"Maestro channel must be 0..{MAESTRO_CHANNELS - 1}, got {channel}")
    target = round(width_us * 4)
    if not 0 < target <= MAESTRO_TARGET_MAX:
        raise ActuatorError(f"Maestro target must be 0.25..4095.75 us, got {width_us} us")
    return bytes([MAESTRO_SET_TARGET, channel, target & 0x7F, (target >> 7) & 0x7F])


def decode_word(reply: bytes) -> int:
    """A Maestro two-byte reply (Get Position, Get Errors): low byte, then high byte."""
    if len(reply) != 2:
        raise ActuatorError(f"Maestro reply must be 2 bytes, got {len(reply)}")
    return int.from_bytes(reply, "little")


def describe_maestro_errors(bits: int) -> str:
    """The names of the error bits set in a Get Errors reply; empty when none are."""
    names = [name for i, name in enumerate(MAESTRO_ERRORS) if bits >> i & 1]
    unknown = bits >> len(MAESTRO_ERRORS)
    if unknown:
        names.append(f"unknown bits 0x{unknown << len(MAESTRO_ERRORS):04X}")
    return ", ".join(names)


class SerialPort(Protocol):
    """What :class:`MaestroOutput` needs of a :class:`SerialLink`."""

    async def read(self) -> bytes: ...
    async def write(self, data: bytes) -> None: ...
    async def close(self) -> None: ...


class MaestroOutput:
    """A Pololu Maestro in serial mode (USB dual port or UART), compact protocol."""

    def __init__(
        self, link: SerialPort, neutral_us: Mapping[int, float], *, reply_timeout_s: float = 0.2
    ) -> None:
        if not neutral_us:
            raise ValueError("Maestro output needs at least one channel")
        self._neutral_command = b"".join(encode_set_target(c, w) for c, w in neutral_us.items())
        self._channels = frozenset(neutral_us)
        self._link = link
        self._reply_timeout_s = reply_timeout_s

    async def open(self) -> None:
        """Set every channel to neutral (the link opens itself)."""
        await self.neutral()

    async def set_pulses(self, pulses_us: Mapping[int, float]) -> None:
        """Send one Set Target per channel, in one write."""
        for channel in pulses_us:
            if channel not in self._channels:
                raise ActuatorError(
                    f"Maestro channel {channel} is not one of {sorted(self._channels)}"
                )
        await self._link.write(b"".join(encode_set_target(c, w) for c, w in pulses_us.items()))

    async def neutral(self) -> None:
        """Send the neutral targets."""
        await self._link.write(self._neutral_command)

    async def check(self) -> str:
        """Get Errors (which also clears them): the names of the errors since the last check."""
        return describe_maestro_errors(await self._query(bytes([MAESTRO_GET_ERRORS])))

    async def read_position(self, channel: int) -> float:
        """Get Position: the pulse width in microseconds the Maestro is sending on ``channel``."""
        if channel not in self._channels:
            raise ActuatorError(f"Maestro channel {channel} is not one of {sorted(self._channels)}")
        return await self._query(bytes([MAESTRO_GET_POSITION, channel])) / 4.0

    async def close(self) -> None:
        """Send neutral and close the link."""
        with contextlib.suppress(ConnectionError):
            await self.neutral()
        await self._link.close()

    async def _query(self, command: bytes) -> int:
        await self._link.write(command)
        reply = b""
        try:
            async with asyncio.timeout(self._reply_timeout_s):
                while len(reply) < 2:
                    reply += await self._link.read()
        except TimeoutError:
            raise TimeoutError(
                f"Maestro did not answer 0x{command[0]:02X} within {self._reply_timeout_s} s"
            ) from None
        return decode_word(reply[:2])


def maestro_output(
    port: str,
    neutral_us: Mapping[int, float],
    *,
    health: DriverHealth,
    baudrate: int = 115_200,
    **link_options: float,
) -> MaestroOutput:
    """A Maestro on serial ``port`` (its USB command port ignores the baud rate)."""
    return MaestroOutput(SerialLink(port, baudrate, health=health, **link_options), neutral_us)


# --- The task --------------------------------------------------------------------------------


@dataclass(frozen=True)
class ActuatorOutput:
    """What was sent: the slewed command, its pulses, and whether a fresh command was followed.

    Without a fresh command the throttle is zero and the azimuth holds (or is centred, at
    start and after an error).
    """

    t_ns: int
    throttle: float
    azimuth_rad: float
    target_azimuth_rad: float
    pulses_us: Mapping[int, float]
    fresh_command: bool


ActuatorPublish = Callable[[ActuatorOutput, DriverHealth], None]


class ActuatorDriver:
    """Sends the latest command every ``period_s``, azimuth slewed at the calibration's rate.

    Neutral at start; throttle zero (azimuth held) when no command is newer than
    ``command_timeout_s``; on any output error neutral (as far as the device still listens),
    then the output is reopened with backoff and starts again from neutral. Each update is
    published with a health snapshot.
    """

    def __init__(
        self,
        output: PulseOutput,
        calibration: ActuatorCalibration,
        *,
        health: DriverHealth,
        publish: ActuatorPublish | None = None,
        period_s: float = 0.02,
        command_timeout_s: float = 0.5,
        check_period_s: float = 1.0,
        backoff_initial_s: float = 0.1,
        backoff_max_s: float = 2.0,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        if period_s <= 0 or command_timeout_s <= 0 or check_period_s <= 0:
            raise ValueError("actuator period, command timeout and check period must be positive")
        self._output = output
        self.calibration = calibration
        self.health = health
        self._publish = publish
        self._period_s = period_s
        self._timeout_ns = int(command_timeout_s * 1e9)
        self._check_period_s = check_period_s
        self._backoff = (backoff_initial_s, backoff_max_s)
        self._clock = clock
        self._meter = RateMeter(window_s=2.0)
        self._command: tuple[float, float, int] | None = None
        self._azimuth = 0.0
        self._last_step_ns: int | None = None
        self._device_fault = ""

    def command(self, throttle: float, azimuth_rad: float) -> None:
        """Set the command to follow (clipped to the limits); a non-finite value means neutral."""
        if not (math.isfinite(throttle) and math.isfinite(azimuth_rad)):
            self._command = None
            raise ValueError(f"actuator command must be finite, got {throttle}, {azimuth_rad}")
        self._command = (throttle, self.calibration.azimuth.clip(azimuth_rad), self._clock())

    async def start(self) -> ActuatorOutput:
        """Open the output at neutral."""
        await self._output.open()
        self._azimuth = 0.0
        self._last_step_ns = self._clock()
        return self._sent(self._last_step_ns, 0.0, 0.0, self.calibration.neutral_pulses(), False)

    async def step(self) -> ActuatorOutput:
        """One update: slew toward the latest fresh command and send its pulses."""
        now = self._clock()
        last = now if self._last_step_ns is None else self._last_step_ns
        dt = min((now - last) / 1e9, 2 * self._period_s)  # after a stall, no leap
        self._last_step_ns = now
        command = self._command
        stale = command is None or now - command[2] > self._timeout_ns
        if command is None or stale:
            throttle, target = 0.0, self._azimuth
        else:
            throttle, target, _ = command
        self._azimuth = float(slew_azimuth(self._azimuth, target, dt, self.calibration.rate_rad_s))
        pulses = self.calibration.pulses(throttle, self._azimuth)
        await self._output.set_pulses(pulses)
        return self._sent(now, throttle, target, pulses, not stale)

    async def run(self) -> None:
        """Update at the fixed period until cancelled; neutral on errors and on the way out."""
        backoff = self._backoff[0]
        loop = asyncio.get_running_loop()
        try:
            while True:
                try:
                    await self.start()
                    backoff = self._backoff[0]
                    next_check = loop.time() + self._check_period_s
                    deadline = loop.time()
                    while True:
                        await self.step()
                        if loop.time() >= next_check:
                            next_check += self._check_period_s
                            self._note_device_fault(await self._output.check())
                        deadline = max(deadline + self._period_s, loop.time())
                        await asyncio.sleep(deadline - loop.time())
                except (OSError, CodecError) as exc:
                    await self._fail_safe(exc)
                    await asyncio.sleep(backoff)
                    backoff = min(2 * backoff, self._backoff[1])
        finally:
            with contextlib.suppress(OSError, CodecError):
                await self._output.close()

    async def _fail_safe(self, exc: BaseException) -> None:
        self.health.last_error = f"{type(exc).__name__}: {exc}"
        if self.health.state not in LINK_STATES:
            self.health.state = "output_error"
        self._azimuth = 0.0
        with contextlib.suppress(OSError, CodecError):
            await self._output.neutral()
        if self._publish is not None:
            self._publish(
                ActuatorOutput(
                    self._clock(), 0.0, 0.0, 0.0, self.calibration.neutral_pulses(), False
                ),
                dataclasses.replace(self.health),
            )

    def _note_device_fault(self, fault: str) -> None:
        self._device_fault = fault
        if fault:
            self.health.last_error = fault

    def _sent(
        self, now: int, throttle: float, target: float, pulses: Mapping[int, float], fresh: bool
    ) -> ActuatorOutput:
        record_good_sample(self.health, self._meter, now)
        if self._device_fault:
            self.health.state = "device_fault"
        elif not fresh:
            self.health.state = "no_command"
        output = ActuatorOutput(now, throttle, self._azimuth, target, pulses, fresh)
        if self._publish is not None:
            self._publish(output, dataclasses.replace(self.health))
        return output
