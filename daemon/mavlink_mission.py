"""The MAVLink mission protocol, vehicle side: the goal as a waypoint, obstacles as a fence.

ArduPilot's conventions, which stock ground stations follow for a Rover boat:

* Mission (MAV_MISSION_TYPE_MISSION): item 0 is home when it is a NAV_WAYPOINT in an
  absolute global frame (MAV_FRAME_GLOBAL / GLOBAL_INT, as QGroundControl, Mission Planner
  and MAVProxy's ``wp load`` send it); it is ignored, home is where the boat arms. Then one
  MAV_CMD_NAV_WAYPOINT, the goal (param2 the acceptance radius, 0 = the configured
  default), and optionally MAV_CMD_DO_CHANGE_SPEED (param2 m/s; the plan's nominal speed,
  within NOM_U's bounds; negative: no change). Several waypoints are refused: the planner
  plans one route to one goal and chooses its own corner waypoints, so it cannot promise
  an order. An upload with no waypoint (MAVSDK's clear for ArduPilot) or MISSION_CLEAR_ALL
  clears the mission (ClearMission; AUTO is then refused: "no mission").
* Fence (MAV_MISSION_TYPE_FENCE): MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION items, each
  polygon's vertices consecutive with param1 = its vertex count; each polygon is an
  obstacle. The chart's obstacles (the configured mission's, ``MissionConfig.charted``)
  always stay: an upload replaces the ground station's polygons (a polygon equal to a
  charted one is not doubled), MISSION_CLEAR_ALL removes only those. The download lists
  the charted polygons first with param2 = 1 (uploaded ones 0) and says so in a STATUSTEXT.
* Frames: MAV_FRAME_LOCAL_NED (x, y in m, x 1e4 in MISSION_ITEM_INT), or a global frame
  when an origin is configured. A download answers in the frame of the upload (global
  whenever an origin is set), with home at item 0 if the upload had it.

Upload: MISSION_COUNT -> MISSION_REQUEST_INT for each seq (re-sent on timeout, a few
retries) -> MISSION_ITEM_INT -> checks -> SetMission to the daemon -> MISSION_ACK. The
mission in force changes only after every item arrived, the checks passed and the daemon
accepted; any refusal is a MISSION_ACK with the matching MAV_MISSION_RESULT and a
STATUSTEXT saying why. A fence sent before any goal is kept and joins the first goal.
"""

from __future__ import annotations

import asyncio
import logging
import math
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink

from daemon.bus import Bus
from daemon.mavlink_streams import BusView, Origin
from daemon.messages import Mission, Obstacle
from daemon.mission_intake import (
    InvalidMissionError,
    MissionLimits,
    check_mission,
    clear_mission,
    submit_mission,
)
from daemon.vehicle_commands import CommandChannel

log = logging.getLogger(__name__)

MAX_MISSION_ITEMS = 16
LOCAL_FRAMES = frozenset({mavlink.MAV_FRAME_LOCAL_NED})
ABSOLUTE_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT})
"""The frames of ArduPilot's home item (absolute altitude)."""
GLOBAL_FRAMES = frozenset({
    mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
})
POSITIONAL = frozenset({mavlink.MAV_CMD_NAV_WAYPOINT,
                        mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION})
INVALID_KIND_RESULT = {
    "vertices": mavlink.MAV_MISSION_INVALID_PARAM1,
    "polygon": mavlink.MAV_MISSION_INVALID,
    "goal": mavlink.MAV_MISSION_INVALID_PARAM5_X,
    "size": mavlink.MAV_MISSION_NO_SPACE,
    "speed": mavlink.MAV_MISSION_INVALID_PARAM2,
}
CHARTED_MATCH_M = 0.02
"""Vertices this close are the same (a charted polygon sent back by a ground station:
MISSION_ITEM_INT's 1e-7 deg is up to 1.1 cm)."""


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
    """A mission item; x, y as local NED metres (converted from its frame) if positional."""

    seq: int
    command: int
    frame: int
    param1: float
    param2: float
    param3: float
    x: float
    y: float


@dataclass(frozen=True)
class Shape:
    """How a ground station wrote the mission in force, so the download reads the same."""

    frame: int
    home: bool


