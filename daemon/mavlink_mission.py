"""The MAVLink mission protocol, vehicle side: the goal as a waypoint, obstacles as a fence.

* Mission (MAV_MISSION_TYPE_MISSION): one MAV_CMD_NAV_WAYPOINT, the goal; param2 is the
  acceptance radius (0 = the configured default). Frame MAV_FRAME_LOCAL_NED (x, y in m,
  x 1e4 in MISSION_ITEM_INT), or a global frame when an origin is configured.
* Fence (MAV_MISSION_TYPE_FENCE): MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION items, each
  polygon's vertices consecutive with param1 = its vertex count; each polygon is an
  obstacle.

Upload: MISSION_COUNT -> MISSION_REQUEST_INT for each seq (re-sent on timeout, a few
retries) -> MISSION_ITEM_INT -> checks -> SetMission to the daemon -> MISSION_ACK. The
mission in force changes only after every item arrived, the checks passed and the daemon
accepted; any refusal is a MISSION_ACK with the matching MAV_MISSION_RESULT and a
STATUSTEXT saying why. A fence sent before any goal is kept and joins the first goal.
Download (MISSION_REQUEST_LIST) returns the mission in force in the same encoding.
"""

from __future__ import annotations

import asyncio
import logging
import math
from dataclasses import dataclass, field
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink

from daemon.bus import Bus
from daemon.mavlink_streams import Origin
from daemon.messages import Mission, Obstacle
from daemon.mission_intake import (
    InvalidMissionError,
    MissionLimits,
    check_mission,
    submit_mission,
)
from daemon.vehicle_commands import CommandChannel

log = logging.getLogger(__name__)

LOCAL_FRAMES = frozenset({mavlink.MAV_FRAME_LOCAL_NED})
GLOBAL_FRAMES = frozenset({
    mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
})
INVALID_KIND_RESULT = {
    "vertices": mavlink.MAV_MISSION_INVALID_PARAM1,
    "polygon": mavlink.MAV_MISSION_INVALID,
    "goal": mavlink.MAV_MISSION_INVALID_PARAM5_X,
    "size": mavlink.MAV_MISSION_NO_SPACE,
}


class Port(Protocol):
    """What the mission protocol needs of the link."""

    mav: Any

    def send(self, message: Any) -> None: ...

    def say(self, severity: int, text: str) -> None: ...


class UploadRefusedError(Exception):
    """An upload refused with a MAV_MISSION_RESULT and a reason."""

    def __init__(self, result: int, reason: str) -> None:
        super().__init__(reason)
        self.result = result


@dataclass(frozen=True)
class Item:
    """A mission item with x, y as local NED metres (converted from its frame)."""

    seq: int
    command: int
    param1: float
    param2: float
    x: float
    y: float


def _item(msg: Any, origin: Origin | None) -> Item:
    """Normalise MISSION_ITEM_INT / MISSION_ITEM into local NED metres, or UploadRefusedError."""
    is_int = msg.get_type() == "MISSION_ITEM_INT"
    if msg.frame in LOCAL_FRAMES:
        scale = 1e4 if is_int else 1.0
        x, y = msg.x / scale, msg.y / scale
    elif msg.frame in GLOBAL_FRAMES:
        if origin is None:
            raise UploadRefusedError(mavlink.MAV_MISSION_UNSUPPORTED_FRAME,
                          "global frame needs an origin; use MAV_FRAME_LOCAL_NED")
        scale = 1e7 if is_int else 1.0
        x, y = origin.to_local(msg.x / scale, msg.y / scale)
    else:
        raise UploadRefusedError(mavlink.MAV_MISSION_UNSUPPORTED_FRAME,
                      f"frame {msg.frame} unsupported; use MAV_FRAME_LOCAL_NED")
    values = (msg.param1, msg.param2, x, y)
    if not all(math.isfinite(v) for v in values):
        raise UploadRefusedError(mavlink.MAV_MISSION_INVALID,
                                 f"item {msg.seq} has a non-finite value")
    return Item(msg.seq, msg.command, *values)


def goal_from(items: list[Item], default_tolerance: float) -> tuple[tuple[float, float], float]:
    """The goal (world X, Y) and tolerance of a one-waypoint mission, or UploadRefusedError."""
    (item,) = items
    if item.command != mavlink.MAV_CMD_NAV_WAYPOINT:
        raise UploadRefusedError(mavlink.MAV_MISSION_UNSUPPORTED,
                      f"mission item command {item.command} unsupported; send a NAV_WAYPOINT")
    if item.param2 < 0:
        raise UploadRefusedError(mavlink.MAV_MISSION_INVALID_PARAM2,
                                 "acceptance radius is negative")
    tolerance = item.param2 if item.param2 > 0 else default_tolerance
    return (item.x, -item.y), tolerance


