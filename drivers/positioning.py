"""Hexamite HX900 ultrasonic positioning: range-line grammar, two-circle fix, driver task.

Two onshore pilots a known baseline apart time the flight of a 40 kHz ping to the onboard
beacons; their lines reach the vessel over a transparent 9600-baud radio modem (9XStream) at
about 1.75 Hz. The HX900's serial text is not publicly documented, so the line format is a
:class:`LineGrammar` chosen by name (:data:`GRAMMARS`). The default, ``"hexamite-rxc"``, is the
format Hexamite's HX19 documentation prints: an ``X<beacon>`` line announcing each emission,
then one ``R<pilot> X<beacon> C<millimetres>`` line per pilot that heard it. To add the real
format once bytes are captured, register another grammar (see ``drivers/DEVICES.md``).

Ranges from the two pilots for the same beacon and ping are paired, turned into a position by
two-circle intersection in the tank frame (the water side of the baseline picks the solution)
and given a covariance from the range noise through the geometry's Jacobian.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Literal

import numpy as np

from drivers.common import (
    ByteSource,
    CodecError,
    DriverHealth,
    FramingError,
    LineFramer,
    RateMeter,
    record_good_sample,
)
from drivers.serial_link import SerialLink

BAUDRATE = 9600


class PositioningError(CodecError):
    """A positioning line that does not match the configured grammar."""


@dataclass(frozen=True)
class RangeReading:
    """One pilot's range to one beacon (metres); ``sequence`` if the format numbers pings."""

    pilot: int
    beacon: int
    range_m: float
    sequence: int | None = None


@dataclass(frozen=True)
class PingStart:
    """A line announcing that ``beacon`` emitted: the ranges that follow belong to one ping."""

    beacon: int


@dataclass(frozen=True)
class LineGrammar:
    """A line format: regexes with named groups, and the distance field's counts per metre.

    ``range_pattern`` needs groups ``pilot``, ``beacon`` and ``distance`` (optional ``seq``);
    ``ping_pattern`` (optional) matches a line that starts a ping and has a ``beacon`` group.
    Lines are matched whole (without CR LF and surrounding blanks) as bytes. The ``*_format``
    strings write the same lines (``str.format`` with the group names), for the twin.
    """

    name: str
    range_pattern: re.Pattern[bytes]
    range_format: str
    counts_per_metre: float
    ping_pattern: re.Pattern[bytes] | None = None
    ping_format: str | None = None
    description: str = ""

    def parse(self, line: bytes) -> RangeReading | PingStart:
        """Decode one line; raises :class:`PositioningError` if it matches neither pattern."""
        match = self.range_pattern.fullmatch(line)
        if match is not None:
            groups = match.groupdict()
            seq = groups.get("seq")
            return RangeReading(
                pilot=int(groups["pilot"]),
                beacon=int(groups["beacon"]),
                range_m=int(groups["distance"]) / self.counts_per_metre,
                sequence=None if seq is None else int(seq),
            )
        if self.ping_pattern is not None:
            ping = self.ping_pattern.fullmatch(line)
            if ping is not None:
                return PingStart(int(ping.group("beacon")))
        raise PositioningError(f"line does not match grammar {self.name!r}: {line[:40]!r}")

    def salvage(self, line: bytes) -> RangeReading | None:
        """The range report that ends ``line`` after leading noise (a glued-on partial line)."""
        for match in self.range_pattern.finditer(line):
            if match.end() == len(line):
                return self.parse(line[match.start() :])
        return None

    def encode_range(self, reading: RangeReading) -> bytes:
        """The line (with CR LF) that reports ``reading``, rounded to the distance unit."""
        distance = round(reading.range_m * self.counts_per_metre)
        fields = {"pilot": reading.pilot, "beacon": reading.beacon, "seq": reading.sequence}
        return (self.range_format.format(distance=distance, **fields) + "\r\n").encode()

    def encode_ping(self, beacon: int) -> bytes:
        """The ping-start line (with CR LF), or nothing if the format has none."""
        if self.ping_format is None:
            return b""
        return (self.ping_format.format(beacon=beacon) + "\r\n").encode()


GRAMMARS: dict[str, LineGrammar] = {
    "hexamite-rxc": LineGrammar(
        name="hexamite-rxc",
        range_pattern=re.compile(
            rb"R(?P<pilot>\d{1,3}) X(?P<beacon>\d{1,3}) C(?P<distance>\d{1,6})(?: U\d{1,3})?"
        ),
        range_format="R{pilot} X{beacon} C{distance}",
        ping_pattern=re.compile(rb"X(?P<beacon>\d{1,3})"),
        ping_format="X{beacon}",
        counts_per_metre=1000.0,
        description="HX19-style: 'X<beacon>' per emission, 'R<pilot> X<beacon> C<mm>' per range",
    ),
}


