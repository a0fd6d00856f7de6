"""Compiled hull and point nearest points (algorithms.hull_geometry) against shapely."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from algorithms.hull_geometry import ObstacleEdges, hull_nearest, hulls_touch, point_nearest
from algorithms.obstacles import Footprint

FOOTPRINT = Footprint(1.25, 0.25)
OBSTACLES = (
    Polygon([(1.0, 0.5), (2.2, 0.6), (2.4, 1.6), (1.2, 2.0)]),                  # convex quad
    Polygon([(-3, -3), (-1, -3), (-1, -2.5), (-2.5, -2.5), (-2.5, -1), (-3, -1)]),  # L
    Polygon([(-2.5, 0.5), (-0.5, 0.5), (-0.5, 2.5), (-2.5, 2.5)],             # with a hole
            [[(-2.0, 1.0), (-1.0, 1.0), (-1.0, 2.0), (-2.0, 2.0)]]),
    Polygon([(0.5, -2.0), (2.5, -1.9), (2.5, -1.88), (0.5, -1.97)]),            # sliver
    Polygon([(2.0, -0.5), (3.0, 0.0), (2.2, 0.3)]),                              # triangle
)
TIE = 1e-9


def compiled_hull(corners: np.ndarray, obstacles: ObstacleEdges
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    k = len(obstacles.starts) - 1
    dist, p, q = np.full(k, np.nan), np.full((k, 2), np.nan), np.full((k, 2), np.nan)
    hull_nearest(corners, obstacles.edges, obstacles.starts, dist, p, q)
    return dist, p, q


def compiled_point(point: np.ndarray, obstacles: ObstacleEdges
                   ) -> tuple[np.ndarray, np.ndarray]:
    k = len(obstacles.starts) - 1
    dist, q = np.full(k, np.nan), np.full((k, 2), np.nan)
    point_nearest(float(point[0]), float(point[1]), obstacles.edges, obstacles.starts, dist, q)
    return dist, q


def _candidates(points: np.ndarray, segments: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distances (n m,) and nearest points (n m, 2) from points (n, 2) to segments (m, 4)."""
    a, b = segments[None, :, :2], segments[None, :, 2:]
    ab = b - a
    r = np.clip(((points[:, None] - a) * ab).sum(-1) / (ab * ab).sum(-1), 0.0, 1.0)
    q = a + r[..., None] * ab
    return np.hypot(*(q - points[:, None]).transpose(2, 0, 1)).ravel(), q.reshape(-1, 2)


def _unique_pair(pairs: np.ndarray, dist: np.ndarray) -> bool:
    """Whether no other candidate point pair (n, 4) is within TIE of the nearest one."""
    best = int(np.argmin(dist))
    other = np.abs(pairs - pairs[best]).max(axis=1) > TIE
    return not np.any(dist[other] < dist[best] + TIE)


def _hull_pair_is_unique(corners: np.ndarray, poly: Polygon) -> bool:
    """Whether the hull-obstacle nearest pair is unique among the corner-to-edge and
    vertex-to-hull-edge candidates."""
    obstacle = ObstacleEdges.from_polygons((poly,)).edges
    hull = np.concatenate([corners, np.roll(corners, -1, axis=0)], axis=1)
    d1, q1 = _candidates(corners, obstacle)
    d2, p2 = _candidates(obstacle[:, :2], hull)
    pairs = np.concatenate([
        np.concatenate([np.repeat(corners, len(obstacle), axis=0), q1], axis=1),
        np.concatenate([p2, np.repeat(obstacle[:, :2], 4, axis=0)], axis=1)])
    return _unique_pair(pairs, np.concatenate([d1, d2]))


def _point_pair_is_unique(point: np.ndarray, poly: Polygon) -> bool:
    d, q = _candidates(point[None], ObstacleEdges.from_polygons((poly,)).edges)
    return _unique_pair(np.concatenate([np.repeat(point[None], len(q), axis=0), q], axis=1), d)