def _item(msg: Any, origin: Origin | None) -> Item:
    """Normalise MISSION_ITEM_INT / MISSION_ITEM into local NED metres, or UploadRefusedError."""
    is_int = msg.get_type() == "MISSION_ITEM_INT"
    x = y = 0.0  # DO_CHANGE_SPEED and other commands without a position
    if msg.command in POSITIONAL and msg.frame in LOCAL_FRAMES:
        scale = 1e4 if is_int else 1.0
        x, y = msg.x / scale, msg.y / scale
    elif msg.command in POSITIONAL and msg.frame in GLOBAL_FRAMES:
        if origin is None:
            raise UploadRefusedError(mavlink.MAV_MISSION_UNSUPPORTED_FRAME,
                          "global frame needs an origin; use MAV_FRAME_LOCAL_NED")
        scale = 1e7 if is_int else 1.0
        x, y = origin.to_local(msg.x / scale, msg.y / scale)
    elif msg.command in POSITIONAL:
        raise UploadRefusedError(mavlink.MAV_MISSION_UNSUPPORTED_FRAME,
                      f"frame {msg.frame} unsupported; use MAV_FRAME_LOCAL_NED")
    values = (msg.param1, msg.param2, x, y)
    if not all(math.isfinite(v) for v in values):
        raise UploadRefusedError(mavlink.MAV_MISSION_INVALID,
                                 f"item {msg.seq} has a non-finite value")
    return Item(msg.seq, msg.command, msg.frame, msg.param1, msg.param2, msg.param3, x, y)


def is_home(items: list[Item]) -> bool:
    """Whether item 0 is ArduPilot's home item (see the module docstring)."""
    return bool(items) and items[0].command == mavlink.MAV_CMD_NAV_WAYPOINT and (
        items[0].frame in ABSOLUTE_FRAMES)


def _speed(item: Item) -> float | None:
    """The nominal speed of a DO_CHANGE_SPEED (None: no change), or UploadRefusedError."""
    if math.isfinite(item.param3) and item.param3 > 0:
        raise UploadRefusedError(mavlink.MAV_MISSION_INVALID_PARAM3,
                                 f"item {item.seq}: DO_CHANGE_SPEED throttle {item.param3:g} % "
                                 "unsupported; the planner sets thrust from the speed")
    return None if item.param2 < 0 else item.param2  # the bounds: check_mission


def plan_of(items: list[Item], default_tolerance: float
            ) -> tuple[tuple[float, float], float, float | None] | None:
    """(goal world X, Y; tolerance; speed) of a mission upload, None if it has no waypoint
    (a clear), or UploadRefusedError."""
    body = items[1:] if is_home(items) else items
    waypoints = [i for i in body if i.command == mavlink.MAV_CMD_NAV_WAYPOINT]
    speeds = {_speed(i) for i in body if i.command == mavlink.MAV_CMD_DO_CHANGE_SPEED}
    other = [i for i in body if i.command not in (mavlink.MAV_CMD_NAV_WAYPOINT,
                                                   mavlink.MAV_CMD_DO_CHANGE_SPEED)]
    if other:
        raise UploadRefusedError(mavlink.MAV_MISSION_UNSUPPORTED,
                                 f"item {other[0].seq}: command {other[0].command} unsupported; "
                                 "send NAV_WAYPOINT and DO_CHANGE_SPEED only")
    if len(waypoints) > 1:
        raise UploadRefusedError(mavlink.MAV_MISSION_UNSUPPORTED,
                                 f"{len(waypoints)} waypoints: the vehicle takes one goal (its "
                                 "planner chooses the route and cannot keep an order)")
    speeds.discard(None)
    if len(speeds) > 1:
        raise UploadRefusedError(mavlink.MAV_MISSION_UNSUPPORTED,
                                 "several speeds: the plan has one nominal speed")
    if not waypoints:
        return None
    (item,) = waypoints
    if item.param2 < 0:
        raise UploadRefusedError(mavlink.MAV_MISSION_INVALID_PARAM2,
                                 "acceptance radius is negative")
    tolerance = item.param2 if item.param2 > 0 else default_tolerance
    return (item.x, -item.y), tolerance, (speeds.pop() if speeds else None)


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


def same_polygon(a: Obstacle, b: Obstacle) -> bool:
    """Whether two polygons have the same vertices (within CHARTED_MATCH_M)."""
    return len(a.vertices) == len(b.vertices) and all(
        math.dist(p, q) <= CHARTED_MATCH_M for p, q in zip(a.vertices, b.vertices, strict=True))


