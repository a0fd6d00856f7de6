"""What every device driver shares: its codec error type, its health record and rate meter."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

#: Health states owned by the serial link; a driver may add its own (e.g. "sensor_error").
#: "starting": port open (or being opened) and no bytes yet; "ok": data flowing;
#: "stalled": port open but silent for longer than the stall timeout;
#: "disconnected": port gone, being reopened with backoff.
LINK_STATES = frozenset({"starting", "stalled", "disconnected"})


class CodecError(ValueError):
    """Bytes that do not decode, or a command that cannot be encoded.

    Every codec raises only subclasses of this; the driver task counts them and resyncs.
    """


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
    last_error: str = ""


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


def record_good_sample(health: DriverHealth, meter: RateMeter, t_ns: int) -> None:
    """Update ``health`` for one good sample received at ``t_ns``."""
    health.samples += 1
    health.last_good_ns = t_ns
    health.rate_hz = meter.tick(t_ns)
    health.state = "ok"
