"""The live view: Foxglove connects to ``ws://HOST:PORT`` and sees what the log records.

foxglove-sdk's WebSocket server (Foxglove's ws-protocol) serves the same channels as the
MCAP log (``daemon.recorder``): every bus topic as JSON with the project's schema, and
``daemon.foxglove_view``'s standard channels. Bus topics are read like the recorder reads
them (bounded queues, oldest dropped), and ``Channel.log`` only queues to the SDK's own
threads, which drop a slow client's oldest data: a viewer never holds up the control loop.
The protocol does not replay the past, so the latest mission, plan, model and mode are sent
again every ``resend_period_s`` for a viewer that connects later. foxglove-sdk 0.30's
``server.stop()`` waits for every viewer's queued data, forever for one that stopped reading,
so it runs on a thread of its own and the view gives it ``STOP_WAIT_S`` before leaving it.
"""

from __future__ import annotations

import asyncio
import json
import threading
from dataclasses import dataclass
from typing import Any

import foxglove

from daemon.bus import Bus, Stamped
from daemon.foxglove_view import GEOGRAPHIC_TOPICS, STANDARD_TOPICS, FoxgloveView
from daemon.mavlink_streams import Origin
from daemon.messages import TOPICS, Event, Severity
from daemon.recorder import WallTime
from daemon.schemas import encode, schema, schema_name

RESENT_TOPICS = ("mission", "plan", "model", "mode")
"""Topics that change seldom: sent again for viewers that connect after they changed."""
STOP_WAIT_S = 2.0


@dataclass(frozen=True)
class FoxgloveConfig:
    """Where the live view listens (``[foxglove]`` in the config; port 0: any free port)."""

    host: str = "127.0.0.1"
    port: int = 8765
    resend_period_s: float = 1.0


class FoxgloveLive:
    """Serves the bus to Foxglove until cancelled; the server stops on every exit path."""

    def __init__(self, bus: Bus, config: FoxgloveConfig, origin: Origin | None,
                 vehicle_id: str = "usv") -> None:
        self.bus = bus
        self.config = config
        self.vehicle_id = vehicle_id
        self._view = FoxgloveView(origin)
        self._wall = WallTime(bus.clock)
        self._context = foxglove.Context()
        self._channels: dict[str, Any] = {}

    def _advertise(self) -> None:
        """A channel per bus topic and per standard topic, so a viewer lists them all at once."""
        for name, cls in TOPICS.items():
            self._channels[name] = foxglove.Channel(
                name, schema=foxglove.Schema(name=schema_name(cls), encoding="jsonschema",
                                             data=json.dumps(schema(cls)).encode()),
                message_encoding="json", context=self._context)
        for topic, cls in STANDARD_TOPICS.items():
            if self._view.origin is not None or topic not in GEOGRAPHIC_TOPICS:
                self._channels[topic] = foxglove.Channel(
                    topic, schema=cls.get_schema(), message_encoding="protobuf",
                    context=self._context)

    def _log(self, name: str, stamped: Stamped[Any], log_time_ns: int) -> None:
        """Encode and send only what some viewer subscribed to (the view still sees all)."""
        channel = self._channels[name]
        if channel.has_sinks():
            channel.log(encode(stamped.value), log_time=log_time_ns)
        for topic, message in self._view.messages(name, stamped.value, log_time_ns):
            channel = self._channels[topic]
            if channel.has_sinks():
                channel.log(message.encode(), log_time=log_time_ns)

    async def run(self) -> None:
        """Start the server, then forward every topic until cancelled."""
        subs = {name: self.bus.topic(name, cls).subscribe(1024) for name, cls in TOPICS.items()}
        server = None
        try:
            self._advertise()
            try:
                server = foxglove.start_server(
                    name=f"usv {self.vehicle_id}", host=self.config.host,
                    port=self.config.port, context=self._context)
            except RuntimeError as exc:  # the supervisor reports it and tries again
                raise RuntimeError(f"[foxglove] host = {self.config.host!r}, port = "
                                   f"{self.config.port}: {exc}") from None
            self.bus["events"].publish(Event(
                self.bus.clock.now_ns(), Severity.INFO, "foxglove",
                f"live view on ws://{self.config.host}:{server.port}"))
            async with asyncio.TaskGroup() as tg:
                for name, sub in subs.items():
                    tg.create_task(self._forward(name, sub))
                tg.create_task(self._resend())
        finally:
            for sub in subs.values():
                sub.close()
            for channel in self._channels.values():
                channel.close()
            self._channels.clear()
            if server is not None:
                await self._stop(server)

    async def _stop(self, server: Any) -> None:
        port = server.port
        stopping = threading.Thread(target=server.stop, name="foxglove-stop", daemon=True)
        stopping.start()
        for _ in range(round(STOP_WAIT_S / 0.05)):
            if not stopping.is_alive():
                return
            await asyncio.sleep(0.05)
        self.bus["events"].publish(Event(
            self.bus.clock.now_ns(), Severity.WARNING, "foxglove",
            f"a viewer stopped reading: the server on port {port} stops in the "
            "background"))

    async def _forward(self, name: str, sub: Any) -> None:
        while True:
            stamped = await sub.get()
            self._log(name, stamped, self._wall.of(stamped.t_ns))

    async def _resend(self) -> None:
        while True:
            await asyncio.sleep(self.config.resend_period_s)
            for name in RESENT_TOPICS:
                if (latest := self.bus[name].latest) is not None:
                    self._log(name, latest, self._wall.now())