def _on(geom: shapely.Geometry, point: np.ndarray) -> bool:
    """Whether point is in geom, to rounding (a crossing point is computed, not exact)."""
    return shapely.distance(geom, shapely.Point(point)) <= 1e-12


def test_random_hull_poses_agree_with_shapely():
    rng = np.random.default_rng(7)
    n = 300
    poses = np.column_stack([rng.uniform(-3, 3, (n, 2)), rng.uniform(-math.pi, math.pi, n)])
    all_corners = FOOTPRINT.corners(poses)
    obstacles = ObstacleEdges.from_polygons(OBSTACLES)
    ref = np.array(OBSTACLES, dtype=object)
    hulls = shapely.polygons(all_corners)
    want_dist = shapely.distance(hulls[:, None], ref[None, :])
    want_line = shapely.get_coordinates(shapely.shortest_line(
        hulls[:, None], ref[None, :])).reshape(n, len(ref), 2, 2)
    points = shapely.points(all_corners)
    want_pdist = shapely.distance(points[..., None], ref[None, None, :])
    want_pline = shapely.get_coordinates(shapely.shortest_line(
        points[..., None], ref[None, None, :])).reshape(n, 4, len(ref), 2, 2)
    checked = contacts = 0
    for j, corners in enumerate(all_corners):
        dist, p, q = compiled_hull(corners, obstacles)
        np.testing.assert_allclose(dist, want_dist[j], rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.hypot(*(q - p).T), dist, rtol=0, atol=1e-12)
        for i, poly in enumerate(OBSTACLES):
            if dist[i] == 0.0:
                contacts += 1
                assert _on(poly, p[i]) and _on(shapely.polygons(corners), p[i])
            elif _hull_pair_is_unique(corners, poly):
                checked += 1
                np.testing.assert_allclose(p[i], want_line[j, i, 0], rtol=0, atol=1e-9)
                np.testing.assert_allclose(q[i], want_line[j, i, 1], rtol=0, atol=1e-9)
        for a, corner in enumerate(corners):
            pdist, pq = compiled_point(corner, obstacles)
            np.testing.assert_allclose(pdist, want_pdist[j, a], rtol=0, atol=1e-12)
            np.testing.assert_allclose(np.hypot(*(pq - corner).T), pdist, rtol=0, atol=1e-12)
            for i, poly in enumerate(OBSTACLES):
                if pdist[i] > 0.0 and _point_pair_is_unique(corner, poly):
                    np.testing.assert_allclose(pq[i], want_pline[j, a, i, 1], rtol=0,
                                               atol=1e-9)
    # the poses exercise both branches
    assert contacts > 20 and checked > 1000


def test_ring_layout_and_no_obstacles():
    obstacles = ObstacleEdges.from_polygons(OBSTACLES)
    assert obstacles.edges.shape == (4 + 6 + 8 + 4 + 3, 4)
    assert obstacles.starts.tolist() == [0, 4, 10, 18, 22, 25]
    np.testing.assert_array_equal(obstacles.bbox[2], [-2.5, 0.5, -0.5, 2.5])
    # a repeated vertex adds no zero-length edge
    assert len(ObstacleEdges.from_polygons((Polygon([(0, 0), (1, 0), (1, 0), (0, 1)]),)
                                           ).edges) == 3
    empty = ObstacleEdges.from_polygons(())
    assert empty.edges.shape == (0, 4) and empty.starts.tolist() == [0]
    assert empty.starts.dtype == np.int64 and empty.bbox.shape == (0, 4)
    corners = FOOTPRINT.corners(np.array([0.0, 0.0, 0.3]))[0]
    assert compiled_hull(corners, empty)[0].shape == (0,)
    assert compiled_point(corners[0], empty)[0].shape == (0,)


