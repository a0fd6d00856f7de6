"""What every device driver shares: its codec error type, its health record and rate meter,
and the transports it is given (a driver never opens its own port: the caller passes a
:class:`~drivers.serial_link.SerialLink`, a pseudo-terminal or a test's fake, as ArduPilot's
HAL hands its drivers a UART)."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace
from typing import Protocol

#: Health states owned by the serial link; a driver may add its own (e.g. "sensor_error").
#: "starting": port open (or being opened) and no bytes yet; "ok": data flowing;
#: "stalled": port open but silent for longer than the stall timeout;
#: "disconnected": port gone, being reopened with backoff.
LINK_STATES = frozenset({"starting", "stalled", "disconnected"})


class ByteSource(Protocol):
    """Where a driver's bytes come from."""

    async def read(self) -> bytes: ...
    async def close(self) -> None: ...


class ByteLink(ByteSource, Protocol):
    """A two-way byte transport, named by its port in a driver's messages."""

    port: str

    async def write(self, data: bytes) -> None: ...


class CodecError(ValueError):
    """Bytes that do not decode, or a command that cannot be encoded.

    Every codec raises only subclasses of this; the driver task counts them and resyncs.
    """


class FramingError(CodecError):
    """Bytes discarded while looking for the start of the next line (a resync)."""


class ChecksumError(CodecError):
    """A complete frame whose checksum does not match its contents."""


@dataclass
class DriverHealth:
    """Per-driver health published beside its data (rates in Hz, times in monotonic ns)."""

    name: str
    connected: bool = False
    rate_hz: float = 0.0
    last_good_ns: int | None = None
    samples: int = 0
    checksum_errors: int = 0
    resyncs: int = 0
    dropped_frames: int = 0
    reconnects: int = 0
    state: str = "starting"
    rejected: int = 0
    rejections: dict[str, int] = field(default_factory=dict)
    last_error: str = ""

    def reject(self, reason: str, message: str) -> None:
        """Count a well-formed sample that was not usable, by ``reason``."""
        self.rejected += 1
        self.rejections[reason] = self.rejections.get(reason, 0) + 1
        self.last_error = message

    def snapshot(self) -> DriverHealth:
        """A copy to publish, unaffected by later updates."""
        return replace(self, rejections=dict(self.rejections))


class RateMeter:
    """Sample rate over a sliding time window, from the samples' monotonic timestamps."""

    def __init__(self, window_s: float = 5.0) -> None:
        if window_s <= 0:
            raise ValueError(f"rate window must be positive, got {window_s} s")
        self._window_ns = int(window_s * 1e9)
        self._times: deque[int] = deque()

    def tick(self, t_ns: int) -> float:
        """Record one sample at ``t_ns`` and return the rate in Hz over the window."""
        self._times.append(t_ns)
        while t_ns - self._times[0] > self._window_ns:
            self._times.popleft()
        span = self._times[-1] - self._times[0]
        return (len(self._times) - 1) * 1e9 / span if span > 0 else 0.0


class StallTolerantClock:
    """The time at which a periodic check judges a device silent: ``now``, but gaining at
    most two periods per check. While the process stalls, the bytes the device sent wait
    unread, so the stall is not counted against the device; the clock catches up a period
    per check once the process runs again (a silent device is then caught at most the
    stall's length later)."""

    def __init__(self, period_ns: int) -> None:
        self._step_ns = 2 * int(period_ns)
        self._judged_ns: int | None = None

    def judge(self, now_ns: int) -> int:
        """The judging time of a check made at ``now_ns``."""
        last = self._judged_ns
        self._judged_ns = now_ns if last is None else min(now_ns, last + self._step_ns)
        return self._judged_ns


def record_good_sample(health: DriverHealth, meter: RateMeter, t_ns: int) -> None:
    """Update ``health`` for one good sample received at ``t_ns``."""
    health.samples += 1
    health.last_good_ns = t_ns
    health.rate_hz = meter.tick(t_ns)
    health.state = "ok"


class LineFramer:
    """Splits a byte stream into lines, resynchronising on garbage and partial lines.

    A line ends at CR or LF (empty lines are skipped). With ``start_bytes`` a line may only
    begin with one of them: bytes outside a line are garbage, and a start byte inside a line
    means the line was cut short, so the partial line is discarded and a new one begins.
    Over-long lines are discarded whole. Each discard is reported as a :class:`FramingError`.
    """

    def __init__(self, *, start_bytes: bytes = b"", max_line: int = 256) -> None:
        self._starts = frozenset(start_bytes)
        self._max_line = max_line
        self._line = bytearray()
        self._skipping = False  # inside garbage or an over-long line, until a boundary

    def feed(self, data: bytes) -> list[bytes | FramingError]:
        """Return the complete lines (without terminators) and discards found in ``data``."""
        out: list[bytes | FramingError] = []
        line = self._line
        for byte in data:
            if byte in (0x0D, 0x0A):
                if line and not self._skipping:
                    out.append(bytes(line))
                line.clear()
                self._skipping = False
            elif byte in self._starts:
                if line and not self._skipping:
                    out.append(FramingError(f"partial line discarded: {bytes(line[:40])!r}"))
                line[:] = bytes((byte,))
                self._skipping = False
            elif self._skipping:
                continue
            elif self._starts and not line:
                out.append(FramingError(f"garbage before line start: {bytes((byte,))!r}"))
                self._skipping = True
            else:
                line.append(byte)
                if len(line) > self._max_line:
                    out.append(FramingError(f"line longer than {self._max_line} bytes discarded"))
                    line.clear()
                    self._skipping = True
        return out