class Encoder:
    """MISSION_ITEM_INT messages of the mission in force, in a frame (for download)."""

    def __init__(self, mav: Any, origin: Origin | None, mission_type: int) -> None:
        self.mav, self.origin, self.mission_type = mav, origin, mission_type
        self.items: list[Any] = []

    def add(self, frame: int, command: int, params: tuple[float, float, float, float],
            xy_world: tuple[float, float] | None) -> None:
        """Append one item at world (X, Y) (None: a non-positional command)."""
        x = y = 0
        if xy_world is not None:
            x_ned, y_ned = xy_world[0], -xy_world[1]
            if frame in GLOBAL_FRAMES:
                assert self.origin is not None
                lat, lon = self.origin.to_global(x_ned, y_ned)
                x, y = round(lat * 1e7), round(lon * 1e7)
            else:
                x, y = round(x_ned * 1e4), round(y_ned * 1e4)
        self.items.append(self.mav.mission_item_int_encode(
            0, 0, len(self.items), frame, command, int(not self.items), 1, *params, x, y, 0.0,
            self.mission_type))


def mission_items(mav: Any, mission: Mission | None, origin: Origin | None, shape: Shape,
                  home: tuple[float, float] | None) -> list[Any]:
    """The mission's items for download: home (world X, Y) first if ``shape.home``."""
    if mission is None:
        return []
    out = Encoder(mav, origin, mavlink.MAV_MISSION_TYPE_MISSION)
    if shape.home:
        home_frame = (mavlink.MAV_FRAME_GLOBAL if origin is not None
                      else mavlink.MAV_FRAME_LOCAL_NED)
        out.add(home_frame, mavlink.MAV_CMD_NAV_WAYPOINT, (0.0, 0.0, 0.0, 0.0),
                home or (0.0, 0.0))
    out.add(shape.frame, mavlink.MAV_CMD_NAV_WAYPOINT, (0.0, mission.goal_tolerance, 0.0, 0.0),
            mission.goal)
    if mission.speed is not None:
        out.add(mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_CHANGE_SPEED,
                (1.0, mission.speed, -1.0, 0.0), None)
    return out.items


def fence_items(mav: Any, charted: tuple[Obstacle, ...], uploaded: tuple[Obstacle, ...],
                origin: Origin | None, frame: int) -> list[Any]:
    """The fence for download: the charted polygons (param2 = 1), then the uploaded ones."""
    out = Encoder(mav, origin, mavlink.MAV_MISSION_TYPE_FENCE)
    for flag, obstacles in ((1.0, charted), (0.0, uploaded)):
        for obstacle in obstacles:
            n = float(len(obstacle.vertices))
            for xy in obstacle.vertices:
                out.add(frame, mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
                        (n, flag, 0.0, 0.0), xy)
    return out.items


@dataclass(frozen=True)
class MissionConfig:
    """Timeouts of the mission protocol, the default goal tolerance and the chart."""

    item_timeout_s: float = 1.0
    retries: int = 4
    default_tolerance_m: float = 0.5
    command_timeout_s: float = 2.0
    limits: MissionLimits = field(default_factory=MissionLimits)
    charted: tuple[Obstacle, ...] = ()
    """The configured mission's obstacles: part of every fence, never cleared."""


