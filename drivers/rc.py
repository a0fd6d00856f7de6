"""RC receiver: throttle and azimuth sticks and the three-position mode switch (thesis A.5).

Two wire formats decode to the same :class:`RcFrame` (pulse widths in microseconds):

* **SBUS**: 25-byte frames at 100000 baud 8E2: header ``0x0F``, 16 channels of 11 bits packed
  LSB first, a flags byte (bit 0 channel 17, bit 1 channel 18, bit 2 frame lost, bit 3
  failsafe) and an end byte that is not checked. SBUS has no checksum, so frames are found by
  the header and by the idle gap between them (:class:`SbusStreamDecoder`).
* **PPM capture**: a capture device (a microcontroller on a USB serial port, or a pty) prints
  one line per PPM frame: the channel widths in microseconds as decimal numbers separated by
  spaces or tabs, ended by LF (CR LF accepted), e.g. ``1500 1500 1000 1500 1500 1500\\n``.

:func:`interpret` turns a frame into an :class:`RcState`: sticks normalised to -1..1, the switch
decoded with hysteresis, and signal loss (silence, failsafe flag, widths out of range) as a
distinct state that the daemon's failsafe acts on. :class:`RcReceiver` is the asyncio task.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import enum
import math
import re
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

from drivers.common import (
    LINK_STATES,
    ByteSource,
    CodecError,
    DriverHealth,
    RateMeter,
    StallTolerantClock,
    record_good_sample,
)
from drivers.serial_link import SerialLink

SBUS_FRAME_LEN = 25
SBUS_HEADER = 0x0F
SBUS_CHANNELS = 16
SBUS_BAUDRATE = 100_000
SBUS_CH17 = 0x01
SBUS_CH18 = 0x02
SBUS_FRAME_LOST = 0x04
SBUS_FAILSAFE = 0x08
# Raw 172..1811 is 1000..2000 us (the convention of PX4 and ArduPilot; assumed, see DEVICES.md).
SBUS_RAW_MIN, SBUS_RAW_MAX = 172, 1811
PPM_MAX_CHANNELS = 16
PPM_MAX_LINE = 160


class SbusError(CodecError):
    """Bytes that are not an SBUS frame."""


class PpmError(CodecError):
    """A capture line that is not a list of pulse widths."""


class RcFrame(Protocol):
    """What both wire formats decode to."""

    @property
    def widths_us(self) -> tuple[float, ...]: ...
    @property
    def failsafe(self) -> bool: ...
    @property
    def frame_lost(self) -> bool: ...


def sbus_raw_to_us(raw: int) -> float:
    """Pulse width in microseconds of an SBUS channel value."""
    return 1000.0 + (raw - SBUS_RAW_MIN) * 1000.0 / (SBUS_RAW_MAX - SBUS_RAW_MIN)


def sbus_us_to_raw(width_us: float) -> int:
    """SBUS channel value of a pulse width, clipped to 11 bits."""
    raw = round(SBUS_RAW_MIN + (width_us - 1000.0) * (SBUS_RAW_MAX - SBUS_RAW_MIN) / 1000.0)
    return min(max(raw, 0), 0x7FF)


@dataclass(frozen=True)
class SbusFrame:
    """One decoded SBUS frame: raw 11-bit channels and the flags byte's bits."""

    channels: tuple[int, ...]
    ch17: bool = False
    ch18: bool = False
    frame_lost: bool = False
    failsafe: bool = False

    @property
    def widths_us(self) -> tuple[float, ...]:
        """The 16 channels as pulse widths in microseconds."""
        return tuple(sbus_raw_to_us(raw) for raw in self.channels)


def decode_sbus_frame(frame: bytes) -> SbusFrame:
    """Decode one 25-byte SBUS frame; the end byte is not checked."""
    if len(frame) != SBUS_FRAME_LEN:
        raise SbusError(f"SBUS frame must be {SBUS_FRAME_LEN} bytes, got {len(frame)}")
    if frame[0] != SBUS_HEADER:
        raise SbusError(f"SBUS header must be 0x0F, got 0x{frame[0]:02X}")
    bits = int.from_bytes(frame[1:23], "little")
    channels = tuple((bits >> (11 * i)) & 0x7FF for i in range(SBUS_CHANNELS))
    flags = frame[23]
    return SbusFrame(
        channels,
        ch17=bool(flags & SBUS_CH17),
        ch18=bool(flags & SBUS_CH18),
        frame_lost=bool(flags & SBUS_FRAME_LOST),
        failsafe=bool(flags & SBUS_FAILSAFE),
    )


