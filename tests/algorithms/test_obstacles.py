"""Obstacle geometry: distances and directions from points and from the hull."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import Polygon

from algorithms.obstacles import Footprint, ObstacleMap

BOX = Polygon([(2, -1), (4, -1), (4, 1), (2, 1)])
MAP = ObstacleMap((BOX, Polygon([(0, 3), (1, 3), (0.5, 4)])))


def test_distance_and_direction_to_each_obstacle():
    dist, direction = MAP.nearest(np.array([[0.0, 0.0], [3.0, 2.0]]))
    assert dist[0, 0] == pytest.approx(2.0) and direction[0, 0] == pytest.approx([1.0, 0.0])
    assert dist[1, 0] == pytest.approx(1.0) and direction[1, 0] == pytest.approx([0.0, -1.0])
    assert dist[0, 1] == pytest.approx(3.0) and direction[0, 1] == pytest.approx([0.0, 1.0])


def test_inside_points_are_contained_with_zero_distance():
    inside = np.array([[3.0, 0.0]])
    assert MAP.contains(inside)[0] and not MAP.contains(np.array([[0.0, 0.0]]))[0]
    assert MAP.nearest(inside)[0][0, 0] == 0.0


def test_clearance_is_measured_from_the_hull_not_the_centre():
    fp = Footprint(1.25, 0.25)
    along = np.array([[0.0, 0.0, 0.0]])           # bow toward the box
    across = np.array([[0.0, 0.0, math.pi / 2]])  # beam toward the box
    assert MAP.hull_clearance(along, fp)[0][0, 0] == pytest.approx(2.0 - 0.625)
    assert MAP.hull_clearance(across, fp)[0][0, 0] == pytest.approx(2.0 - 0.125)
    assert MAP.hull_hits(np.array([[1.4, 0.0, 0.0]]), fp)[0]
    assert not MAP.hull_hits(np.array([[1.4, 0.0, math.pi / 2]]), fp)[0]


def test_a_footprint_must_have_a_size():
    with pytest.raises(ValueError, match="positive"):
        Footprint(0.0, 0.25)


def test_hull_contact_from_corners_is_the_contact_of_the_hull_at_the_poses():
    fp = Footprint(1.25, 0.25)
    rng = np.random.default_rng(3)
    poses = np.column_stack([rng.uniform(0, 5, 200), rng.uniform(-2, 5, 200),
                             rng.uniform(-math.pi, math.pi, 200)])
    hits = MAP.hull_hits(poses, fp)
    assert 0 < hits.sum() < len(poses)
    assert np.array_equal(MAP.hulls_hit(fp.corners(poses)), hits)
    assert not ObstacleMap(()).hulls_hit(fp.corners(poses)).any()