def obstacles_from(items: list[Item]) -> tuple[Obstacle, ...]:
    """Exclusion polygons of a fence, or UploadRefusedError."""
    obstacles = []
    k = 0
    while k < len(items):
        head = items[k]
        if head.command != mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION:
            raise UploadRefusedError(mavlink.MAV_MISSION_UNSUPPORTED,
                          f"fence item {k}: command {head.command} unsupported; "
                          "only exclusion polygons")
        n = round(head.param1)
        if n < 3:
            raise UploadRefusedError(mavlink.MAV_MISSION_INVALID_PARAM1,
                          f"fence polygon at item {k} has {n} vertices, needs 3 or more")
        group = items[k:k + n]
        if len(group) < n or any(i.command != head.command or round(i.param1) != n
                                 for i in group):
            raise UploadRefusedError(mavlink.MAV_MISSION_INVALID_PARAM1,
                          f"fence polygon at item {k} does not have its {n} vertices")
        obstacles.append(Obstacle(tuple((i.x, -i.y) for i in group)))
        k += n
    return tuple(obstacles)


def mission_items(mav: Any, mission: Mission | None, mission_type: int) -> list[Any]:
    """MISSION_ITEM_INT messages of the mission in force (for download)."""
    if mission is None:
        return []
    if mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
        x, y = mission.goal
        return [mav.mission_item_int_encode(
            0, 0, 0, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1,
            0.0, mission.goal_tolerance, 0.0, 0.0, round(x * 1e4), round(-y * 1e4), 0.0,
            mission_type)]
    if mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
        items = []
        for obstacle in mission.obstacles:
            n = len(obstacle.vertices)
            for x, y in obstacle.vertices:
                items.append(mav.mission_item_int_encode(
                    0, 0, len(items), mavlink.MAV_FRAME_LOCAL_NED,
                    mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, 0, 1, float(n), 0.0,
                    0.0, 0.0, round(x * 1e4), round(-y * 1e4), 0.0, mission_type))
        return items
    return []


@dataclass(frozen=True)
class MissionConfig:
    """Timeouts of the mission protocol and the default goal tolerance."""

    item_timeout_s: float = 1.0
    retries: int = 4
    default_tolerance_m: float = 0.5
    command_timeout_s: float = 2.0
    limits: MissionLimits = field(default_factory=MissionLimits)


