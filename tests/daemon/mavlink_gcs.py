"""pymavlink's mavutil as a ground station for the tests, polled without blocking the loop."""

from __future__ import annotations

import asyncio
import contextlib
import os
from collections import deque
from collections.abc import AsyncIterator, Callable
from typing import Any

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # imported before MAVLINK20 was set
    mavutil.set_dialect(mavutil.current_dialect)
from telemetry_boat import Boat

from daemon.bus import Bus
from daemon.mavlink_link import MavlinkConfig, MavlinkLink
from daemon.parameters import ParameterStore
from daemon.vehicle_commands import CommandChannel


class Gcs:
    """A mavutil ground station listening where the vehicle sends."""

    def __init__(self, port: int, key: bytes | None = None) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                               source_component=190)
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True)
        self.mav = self.conn.mav
        self.seen: list[Any] = []
        self.backlog: deque[Any] = deque(maxlen=500)  # received, not yet asked for

    async def recv(self, kind: str | tuple[str, ...], timeout: float = 3.0,
                   where: Callable[[Any], bool] = lambda m: True) -> Any:
        """The oldest unread message of ``kind`` satisfying ``where`` (or TimeoutError)."""
        kinds = (kind,) if isinstance(kind, str) else kind
        for msg in self.backlog:
            if msg.get_type() in kinds and where(msg):
                self.backlog.remove(msg)
                return msg
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while loop.time() < deadline:
            msg = self.conn.recv_msg()
            if msg is None:
                await asyncio.sleep(0.002)
                continue
            self.seen.append(msg)
            if msg.get_type() in kinds and where(msg):
                return msg
            self.backlog.append(msg)
        raise TimeoutError(f"no {kinds} within {timeout} s")

    async def statustext(self, where: Callable[[str], bool] = lambda t: True,
                         timeout: float = 3.0) -> str:
        """The next STATUSTEXT whose text (MAVLink 2 chunks joined) satisfies ``where``."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        parts: dict[int, list[str]] = {}
        while (left := deadline - loop.time()) > 0:
            msg = await self.recv("STATUSTEXT", left)
            parts.setdefault(msg.id, []).append(msg.text)
            if msg.id == 0 or len(msg.text) < 50:
                text = "".join(parts.pop(msg.id))
                if where(text):
                    return text
        raise TimeoutError(f"no such STATUSTEXT within {timeout} s")

    async def collect(self, seconds: float) -> list[Any]:
        """Every message received during ``seconds`` (the backlog is dropped)."""
        self.backlog.clear()
        loop = asyncio.get_running_loop()
        deadline = loop.time() + seconds
        out = []
        while loop.time() < deadline:
            msg = self.conn.recv_msg()
            if msg is None:
                await asyncio.sleep(0.002)
            else:
                out.append(msg)
        return out

    def close(self) -> None:
        self.conn.close()


@contextlib.asynccontextmanager
async def vehicle(config: MavlinkConfig, store: ParameterStore | None = None,
                  plan_delay_s: float = 0.3) -> AsyncIterator[tuple[MavlinkLink, Boat]]:
    """A boat on a real bus with a MAVLink link, running until the block ends."""
    bus = Bus()
    commands = CommandChannel()
    boat = Boat(bus, commands, plan_delay_s=plan_delay_s)
    link = MavlinkLink(bus, config, commands, store or ParameterStore(None))
    tasks = [asyncio.create_task(boat.run()), asyncio.create_task(link.run())]
    await asyncio.sleep(0.05)
    try:
        yield link, boat
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
