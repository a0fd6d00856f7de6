"""The heuristic's quick visibility test (ConvexPieces) against shapely, and h against the
plain min over shapely-visible nodes of 3.149."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from algorithms.heuristic import CLEAR, TOUCHING, UNSURE, ConvexPieces
from algorithms.planner import PlanningProblem, _Search
from algorithms.scenario import load_scenario

SCENARIOS = sorted(p.stem for p in Path("scenarios").glob("*.toml")
                   if load_scenario(str(p)).obstacles)


def _random_geometry(rng: np.random.Generator, star: bool) -> shapely.Geometry:
    """One to three random polygons, convex or star-shaped (mostly not convex), united."""
    polys = []
    for _ in range(rng.integers(1, 4)):
        n = rng.integers(3, 10)
        angle = np.sort(rng.uniform(0.0, 2 * np.pi, n))
        radius = rng.uniform(0.3, 2.0, n) if star else np.ones(n)
        ring = rng.uniform(-4, 4, 2) + radius[:, None] * np.stack([np.cos(angle),
                                                                   np.sin(angle)], 1)
        polys.append(Polygon(ring).buffer(0))
    return shapely.union_all(polys)


def _search(name: str) -> _Search:
    return _Search(PlanningProblem.from_scenario(load_scenario(f"scenarios/{name}.toml")), True)


def _check(geometry: shapely.Geometry, points: np.ndarray, targets: np.ndarray) -> np.ndarray:
    pieces = ConvexPieces(geometry)
    status = pieces.segments(points, pieces.shadows(targets))
    segs = np.stack(np.broadcast_arrays(points[:, None], targets[None]), axis=2)
    truth = shapely.intersects(shapely.linestrings(segs.reshape(-1, 2, 2)), geometry)
    truth = truth.reshape(status.shape)
    assert not np.any((status == TOUCHING) & ~truth)
    assert not np.any((status == CLEAR) & truth)
    return status


@pytest.mark.parametrize("star", [False, True])
def test_convex_pieces_never_contradict_shapely(star):
    rng = np.random.default_rng(11 + star)
    counts = np.zeros(3, dtype=int)
    for _ in range(15):
        geometry = _random_geometry(rng, star)
        corners = shapely.get_coordinates(geometry)
        targets = np.concatenate([rng.uniform(-7, 7, (12, 2)), corners[:6]])
        points = np.concatenate([rng.uniform(-7, 7, (120, 2)), corners[:10],
                                 targets[:4] + 1e-12])  # on corners, next to targets
        status = _check(geometry, points, targets)
        counts += np.bincount(status[:120, :12].ravel(), minlength=3)
    # between random points shapely decides only the few segments the pieces cannot: those
    # that graze a piece, or cross the convex hull of a part the pieces could not cut
    assert counts[UNSURE] < (0.1 if star else 0.01) * counts.sum()


@pytest.mark.parametrize("name", SCENARIOS)
def test_convex_pieces_of_each_scenario_never_contradict_shapely(name):
    h = _search(name).heuristic
    rng = np.random.default_rng(5)
    lo, hi = h.nodes.min(axis=0) - 1.0, h.nodes.max(axis=0) + 1.0
    _check(h.expanded, rng.uniform(lo, hi, (300, 2)), h.nodes[h._reaching])


def test_a_wall_with_an_inside_corner_is_cut_into_convex_pieces():
    wall = shapely.union_all([Polygon([(0, 0), (6, 0), (6, 1), (0, 1)]),
                              Polygon([(5, 0), (6, 0), (6, 4), (5, 4)])])
    pieces = ConvexPieces(wall)
    assert pieces.convex.all() and len(pieces.pieces) == 2
    assert shapely.union_all([Polygon(r) for r in pieces.pieces]).symmetric_difference(
        wall).area == pytest.approx(0.0, abs=1e-12)


def _shapely_visible(h, points: np.ndarray, targets: np.ndarray) -> np.ndarray:
    segs = np.stack(np.broadcast_arrays(points[:, None], targets[None]), axis=2)
    lines = shapely.linestrings(segs.reshape(-1, 2, 2))
    return ~shapely.intersects(lines, h.expanded).reshape(segs.shape[:2])


@pytest.mark.parametrize("name", SCENARIOS)
def test_visibility_graph_equals_shapely(name):
    h = _search(name).heuristic
    assert np.array_equal(h.visible(h.nodes, h.nodes), _shapely_visible(h, h.nodes, h.nodes))


@pytest.mark.parametrize("name", SCENARIOS)
def test_heuristic_equals_the_min_over_nodes_shapely_sees(name):
    h = _search(name).heuristic
    rng = np.random.default_rng(9)
    lo, hi = h.nodes.min(axis=0) - 1.0, h.nodes.max(axis=0) + 1.0
    points = rng.uniform(lo, hi, (400, 2))
    bound = (np.linalg.norm(points[:, None] - h.nodes[None], axis=-1) / h.U * h._discounted
             + h.cost_to_goal[None, :])
    seen = _shapely_visible(h, points, h.nodes) & np.isfinite(bound)
    want = np.maximum(np.where(seen, bound, np.inf).min(axis=1) - h.goal_tolerance / h.U, 0.0)
    np.testing.assert_allclose(h(points), want, rtol=1e-12, atol=0)


def test_without_obstacles_h_is_the_straight_line_to_the_goal():
    from algorithms.heuristic import Heuristic
    from algorithms.obstacles import ObstacleMap

    h = Heuristic(ObstacleMap(()), 0.125, np.zeros((0, 2)), (4.0, 1.0), 0.5, 0.15)
    points = np.array([[0.0, 0.0], [4.0, 1.2], [-3.0, 2.0]])
    want = np.maximum(np.hypot(*(points - [4.0, 1.0]).T) / 0.15 - 0.5 / 0.15, 0.0)
    assert h(points) == pytest.approx(want, rel=1e-12)


def test_h_runs_round_the_grown_corners_not_the_waypoints():
    # A 2 m block between start and goal: the shortest way round for a 0.25 m hull passes
    # the block's corners grown by 0.125 m; the waypoints sit 0.375 m off them, so an h
    # through the waypoints alone (a corner node is never visible when it lies on the
    # shrunk boundary) is above the cost of a real route.
    from algorithms.heuristic import Heuristic, corner_waypoints
    from algorithms.obstacles import ObstacleMap

    block = ObstacleMap((Polygon([(-1, -1), (1, -1), (1, 1), (-1, 1)]),))
    h = Heuristic(block, 0.125, corner_waypoints(block, 0.375, 0.25), (3.0, 0.0), 0.0, 1.0)
    # the true shortest route round the block grown by a round 0.125 m: tangent from the
    # start to the corner circle at (-1, 1), arc to its top, across, and back down alike
    d, r = np.hypot(2.0, 1.0), 0.125
    tangent_at = np.arctan2(-1.0, -2.0) + 2 * np.pi - np.arccos(r / d)
    shortest = 2 * (np.sqrt(d**2 - r**2) + r * (tangent_at - np.pi / 2)) + 2.0
    via_waypoints = np.hypot(1.625, 1.375) * 2 + 2.75
    assert shortest - 0.01 < float(h(np.array([[-3.0, 0.0]]))[0]) <= shortest < via_waypoints