class MissionProtocol:
    """Answers a ground station's mission messages; one upload at a time."""

    def __init__(self, port: Port, bus: Bus, commands: CommandChannel,
                 config: MissionConfig, origin: Origin | None) -> None:
        self.port = port
        self.bus = bus
        self.commands = commands
        self.config = config
        self.origin = origin
        self.uploads_accepted = 0
        self.uploads_refused = 0
        self._fence_without_goal: tuple[Obstacle, ...] = ()
        self._upload: asyncio.Task[None] | None = None
        self._upload_from: tuple[int, int] | None = None
        self._items: asyncio.Queue[Any] = asyncio.Queue(16)

    def _mission(self) -> Mission | None:
        stamped = self.bus.topic("mission", Mission).latest
        return None if stamped is None else stamped.value

    def _ack(self, sender: tuple[int, int], mission_type: int, result: int) -> None:
        self.port.send(self.port.mav.mission_ack_encode(sender[0], sender[1], result,
                                                        mission_type))

    def _refuse(self, sender: tuple[int, int], mission_type: int, result: int,
                reason: str) -> None:
        self.uploads_refused += 1
        log.warning("mission refused: %s", reason)
        self.port.say(mavlink.MAV_SEVERITY_WARNING, f"Mission refused: {reason}")
        self._ack(sender, mission_type, result)

    def handle(self, msg: Any) -> None:
        """Process one mission-protocol message addressed to this vehicle."""
        kind = msg.get_type()
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        mission_type = getattr(msg, "mission_type", mavlink.MAV_MISSION_TYPE_MISSION)
        if kind == "MISSION_COUNT":
            self._start_upload(sender, msg.count, mission_type)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            if self._upload is not None and sender == self._upload_from:
                if self._items.full():
                    self._items.get_nowait()
                self._items.put_nowait(msg)
        elif kind == "MISSION_REQUEST_LIST":
            items = mission_items(self.port.mav, self._mission(), mission_type)
            self.port.send(self.port.mav.mission_count_encode(sender[0], sender[1], len(items),
                                                              mission_type))
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            items = mission_items(self.port.mav, self._mission(), mission_type)
            if 0 <= msg.seq < len(items):
                item = items[msg.seq]
                item.target_system, item.target_component = sender
                self.port.send(item)
            else:
                self._ack(sender, mission_type, mavlink.MAV_MISSION_INVALID_SEQUENCE)
        elif kind == "MISSION_CLEAR_ALL":
            self._start_clear(sender, mission_type)

    def _start_upload(self, sender: tuple[int, int], count: int, mission_type: int) -> None:
        if self._upload is not None and not self._upload.done():
            if sender != self._upload_from:
                self._refuse(sender, mission_type, mavlink.MAV_MISSION_DENIED,
                             "another upload is in progress")
                return
            self._upload.cancel()
        self._items = asyncio.Queue(16)
        self._upload_from = sender
        self._upload = asyncio.get_running_loop().create_task(
            self._receive(sender, count, mission_type))

    def _start_clear(self, sender: tuple[int, int], mission_type: int) -> None:
        if mission_type != mavlink.MAV_MISSION_TYPE_FENCE:
            self._refuse(sender, mission_type, mavlink.MAV_MISSION_UNSUPPORTED,
                         "the goal cannot be cleared; upload a new one")
            return
        asyncio.get_running_loop().create_task(self._install(sender, mission_type, None, ()))

    async def _receive(self, sender: tuple[int, int], count: int, mission_type: int) -> None:
        try:
            if mission_type == mavlink.MAV_MISSION_TYPE_MISSION and count != 1:
                raise UploadRefusedError(mavlink.MAV_MISSION_NO_SPACE,
                              f"{count} items: the vehicle takes one goal waypoint "
                              "(the planner chooses the route)")
            limit = self.config.limits.max_vertices
            if mission_type == mavlink.MAV_MISSION_TYPE_FENCE and count > limit:
                raise UploadRefusedError(mavlink.MAV_MISSION_NO_SPACE, f"{count} fence items "
                                         f"refused: at most {limit} (intake.max_vertices)")
            if mission_type not in (mavlink.MAV_MISSION_TYPE_MISSION,
                                    mavlink.MAV_MISSION_TYPE_FENCE):
                raise UploadRefusedError(mavlink.MAV_MISSION_UNSUPPORTED,
                              f"mission type {mission_type} unsupported")
            items = [await self._request(sender, seq, mission_type) for seq in range(count)]
            if mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
                goal, tolerance = goal_from(items, self.config.default_tolerance_m)
                await self._install(sender, mission_type, (goal, tolerance), None)
            else:
                await self._install(sender, mission_type, None, obstacles_from(items))
        except UploadRefusedError as exc:
            self._refuse(sender, mission_type, exc.result, str(exc))
        except TimeoutError:
            self._refuse(sender, mission_type, mavlink.MAV_MISSION_OPERATION_CANCELLED,
                         "upload timed out waiting for an item")

    async def _request(self, sender: tuple[int, int], seq: int, mission_type: int) -> Item:
        for _ in range(self.config.retries):
            self.port.send(self.port.mav.mission_request_int_encode(sender[0], sender[1], seq,
                                                                    mission_type))
            deadline = asyncio.get_running_loop().time() + self.config.item_timeout_s
            while (left := deadline - asyncio.get_running_loop().time()) > 0:
                try:
                    async with asyncio.timeout(left):
                        msg = await self._items.get()
                except TimeoutError:
                    break
                if getattr(msg, "mission_type", mission_type) != mission_type:
                    raise UploadRefusedError(mavlink.MAV_MISSION_INVALID_SEQUENCE,
                                  "item of another mission type during the upload")
                if msg.seq == seq:
                    return _item(msg, self.origin)
                if msg.seq > seq:
                    raise UploadRefusedError(mavlink.MAV_MISSION_INVALID_SEQUENCE,
                                  f"item {msg.seq} arrived, {seq} was requested")
        raise TimeoutError

    async def _install(self, sender: tuple[int, int], mission_type: int,
                       goal: tuple[tuple[float, float], float] | None,
                       obstacles: tuple[Obstacle, ...] | None) -> None:
        current = self._mission()
        if goal is None and current is None:
            assert obstacles is not None
            candidate = Mission((0.0, 0.0), 1.0, obstacles)
            try:
                check_mission(candidate, self.config.limits)
            except InvalidMissionError as exc:
                if exc.kind != "goal":
                    self._refuse(sender, mission_type, INVALID_KIND_RESULT[exc.kind], str(exc))
                    return
            self._fence_without_goal = obstacles
            self.uploads_accepted += 1
            self.port.say(mavlink.MAV_SEVERITY_INFO,
                          f"Fence of {len(obstacles)} obstacles kept until a goal arrives")
            self._ack(sender, mission_type, mavlink.MAV_MISSION_ACCEPTED)
            return
        if goal is None:
            assert current is not None and obstacles is not None
            (xy, tolerance) = current.goal, current.goal_tolerance
        else:
            xy, tolerance = goal
            if obstacles is None:
                obstacles = current.obstacles if current is not None else self._fence_without_goal
        mission = Mission(xy, tolerance, obstacles, source="mavlink")
        try:
            check_mission(mission, self.config.limits)
        except InvalidMissionError as exc:
            result = INVALID_KIND_RESULT[exc.kind]
            if exc.kind == "goal" and mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
                result = mavlink.MAV_MISSION_INVALID
            self._refuse(sender, mission_type, result, str(exc))
            return
        reply = await submit_mission(self.bus, self.commands, mission,
                                     self.config.command_timeout_s, self.config.limits)
        if not reply.accepted:
            self._refuse(sender, mission_type, mavlink.MAV_MISSION_DENIED, reply.reason)
            return
        self._fence_without_goal = ()
        self.uploads_accepted += 1
        x, y = mission.goal
        self.port.say(mavlink.MAV_SEVERITY_INFO,
                      f"Mission accepted: goal ({x:.1f}, {y:.1f}), "
                      f"{len(mission.obstacles)} obstacles")
        self._ack(sender, mission_type, mavlink.MAV_MISSION_ACCEPTED)
