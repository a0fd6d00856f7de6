"""Obstacle geometry for the collision prediction and the planner (thesis 3.7.8, 3.8), by shapely.

Obstacles are shapely polygons in the world frame. The vessel is a rectangular hull
footprint centred on its reference point, so clearance is measured from the hull, not from
the centre: the thesis vessel is 1.25 m long (3.9.1); its beam is not given, and we take
0.25 m (a 5:1 model hull), which with the thesis's 1.5-width waypoint offset leaves a full
beam between a hull on a waypoint and the obstacle's corner.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely
from shapely.geometry import Polygon

from algorithms.hull_geometry import ObstacleEdges, hulls_touch

HULL_LENGTH = 1.25
HULL_WIDTH = 0.25
"""Default footprint (m): the thesis vessel's length, and our chosen beam."""


@dataclass(frozen=True)
class Footprint:
    """The hull as a length x width rectangle centred on the pose, long axis along psi."""

    length: float = HULL_LENGTH
    width: float = HULL_WIDTH

    def __post_init__(self) -> None:
        if not (self.length > 0 and self.width > 0 and np.isfinite(self.length + self.width)):
            raise ValueError(f"footprint length and width must be positive, got "
                             f"{self.length} x {self.width}")

    def corners(self, poses: np.ndarray) -> np.ndarray:
        """Hull corners (n, 4, 2) at poses (n, 3) = [X, Y, psi]."""
        poses = np.atleast_2d(poses)
        c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
        lx, ly = self._local[:, 0], self._local[:, 1]
        out = np.empty((len(poses), 4, 2))
        out[..., 0] = poses[:, 0:1] + (lx * c - ly * s)
        out[..., 1] = poses[:, 1:2] + (lx * s + ly * c)
        return out

    @cached_property
    def _local(self) -> np.ndarray:
        hx, hy = 0.5 * self.length, 0.5 * self.width
        return np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])

    def hulls(self, poses: np.ndarray) -> np.ndarray:
        """Hull polygons (n,) at poses (n, 3)."""
        return shapely.polygons(self.corners(poses))


@dataclass(frozen=True)
class ObstacleMap:
    """A set of polygonal obstacles with the queries the planner and Algorithm 7 need."""

    polygons: tuple[Polygon, ...]

    @cached_property
    def union(self) -> shapely.Geometry:
        """All obstacles as one prepared geometry (empty when there are none)."""
        geom = shapely.union_all(list(self.polygons))
        shapely.prepare(geom)
        return geom

    @cached_property
    def edges(self) -> ObstacleEdges:
        """The obstacles' ring edges as arrays, for the compiled gates."""
        return ObstacleEdges.from_polygons(self.polygons)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Whether each point (n, 2) is inside (or on the edge of) an obstacle."""
        points = np.atleast_2d(points)
        if not self.polygons:
            return np.zeros(len(points), dtype=bool)
        return shapely.intersects_xy(self.union, points[:, 0], points[:, 1])

    @cached_property
    def _prepared(self) -> np.ndarray:
        """The polygons as a prepared shapely array, for vectorised distances."""
        geoms = np.array(self.polygons, dtype=object)
        shapely.prepare(geoms)
        return geoms

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Distance (n, k) from each point (n, 2) to each of the k obstacles."""
        points = shapely.points(np.atleast_2d(points))
        return shapely.distance(points[:, None], self._prepared[None, :])

    def nearest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance (n, k) and unit direction (n, k, 2) from each point to the nearest point
        of each of the k obstacles (direction zero inside an obstacle)."""
        return self.nearest_points(shapely.points(np.atleast_2d(points)))[:2]

    def hull_clearance(
        self, poses: np.ndarray, footprint: Footprint
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distance (n, k) from the hull at each pose to each obstacle, the unit direction
        (n, k, 2) from the hull's nearest point toward the obstacle's, and that hull point
        (n, k, 2)."""
        return self.nearest_points(footprint.hulls(np.atleast_2d(poses)))

    def hull_hits(self, poses: np.ndarray, footprint: Footprint) -> np.ndarray:
        """Whether the hull at each pose (n, 3) touches any obstacle."""
        return self.hulls_hit(footprint.corners(poses))

    def hulls_hit(self, corners: np.ndarray) -> np.ndarray:
        """Whether the hull with each set of corners (n, 4, 2) touches any obstacle (by
        ``hull_geometry.hulls_touch``: a shapely call per check cost more than the check)."""
        e = self.edges
        return hulls_touch(np.ascontiguousarray(corners, dtype=float), e.edges, e.starts,
                           e.bbox)

    def nearest_points(self, geoms: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distance (n, k) from each geometry to each obstacle, the unit direction (n, k, 2)
        from its nearest point toward the obstacle's (zero where they touch), and its
        nearest point (n, k, 2), by one vectorised shortest-line query."""
        n, k = len(geoms), len(self.polygons)
        if n == 0 or k == 0:
            return np.zeros((n, k)), np.zeros((n, k, 2)), np.zeros((n, k, 2))
        line = shapely.get_coordinates(shapely.shortest_line(
            np.asarray(geoms)[:, None], self._prepared[None, :])).reshape(n, k, 2, 2)
        delta = line[:, :, 1] - line[:, :, 0]
        dist = np.hypot(delta[..., 0], delta[..., 1])
        direction = np.zeros((n, k, 2))
        ok = dist > 0.0
        direction[ok] = delta[ok] / dist[ok, None]
        return dist, direction, line[:, :, 0]