def encode_sbus_frame(frame: SbusFrame, end_byte: int = 0x00) -> bytes:
    """The 25 bytes of ``frame`` (for transmitters and twins)."""
    if len(frame.channels) != SBUS_CHANNELS:
        raise SbusError(f"SBUS has {SBUS_CHANNELS} channels, got {len(frame.channels)}")
    if any(not 0 <= raw <= 0x7FF for raw in frame.channels):
        raise SbusError(f"SBUS channel values are 11 bits, got {frame.channels}")
    if not 0 <= end_byte <= 0xFF:
        raise SbusError(f"SBUS end byte must be one byte, got {end_byte}")
    bits = sum(raw << (11 * i) for i, raw in enumerate(frame.channels))
    flags = (
        SBUS_CH17 * frame.ch17
        | SBUS_CH18 * frame.ch18
        | SBUS_FRAME_LOST * frame.frame_lost
        | SBUS_FAILSAFE * frame.failsafe
    )
    return bytes([SBUS_HEADER]) + bits.to_bytes(22, "little") + bytes([flags, end_byte])


class SbusStreamDecoder:
    """Finds SBUS frames in a byte stream fed in arbitrary chunks.

    An idle line for ``gap_s`` (frames take 3 ms and come every 7 or 14 ms) marks a frame
    boundary: a chunk after a gap starts a frame, and any partial frame before it is dropped.
    Frames that follow a good frame are taken at 25-byte strides while their header is 0x0F.
    Without a boundary (garbage in the same burst) a frame is accepted where a header is
    followed by another header 25 bytes later.
    """

    def __init__(self, gap_s: float = 0.003) -> None:
        if gap_s <= 0:
            raise ValueError(f"SBUS frame gap must be positive, got {gap_s} s")
        self._gap_ns = int(gap_s * 1e9)
        self._buf = bytearray()
        self._aligned = True
        self._last_ns: int | None = None
        self.resyncs = 0
        self.dropped_frames = 0

    def feed(self, data: bytes, now_ns: int) -> list[SbusFrame]:
        """Add bytes received at ``now_ns`` and return the frames they complete."""
        if self._last_ns is not None and now_ns - self._last_ns >= self._gap_ns:
            if self._buf:
                self.dropped_frames += 1
                self._buf.clear()
            self._aligned = True
        self._last_ns = now_ns
        self._buf += data
        frames: list[SbusFrame] = []
        buf = self._buf
        while True:
            if self._aligned:
                if len(buf) < SBUS_FRAME_LEN:
                    break
                if buf[0] == SBUS_HEADER:
                    frames.append(decode_sbus_frame(bytes(buf[:SBUS_FRAME_LEN])))
                    del buf[:SBUS_FRAME_LEN]
                    continue
                self._aligned = False
                self.resyncs += 1
                del buf[:1]
            if not self._find_confirmed_header():
                break
        return frames

    def _find_confirmed_header(self) -> bool:
        """Drop bytes up to a header confirmed by the next one; False if more bytes are needed."""
        buf = self._buf
        i = buf.find(SBUS_HEADER)
        while i >= 0 and i + SBUS_FRAME_LEN < len(buf):
            if buf[i + SBUS_FRAME_LEN] == SBUS_HEADER:
                del buf[:i]
                self._aligned = True
                return True
            i = buf.find(SBUS_HEADER, i + 1)
        if i < 0:
            buf.clear()
        else:
            del buf[:i]
        return False


@dataclass(frozen=True)
class PpmFrame:
    """One line of the capture device: the channels' pulse widths in microseconds."""

    widths_us: tuple[float, ...]
    failsafe: bool = False
    frame_lost: bool = False


_WIDTH = re.compile(rb"\d{1,5}(?:\.\d{1,3})?")


def decode_ppm_line(line: bytes) -> PpmFrame:
    """Decode one capture line (without its LF) of space- or tab-separated widths."""
    fields = line.rstrip(b"\r").split()
    if not 1 <= len(fields) <= PPM_MAX_CHANNELS:
        raise PpmError(f"PPM line must hold 1..{PPM_MAX_CHANNELS} widths, got {len(fields)}")
    for f in fields:
        if not _WIDTH.fullmatch(f):
            raise PpmError(f"PPM width must be a decimal number of microseconds, got {f[:12]!r}")
    return PpmFrame(tuple(float(f) for f in fields))


