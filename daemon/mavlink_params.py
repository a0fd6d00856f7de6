"""The MAVLink parameter protocol over ``daemon.parameters``.

PARAM_REQUEST_LIST sends every PARAM_VALUE (paced, so a radio modem keeps up);
PARAM_REQUEST_READ one by id or index; PARAM_SET checks the bounds, asks the daemon
(SetParameter), writes the accepted value to the store (persisted atomically) and answers
with PARAM_VALUE, the new value or, if refused, the unchanged one plus a STATUSTEXT saying
why. Values are REAL32.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from daemon.mavlink_mission import Port
from daemon.parameters import ParameterError, ParameterStore
from daemon.vehicle_commands import CommandChannel, SetParameter

log = logging.getLogger(__name__)

LIST_BURST = 10
LIST_PAUSE_S = 0.01


class ParamProtocol:
    """Answers a ground station's parameter messages."""

    def __init__(self, port: Port, store: ParameterStore, commands: CommandChannel,
                 command_timeout_s: float = 2.0) -> None:
        self.port = port
        self.store = store
        self.commands = commands
        self.command_timeout_s = command_timeout_s
        self.sets_accepted = 0
        self.sets_refused = 0
        self._tasks: set[asyncio.Task[None]] = set()

    def _value(self, name: str) -> Any:
        values = self.store.values()
        return self.port.mav.param_value_encode(
            name.encode(), values[name], mavlink.MAV_PARAM_TYPE_REAL32, len(values),
            self.store.index(name))

    def _spawn(self, coro: Any) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    def handle(self, msg: Any) -> None:
        """Process one parameter-protocol message addressed to this vehicle."""
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            self._spawn(self._send_all())
        elif kind == "PARAM_REQUEST_READ":
            names = list(self.store.values())
            name = msg.param_id if msg.param_index < 0 else (
                names[msg.param_index] if msg.param_index < len(names) else None)
            if name in names:
                self.port.send(self._value(name))
        elif kind == "PARAM_SET":
            self._spawn(self._set(msg.param_id, msg.param_value))

    async def _send_all(self) -> None:
        for k, name in enumerate(self.store.values()):
            self.port.send(self._value(name))
            if k % LIST_BURST == LIST_BURST - 1:
                await asyncio.sleep(LIST_PAUSE_S)

    async def _set(self, name: str, value: float) -> None:
        try:
            value = self.store.check(name, value)
        except ParameterError as exc:
            self._refused(name, str(exc))
            return
        reply = await self.commands.submit(SetParameter(name, value, "mavlink"),
                                           self.command_timeout_s)
        if not reply.accepted:
            self._refused(name, f"{name}: {reply.reason}")
            return
        self.store.set(name, value)
        self.sets_accepted += 1
        log.info("parameter %s set to %g", name, value)
        self.port.send(self._value(name))

    def _refused(self, name: str, reason: str) -> None:
        self.sets_refused += 1
        log.warning("PARAM_SET refused: %s", reason)
        self.port.say(mavlink.MAV_SEVERITY_WARNING, f"PARAM_SET refused: {reason}")
        if name in self.store.values():
            self.port.send(self._value(name))
