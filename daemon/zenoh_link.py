"""The vehicle on a zenoh network (eclipse-zenoh 1.x): key expressions ``usv/<id>/<topic>``.

* Published as they appear on the bus: ``state`` (the control loop's, one per control
  tick, stamped with it), ``mode``, ``health``, ``events``, ``plan``, ``progress``,
  ``model``, ``mission``. The estimator's per-measurement ``estimate`` stays on the bus
  and in the MCAP log.
* Queryables: ``status`` (VehicleStatus), ``params`` (ParameterTable), ``model``, ``plan``
  (the latest message; an error reply "no plan yet" before the first one).
* Commands as queries with a payload on ``cmd/mission`` (Mission), ``cmd/mode``
  (ModeRequest), ``cmd/arm`` (ArmRequest), ``cmd/replan`` (no payload), ``cmd/param``
  (ParameterRequest); the reply is a CommandReply saying accepted or why not. A command
  key with a wildcard (``usv/*/cmd/arm``) is refused: a command names one vehicle.

Payloads are ``daemon.schemas`` JSON. Every command gets a reply: a payload over its limit
(``MissionLimits.max_payload_bytes`` for a mission, ``COMMAND_PAYLOAD_BYTES`` for the others)
is refused unread, a mission is decoded and checked in a worker thread
(``daemon.mission_intake``), and a handler that fails answers with what went wrong.

zenoh has no asyncio API: its callbacks run on zenoh
threads and only hand the query to the event loop (``call_soon_threadsafe``), where it is
answered; the session is closed on every exit path, because an open callback queryable
hangs interpreter exit. Default network: peer mode on loopback (listening on
``tcp/127.0.0.1:7447``, where ``usv gcs`` connects by default), multicast scouting off;
``listen`` / ``connect`` endpoints (a router's, or other peers') join a fleet.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import zenoh

from daemon.bus import Bus
from daemon.errors import UserError
from daemon.messages import (
    TOPICS,
    Event,
    Health,
    ManeuverProgress,
    Mission,
    ModelMessage,
    ModeState,
    PlanMessage,
    VehicleState,
)
from daemon.mission_intake import MissionLimits, payload_refusal, submit_mission
from daemon.parameters import PARAMETERS, ParameterError, ParameterStore
from daemon.schemas import PayloadError, decode, encode
from daemon.telemetry_messages import (
    ArmRequest,
    CommandReply,
    ModeRequest,
    ParameterRequest,
    ParameterTable,
    ParameterValue,
    VehicleStatus,
)
from daemon.vehicle_commands import (
    Admission,
    Arm,
    CommandChannel,
    Replan,
    Reply,
    SetMode,
    SetParameter,
)

log = logging.getLogger(__name__)

PUBLISHED: tuple[str, ...] = ("state", "mode", "health", "events", "plan", "progress",
                              "model", "mission")
QUERYABLES: tuple[str, ...] = ("status", "params", "model", "plan", "cmd/**")
LAST_EVENTS = 10
COMMAND_PAYLOAD_BYTES = 4096
"""The largest payload of a command other than ``cmd/mission`` (a mode request is ~40 bytes);
a mission's is ``MissionLimits.max_payload_bytes``."""


class ZenohConfigError(UserError):
    """A zenoh setting the zenoh library refused."""


@dataclass(frozen=True)
class ZenohConfig:
    """The vehicle's id and how its session joins the network."""

    vehicle_id: str = "usv1"
    mode: str = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    command_timeout_s: float = 2.0
    plan_timeout_s: float = 120.0
    mission_limits: MissionLimits = field(default_factory=MissionLimits)

    def __post_init__(self) -> None:
        vid = self.vehicle_id
        if not vid or any(c in vid for c in "/*$?#") or vid != vid.strip():
            raise ZenohConfigError(f"zenoh.vehicle_id: {vid!r} cannot be a key-expression chunk")


