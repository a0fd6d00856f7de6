"""PNI TCM2.6 tilt-compensated compass: output-word codec, heading frame, and driver task.

Wire format (TCM2.5/2.6 user manual, "RS232 Data Output Word", 9600 8N1)::

    $C<hdg>P<pitch>R<roll>X<bx>Y<by>Z<bz>T<temp>E<err>*<cs>\\r\\n   standard word (sdo=t)
    $HCHDM,<hdg>,M*<cs>\\r\\n                                        NMEA mode (sdo=n)

Only enabled fields are present and ``E`` only when an error exists; ``<cs>`` is the XOR of
the bytes between ``$`` and ``*`` as two hex digits. Fields are split on their letter tags,
never by a float parse (``R12.8E002`` is a roll of 12.8 and error 002, not 12.8e2).
Command replies are lines starting with ``:`` (``:`` alone, ``:name=value`` or ``:E<code>``).
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import math
import re
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import reduce

from drivers.common import (
    ByteLink,
    ChecksumError,
    CodecError,
    DriverHealth,
    FramingError,
    LineFramer,
    RateMeter,
    record_good_sample,
)
from drivers.serial_link import SerialLink

BAUDRATE = 9600
MAX_WORD = 96  # the longest standard word is about 60 bytes


class Tcm2Error(CodecError):
    """A TCM2 line that does not decode."""


class Tcm2ChecksumError(Tcm2Error, ChecksumError):
    """A TCM2 word whose checksum does not match."""


class Tcm2Fault(enum.IntFlag):
    """Bits of the three-hex-digit ``E`` field (manual Table 3, plus the distortion flag)."""

    NONE = 0
    DISTORTION = 0x001  # manual's output-word example: "E001 = distortion flag raised"
    INCLINOMETER_RANGE = 0x002
    MAGNETOMETER_RANGE = 0x004
    COMMAND_INVALID = 0x010
    PARAMETER_INVALID = 0x040
    EEPROM2 = 0x400
    EEPROM1 = 0x800


#: Faults that make the sample unusable: the manual says to disregard the data.
DISCARD_FAULTS = Tcm2Fault.INCLINOMETER_RANGE | Tcm2Fault.MAGNETOMETER_RANGE


@dataclass(frozen=True)
class CompassReading:
    """One decoded output word, in the device's units (degrees, microtesla, degrees C)."""

    heading_deg: float | None
    pitch_deg: float | None = None
    roll_deg: float | None = None
    field_ut: tuple[float | None, float | None, float | None] = (None, None, None)
    temperature_c: float | None = None
    faults: Tcm2Fault = Tcm2Fault.NONE


@dataclass(frozen=True)
class CommandReply:
    """A reply to a command: the text after ``:``, and the error code of ``:E<code>``."""

    text: str
    error: Tcm2Fault | None = None


_NUMBER = re.compile(rb"-?\d{1,5}(?:\.\d{1,4})?")
_FIELD = re.compile(rb"([CPRXYZT])([^CPRXYZT]*)")
_ERROR_FIELD = re.compile(rb"E([0-9A-Fa-f]{3})\Z")
_HEX2 = re.compile(rb"[0-9A-Fa-f]{2}")
_HEX3 = re.compile(rb"[0-9A-Fa-f]{3}")
_HDM = re.compile(rb"HCHDM,(-?\d{1,3}(?:\.\d{1,4})?),M")
_REPLY = re.compile(rb":[ -~]{0,40}")


def checksum(body: bytes) -> int:
    """XOR of ``body`` (the bytes between ``$`` and ``*``)."""
    return reduce(lambda acc, b: acc ^ b, body, 0)


def decode_line(line: bytes) -> CompassReading | CommandReply:
    """Decode one line (without CR LF): an output word, an NMEA heading or a command reply."""
    if line.startswith(b":"):
        return _decode_reply(line)
    if not line.startswith(b"$"):
        raise Tcm2Error(f"not a TCM2 line: {line[:40]!r}")
    body, star, cs = line[1:].rpartition(b"*")
    if not star or not _HEX2.fullmatch(cs):
        raise Tcm2Error(f"no '*hh' checksum at the end: {line[:40]!r}")
    if checksum(body) != int(cs, 16):
        raise Tcm2ChecksumError(f"checksum {cs.decode()} != {checksum(body):02X}: {line[:40]!r}")
    if body.startswith(b"HCHDM,"):
        hdm = _HDM.fullmatch(body)
        if hdm is None:
            raise Tcm2Error(f"malformed HCHDM sentence: {line[:40]!r}")
        return CompassReading(heading_deg=_heading(hdm.group(1), line))
    return _decode_word(body, line)


