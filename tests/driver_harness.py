"""Helpers for tests that run a real driver task against a twin on a pseudo-terminal."""

from __future__ import annotations

import asyncio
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
