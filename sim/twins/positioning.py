"""HX900 positioning twin: the pilots' range lines, from the plant's true position, over a radio.

Each ping (about 1.75 Hz) one onboard beacon answers; each pilot that hears it reports its
range in the configured line grammar. The 9XStream modem is transparent and error-checked, so
the twin never flips bits: it loses whole packets (one line each) with a given probability.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import os
from collections import deque
from collections.abc import Callable

import numpy as np

from drivers.positioning import Baseline, RangeReading, grammar
from sim.twins.pty_device import PtyDevice

RATED_RANGE_M = 16.0  # beyond this a pilot hears nothing (thesis A.3.1)


class PositioningTwin:
    """Two HX900 pilots behind a radio modem on a pseudo-terminal; run :meth:`run` as a task."""

    def __init__(
        self,
        truth: Callable[[], tuple[float, float]],
        *,
        baseline: Baseline | None = None,
        beacons: tuple[int, ...] = (1,),
        range_noise_m: float = 0.0,
        drop_probability: float = 0.0,
        rate_hz: float = 1.75,
        grammar_name: str = "hexamite-rxc",
        link_path: str | os.PathLike[str] | None = None,
        seed: int | None = None,
    ) -> None:
        if not 0.0 <= drop_probability <= 1.0:
            raise ValueError(f"drop probability must be in 0..1, got {drop_probability}")
        self.truth = truth
        self.baseline = baseline or Baseline()
        self.range_noise_m = range_noise_m
        self.drop_probability = drop_probability
        self.rate_hz = rate_hz
        self.grammar = grammar(grammar_name)
        self.device = PtyDevice(link_path)
        self.delivered: deque[tuple[RangeReading, ...]] = deque(maxlen=10_000)  # per ping
        self.dropped_packets = 0
        self._beacons = itertools.cycle(beacons)
        self._rng = np.random.default_rng(seed)

    @property
    def path(self) -> str:
        """The port the driver opens (plugged on first access)."""
        return self.device.ensure_plugged()

    async def run(self) -> None:
        """Emit one ping per period until cancelled."""
        self.device.ensure_plugged()
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            next_t += 1.0 / self.rate_hz
            await asyncio.sleep(max(0.0, next_t - loop.time()))
            if self.device.plugged:
                self.ping()

    def ping(self) -> None:
        """Send one ping's lines now, each a radio packet that may be lost."""
        beacon = next(self._beacons)
        x, y = self.truth()
        self._transmit(self.grammar.encode_ping(beacon))
        delivered = []
        for pilot, (px, py) in zip(self.baseline.ids, self.baseline.positions, strict=True):
            true_range = math.hypot(x - px, y - py)
            if true_range > RATED_RANGE_M:
                continue
            measured = max(0.0, true_range + self._rng.normal(0.0, 1.0) * self.range_noise_m)
            reading = RangeReading(pilot, beacon, measured)
            line = self.grammar.encode_range(reading)
            if self._transmit(line):
                delivered.append(self.grammar.parse(line.rstrip()))  # as encoded (rounded)
        self.delivered.append(tuple(delivered))

    def _transmit(self, packet: bytes) -> bool:
        """Send one radio packet unless the radio loses it; True if it got through."""
        if not packet:
            return False
        if self._rng.random() < self.drop_probability:
            self.dropped_packets += 1
            return False
        self.device.send(packet)
        return True
