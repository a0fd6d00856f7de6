"""What every device driver shares: its codec error type and its health record."""

from __future__ import annotations

from dataclasses import dataclass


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
