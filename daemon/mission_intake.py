"""Missions from ground stations: checked, handed to the daemon, published when accepted.

MAVLink uploads, zenoh's ``cmd/mission`` and the scenario file named in the daemon's config
end here, so all refuse the same missions for the same reasons. What a ground station sends
is bounded before it costs anything (``MissionLimits``: payload bytes before decoding, then
obstacles and vertices) and checked off the event loop, so no ground input can cost the
control loop its deadline. Goals and obstacles must lie in the operating area: by default
where the positioning system gives fixes (both pilots within their useful range, thesis
A.3.1, on the water side of their baseline).

A mission replaces the current one only when it is valid and the daemon accepted
``SetMission``; then it is published on the bus's ``mission`` topic (the daemon's planner
reads it from there, the recorder logs it). Anything else leaves the current mission as
it was.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Point, Polygon

from algorithms.scenario import Scenario
from daemon.bus import Bus
from daemon.messages import Event, Mission, Obstacle, Severity
from daemon.parameters import PARAMETERS
from daemon.vehicle_commands import ClearMission, CommandChannel, Reply, SetMission
from drivers.positioning import Baseline

NOMINAL_SPEED = next(spec for spec in PARAMETERS if spec.name == "NOM_U")
"""A mission's own nominal speed has the bounds of the parameter it stands in for."""


class InvalidMissionError(ValueError):
    """A mission that cannot be flown; ``kind`` is "vertices", "polygon", "goal", "speed" or
    "size" (more than the limits allow)."""

    def __init__(self, kind: str, reason: str) -> None:
        super().__init__(reason)
        self.kind = kind


@dataclass(frozen=True)
class MissionLimits:
    """What a mission may be: sizes far above any real mission, and where it may lie.

    ``area`` None accepts goals and obstacles anywhere; obstacles may reach
    ``obstacle_margin_m`` beyond it (a tank wall may extend past where the boat can go).
    """

    max_payload_bytes: int = 262_144
    max_obstacles: int = 100
    max_vertices: int = 1000
    area: Polygon | None = None
    obstacle_margin_m: float = 10.0

    def describe_area(self) -> str:
        """The operating area's extent in one phrase."""
        assert self.area is not None
        x0, y0, x1, y1 = self.area.bounds
        return f"x {x0:.1f}..{x1:.1f} m, y {y0:.1f}..{y1:.1f} m"


def positioning_coverage(baseline: Baseline) -> Polygon:
    """Where the positioning gives fixes: within ``max_range_m`` of both pilots, on the water
    side of the line from pilot a to pilot b."""
    a, b = (np.asarray(p, dtype=float) for p in baseline.positions)
    r = baseline.max_range_m
    u = (b - a) / np.linalg.norm(b - a)
    n = np.array([-u[1], u[0]]) * (1.0 if baseline.water_side == "left" else -1.0)
    side = Polygon([a - 2 * r * u, b + 2 * r * u, b + 2 * r * (u + n), a + 2 * r * (n - u)])
    return Point(a).buffer(r).intersection(Point(b).buffer(r)).intersection(side)


def scenario_mission(scenario: Scenario) -> Mission:
    """The Mission message of a scenario file's goal and obstacles."""
    obstacles = tuple(Obstacle(tuple((float(x), float(y)) for x, y in p.exterior.coords[:-1]))
                      for p in scenario.obstacles)
    return Mission(scenario.goal, scenario.goal_tolerance, obstacles, scenario.name)


def check_mission(mission: Mission, limits: MissionLimits = MissionLimits()) -> None:
    """Raise InvalidMissionError if the mission exceeds ``limits`` (checked first, so the
    rest is bounded), its goal or an obstacle is outside the operating area, an obstacle is
    not a simple polygon of >= 3 vertices, the tolerance is not positive, the goal lies
    inside an obstacle, or the speed is outside NOM_U's bounds."""
    if len(mission.obstacles) > limits.max_obstacles:
        raise InvalidMissionError("size", f"{len(mission.obstacles)} obstacles refused: at "
                                  f"most {limits.max_obstacles} (intake.max_obstacles)")
    total = sum(len(o.vertices) for o in mission.obstacles)
    if total > limits.max_vertices:
        raise InvalidMissionError("size", f"obstacles of {total} vertices refused: at most "
                                  f"{limits.max_vertices} in all (intake.max_vertices)")
    speed = mission.speed
    if speed is not None and not NOMINAL_SPEED.low <= speed <= NOMINAL_SPEED.high:
        raise InvalidMissionError("speed", f"speed {speed:g} m/s outside the nominal speed's "
                                  f"bounds [{NOMINAL_SPEED.low:g}, {NOMINAL_SPEED.high:g}] "
                                  "(NOM_U)")
    if not mission.goal_tolerance > 0.0:
        raise InvalidMissionError("goal", f"goal tolerance {mission.goal_tolerance:g} m is not > 0")
    goal = Point(mission.goal)
    x, y = mission.goal
    if limits.area is not None and not limits.area.covers(goal):
        raise InvalidMissionError("goal", f"goal ({x:.1f}, {y:.1f}) refused: outside the "
                                  f"operating area ({limits.describe_area()})")
    reach = None if limits.area is None else limits.area.buffer(limits.obstacle_margin_m)
    if reach is not None:
        shapely.prepare(reach)
    for k, obstacle in enumerate(mission.obstacles):
        n = len(obstacle.vertices)
        if n < 3:
            raise InvalidMissionError("vertices", f"obstacle {k} has {n} vertices, needs 3 or more")
        polygon = Polygon(obstacle.vertices)
        if reach is not None and not reach.covers(polygon):
            raise InvalidMissionError(
                "polygon", f"obstacle {k} refused: it reaches more than "
                f"{limits.obstacle_margin_m:g} m outside the operating area "
                f"({limits.describe_area()})")
        if not polygon.is_valid or polygon.area <= 0.0:
            raise InvalidMissionError("polygon", f"obstacle {k} crosses itself or has no area")
        if polygon.covers(goal):
            raise InvalidMissionError("goal", f"goal ({x:.1f}, {y:.1f}) is inside obstacle {k}")


def payload_refusal(size: int, limits: MissionLimits) -> str | None:
    """Why a mission payload of ``size`` bytes is refused unread (too large), or None."""
    if size > limits.max_payload_bytes:
        return (f"mission of {size:,} bytes refused unread: at most "
                f"{limits.max_payload_bytes:,} bytes (intake.max_payload_bytes)")
    return None


async def submit_mission(bus: Bus, commands: CommandChannel, mission: Mission,
                         timeout: float = 2.0, limits: MissionLimits = MissionLimits()) -> Reply:
    """Check ``mission`` (in a worker thread), hand it to the daemon and publish it if
    accepted."""
    try:
        await asyncio.to_thread(check_mission, mission, limits)
    except InvalidMissionError as exc:
        return Reply(False, str(exc))
    reply = await commands.submit(SetMission(mission, mission.source), timeout)
    if reply.accepted:
        bus.topic("mission", Mission).publish(mission)
    return reply


async def clear_mission(bus: Bus, commands: CommandChannel, source: str,
                        timeout: float = 2.0) -> Reply:
    """Ask the daemon to forget the mission; if accepted, the ``mission`` topic has none
    (AUTO is then refused: "no mission") and an event says who cleared it."""
    reply = await commands.submit(ClearMission(source), timeout)
    if reply.accepted:
        bus.topic("mission", Mission).clear()
        bus.topic("events", Event).publish(Event(bus.clock.now_ns(), Severity.INFO, source,
                                                 "mission cleared"))
    return reply
