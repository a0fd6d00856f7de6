"""Helpers for tests that run a real driver task against a twin on a pseudo-terminal."""

from __future__ import annotations

import asyncio
import heapq
from collections.abc import Callable
from typing import Any

from drivers.common import DriverHealth


class Collector:
    """A driver's ``publish`` callback that keeps every (measurement, health) it is given."""

    def __init__(self) -> None:
        self.items: list[tuple[Any, DriverHealth]] = []

    def __call__(self, measurement: Any, health: DriverHealth) -> None:
        self.items.append((measurement, health))

    async def wait_for(self, count: int, timeout: float = 5.0) -> None:
        """Wait until ``count`` samples have arrived (TimeoutError otherwise)."""
        async with asyncio.timeout(timeout):
            while len(self.items) < count:
                await asyncio.sleep(0.01)


async def until(condition: Callable[[], bool], timeout: float = 3.0) -> None:
    """Wait until ``condition()`` holds (TimeoutError otherwise)."""
    async with asyncio.timeout(timeout):
        while not condition():
            await asyncio.sleep(0.01)


class FakeClock:
    """Time that moves only when the test advances it, for a driver's ``clock`` (ns) and
    ``sleep`` (s): what a driver does in a given time, without racing the wall clock."""

    def __init__(self) -> None:
        self.t_ns = 0
        self._sleepers: list[tuple[int, int, asyncio.Future[None]]] = []

    def now_ns(self) -> int:
        return self.t_ns

    async def sleep(self, seconds: float) -> None:
        future = asyncio.get_running_loop().create_future()
        heapq.heappush(self._sleepers, (self.t_ns + round(seconds * 1e9), id(future), future))
        await future

    async def advance(self, seconds: float) -> None:
        """Move time on by ``seconds``, waking each sleeper at its time and letting it run
        until it sleeps again."""
        end = self.t_ns + round(seconds * 1e9)
        while self._sleepers and self._sleepers[0][0] <= end:
            self.t_ns, _, future = heapq.heappop(self._sleepers)
            future.set_result(None)
            for _ in range(20):  # the woken task runs to its next await
                await asyncio.sleep(0)
        self.t_ns = end
