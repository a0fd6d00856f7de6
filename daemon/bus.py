"""The topic bus: the only thing the daemon's tasks share (uORB / MOOSDB style).

A topic has a name, a message type and two ways to read it:

* ``latest`` — the last value published (state, health, the current plan): a reader that
  wakes up late sees the newest value and nothing stale;
* ``subscribe()`` — a bounded queue of every value from now on (events, measurements for
  the logger and telemetry); when a slow reader's queue is full the oldest value is
  dropped and counted, so no reader can stall a publisher or grow without bound.

Publishing never blocks and never awaits: the control loop can publish from its hot path.
Everything runs on one event loop; threads (zenoh callbacks) hand data in with
``publish_threadsafe``. Time comes from an injected ``Clock`` so tests can drive it.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Generic, Protocol, TypeVar

T = TypeVar("T")


class Clock(Protocol):
    """Monotonic time in nanoseconds, sleeping until an absolute deadline on it, and
    sleeping a number of its seconds."""

    def now_ns(self) -> int: ...

    async def sleep_until(self, deadline_ns: int) -> None: ...

    async def sleep(self, seconds: float) -> None: ...


SPIN_NS = 1_500_000
"""The last stretch before a deadline that ``MonotonicClock.sleep_until`` spins through.

The event loop's timers wake up to a millisecond late (epoll's timeout resolution), which
alone is a p50 lateness of about 0.8 ms; sleeping to 1.5 ms short and spinning the rest
puts the control loop on its deadline, for at most 1.5 ms of one core per period."""


class MonotonicClock:
    """The real clock: ``time.monotonic_ns`` and the event loop's timers."""

    def now_ns(self) -> int:
        """Monotonic time in ns."""
        return time.monotonic_ns()

    async def sleep_until(self, deadline_ns: int) -> None:
        """Sleep until the monotonic clock reaches ``deadline_ns`` (returns at once if past):
        on the loop's timers to SPIN_NS short of it, then spinning."""
        delay = (deadline_ns - SPIN_NS - time.monotonic_ns()) / 1e9
        if delay > 0:
            await asyncio.sleep(delay)
        while time.monotonic_ns() < deadline_ns:
            pass

    async def sleep(self, seconds: float) -> None:
        """Sleep ``seconds`` on the loop's timers (no spinning: for watchdogs, not deadlines)."""
        await asyncio.sleep(seconds)


@dataclass(frozen=True)
class Stamped(Generic[T]):
    """A published value with the bus time it was published at."""

    t_ns: int
    value: T


@dataclass
class Subscription(Generic[T]):
    """A bounded queue of a topic's values; ``dropped`` counts values lost to a slow reader."""

    topic: Topic[T]
    queue: asyncio.Queue[Stamped[T]]
    dropped: int = 0

    async def get(self) -> Stamped[T]:
        """The next value (waits). With a backlog it still yields to the event loop once per
        value: ``await queue.get()`` on a non-empty queue does not, so a reader draining a
        burst (the recorder after a plan, say) would hold the control loop off meanwhile."""
        if self.queue.empty():
            return await self.queue.get()
        await asyncio.sleep(0)
        return self.queue.get_nowait()

    def get_nowait(self) -> Stamped[T] | None:
        """The next value, or None if there is none yet."""
        try:
            return self.queue.get_nowait()
        except asyncio.QueueEmpty:
            return None

    def close(self) -> None:
        """Stop receiving."""
        self.topic._subscriptions.discard(self)

    def __hash__(self) -> int:
        return id(self)


@dataclass(eq=False)
class Topic(Generic[T]):
    """One named, typed topic."""

    name: str
    type: type
    clock: Clock
    latest: Stamped[T] | None = None
    published: int = 0
    _subscriptions: set[Subscription[T]] = field(default_factory=set)
    _changed: asyncio.Event | None = None

    def clear(self) -> None:
        """Forget the latest value (a mission cleared); subscribers are not told, so the
        caller publishes an event saying so."""
        self.latest = None

    def publish(self, value: T) -> Stamped[T]:
        """Set the latest value and hand it to every subscriber; never blocks."""
        if not isinstance(value, self.type):
            raise TypeError(
                f"topic '{self.name}' carries {self.type.__name__}, not {type(value).__name__}"
            )
        stamped = Stamped(self.clock.now_ns(), value)
        self.latest = stamped
        self.published += 1
        for sub in self._subscriptions:
            if sub.queue.full():
                sub.queue.get_nowait()
                sub.dropped += 1
            sub.queue.put_nowait(stamped)
        if self._changed is not None:
            self._changed.set()
            self._changed = None
        return stamped

    def subscribe(self, maxsize: int = 256) -> Subscription[T]:
        """A queue of every value published from now on (oldest dropped when full)."""
        sub: Subscription[T] = Subscription(self, asyncio.Queue(maxsize))
        self._subscriptions.add(sub)
        return sub

    async def next(self) -> Stamped[T]:
        """Wait for the next publication and return it."""
        if self._changed is None:
            self._changed = asyncio.Event()
        await self._changed.wait()
        assert self.latest is not None  # set by the publish that woke us
        return self.latest


class Bus:
    """The set of topics of one daemon; topics are declared once with their type."""

    def __init__(self, clock: Clock | None = None) -> None:
        self.clock: Clock = clock or MonotonicClock()
        self._topics: dict[str, Topic[Any]] = {}
        self._loop: asyncio.AbstractEventLoop | None = None

    def topic(self, name: str, type_: type[T]) -> Topic[T]:
        """The topic ``name`` carrying ``type_``, declared on first use."""
        existing = self._topics.get(name)
        if existing is None:
            existing = self._topics[name] = Topic(name, type_, self.clock)
        elif existing.type is not type_:
            raise TypeError(
                f"topic '{name}' is declared as {existing.type.__name__}, not {type_.__name__}"
            )
        return existing

    def __getitem__(self, name: str) -> Topic[Any]:
        return self._topics[name]

    def __iter__(self) -> Iterator[Topic[Any]]:
        return iter(list(self._topics.values()))

    def bind_loop(self, loop: asyncio.AbstractEventLoop) -> None:
        """Remember the event loop that owns the bus, for ``publish_threadsafe``."""
        self._loop = loop

    def publish_threadsafe(self, name: str, value: Any) -> None:
        """Publish from another thread (e.g. a zenoh callback) on the bus's event loop."""
        if self._loop is None:
            raise RuntimeError("bus.bind_loop() was not called")
        self._loop.call_soon_threadsafe(self._topics[name].publish, value)