def session_config(mode: str, listen: tuple[str, ...], connect: tuple[str, ...],
                   multicast_scouting: bool) -> zenoh.Config:
    """A zenoh.Config for these settings (ZenohConfigError on a value zenoh refuses)."""
    conf = zenoh.Config()
    try:
        conf.insert_json5("mode", json.dumps(mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(multicast_scouting))
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    except zenoh.ZError as exc:
        raise ZenohConfigError(f"zenoh configuration refused: {exc}") from None
    return conf


class ZenohLink:
    """One vehicle's zenoh session attached to the bus; start ``run()`` in a TaskGroup."""

    def __init__(self, bus: Bus, config: ZenohConfig, commands: CommandChannel,
                 params: ParameterStore) -> None:
        self.bus = bus
        self.config = config
        self.commands = commands
        self.params = params
        self.prefix = f"usv/{config.vehicle_id}"
        self.queries_answered = 0
        self.published = 0
        self.admission = Admission()
        self._events: deque[Event] = deque(maxlen=LAST_EVENTS)
        self._tasks: set[asyncio.Task[None]] = set()

    def _latest(self, name: str, type_: type) -> Any:
        stamped = self.bus.topic(name, type_).latest
        return None if stamped is None else stamped.value

    async def run(self) -> None:
        """Open the session and serve until cancelled; the session is always closed."""
        loop = asyncio.get_running_loop()
        conf = session_config(self.config.mode, self.config.listen, self.config.connect,
                              self.config.multicast_scouting)
        opening = loop.run_in_executor(None, zenoh.open, conf)
        try:
            session = await asyncio.shield(opening)
        except zenoh.ZError as exc:
            raise ZenohConfigError(f"zenoh session did not open: {exc}") from None
        except asyncio.CancelledError:  # still opening: close it once open, or exit hangs
            with contextlib.suppress(zenoh.ZError):
                (await opening).close()
            raise
        subscriptions = []
        try:
            for name in QUERYABLES:
                session.declare_queryable(
                    f"{self.prefix}/{name}",
                    lambda query, n=name: self._received(loop, query, n))
            log.info("zenoh session for %s open", self.prefix)
            async with asyncio.TaskGroup() as tg:
                for name in PUBLISHED:
                    sub = self.bus.topic(name, TOPICS[name]).subscribe()
                    subscriptions.append(sub)
                    publisher = session.declare_publisher(f"{self.prefix}/{name}")
                    tg.create_task(self._forward(sub, publisher, name == "events"))
        finally:
            for sub in subscriptions:
                sub.close()
            for task in self._tasks:
                task.cancel()
            session.close()

    async def _forward(self, sub: Any, publisher: Any, keep_events: bool) -> None:
        while True:
            value = (await sub.get()).value
            if keep_events:
                self._events.append(value)
            publisher.put(encode(value))
            self.published += 1

    def _received(self, loop: asyncio.AbstractEventLoop, query: zenoh.Query, name: str) -> None:
        """On the zenoh thread: refuse a command over the link's rate here, copy the payload
        out unless it is over the limit (then only its size goes on), and hand the query to
        the loop thread."""
        key = str(query.key_expr)
        if name == "cmd/**" and not self.admission.admit():
            command = key.removeprefix(f"{self.prefix}/cmd/")
            try:
                query.reply(key, encode(CommandReply(command, False, self.admission.refusal)))
            finally:
                query.drop()
            return
        payload = query.payload
        size = 0 if payload is None else len(payload)
        limit = (self.config.mission_limits.max_payload_bytes
                 if name == "cmd/**" and key.endswith("/cmd/mission")
                 else COMMAND_PAYLOAD_BYTES)
        data = b"" if payload is None or size > limit else payload.to_bytes()
        loop.call_soon_threadsafe(self._answer, query, name, data, size)

    def _answer(self, query: zenoh.Query, name: str, payload: bytes = b"",
                size: int = 0) -> None:
        """Answer a query on the loop thread (commands finish in a task)."""
        if name == "cmd/**":
            key = str(query.key_expr)
            command = key.removeprefix(f"{self.prefix}/cmd/")
            if command == key or any(c in command for c in "*$/"):
                query.reply_err(b"a command must name one vehicle and one command")
                query.drop()
                return
            task = asyncio.get_running_loop().create_task(
                self._command(query, command, payload, size))
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)
            return
        try:
            snapshot = self._snapshot(name)
            if snapshot is None:
                query.reply_err(f"no {name} yet".encode())
            else:
                query.reply(f"{self.prefix}/{name}", snapshot)
            self.queries_answered += 1
        except Exception as exc:  # every query gets an answer, whatever went wrong
            log.exception("zenoh query %s failed", name)
            query.reply_err(f"{name} failed: {type(exc).__name__}: {exc}".encode())
        finally:
            query.drop()

    def _snapshot(self, name: str) -> bytes | None:
        if name == "status":
            return encode(self.status())
        if name == "params":
            values = self.params.values()
            return encode(ParameterTable(self.config.vehicle_id, tuple(
                ParameterValue(s.name, values[s.name], s.low, s.high, s.description)
                for s in PARAMETERS)))
        if name == "model":
            model = self._latest("model", ModelMessage)
            return None if model is None else encode(model)
        if name == "plan":
            plan = self._latest("plan", PlanMessage)
            return None if plan is None else encode(plan)
        return None

    def status(self) -> VehicleStatus:
        """The vehicle's status as a ground station shows it."""
        plan = self._latest("plan", PlanMessage)
        return VehicleStatus(
            vehicle_id=self.config.vehicle_id,
            t_ns=self.bus.clock.now_ns(),
            mode=self._latest("mode", ModeState),
            state=self._latest("state", VehicleState),
            progress=self._latest("progress", ManeuverProgress),
            p_hit=None if plan is None else plan.p_hit,
            health=self._latest("health", Health),
            mission=self._latest("mission", Mission),
            last_events=tuple(self._events),
        )

    async def _command(self, query: zenoh.Query, command: str, payload: bytes,
                       size: int) -> None:
        """Execute and reply: every command gets a reply, refused with the reason when its
        handling failed."""
        try:
            try:
                reply = await self._execute(command, payload, size)
            except Exception as exc:
                log.exception("zenoh command %s failed", command)
                reply = Reply(False, f"{command} not handled: {type(exc).__name__}: {exc}")
            query.reply(f"{self.prefix}/cmd/{command}",
                        encode(CommandReply(command, reply.accepted, reply.reason)))
            self.queries_answered += 1
        finally:
            query.drop()

    async def _execute(self, command: str, payload: bytes, size: int) -> Reply:
        timeout = self.config.command_timeout_s
        source = "zenoh"
        limits = self.config.mission_limits
        try:
            if command == "mission":
                refusal = payload_refusal(size, limits)
                if refusal is not None:
                    return Reply(False, refusal)
                mission = await asyncio.to_thread(decode, Mission, payload)  # off the loop
                return await submit_mission(self.bus, self.commands, mission, timeout, limits)
            if size > COMMAND_PAYLOAD_BYTES:
                return Reply(False, f"{command} payload of {size:,} bytes refused unread: at "
                                    f"most {COMMAND_PAYLOAD_BYTES:,} bytes")
            if command == "mode":
                request = SetMode(decode(ModeRequest, payload).mode, source)
            elif command == "arm":
                request = Arm(decode(ArmRequest, payload).armed, source)
            elif command == "replan":
                request, timeout = Replan(source), self.config.plan_timeout_s
            elif command == "param":
                p = decode(ParameterRequest, payload)
                request = SetParameter(p.name, self.params.check(p.name, p.value), source)
            else:
                return Reply(False, f"unknown command {command!r} "
                                    "(mission, mode, arm, replan, param)")
        except (PayloadError, ParameterError) as exc:
            return Reply(False, f"bad {command} payload: {exc}")
        reply = await self.commands.submit(request, timeout)
        if reply.accepted and isinstance(request, SetParameter):
            self.params.set(request.name, request.value)
        return reply

