"""The A* heuristic of 3.8.2 and the waypoint library of Algorithm 8 (step 4).

Obstacles are expanded by half the hull's width (a round buffer whose polygon is inscribed
in the true offset curve, so no path it allows is shorter than a real one); the corners of
the expanded obstacles, the waypoints and the goal are the nodes of a visibility graph whose
edges cost length / U, scaled by cw for edges that end at a waypoint or the goal (3.146).
scipy's Dijkstra gives every node's cost to the goal once; online, the plan's end is joined
to every node it sees, h = min_n (C_n + c_n) (3.149), less the goal tolerance.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from shapely.geometry import Polygon

from algorithms.obstacles import ObstacleMap


def corner_waypoints(
    obstacles: ObstacleMap, offset: float, clearance: float
) -> np.ndarray:
    """Waypoints off every convex corner of every obstacle, offset by ``offset`` in X and in
    Y away from the obstacle (3.8); those closer than ``clearance`` to an obstacle dropped."""
    points = []
    for poly in obstacles.polygons:
        ring = np.asarray(shapely.geometry.polygon.orient(poly, 1.0).exterior.coords)[:-1]
        prev, nxt = np.roll(ring, 1, axis=0), np.roll(ring, -1, axis=0)
        e1, e2 = ring - prev, nxt - ring
        convex = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] > 1e-12
        # outward normals of the two edges (counter-clockwise ring: normal = (dy, -dx))
        n1 = np.stack([e1[:, 1], -e1[:, 0]], -1) / np.linalg.norm(e1, axis=1)[:, None]
        n2 = np.stack([e2[:, 1], -e2[:, 0]], -1) / np.linalg.norm(e2, axis=1)[:, None]
        bisector = n1 + n2
        sign = np.where(np.abs(bisector) > 1e-9, np.sign(bisector), 0.0)
        points.append(ring[convex] + offset * sign[convex])
    if not points:
        return np.zeros((0, 2))
    pts = np.concatenate(points)
    dist, _ = obstacles.nearest(pts)
    return pts[dist.min(axis=1) >= clearance]


@dataclass(frozen=True)
class Heuristic:
    """Cost-to-go lower bound h of (3.149) over a visibility graph precomputed once."""

    obstacles: ObstacleMap
    half_width: float
    waypoints: np.ndarray
    goal: tuple[float, float]
    goal_tolerance: float
    U: float
    cw: float = 1.0

    @cached_property
    def expanded(self) -> shapely.Geometry:
        """The obstacles grown by half the hull width, slightly shrunk for visibility tests
        (a segment touching an expanded corner stays visible)."""
        grown = [p.buffer(self.half_width, quad_segs=2) for p in self.obstacles.polygons]
        geom = shapely.union_all(grown).buffer(-1e-7) if grown else Polygon()
        shapely.prepare(geom)
        return geom

    @cached_property
    def nodes(self) -> np.ndarray:
        """Expanded corners, then waypoints, then the goal (last)."""
        corners = [np.asarray(g.exterior.coords)[:-1]
                   for g in shapely.get_parts(self.expanded)] if not self.expanded.is_empty else []
        parts = [*corners, self.waypoints, np.array([self.goal])]
        return np.concatenate([np.asarray(p, dtype=float).reshape(-1, 2) for p in parts])

    @cached_property
    def _discounted(self) -> np.ndarray:
        """Per node: cw for waypoints and the goal, 1 for corners."""
        n_wp = len(self.waypoints) + 1
        out = np.ones(len(self.nodes))
        out[len(out) - n_wp:] = self.cw
        return out

    def visible(self, points: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """(n, m) whether the segment from each point to each target avoids the expanded
        obstacles."""
        n, m = len(points), len(targets)
        segs = np.stack(np.broadcast_arrays(points[:, None, :], targets[None, :, :]), axis=2)
        if self.expanded.is_empty:
            return np.ones((n, m), dtype=bool)
        lines = shapely.linestrings(segs.reshape(n * m, 2, 2))
        return ~shapely.intersects(lines, self.expanded).reshape(n, m)

    @cached_property
    def cost_to_goal(self) -> np.ndarray:
        """C_n: the least cost from every node to the goal (Dijkstra, Algorithm 8 step 5)."""
        P = self.nodes
        vis = self.visible(P, P)
        length = np.linalg.norm(P[:, None] - P[None], axis=-1)
        weight = np.where(vis, length / self.U * self._discounted[None, :], 0.0)
        np.fill_diagonal(weight, 0.0)
        # edges i -> j; Dijkstra from the goal on the transpose gives costs to the goal
        return dijkstra(csr_matrix(weight.T), indices=len(P) - 1)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """h at plan ends (n, 2): min over visible nodes of c_n + C_n, less the tolerance.

        Nodes are tried in increasing c_n + C_n, a few at a time, so the visibility test
        (the expensive part) stops at each point's first visible node, which is its min.
        """
        points = np.atleast_2d(np.asarray(points, dtype=float))
        P, C = self.nodes, self.cost_to_goal
        c = np.linalg.norm(points[:, None] - P[None], axis=-1) / self.U * self._discounted
        bound = c + C[None, :]
        order = np.argsort(bound, axis=1)
        total = np.full(len(points), np.inf)
        open_ = np.arange(len(points))
        for lo in range(0, len(P), VISIBILITY_BATCH):
            cols = order[open_, lo:lo + VISIBILITY_BATCH]
            finite = np.isfinite(bound[open_[:, None], cols])
            vis = self.visible_pairs(points[open_], P[cols]) & finite
            found = vis.any(axis=1)
            first = cols[np.arange(len(open_)), vis.argmax(axis=1)]
            total[open_[found]] = bound[open_[found], first[found]]
            open_ = open_[~found & finite.all(axis=1)]
            if open_.size == 0:
                break
        return np.maximum(total - self.goal_tolerance / self.U, 0.0)

    def visible_pairs(self, points: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """(n, m) whether the segment from point i to its own targets[i, j] avoids the
        expanded obstacles."""
        n, m = targets.shape[:2]
        if self.expanded.is_empty:
            return np.ones((n, m), dtype=bool)
        segs = np.stack(np.broadcast_arrays(points[:, None, :], targets), axis=2)
        lines = shapely.linestrings(segs.reshape(n * m, 2, 2))
        return ~shapely.intersects(lines, self.expanded).reshape(n, m)


VISIBILITY_BATCH = 3
"""Nodes per point tested for visibility at a time by ``Heuristic.__call__``."""