def grammar(name: str) -> LineGrammar:
    """The registered grammar called ``name``; a clear error lists the known ones."""
    try:
        return GRAMMARS[name]
    except KeyError:
        known = ", ".join(sorted(GRAMMARS))
        raise ValueError(f"unknown positioning grammar {name!r} (known: {known})") from None


class PositioningDecoder:
    """Streaming decoder: feed chunks, get range readings, ping starts and errors."""

    def __init__(self, line_grammar: LineGrammar) -> None:
        self.grammar = line_grammar
        self._framer = LineFramer(max_line=80)

    def feed(self, data: bytes) -> Iterator[RangeReading | PingStart | CodecError]:
        """Yield what ``data`` completes; errors are yielded (not raised) so decoding goes on."""
        for item in self._framer.feed(data):
            if isinstance(item, FramingError):
                yield item
                continue
            line = item.strip(b" \t")
            try:
                yield self.grammar.parse(line)
            except PositioningError as exc:
                salvaged = self.grammar.salvage(line)
                if salvaged is None:
                    yield exc
                else:
                    yield FramingError(f"noise before a range report discarded: {line[:40]!r}")
                    yield salvaged


# --- geometry -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Baseline:
    """The two pilots in the tank frame and where the water is.

    ``water_side`` is the side of the directed line from pilot ``ids[0]`` to ``ids[1]``:
    ``"left"`` is counter-clockwise of it (seen from above, Z up).
    """

    ids: tuple[int, int] = (1, 2)
    positions: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 0.0), (2.0, 0.0))
    water_side: Literal["left", "right"] = "left"
    range_sigma_m: float = 0.01
    min_range_m: float = 0.2
    max_range_m: float = 10.0
    min_crossing_deg: float = 20.0

    def __post_init__(self) -> None:
        a, b = (np.asarray(p, dtype=float) for p in self.positions)
        if self.ids[0] == self.ids[1] or not np.linalg.norm(b - a) > 0:
            raise ValueError(f"pilots must be two distinct ids at distinct positions: {self}")
        if self.water_side not in ("left", "right"):
            raise ValueError(f"water_side must be 'left' or 'right', got {self.water_side!r}")


class Rejected(Exception):  # noqa: N818 - a rejection is an outcome, not a failure
    """A pair of ranges that gives no trustworthy position, with a short ``reason``."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class Fix:
    """A position from one ping: tank-frame metres, its 2x2 covariance, the crossing angle."""

    xy: np.ndarray
    covariance: np.ndarray
    crossing_deg: float


def intersect(r_a: float, r_b: float, baseline: Baseline) -> Fix:
    """Two-circle intersection on the water side, with covariance J diag(σ²) Jᵀ.

    Raises :class:`Rejected` ("out_of_range", "no_intersection", "poor_geometry").
    """
    for r in (r_a, r_b):
        if not baseline.min_range_m <= r <= baseline.max_range_m:
            raise Rejected(
                "out_of_range",
                f"range {r:.3f} m outside {baseline.min_range_m}..{baseline.max_range_m} m",
            )
    p_a, p_b = (np.asarray(p, dtype=float) for p in baseline.positions)
    d = float(np.linalg.norm(p_b - p_a))
    u = (p_b - p_a) / d
    left = np.array([-u[1], u[0]])
    along = (r_a * r_a - r_b * r_b + d * d) / (2 * d)
    across_sq = r_a * r_a - along * along
    if across_sq < 0:
        raise Rejected(
            "no_intersection", f"ranges {r_a:.3f} and {r_b:.3f} m do not meet over a {d} m baseline"
        )
    side = 1.0 if baseline.water_side == "left" else -1.0
    xy = p_a + along * u + side * math.sqrt(across_sq) * left
    # Rows of E are the unit vectors from each pilot: E dp = dr, so J = E^-1.
    e = np.array([(xy - p_a) / r_a, (xy - p_b) / r_b])
    crossing = math.degrees(math.asin(min(1.0, abs(float(np.linalg.det(e))))))
    if crossing < baseline.min_crossing_deg:
        raise Rejected(
            "poor_geometry",
            f"circles cross at {crossing:.1f} deg < {baseline.min_crossing_deg} deg",
        )
    jacobian = np.linalg.inv(e)
    covariance = baseline.range_sigma_m**2 * (jacobian @ jacobian.T)
    return Fix(xy=xy, covariance=covariance, crossing_deg=crossing)


# --- pairing --------------------------------------------------------------------------------


class PingPairer:
    """Pairs one range from each pilot for the same beacon and ping.

    A ping is delimited by a :class:`PingStart` line, by the readings' ``sequence`` when the
    grammar has one, and otherwise by time: ranges more than ``window_ns`` apart never pair.
    A range left without its partner is returned as unpaired.
    """

    def __init__(self, pilot_ids: tuple[int, int], window_ns: int) -> None:
        self._ids = pilot_ids
        self._window_ns = window_ns
        self._pending: dict[int, tuple[RangeReading, int]] = {}  # beacon -> first range, time

    def start_ping(self) -> list[RangeReading]:
        """A new ping begins: whatever is pending is unpaired."""
        unpaired = [reading for reading, _ in self._pending.values()]
        self._pending.clear()
        return unpaired

    def add(
        self, reading: RangeReading, t_ns: int
    ) -> tuple[tuple[RangeReading, RangeReading] | None, list[RangeReading]]:
        """Add a range; return the completed (pilot a, pilot b) pair if any, and the unpaired."""
        unpaired = [r for r, t in self._pending.values() if t_ns - t > self._window_ns]
        self._pending = {
            b: rt for b, rt in self._pending.items() if t_ns - rt[1] <= self._window_ns
        }
        first = self._pending.pop(reading.beacon, None)
        if first is not None:
            earlier = first[0]
            if earlier.pilot != reading.pilot and earlier.sequence == reading.sequence:
                a, b = (earlier, reading) if earlier.pilot == self._ids[0] else (reading, earlier)
                return (a, b), unpaired
            unpaired.append(earlier)
        self._pending[reading.beacon] = (reading, t_ns)
        return None, unpaired


# --- driver ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class PositionMeasurement:
    """A beacon position in the tank frame (metres), stamped when its second range arrived."""

    t_ns: int
    beacon: int
    xy: np.ndarray
    covariance: np.ndarray
    ranges_m: tuple[float, float]
    crossing_deg: float


PositionSink = Callable[[PositionMeasurement, DriverHealth], None]


def serial_link(port: str, health: DriverHealth, *, stall_timeout_s: float = 2.0) -> SerialLink:
    """The radio modem's serial port: 9600 8N1, stalled after ``stall_timeout_s`` of silence."""
    return SerialLink(port, BAUDRATE, health=health, stall_timeout_s=stall_timeout_s)


