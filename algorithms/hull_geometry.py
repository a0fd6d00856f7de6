"""Nearest points between the hull footprint and the obstacles, compiled (numba nopython).

The gates of Algorithm 7 (thesis 3.7.8, ``algorithms.collision``) need, at every gate, the
hull's nearest point to every obstacle and each hull corner's nearest point on it; asking
shapely for these, a few 4-point geometries per call, thousands of times per planning run,
spent the planner's time in shapely's per-call overhead rather than in geometry. Here the
obstacles are flattened once into edge arrays (``ObstacleEdges``) and ``point_nearest`` and
``hull_nearest`` answer the same queries from inside nopython code (the compiled leg kernel),
writing into arrays the caller owns. Shapely remains the reference: the tests
(tests/algorithms/test_hull_geometry.py) compare distances and nearest points with
``shapely.distance`` and ``shapely.shortest_line``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from numba import njit
from shapely.geometry import Polygon


@dataclass(frozen=True)
class ObstacleEdges:
    """Every ring edge of k obstacles, grouped by obstacle, as plain arrays for nopython.

    ``edges`` (E, 4) rows [x0, y0, x1, y1] of the exterior and interior rings (holes);
    obstacle i's edges are ``edges[starts[i]:starts[i + 1]]`` (``starts`` (k + 1,) int64);
    ``bbox`` (k, 4) [xmin, ymin, xmax, ymax].
    """

    edges: np.ndarray
    starts: np.ndarray
    bbox: np.ndarray

    @classmethod
    def from_polygons(cls, polygons: tuple[Polygon, ...]) -> ObstacleEdges:
        """The edges of ``polygons`` (zero-length edges dropped)."""
        blocks: list[np.ndarray] = []
        starts = np.zeros(len(polygons) + 1, dtype=np.int64)
        bbox = np.full((len(polygons), 4), np.nan)
        for i, poly in enumerate(polygons):
            count = 0
            for ring in (poly.exterior, *poly.interiors):
                xy = shapely.get_coordinates(ring)
                seg = np.concatenate([xy[:-1], xy[1:]], axis=1)
                seg = seg[(seg[:, 0] != seg[:, 2]) | (seg[:, 1] != seg[:, 3])]
                blocks.append(seg)
                count += len(seg)
            starts[i + 1] = starts[i] + count
            if not poly.is_empty:
                bbox[i] = poly.bounds
        edges = (np.ascontiguousarray(np.concatenate(blocks), dtype=np.float64) if blocks
                 else np.zeros((0, 4)))
        return cls(edges=edges, starts=starts, bbox=bbox)


@njit(cache=True)
def _segment_point(px: float, py: float, x0: float, y0: float, x1: float, y1: float
                   ) -> tuple[float, float, float]:
    """Squared distance from (px, py) to segment (x0, y0)-(x1, y1) and the segment's
    nearest point (GEOS's projection factor, clamped to the end points)."""
    dx, dy = x1 - x0, y1 - y0
    t, len2 = (px - x0) * dx + (py - y0) * dy, dx * dx + dy * dy
    if t <= 0.0:
        qx, qy = x0, y0
    elif t >= len2:
        qx, qy = x1, y1
    else:
        r = t / len2
        qx, qy = x0 + r * dx, y0 + r * dy
    ex, ey = qx - px, qy - py
    return ex * ex + ey * ey, qx, qy


@njit(cache=True)
def _between(a: float, b: float, c: float) -> bool:
    """Whether c lies in the closed interval spanned by a and b."""
    return min(a, b) <= c <= max(a, b)


@njit(cache=True)
def _segments_meet(ax: float, ay: float, bx: float, by: float,
                   cx: float, cy: float, dx: float, dy: float) -> tuple[bool, float, float]:
    """Whether segments ab and cd cross or touch, and a common point if they do."""
    o1 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    o2 = (bx - ax) * (dy - ay) - (by - ay) * (dx - ax)
    o3 = (dx - cx) * (ay - cy) - (dy - cy) * (ax - cx)
    o4 = (dx - cx) * (by - cy) - (dy - cy) * (bx - cx)
    if ((o1 > 0.0 and o2 < 0.0) or (o1 < 0.0 and o2 > 0.0)) and (
            (o3 > 0.0 and o4 < 0.0) or (o3 < 0.0 and o4 > 0.0)):
        t = o3 / (o3 - o4)
        return True, ax + t * (bx - ax), ay + t * (by - ay)
    if o1 == 0.0 and _between(ax, bx, cx) and _between(ay, by, cy):
        return True, cx, cy
    if o2 == 0.0 and _between(ax, bx, dx) and _between(ay, by, dy):
        return True, dx, dy
    if o3 == 0.0 and _between(cx, dx, ax) and _between(cy, dy, ay):
        return True, ax, ay
    if o4 == 0.0 and _between(cx, dx, bx) and _between(cy, dy, by):
        return True, bx, by
    return False, 0.0, 0.0


@njit(cache=True)
def point_nearest(px: float, py: float, edges: np.ndarray, starts: np.ndarray,
                  dist_out: np.ndarray, q_out: np.ndarray) -> None:
    """Distance (k,) from (px, py) to each obstacle into ``dist_out`` and the obstacle's
    nearest point (k, 2) into ``q_out``; 0 and the point itself when the point is inside
    (even-odd over all the obstacle's rings, so a hole is outside)."""
    for i in range(len(starts) - 1):
        best, qx, qy = math.inf, px, py
        inside = False
        for e in range(starts[i], starts[i + 1]):
            x0, y0, x1, y1 = edges[e, 0], edges[e, 1], edges[e, 2], edges[e, 3]
            if (y0 > py) != (y1 > py) and px < x0 + (py - y0) * (x1 - x0) / (y1 - y0):
                inside = not inside
            d2, sx, sy = _segment_point(px, py, x0, y0, x1, y1)
            if d2 < best:
                best, qx, qy = d2, sx, sy
        if inside:
            dist_out[i], q_out[i, 0], q_out[i, 1] = 0.0, px, py
        else:
            dist_out[i], q_out[i, 0], q_out[i, 1] = math.sqrt(best), qx, qy


@njit(cache=True)
def hull_nearest(corners: np.ndarray, edges: np.ndarray, starts: np.ndarray,
                 dist_out: np.ndarray, p_out: np.ndarray, q_out: np.ndarray) -> None:
    """Distance (k,) between the hull (convex quadrilateral ``corners`` (4, 2), either
    winding) and each obstacle, both as areas, into ``dist_out``; the hull's nearest point
    into ``p_out`` (k, 2) and the obstacle's into ``q_out`` (k, 2). Where they overlap
    (crossing or touching edges, either inside the other) the distance is 0 and p = q is
    some common point."""
    area2 = 0.0
    for a in range(4):
        b = (a + 1) % 4
        area2 += corners[a, 0] * corners[b, 1] - corners[b, 0] * corners[a, 1]
    sign = 1.0 if area2 >= 0.0 else -1.0
    hxmin = min(corners[0, 0], corners[1, 0], corners[2, 0], corners[3, 0])
    hxmax = max(corners[0, 0], corners[1, 0], corners[2, 0], corners[3, 0])
    hymin = min(corners[0, 1], corners[1, 1], corners[2, 1], corners[3, 1])
    hymax = max(corners[0, 1], corners[1, 1], corners[2, 1], corners[3, 1])
    for i in range(len(starts) - 1):
        best, bpx, bpy, bqx, bqy = math.inf, 0.0, 0.0, 0.0, 0.0
        parity = 0  # bit a: corner a inside the obstacle (even-odd)
        contact, cx, cy = False, 0.0, 0.0
        for e in range(starts[i], starts[i + 1]):
            x0, y0, x1, y1 = edges[e, 0], edges[e, 1], edges[e, 2], edges[e, 3]
            # an edge off the hull's bounding box can neither meet the hull's edges nor
            # start inside it
            near = not (max(x0, x1) < hxmin or min(x0, x1) > hxmax
                        or max(y0, y1) < hymin or min(y0, y1) > hymax)
            in_hull = near  # the edge's start vertex, inside or on the hull
            for a in range(4):
                ax, ay = corners[a, 0], corners[a, 1]
                b = (a + 1) % 4
                bx, by = corners[b, 0], corners[b, 1]
                if (y0 > ay) != (y1 > ay) and ax < x0 + (ay - y0) * (x1 - x0) / (y1 - y0):
                    parity ^= 1 << a
                d2, sx, sy = _segment_point(ax, ay, x0, y0, x1, y1)
                if d2 < best:
                    best, bpx, bpy, bqx, bqy = d2, ax, ay, sx, sy
                d2, sx, sy = _segment_point(x0, y0, ax, ay, bx, by)
                if d2 < best:
                    best, bpx, bpy, bqx, bqy = d2, sx, sy, x0, y0
                if near:
                    if sign * ((bx - ax) * (y0 - ay) - (by - ay) * (x0 - ax)) < 0.0:
                        in_hull = False
                    meet, mx, my = _segments_meet(ax, ay, bx, by, x0, y0, x1, y1)
                    if meet:
                        contact, cx, cy = True, mx, my
            if in_hull:
                contact, cx, cy = True, x0, y0
            if contact:
                break
        if not contact and parity != 0:
            a = 0
            while not (parity >> a) & 1:
                a += 1
            contact, cx, cy = True, corners[a, 0], corners[a, 1]
        if contact:
            dist_out[i] = 0.0
            p_out[i, 0], p_out[i, 1], q_out[i, 0], q_out[i, 1] = cx, cy, cx, cy
        else:
            dist_out[i] = math.sqrt(best)
            p_out[i, 0], p_out[i, 1], q_out[i, 0], q_out[i, 1] = bpx, bpy, bqx, bqy


@njit(cache=True)
def hull_touches(corners: np.ndarray, edges: np.ndarray, starts: np.ndarray,
                 bbox: np.ndarray) -> bool:
    """Whether the hull (corners (4, 2)) touches or overlaps any obstacle; obstacles whose
    bounding box misses the hull's are skipped."""
    xmin, xmax = corners[:, 0].min(), corners[:, 0].max()
    ymin, ymax = corners[:, 1].min(), corners[:, 1].max()
    dist = np.empty(1)
    p = np.empty((1, 2))
    q = np.empty((1, 2))
    one = np.zeros(2, dtype=np.int64)
    for i in range(len(starts) - 1):
        if bbox[i, 0] > xmax or bbox[i, 2] < xmin or bbox[i, 1] > ymax or bbox[i, 3] < ymin:
            continue
        one[1] = starts[i + 1] - starts[i]
        hull_nearest(corners, edges[starts[i]:starts[i + 1]], one, dist, p, q)
        if dist[0] == 0.0:
            return True
    return False


@njit(cache=True)
def hulls_touch(corners: np.ndarray, edges: np.ndarray, starts: np.ndarray,
                bbox: np.ndarray) -> np.ndarray:
    """``hull_touches`` for each hull of corners (n, 4, 2): the nominal collision check."""
    out = np.zeros(corners.shape[0], dtype=np.bool_)
    for h in range(corners.shape[0]):
        out[h] = hull_touches(corners[h], edges, starts, bbox)
    return out