def _decode_word(body: bytes, line: bytes) -> CompassReading:
    # E comes last and its hex digits may be tag letters (E00C), so it is cut off first.
    faults = Tcm2Fault.NONE
    error = _ERROR_FIELD.search(body)
    if error is not None:
        faults = Tcm2Fault(int(error.group(1), 16))
        body = body[: error.start()]
    fields: dict[bytes, bytes] = {}
    end = 0
    for match in _FIELD.finditer(body):
        if match.start() != end:
            break
        tag, value = match.groups()
        if tag in fields:
            raise Tcm2Error(f"field {tag.decode()} twice: {line[:40]!r}")
        fields[tag] = value
        end = match.end()
    if end != len(body) or not (fields or error):
        raise Tcm2Error(f"not a TCM2 output word: {line[:40]!r}")
    values = {tag: _number(value, tag, line) for tag, value in fields.items()}
    heading = values.get(b"C")
    if heading is not None and not 0.0 <= heading <= 360.0:
        raise Tcm2Error(f"heading {heading} outside 0..360 deg (units set to mils?): {line[:40]!r}")
    return CompassReading(
        heading_deg=heading,
        pitch_deg=values.get(b"P"),
        roll_deg=values.get(b"R"),
        field_ut=(values.get(b"X"), values.get(b"Y"), values.get(b"Z")),
        temperature_c=values.get(b"T"),
        faults=faults,
    )


def _number(value: bytes, tag: bytes, line: bytes) -> float:
    if not _NUMBER.fullmatch(value):
        raise Tcm2Error(f"field {tag.decode()} is not a number: {line[:40]!r}")
    return float(value)


def _heading(value: bytes, line: bytes) -> float:
    heading = float(value)
    if not 0.0 <= heading <= 360.0:
        raise Tcm2Error(f"heading {heading} outside 0..360 deg: {line[:40]!r}")
    return heading


def _decode_reply(line: bytes) -> CommandReply:
    if not _REPLY.fullmatch(line):
        raise Tcm2Error(f"malformed command reply: {line[:40]!r}")
    text = line[1:].decode("ascii")
    error = None
    if text.startswith("E") and _HEX3.fullmatch(line[2:]):
        error = Tcm2Fault(int(text[1:], 16))
    return CommandReply(text, error)


def encode_word(reading: CompassReading) -> bytes:
    """Encode a standard output word with the fields present in ``reading`` (for the twin)."""
    parts = []
    for tag, value, fmt in (
        ("C", reading.heading_deg, "{:.1f}"),
        ("P", reading.pitch_deg, "{:.1f}"),
        ("R", reading.roll_deg, "{:.1f}"),
        ("X", reading.field_ut[0], "{:.2f}"),
        ("Y", reading.field_ut[1], "{:.2f}"),
        ("Z", reading.field_ut[2], "{:.2f}"),
        ("T", reading.temperature_c, "{:.1f}"),
    ):
        if value is not None:
            parts.append(tag + fmt.format(value))
    if reading.faults:
        parts.append(f"E{int(reading.faults):03X}")
    return _sentence("".join(parts).encode("ascii"))


def encode_hdm(heading_deg: float) -> bytes:
    """Encode the NMEA-mode heading sentence ``$HCHDM,<hdg>,M*hh``."""
    return _sentence(f"HCHDM,{heading_deg:.1f},M".encode("ascii"))


def _sentence(body: bytes) -> bytes:
    return b"$" + body + b"*" + f"{checksum(body):02X}".encode() + b"\r\n"


class Tcm2Decoder:
    """Streaming decoder: feed chunks, get readings, replies and the errors met on the way."""

    def __init__(self) -> None:
        self._framer = LineFramer(start_bytes=b"$:", max_line=MAX_WORD)

    def feed(self, data: bytes) -> Iterator[CompassReading | CommandReply | CodecError]:
        """Yield what ``data`` completes; errors are yielded (not raised) so decoding goes on."""
        for item in self._framer.feed(data):
            if isinstance(item, FramingError):
                yield item
                continue
            try:
                yield decode_line(item)
            except Tcm2Error as exc:
                yield exc


@dataclass(frozen=True)
class HeadingFrame:
    """How a compass heading becomes the project's heading psi.

    The compass reports the heading of its own forward axis, clockwise from magnetic north.
    ``mounting_offset_deg``: clockwise angle from the bow to the compass's forward axis.
    ``declination_deg``: magnetic declination, east positive (true = magnetic + declination).
    ``x_axis_bearing_deg``: true bearing (clockwise from north) of the world X axis; the
    default 0 makes X north, as ARCHITECTURE's NED convention assumes.
    Then psi = radians(x_axis_bearing - (compass - mounting_offset + declination)),
    counter-clockwise from X, wrapped to [-pi, pi).
    """

    mounting_offset_deg: float = 0.0
    declination_deg: float = 0.0
    x_axis_bearing_deg: float = 0.0

    def psi(self, compass_deg: float) -> float:
        """World heading (rad, CCW from X) for a compass heading in degrees."""
        true_bow = compass_deg - self.mounting_offset_deg + self.declination_deg
        return _wrap(math.radians(self.x_axis_bearing_deg - true_bow))

    def compass_deg(self, psi: float) -> float:
        """The compass heading in [0, 360) that :meth:`psi` maps to ``psi`` (for the twin)."""
        true_bow = self.x_axis_bearing_deg - math.degrees(psi)
        return (true_bow - self.declination_deg + self.mounting_offset_deg) % 360.0


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class CompassMeasurement:
    """A good compass sample in the project's frame (radians), stamped on arrival."""

    t_ns: int
    psi: float
    heading_deg: float
    pitch: float | None
    roll: float | None
    field_ut: tuple[float | None, float | None, float | None]
    temperature_c: float | None
    distortion: bool