def encode_ppm_line(widths_us: Sequence[float]) -> bytes:
    """The capture line of ``widths_us`` (for capture devices and twins)."""
    if not 1 <= len(widths_us) <= PPM_MAX_CHANNELS:
        raise PpmError(f"PPM line must hold 1..{PPM_MAX_CHANNELS} widths, got {len(widths_us)}")
    if any(not 0.0 <= w < 100_000.0 for w in widths_us):
        raise PpmError(f"PPM widths must be in 0..99999 us, got {list(widths_us)}")
    return " ".join(f"{w:.1f}" for w in widths_us).encode() + b"\n"


class PpmStreamDecoder:
    """Splits the capture stream into lines; skips the first (maybe partial) line and bad ones."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._synced = False
        self.resyncs = 0
        self.dropped_frames = 0

    def feed(self, data: bytes, now_ns: int = 0) -> list[PpmFrame]:
        """Add bytes and return the frames of the lines they complete (``now_ns`` unused)."""
        self._buf += data
        frames: list[PpmFrame] = []
        while True:
            end = self._buf.find(b"\n")
            if end < 0:
                if len(self._buf) > PPM_MAX_LINE:
                    self._buf.clear()
                    self._synced = False
                    self.resyncs += 1
                break
            line = bytes(self._buf[:end])
            del self._buf[: end + 1]
            if not self._synced:
                self._synced = True
                continue
            if not line.strip():
                continue
            try:
                frames.append(decode_ppm_line(line))
            except PpmError:
                self.resyncs += 1
        return frames


class SwitchPosition(enum.IntEnum):
    """The three-position switch, by pulse width: LOW is the short pulse."""

    LOW = 0
    MIDDLE = 1
    HIGH = 2


@dataclass(frozen=True)
class SwitchThresholds:
    """Widths between the switch positions, and the hysteresis either side of each."""

    low_middle_us: float = 1333.0
    middle_high_us: float = 1667.0
    hysteresis_us: float = 40.0

    def __post_init__(self) -> None:
        if not (
            self.hysteresis_us >= 0
            and self.low_middle_us + self.hysteresis_us < self.middle_high_us - self.hysteresis_us
        ):
            raise ValueError(
                f"switch thresholds need low_middle + hysteresis < middle_high - hysteresis, "
                f"got {self.low_middle_us}, {self.middle_high_us}, {self.hysteresis_us}"
            )


def decode_switch(
    width_us: float, previous: SwitchPosition | None, thresholds: SwitchThresholds
) -> SwitchPosition:
    """Switch position of ``width_us``: leaving ``previous`` needs a threshold plus hysteresis."""
    t = thresholds
    if previous is None:
        if width_us < t.low_middle_us:
            return SwitchPosition.LOW
        return SwitchPosition.MIDDLE if width_us < t.middle_high_us else SwitchPosition.HIGH
    h = t.hysteresis_us
    if width_us > t.middle_high_us + h:
        return SwitchPosition.HIGH
    if width_us < t.low_middle_us - h:
        return SwitchPosition.LOW
    if previous is SwitchPosition.HIGH and width_us >= t.middle_high_us - h:
        return SwitchPosition.HIGH
    if previous is SwitchPosition.LOW and width_us <= t.low_middle_us + h:
        return SwitchPosition.LOW
    return SwitchPosition.MIDDLE


@dataclass(frozen=True)
class StickCalibration:
    """Widths of a stick's two endpoints and its centre; the deadband is around the centre."""

    min_us: float = 1000.0
    centre_us: float = 1500.0
    max_us: float = 2000.0
    deadband_us: float = 0.0
    reversed: bool = False

    def __post_init__(self) -> None:
        if not self.min_us < self.centre_us < self.max_us:
            raise ValueError(
                f"stick needs min < centre < max, got {self.min_us}, {self.centre_us}, "
                f"{self.max_us} us"
            )
        half_span = min(self.centre_us - self.min_us, self.max_us - self.centre_us)
        if not 0 <= self.deadband_us < half_span:
            raise ValueError(
                f"stick deadband must be below both half-spans, got {self.deadband_us}"
            )

    def normalise(self, width_us: float) -> float:
        """Stick value in -1..1 of a pulse width."""
        offset = width_us - self.centre_us
        if abs(offset) <= self.deadband_us:
            return 0.0
        half_span = (self.max_us if offset > 0 else self.min_us) - self.centre_us
        value = (abs(offset) - self.deadband_us) / (abs(half_span) - self.deadband_us)
        value = math.copysign(min(value, 1.0), offset)
        return -value if self.reversed else value

    def width_us(self, value: float) -> float:
        """Pulse width of a stick value in -1..1 (the inverse of :meth:`normalise`)."""
        value = min(max(-value if self.reversed else value, -1.0), 1.0)
        if value == 0.0:
            return self.centre_us
        half_span = abs((self.max_us if value > 0 else self.min_us) - self.centre_us)
        magnitude = self.deadband_us + abs(value) * (half_span - self.deadband_us)
        return self.centre_us + math.copysign(magnitude, value)