class PositioningDriver:
    """Driver task: reads the radio modem, publishes (measurement, health) per paired ping."""

    def __init__(
        self,
        link: ByteSource,
        publish: PositionSink,
        *,
        health: DriverHealth,
        baseline: Baseline | None = None,
        grammar_name: str = "hexamite-rxc",
        pair_window_s: float = 0.25,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        """``link`` is the radio modem's port (``serial_link``), writing ``health`` too."""
        self.baseline = baseline or Baseline()
        self.health = health
        self.link = link
        self._publish = publish
        self._decoder = PositioningDecoder(grammar(grammar_name))
        self._pairer = PingPairer(self.baseline.ids, int(pair_window_s * 1e9))
        self._clock = clock
        self._rate = RateMeter(window_s=6.0)

    async def run(self) -> None:
        """Read and publish until cancelled."""
        try:
            while True:
                data = await self.link.read()
                t_ns = self._clock()
                for item in self._decoder.feed(data):
                    self.handle(item, t_ns)
        finally:
            await self.link.close()

    def handle(self, item: RangeReading | PingStart | CodecError, t_ns: int) -> None:
        """Account for one decoded item received at ``t_ns``; publish a fix when one completes."""
        health = self.health
        if isinstance(item, FramingError):
            health.resyncs += 1
        elif isinstance(item, CodecError):
            health.dropped_frames += 1
            health.last_error = str(item)
        elif isinstance(item, PingStart):
            self._count_unpaired(self._pairer.start_ping())
        elif item.pilot not in self.baseline.ids:
            health.reject("unknown_pilot", f"range from pilot {item.pilot}, not in the baseline")
        else:
            pair, unpaired = self._pairer.add(item, t_ns)
            self._count_unpaired(unpaired)
            if pair is not None:
                self._solve(pair, t_ns)

    def _count_unpaired(self, unpaired: list[RangeReading]) -> None:
        for reading in unpaired:
            self.health.reject(
                "unpaired", f"pilot {reading.pilot} range to beacon {reading.beacon} had no partner"
            )

    def _solve(self, pair: tuple[RangeReading, RangeReading], t_ns: int) -> None:
        a, b = pair
        try:
            fix = intersect(a.range_m, b.range_m, self.baseline)
        except Rejected as rejection:
            self.health.reject(rejection.reason, str(rejection))
            return
        record_good_sample(self.health, self._rate, t_ns)
        measurement = PositionMeasurement(
            t_ns=t_ns,
            beacon=a.beacon,
            xy=fix.xy,
            covariance=fix.covariance,
            ranges_m=(a.range_m, b.range_m),
            crossing_deg=fix.crossing_deg,
        )
        self._publish(measurement, self.health.snapshot())