class Tcm2ConfigurationError(ConnectionError):
    """The compass did not acknowledge a start-up command."""


CompassSink = Callable[[CompassMeasurement, DriverHealth], None]

#: Start-up commands: halt, 8 Hz, standard output word, continuous output.
STARTUP_COMMANDS = ("h", "sp=8", "sdo=t", "go")


def serial_link(port: str, health: DriverHealth, *, stall_timeout_s: float = 0.5) -> SerialLink:
    """The compass's serial port: 9600 8N1, stalled after ``stall_timeout_s`` of silence."""
    return SerialLink(port, BAUDRATE, health=health, stall_timeout_s=stall_timeout_s)


class Tcm2Driver:
    """Driver task: configures the compass, then publishes (measurement, health) per word."""

    def __init__(
        self,
        link: ByteLink,
        publish: CompassSink,
        *,
        health: DriverHealth,
        frame: HeadingFrame | None = None,
        configure: bool = True,
        reply_timeout_s: float = 1.0,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        """``link`` is the compass's port (``serial_link``); ``health`` is the record the link
        also writes, carried across restarts of the driver."""
        self.health = health
        self.link = link
        self._publish = publish
        self._frame = frame or HeadingFrame()
        self._configure = configure
        self._reply_timeout_s = reply_timeout_s
        self._clock = clock
        self._decoder = Tcm2Decoder()
        self._rate = RateMeter(window_s=2.0)
        self._replies: asyncio.Queue[CommandReply] = asyncio.Queue()

    async def run(self) -> None:
        """Read forever; raises :class:`Tcm2ConfigurationError` if start-up is not answered."""
        reader = asyncio.create_task(self._read_forever())
        try:
            if self._configure:
                await self._send_startup()
            await reader
        finally:
            reader.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await reader
            await self.link.close()

    async def _send_startup(self) -> None:
        for command in STARTUP_COMMANDS:
            await self._command(command, wait_for_reply=command != "go")

    async def _command(self, command: str, *, wait_for_reply: bool) -> None:
        while not self._replies.empty():
            self._replies.get_nowait()
        try:
            async with asyncio.timeout(self._reply_timeout_s):
                await self.link.write(command.encode() + b"\r")
            if not wait_for_reply:
                return
            async with asyncio.timeout(self._reply_timeout_s):
                reply = await self._replies.get()
        except (TimeoutError, ConnectionError) as exc:
            detail = f": {exc}" if str(exc) else ""
            raise Tcm2ConfigurationError(
                f"{self.link.port}: TCM2 did not answer {command!r} within "
                f"{self._reply_timeout_s:g} s (check power, wiring and 9600 8N1){detail}"
            ) from None
        if reply.error is not None:
            raise Tcm2ConfigurationError(
                f"{self.link.port}: TCM2 refused {command!r}: E{int(reply.error):03X}"
            )

    async def _read_forever(self) -> None:
        while True:
            data = await self.link.read()
            t_ns = self._clock()
            for item in self._decoder.feed(data):
                self._handle(item, t_ns)

    def _handle(self, item: CompassReading | CommandReply | CodecError, t_ns: int) -> None:
        health = self.health
        if isinstance(item, CommandReply):
            self._replies.put_nowait(item)
        elif isinstance(item, FramingError):
            health.resyncs += 1
        elif isinstance(item, ChecksumError):
            health.checksum_errors += 1
            health.last_error = str(item)
        elif isinstance(item, CodecError):
            health.dropped_frames += 1
            health.last_error = str(item)
        elif item.faults & DISCARD_FAULTS:
            health.state = "sensor_error"
            health.reject("sensor_range", f"compass reports {item.faults!r}, sample discarded")
        elif item.heading_deg is None:
            health.reject("no_heading", "output word has no heading field (enable it: ec=e)")
        else:
            record_good_sample(health, self._rate, t_ns)
            measurement = self._measurement(item, item.heading_deg, t_ns)
            self._publish(measurement, health.snapshot())

    def _measurement(
        self, reading: CompassReading, heading_deg: float, t_ns: int
    ) -> CompassMeasurement:
        return CompassMeasurement(
            t_ns=t_ns,
            psi=self._frame.psi(heading_deg),
            heading_deg=heading_deg,
            pitch=None if reading.pitch_deg is None else math.radians(reading.pitch_deg),
            roll=None if reading.roll_deg is None else math.radians(reading.roll_deg),
            field_ut=reading.field_ut,
            temperature_c=reading.temperature_c,
            distortion=bool(reading.faults & Tcm2Fault.DISTORTION),
        )