@dataclass(frozen=True)
class RcConfig:
    """Which receiver channel (1-based) carries what, and how to read it."""

    throttle_channel: int = 3
    azimuth_channel: int = 1
    mode_channel: int = 5
    throttle: StickCalibration = field(default_factory=StickCalibration)
    azimuth: StickCalibration = field(default_factory=StickCalibration)
    switch: SwitchThresholds = field(default_factory=SwitchThresholds)
    valid_min_us: float = 800.0
    valid_max_us: float = 2200.0
    timeout_s: float = 0.25

    def __post_init__(self) -> None:
        channels = (self.throttle_channel, self.azimuth_channel, self.mode_channel)
        if any(not 1 <= c <= PPM_MAX_CHANNELS for c in channels):
            raise ValueError(f"RC channels are 1..{PPM_MAX_CHANNELS}, got {channels}")
        if not self.valid_min_us < self.valid_max_us or self.timeout_s <= 0:
            raise ValueError("RC config needs valid_min_us < valid_max_us and timeout_s > 0")


class RcLoss(enum.Enum):
    """Why the RC signal cannot be trusted."""

    NO_SIGNAL = "no frame received yet"
    TIMEOUT = "no frames for the timeout"
    FAILSAFE = "receiver reports failsafe"
    OUT_OF_RANGE = "pulse width missing or out of range"


@dataclass(frozen=True)
class RcState:
    """The pilot's inputs, or why there are none (sticks zero and no switch while lost)."""

    t_ns: int
    loss: RcLoss | None
    throttle: float = 0.0
    azimuth: float = 0.0
    switch: SwitchPosition | None = None
    widths_us: tuple[float, ...] = ()
    detail: str = ""

    @property
    def signal_ok(self) -> bool:
        """Whether the sticks and switch may be obeyed."""
        return self.loss is None

    @property
    def lost(self) -> bool:
        """Whether the signal is lost (the failsafe's trigger)."""
        return self.loss is not None

    @property
    def reason(self) -> str:
        """One line saying why the signal is lost; empty when it is not."""
        if self.loss is None:
            return ""
        return f"{self.loss.value}: {self.detail}" if self.detail else self.loss.value


def interpret(
    frame: RcFrame, config: RcConfig, previous_switch: SwitchPosition | None, t_ns: int
) -> RcState:
    """The RC state a frame says: lost on failsafe or on any needed width out of range."""
    widths = tuple(frame.widths_us)
    if frame.failsafe:
        return RcState(t_ns, RcLoss.FAILSAFE, widths_us=widths)
    needed = {
        "throttle": config.throttle_channel,
        "azimuth": config.azimuth_channel,
        "mode": config.mode_channel,
    }
    for name, channel in needed.items():
        if channel > len(widths):
            return RcState(t_ns, RcLoss.OUT_OF_RANGE, widths_us=widths, detail=f"no {name} channel")
        w = widths[channel - 1]
        if not config.valid_min_us <= w <= config.valid_max_us:
            detail = f"{name} channel {channel} at {w:.0f} us"
            return RcState(t_ns, RcLoss.OUT_OF_RANGE, widths_us=widths, detail=detail)
    return RcState(
        t_ns,
        None,
        throttle=config.throttle.normalise(widths[config.throttle_channel - 1]),
        azimuth=config.azimuth.normalise(widths[config.azimuth_channel - 1]),
        switch=decode_switch(widths[config.mode_channel - 1], previous_switch, config.switch),
        widths_us=widths,
    )


