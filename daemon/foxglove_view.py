"""The bus as Foxglove's standard messages, so its Map and 3D panels show the boat unconfigured.

The recorder logs these beside the JSON channels and the live view (``daemon.foxglove_live``)
serves them; both use one :class:`FoxgloveView`. Schemas and encodings are foxglove-sdk's
(protobuf, schema names ``foxglove.*``):

==================  ======================  =========================================
topic               schema                  from
==================  ======================  =========================================
``/tf``             foxglove.FrameTransform ``state``: frame ``world`` -> ``usv``
``/usv/pose``       foxglove.PoseInFrame    ``state``: the pose in ``world``
``/usv/fix``        foxglove.LocationFix    ``state``, with an origin: lat/lon, heading
``/usv/chart``      foxglove.SceneUpdate    ``mission``: obstacles and the goal circle
``/usv/plan``       foxglove.SceneUpdate    ``plan``: planned mean path, 1-sigma envelope
``/usv/map``        foxglove.GeoJSON        ``mission`` and ``plan``, with an origin
``/usv/log``        foxglove.Log            ``events``
==================  ======================  =========================================

Frame ``world`` is the thesis's world frame with z up (X, Y, psi counter-clockwise from X
about z), so poses go in as they are; geographic positions go through the NED edge of
``daemon.mavlink_streams`` (x = X, y = -Y) and the origin's flat-earth conversion.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
from foxglove.messages import (
    Color,
    CylinderPrimitive,
    FrameTransform,
    GeoJson,
    LinePrimitive,
    LinePrimitiveLineType,
    LocationFix,
    LocationFixPositionCovarianceType,
    Log,
    LogLevel,
    Point3,
    Pose,
    PoseInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    TextPrimitive,
    Timestamp,
    TriangleListPrimitive,
    Vector3,
)

from daemon.mavlink_streams import Origin, ned_pose, ned_velocity
from daemon.messages import Event, Mission, PlanMessage, Severity, VehicleState
from daemon.plan_envelope import path_envelope

WORLD_FRAME = "world"
BODY_FRAME = "usv"

STANDARD_TOPICS: dict[str, type] = {
    "/tf": FrameTransform,
    "/usv/pose": PoseInFrame,
    "/usv/fix": LocationFix,
    "/usv/chart": SceneUpdate,
    "/usv/plan": SceneUpdate,
    "/usv/map": GeoJson,
    "/usv/log": Log,
}
"""Every standard topic and its message type (``get_schema()`` gives the Foxglove schema)."""
GEOGRAPHIC_TOPICS = ("/usv/fix", "/usv/map")
"""The standard topics there are only with an origin."""

SOURCE_TOPICS = ("state", "mission", "plan", "events")
"""The bus topics the view reads."""

LEVELS = {Severity.INFO: LogLevel.Info, Severity.WARNING: LogLevel.Warning,
          Severity.CRITICAL: LogLevel.Fatal}
OBSTACLE = Color(r=0.45, g=0.45, b=0.45, a=1.0)
GOAL = Color(r=0.1, g=0.7, b=0.2, a=0.35)
PLAN = Color(r=0.12, g=0.47, b=0.71, a=1.0)
ENVELOPE = Color(r=0.12, g=0.47, b=0.71, a=0.25)
LINE_PX = 3.0


def _stamp(t_ns: int) -> Timestamp:
    return Timestamp(t_ns // 1_000_000_000, t_ns % 1_000_000_000)


def _yaw(psi: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(psi / 2.0), w=math.cos(psi / 2.0))


def _points(xy: Any) -> list[Point3]:
    return [Point3(x=float(x), y=float(y), z=0.0) for x, y in xy]


def _line(kind: LinePrimitiveLineType, xy: Any, color: Color) -> LinePrimitive:
    return LinePrimitive(type=kind, thickness=LINE_PX, scale_invariant=True,
                         points=_points(xy), color=color)


def location_fix(state: VehicleState, origin: Origin, t_ns: int) -> LocationFix:
    """The pose as latitude/longitude, heading clockwise from north, ENU covariance."""
    x, y, yaw = ned_pose(state.pose)
    lat, lon = origin.to_global(x, y)
    vn, ve, _ = ned_velocity(state.pose, state.nu)
    covariance, kind = None, LocationFixPositionCovarianceType.Unknown
    if len(state.cov) == 36:  # the world (X, Y) block; ENU is (E, N) = (-Y, X)
        cxx, cxy, cyy = state.cov[0], state.cov[1], state.cov[7]
        covariance = [cyy, -cxy, 0.0, -cxy, cxx, 0.0, 0.0, 0.0, 0.0]
        kind = LocationFixPositionCovarianceType.Known
    return LocationFix(timestamp=_stamp(t_ns), frame_id=BODY_FRAME, latitude=lat,
                       longitude=lon, heading=yaw % (2.0 * math.pi),
                       velocity=Vector3(x=ve, y=vn, z=0.0), position_covariance=covariance,
                       position_covariance_type=kind)


def chart_scene(mission: Mission, t_ns: int) -> SceneUpdate:
    """The obstacles (closed outlines) and the goal (its tolerance circle, labelled)."""
    obstacles = SceneEntity(
        timestamp=_stamp(t_ns), frame_id=WORLD_FRAME, id="obstacles",
        lines=[_line(LinePrimitiveLineType.LineLoop, o.vertices, OBSTACLE)
               for o in mission.obstacles])
    gx, gy = mission.goal
    at_goal = Pose(position=Vector3(x=gx, y=gy, z=0.0), orientation=_yaw(0.0))
    diameter = 2.0 * mission.goal_tolerance
    goal = SceneEntity(
        timestamp=_stamp(t_ns), frame_id=WORLD_FRAME, id="goal",
        cylinders=[CylinderPrimitive(pose=at_goal, size=Vector3(x=diameter, y=diameter, z=0.01),
                                     bottom_scale=1.0, top_scale=1.0, color=GOAL)],
        texts=[TextPrimitive(pose=at_goal, billboard=True, font_size=14.0,
                             scale_invariant=True, color=GOAL, text="goal")])
    return SceneUpdate(entities=[obstacles, goal])


def plan_scene(plan: PlanMessage, t_ns: int) -> SceneUpdate:
    """The planned (predicted mean) path and its 1-sigma cross-track envelope as a band;
    empty entities when the plan has no path, so an old plan does not linger."""
    path = np.array(plan.mean_path, dtype=float).reshape(-1, 2)
    sigma = np.array(plan.cross_track_std, dtype=float)
    lines, triangles = [], []
    if len(path) > 1:
        lines.append(_line(LinePrimitiveLineType.LineStrip, path, PLAN))
        if len(sigma) == len(path):
            left, right = path_envelope(path, sigma)
            quads = np.stack([left[:-1], right[:-1], left[1:], right[:-1], right[1:],
                              left[1:]], axis=1).reshape(-1, 2)
            triangles.append(TriangleListPrimitive(points=_points(quads), color=ENVELOPE))
    return SceneUpdate(entities=[
        SceneEntity(timestamp=_stamp(t_ns), frame_id=WORLD_FRAME, id="plan", lines=lines),
        SceneEntity(timestamp=_stamp(t_ns), frame_id=WORLD_FRAME, id="envelope",
                    triangles=triangles)])


def map_geojson(mission: Mission | None, plan: PlanMessage | None, origin: Origin) -> GeoJson:
    """Obstacles, goal and planned path as a GeoJSON FeatureCollection for the Map panel."""

    def lon_lat(x: float, y: float) -> list[float]:
        lat, lon = origin.to_global(x, -y)  # world to NED (x = X, y = -Y)
        return [lon, lat]

    features = []
    if mission is not None:
        for k, obstacle in enumerate(mission.obstacles):
            ring = [lon_lat(*v) for v in (*obstacle.vertices, obstacle.vertices[0])]
            features.append({"type": "Feature", "properties": {"name": f"obstacle {k + 1}"},
                             "geometry": {"type": "Polygon", "coordinates": [ring]}})
        features.append({"type": "Feature",
                         "properties": {"name": f"goal +- {mission.goal_tolerance:g} m"},
                         "geometry": {"type": "Point", "coordinates": lon_lat(*mission.goal)}})
    if plan is not None and len(plan.mean_path) > 1:
        features.append({"type": "Feature", "properties": {"name": f"plan {plan.plan}"},
                         "geometry": {"type": "LineString",
                                      "coordinates": [lon_lat(*p) for p in plan.mean_path]}})
    return GeoJson(geojson=json.dumps({"type": "FeatureCollection", "features": features}))


class FoxgloveView:
    """Turns bus messages into (topic, Foxglove message) pairs; keeps the latest mission and
    plan, which the Map's GeoJSON combines. ``origin`` None: no LocationFix, no GeoJSON."""

    def __init__(self, origin: Origin | None) -> None:
        self.origin = origin
        self._mission: Mission | None = None
        self._plan: PlanMessage | None = None

    def messages(self, topic: str, value: Any, t_ns: int) -> list[tuple[str, Any]]:
        """The standard messages of one bus message on ``topic``, stamped ``t_ns`` (wall
        clock, ns since the epoch); none for topics the view does not read."""
        if topic == "state":
            x, y, psi = value.pose
            translation, rotation = Vector3(x=x, y=y, z=0.0), _yaw(psi)
            out: list[tuple[str, Any]] = [
                ("/tf", FrameTransform(timestamp=_stamp(t_ns), parent_frame_id=WORLD_FRAME,
                                       child_frame_id=BODY_FRAME, translation=translation,
                                       rotation=rotation)),
                ("/usv/pose", PoseInFrame(timestamp=_stamp(t_ns), frame_id=WORLD_FRAME,
                                          pose=Pose(position=translation,
                                                    orientation=rotation)))]
            if self.origin is not None:
                out.append(("/usv/fix", location_fix(value, self.origin, t_ns)))
            return out
        if topic == "events":
            event: Event = value
            return [("/usv/log", Log(timestamp=_stamp(t_ns), level=LEVELS[event.severity],
                                     message=event.text, name=event.source))]
        if topic == "mission":
            self._mission = value
            out = [("/usv/chart", chart_scene(value, t_ns))]
        elif topic == "plan":
            self._plan = value
            out = [("/usv/plan", plan_scene(value, t_ns))]
        else:
            return []
        if self.origin is not None:
            out.append(("/usv/map", map_geojson(self._mission, self._plan, self.origin)))
        return out