BIG = Polygon([(-10, -10), (10, -10), (10, 10), (-10, 10)])
SMALL = Polygon([(-0.1, -0.05), (0.1, -0.05), (0.0, 0.08)])
HOLED = Polygon([(-5, -5), (5, -5), (5, 5), (-5, 5)], [[(-2, -1), (2, -1), (2, 1), (-2, 1)]])


@pytest.mark.parametrize(("pose", "poly"), [
    ((1.0, 0.9, 0.4), OBSTACLES[0]),   # overlapping: edges cross
    ((0.0, 0.0, 1.0), BIG),            # hull inside the obstacle
    ((0.0, 0.0, 0.2), SMALL),          # obstacle inside the hull
    ((1.625, 0.0, 0.0), BIG.difference(Polygon([(1, -1), (3, -1), (3, 1), (1, 1)]))),
])
def test_contact_is_distance_zero_at_a_common_point(pose, poly):
    corners = FOOTPRINT.corners(np.array(pose))[0]
    dist, p, q = compiled_hull(corners, ObstacleEdges.from_polygons((poly,)))
    assert shapely.distance(shapely.polygons(corners), poly) == 0.0
    assert dist[0] == 0.0 and np.array_equal(p, q)
    assert _on(poly, p[0]) and _on(shapely.polygons(corners), p[0])


def test_hull_inside_a_hole_is_clear_of_the_hole_s_ring():
    corners = FOOTPRINT.corners(np.array([0.3, 0.2, 0.1]))[0]
    dist, p, q = compiled_hull(corners, ObstacleEdges.from_polygons((HOLED,)))
    want = shapely.distance(shapely.polygons(corners), HOLED)
    assert 0.5 < want < 1.0 and dist[0] == pytest.approx(want, abs=1e-12)
    assert q[0, 1] == pytest.approx(1.0)  # on the hole's upper edge, not the outer ring
    line = shapely.get_coordinates(shapely.shortest_line(shapely.polygons(corners), HOLED))
    np.testing.assert_allclose(np.concatenate([p[0], q[0]]), line.ravel(), atol=1e-9)


def test_points_inside_a_hole_on_an_edge_and_inside():
    obstacles = ObstacleEdges.from_polygons((HOLED,))
    dist, q = compiled_point(np.array([0.5, 0.25]), obstacles)  # in the hole
    assert dist[0] == pytest.approx(0.75, abs=1e-12) and q[0] == pytest.approx([0.5, 1.0])
    dist, q = compiled_point(np.array([3.0, -1.0]), obstacles)  # on the exterior's body
    assert dist[0] == 0.0 and q[0].tolist() == [3.0, -1.0]
    dist, q = compiled_point(np.array([1.0, -1.0]), obstacles)  # on the hole's edge
    assert dist[0] == 0.0 and q[0].tolist() == [1.0, -1.0]
    dist, q = compiled_point(np.array([5.0, 2.0]), obstacles)   # on the outer edge
    assert dist[0] == 0.0 and q[0].tolist() == [5.0, 2.0]
    dist, q = compiled_point(np.array([6.0, 7.0]), obstacles)   # outside, nearest a vertex
    assert dist[0] == pytest.approx(math.hypot(1.0, 2.0), abs=1e-12)
    assert q[0].tolist() == [5.0, 5.0]


def test_the_nominal_hull_check_agrees_with_shapely():
    # hulls_touch is the planner's nominal collision test of every candidate maneuver
    rng = np.random.default_rng(8)
    poses = np.column_stack([rng.uniform(-3.5, 3.5, 2000), rng.uniform(-3.5, 3.5, 2000),
                             rng.uniform(-math.pi, math.pi, 2000)])
    corners = FOOTPRINT.corners(poses)
    e = ObstacleEdges.from_polygons(OBSTACLES)
    expected = shapely.intersects(shapely.polygons(corners), shapely.union_all(OBSTACLES))
    assert 200 < expected.sum() < 1800
    assert np.array_equal(hulls_touch(corners, e.edges, e.starts, e.bbox), expected)