class RcDecoder(Protocol):
    """A stream decoder of either wire format."""

    resyncs: int
    dropped_frames: int

    def feed(self, data: bytes, now_ns: int) -> Sequence[RcFrame]: ...


RcPublish = Callable[[RcState, DriverHealth], None]


class RcReceiver:
    """The receiver task: decodes frames, publishes (state, health), and declares silence lost.

    ``publish`` is called for every frame and, while no good frame arrives within
    ``config.timeout_s``, every half timeout with a lost state. The health published is a
    snapshot; ``health`` itself is shared with the link. ``clock`` gives the time in ns and
    ``sleep`` sleeps seconds of it (default: the monotonic clock and the loop's timers), so
    the silence checks run on the clock that stamps the frames.
    """

    def __init__(
        self,
        source: ByteSource,
        decoder: RcDecoder,
        config: RcConfig,
        *,
        health: DriverHealth,
        publish: RcPublish,
        clock: Callable[[], int] = time.monotonic_ns,
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
    ) -> None:
        self._source = source
        self._decoder = decoder
        self._config = config
        self.health = health
        self._publish = publish
        self._clock = clock
        self._sleep = sleep
        self._meter = RateMeter(window_s=2.0)
        self._counted = (0, 0)
        self.state = RcState(clock(), RcLoss.NO_SIGNAL)

    async def run(self) -> None:
        """Read, decode and publish until cancelled; closes the source on the way out."""
        try:
            async with asyncio.TaskGroup() as group:
                group.create_task(self._watch_silence())
                await self._read_forever()
        finally:
            with contextlib.suppress(ConnectionError):
                await self._source.close()

    async def _read_forever(self) -> None:
        while True:
            data = await self._source.read()
            now = self._clock()
            frames = self._decoder.feed(data, now)
            self._count_decoder_errors()
            for frame in frames:
                self._on_frame(frame, now)

    def _on_frame(self, frame: RcFrame, now: int) -> None:
        if frame.frame_lost:
            self.health.dropped_frames += 1
        state = interpret(frame, self._config, self.state.switch, now)
        if state.signal_ok:
            record_good_sample(self.health, self._meter, now)
        else:
            self.health.state = "signal_lost"
            self.health.last_error = state.reason
        self._set(state)

    async def _watch_silence(self) -> None:
        timeout_ns = int(self._config.timeout_s * 1e9)
        judging = StallTolerantClock(timeout_ns // 2)
        judging.judge(self._clock())
        while True:
            await self._sleep(self._config.timeout_s / 2)
            now = self._clock()
            judged = judging.judge(now)  # a stall of this process is not silence
            last = self.health.last_good_ns
            silent = last is None or judged - last > timeout_ns
            if silent and self.state.loss in (None, RcLoss.TIMEOUT, RcLoss.NO_SIGNAL):
                loss = RcLoss.NO_SIGNAL if last is None else RcLoss.TIMEOUT
                detail = "" if last is None else f"last good frame {(now - last) / 1e9:.2f} s ago"
                self.health.rate_hz = 0.0
                if self.health.state not in LINK_STATES:  # "disconnected" says more
                    self.health.state = "signal_lost"
                    self.health.last_error = loss.value
                self._set(RcState(now, loss, detail=detail))

    def _count_decoder_errors(self) -> None:
        resyncs, dropped = self._decoder.resyncs, self._decoder.dropped_frames
        self.health.resyncs += resyncs - self._counted[0]
        self.health.dropped_frames += dropped - self._counted[1]
        self._counted = (resyncs, dropped)

    def _set(self, state: RcState) -> None:
        self.state = state
        self._publish(state, dataclasses.replace(self.health))


PROTOCOLS = ("sbus", "ppm")
PPM_BAUDRATE = 115_200


def serial_link(port: str, protocol: str, health: DriverHealth,
                **link_options: float) -> SerialLink:
    """The receiver's serial port: SBUS at 100000 baud 8E2 (an inverter is needed on most
    UARTs), or a PPM capture device's 115200 8N1."""
    if protocol == "sbus":
        return SerialLink(port, SBUS_BAUDRATE, health=health, parity="E", stopbits=2,
                          **link_options)
    return SerialLink(port, PPM_BAUDRATE, health=health, **link_options)


def stream_decoder(protocol: str) -> RcDecoder:
    """The stream decoder of ``protocol`` (one of :data:`PROTOCOLS`)."""
    return SbusStreamDecoder() if protocol == "sbus" else PpmStreamDecoder()