class MissionProtocol:
    """Answers a ground station's mission messages; one upload at a time."""

    def __init__(self, port: Port, bus: Bus, commands: CommandChannel,
                 config: MissionConfig, origin: Origin | None,
                 view: BusView | None = None) -> None:
        self.port = port
        self.bus = bus
        self.commands = commands
        self.config = config
        self.origin = origin
        self.view = view or BusView(bus, origin)
        self.uploads_accepted = 0
        self.uploads_refused = 0
        self._fence_without_goal: tuple[Obstacle, ...] = ()
        self._upload: asyncio.Task[None] | None = None
        self._upload_from: tuple[int, int] | None = None
        self._items: asyncio.Queue[Any] = asyncio.Queue(16)
        self._tasks: set[asyncio.Task[None]] = set()
        default = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT if origin is not None
                   else mavlink.MAV_FRAME_LOCAL_NED)
        self._default = Shape(default, origin is not None)
        self._shapes: dict[int, tuple[Mission | None, Shape]] = {}

    def _mission(self) -> Mission | None:
        stamped = self.bus.topic("mission", Mission).latest
        return None if stamped is None else stamped.value

    def _shape(self, mission_type: int, mission: Mission | None) -> Shape:
        """The shape of the upload that made ``mission``, else the default."""
        made, shape = self._shapes.get(mission_type, (None, self._default))
        return shape if made is mission and mission is not None else self._default

    def _split(self, obstacles: tuple[Obstacle, ...]) -> tuple[tuple[Obstacle, ...],
                                                               tuple[Obstacle, ...]]:
        """(charted, uploaded) of a mission's obstacles."""
        charted = tuple(o for o in obstacles
                        if any(same_polygon(o, c) for c in self.config.charted))
        return charted, tuple(o for o in obstacles if o not in charted)

    def _download(self, mission_type: int) -> list[Any]:
        mission = self._mission()
        if mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            home = self.view.home()
            home_world = None if home is None else (home[0], -home[1])
            return mission_items(self.port.mav, mission, self.origin,
                                 self._shape(mission_type, mission), home_world)
        if mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
            obstacles = (mission.obstacles if mission is not None
                         else self.config.charted + self._fence_without_goal)
            charted, uploaded = self._split(obstacles)
            return fence_items(self.port.mav, charted, uploaded, self.origin,
                               self._shape(mission_type, mission).frame)
        return []

    def _ack(self, sender: tuple[int, int], mission_type: int, result: int) -> None:
        self.port.send(self.port.mav.mission_ack_encode(sender[0], sender[1], result,
                                                        mission_type))

    def _refuse(self, sender: tuple[int, int], mission_type: int, result: int,
                reason: str) -> None:
        self.uploads_refused += 1
        log.warning("mission refused: %s", reason)
        self.port.say(mavlink.MAV_SEVERITY_WARNING, f"Mission refused: {reason}")
        self._ack(sender, mission_type, result)

    def _spawn(self, coro: Any) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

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
            items = self._download(mission_type)
            if mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
                self._say_fence_origin(items)
            self.port.send(self.port.mav.mission_count_encode(sender[0], sender[1], len(items),
                                                              mission_type))
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            items = self._download(mission_type)
            if 0 <= msg.seq < len(items):
                item = items[msg.seq]
                item.target_system, item.target_component = sender
                self.port.send(item if kind == "MISSION_REQUEST_INT" else self._as_float(item))
            else:
                self._ack(sender, mission_type, mavlink.MAV_MISSION_INVALID_SEQUENCE)
        elif kind == "MISSION_ACK":
            pass  # the end of a download
        elif kind == "MISSION_CLEAR_ALL":
            self._spawn(self._clear(sender, mission_type))

    def _as_float(self, item: Any) -> Any:
        scale = 1e7 if item.frame in GLOBAL_FRAMES else 1e4
        return self.port.mav.mission_item_encode(
            item.target_system, item.target_component, item.seq, item.frame, item.command,
            item.current, item.autocontinue, item.param1, item.param2, item.param3, item.param4,
            item.x / scale, item.y / scale, item.z, item.mission_type)

    def _say_fence_origin(self, items: list[Any]) -> None:
        """Which fence items are the chart's (kept by a clear) and which were uploaded."""
        charted = sum(1 for i in items if i.param2 == 1.0)
        n = len(items)
        parts = [f"items 0-{charted - 1} charted (param2=1, kept by clear)" if charted else "",
                 f"{charted}-{n - 1} uploaded" if n > charted else ""]
        if n:
            self.port.say(mavlink.MAV_SEVERITY_INFO,
                          "Fence: " + ", ".join(p for p in parts if p))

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

    async def _clear(self, sender: tuple[int, int], mission_type: int) -> None:
        if mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
            await self._install_fence(sender, ())
            return
        if mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            self._refuse(sender, mission_type, mavlink.MAV_MISSION_UNSUPPORTED,
                         f"mission type {mission_type} unsupported")
            return
        current = self._mission()
        reply = await clear_mission(self.bus, self.commands, "mavlink",
                                    self.config.command_timeout_s)
        if not reply.accepted:
            self._refuse(sender, mission_type, mavlink.MAV_MISSION_DENIED, reply.reason)
            return
        if current is not None:  # the fence is another list: it waits for the next goal
            self._fence_without_goal = self._split(current.obstacles)[1]
        self.port.say(mavlink.MAV_SEVERITY_INFO, "Mission cleared: no goal (AUTO refused until "
                      "one is uploaded)")
        self._ack(sender, mission_type, mavlink.MAV_MISSION_ACCEPTED)

    async def _receive(self, sender: tuple[int, int], count: int, mission_type: int) -> None:
        try:
            limit = self.config.limits.max_vertices
            if mission_type == mavlink.MAV_MISSION_TYPE_FENCE and count > limit:
                raise UploadRefusedError(mavlink.MAV_MISSION_NO_SPACE, f"{count} fence items "
                                         f"refused: at most {limit} (intake.max_vertices)")
            limit = MAX_MISSION_ITEMS if mission_type == mavlink.MAV_MISSION_TYPE_MISSION else limit
            if mission_type not in (mavlink.MAV_MISSION_TYPE_MISSION,
                                    mavlink.MAV_MISSION_TYPE_FENCE):
                raise UploadRefusedError(mavlink.MAV_MISSION_UNSUPPORTED,
                              f"mission type {mission_type} unsupported")
            if count > limit:
                raise UploadRefusedError(mavlink.MAV_MISSION_NO_SPACE,
                              f"{count} items, at most {limit}")
            items = [await self._request(sender, seq, mission_type) for seq in range(count)]
            if mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
                await self._install_fence(sender, obstacles_from(items),
                                          items[0].frame if items else None)
                return
            plan = plan_of(items, self.config.default_tolerance_m)
            if plan is None:
                await self._clear(sender, mission_type)
                return
            body = items[1:] if is_home(items) else items
            frame = next(i.frame for i in body if i.command == mavlink.MAV_CMD_NAV_WAYPOINT)
            await self._install_goal(sender, plan, Shape(frame, is_home(items)))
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

    async def _install_fence(self, sender: tuple[int, int], uploaded: tuple[Obstacle, ...],
                             frame: int | None = None) -> None:
        """The chart's obstacles plus ``uploaded`` (without those the chart already has)."""
        fence = mavlink.MAV_MISSION_TYPE_FENCE
        charted = self.config.charted
        uploaded = tuple(o for o in uploaded if not any(same_polygon(o, c) for c in charted))
        current = self._mission()
        if current is None:
            try:
                check_mission(Mission((0.0, 0.0), 1.0, charted + uploaded), self.config.limits)
            except InvalidMissionError as exc:
                if exc.kind != "goal":
                    self._refuse(sender, fence, INVALID_KIND_RESULT[exc.kind], str(exc))
                    return
            self._fence_without_goal = uploaded
            self.uploads_accepted += 1
            self.port.say(mavlink.MAV_SEVERITY_INFO, f"Fence of {len(uploaded)} uploaded "
                          "obstacles kept until a goal arrives")
            self._ack(sender, fence, mavlink.MAV_MISSION_ACCEPTED)
            return
        mission = replace(current, obstacles=charted + uploaded, source="mavlink")
        if await self._submit(sender, fence, mission):
            if frame is not None:
                self._shapes[fence] = (mission, Shape(frame, False))
            goal_shape = self._shapes.get(mavlink.MAV_MISSION_TYPE_MISSION)
            if goal_shape is not None and goal_shape[0] is current:
                self._shapes[mavlink.MAV_MISSION_TYPE_MISSION] = (mission, goal_shape[1])

    async def _install_goal(self, sender: tuple[int, int],
                            plan: tuple[tuple[float, float], float, float | None],
                            shape: Shape) -> None:
        current = self._mission()
        xy, tolerance, speed = plan
        obstacles = (current.obstacles if current is not None
                     else self.config.charted + self._fence_without_goal)
        mission = Mission(xy, tolerance, obstacles, source="mavlink", speed=speed)
        if await self._submit(sender, mavlink.MAV_MISSION_TYPE_MISSION, mission):
            self._fence_without_goal = ()
            self._shapes[mavlink.MAV_MISSION_TYPE_MISSION] = (mission, shape)
            fence_shape = self._shapes.get(mavlink.MAV_MISSION_TYPE_FENCE)
            if fence_shape is not None and fence_shape[0] is current:
                self._shapes[mavlink.MAV_MISSION_TYPE_FENCE] = (mission, fence_shape[1])

    async def _submit(self, sender: tuple[int, int], mission_type: int,
                      mission: Mission) -> bool:
        """Check and hand ``mission`` to the daemon; acknowledge; whether it is in force."""
        try:
            check_mission(mission, self.config.limits)
        except InvalidMissionError as exc:
            result = INVALID_KIND_RESULT[exc.kind]
            if exc.kind == "goal" and mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
                result = mavlink.MAV_MISSION_INVALID
            self._refuse(sender, mission_type, result, str(exc))
            return False
        reply = await submit_mission(self.bus, self.commands, mission,
                                     self.config.command_timeout_s, self.config.limits)
        if not reply.accepted:
            self._refuse(sender, mission_type, mavlink.MAV_MISSION_DENIED, reply.reason)
            return False
        self.uploads_accepted += 1
        x, y = mission.goal
        speed = "" if mission.speed is None else f" at {mission.speed:g} m/s"
        self.port.say(mavlink.MAV_SEVERITY_INFO,
                      f"Mission accepted: goal ({x:.1f}, {y:.1f}){speed}, "
                      f"{len(mission.obstacles)} obstacles")
        self._ack(sender, mission_type, mavlink.MAV_MISSION_ACCEPTED)
        return True
