"""Missions from ground stations: checked, handed to the daemon, published when accepted.

MAVLink uploads and zenoh's ``cmd/mission`` end here, so both refuse the same missions
for the same reasons. A mission replaces the current one only when it is valid and the
daemon accepted ``SetMission``; then it is published on the bus's ``mission`` topic (the
daemon's planner reads it from there, the recorder logs it). Anything else leaves the
current mission as it was.
"""

from __future__ import annotations

from shapely.geometry import Point, Polygon

from daemon.bus import Bus
from daemon.messages import Event, Mission, Severity
from daemon.parameters import PARAMETERS
from daemon.vehicle_commands import ClearMission, CommandChannel, Reply, SetMission

NOMINAL_SPEED = next(spec for spec in PARAMETERS if spec.name == "NOM_U")
"""A mission's own nominal speed has the bounds of the parameter it stands in for."""


class InvalidMissionError(ValueError):
    """A mission that cannot be flown; ``kind`` is "vertices", "polygon", "goal" or "speed"."""

    def __init__(self, kind: str, reason: str) -> None:
        super().__init__(reason)
        self.kind = kind


def check_mission(mission: Mission) -> None:
    """Raise InvalidMissionError if an obstacle is not a simple polygon of >= 3 vertices, the
    tolerance is not positive, the goal lies inside an obstacle, or the speed is outside
    NOM_U's bounds."""
    speed = mission.speed
    if speed is not None and not NOMINAL_SPEED.low <= speed <= NOMINAL_SPEED.high:
        raise InvalidMissionError("speed", f"speed {speed:g} m/s outside the nominal speed's "
                                  f"bounds [{NOMINAL_SPEED.low:g}, {NOMINAL_SPEED.high:g}] "
                                  "(NOM_U)")
    if not mission.goal_tolerance > 0.0:
        raise InvalidMissionError("goal", f"goal tolerance {mission.goal_tolerance:g} m is not > 0")
    goal = Point(mission.goal)
    for k, obstacle in enumerate(mission.obstacles):
        n = len(obstacle.vertices)
        if n < 3:
            raise InvalidMissionError("vertices", f"obstacle {k} has {n} vertices, needs 3 or more")
        polygon = Polygon(obstacle.vertices)
        if not polygon.is_valid or polygon.area <= 0.0:
            raise InvalidMissionError("polygon", f"obstacle {k} crosses itself or has no area")
        if polygon.covers(goal):
            x, y = mission.goal
            raise InvalidMissionError("goal", f"goal ({x:.1f}, {y:.1f}) is inside obstacle {k}")


async def submit_mission(bus: Bus, commands: CommandChannel, mission: Mission,
                         timeout: float = 2.0) -> Reply:
    """Check ``mission``, hand it to the daemon and publish it if accepted."""
    try:
        check_mission(mission)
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
