"""The topic bus: latest values, bounded subscriptions, types, threads."""

from __future__ import annotations

import asyncio
import threading
from dataclasses import dataclass

import pytest

from daemon.bus import Bus


@dataclass(frozen=True)
class Heading:
    psi: float


class FakeClock:
    def __init__(self) -> None:
        self.t = 0

    def now_ns(self) -> int:
        self.t += 10
        return self.t

    async def sleep_until(self, deadline_ns: int) -> None:
        self.t = max(self.t, deadline_ns)

    async def sleep(self, seconds: float) -> None:
        self.t += round(seconds * 1e9)


@pytest.mark.asyncio
async def test_latest_value_and_subscription_see_every_publication():
    bus = Bus(FakeClock())
    topic = bus.topic("compass", Heading)
    sub = topic.subscribe()
    for k in range(3):
        topic.publish(Heading(0.1 * k))
    assert topic.latest.value == Heading(0.2) and topic.latest.t_ns == 30
    assert [(await sub.get()).value.psi for _ in range(3)] == pytest.approx([0.0, 0.1, 0.2])
    assert sub.get_nowait() is None


@pytest.mark.asyncio
async def test_a_slow_reader_loses_the_oldest_values_and_counts_them():
    bus = Bus(FakeClock())
    topic = bus.topic("compass", Heading)
    sub = topic.subscribe(maxsize=2)
    for k in range(5):
        topic.publish(Heading(k))
    assert sub.dropped == 3
    assert [(await sub.get()).value.psi for _ in range(2)] == [3, 4]


@pytest.mark.asyncio
async def test_next_wakes_on_the_next_publication():
    bus = Bus(FakeClock())
    topic = bus.topic("compass", Heading)
    waiter = asyncio.create_task(topic.next())
    await asyncio.sleep(0)
    topic.publish(Heading(1.0))
    assert (await asyncio.wait_for(waiter, 1.0)).value == Heading(1.0)


def test_types_are_enforced():
    bus = Bus(FakeClock())
    topic = bus.topic("compass", Heading)
    with pytest.raises(TypeError, match="carries Heading"):
        topic.publish(1.0)
    with pytest.raises(TypeError, match="declared as Heading"):
        bus.topic("compass", float)
    assert bus.topic("compass", Heading) is topic


@pytest.mark.asyncio
async def test_publish_from_another_thread_lands_on_the_loop():
    bus = Bus()
    bus.bind_loop(asyncio.get_running_loop())
    topic = bus.topic("compass", Heading)
    sub = topic.subscribe()
    threading.Thread(target=bus.publish_threadsafe, args=("compass", Heading(2.0))).start()
    assert (await asyncio.wait_for(sub.get(), 2.0)).value == Heading(2.0)
