"""Seeded random harbour-like maps for the planner (issue 19): maps nobody tuned it for.

Each map has 3-8 polygonal obstacles (piers: long thin rectangles; islands: convex or
star-shaped polygons) within 2 m of the straight line from the start to a goal 6-12 m
away. Every obstacle after the first is placed a passage of 0.5-2.5 m from one already
there, mostly across the route, and no closer than 0.5 m to any other, so the maps are
made of passages of that width; the start's hull and the goal are kept 1 m clear. Some
maps have a mean current (``mean_force``). The same seed gives the same maps.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from shapely import affinity
from shapely.geometry import Point, Polygon

from algorithms.model import PARAM_INDEX, load_vessel
from algorithms.obstacles import Footprint
from algorithms.scenario import Scenario

PASSAGE_M = (0.5, 2.5)
DISTANCE_M = (6.0, 12.0)
OBSTACLES = (3, 8)
CLEAR_OF_ENDS_M = 1.0
NEAR_ROUTE_M = 2.0
"""Farthest an obstacle lies from the straight line from the start to the goal."""
CURRENT_SHARE = 0.4
"""Share of the maps with a mean current, of magnitude up to that of islands_current."""
MAX_FORCE = 0.0024


def _shape(rng: np.random.Generator) -> Polygon:
    """A pier (rectangle 0.3-0.6 m by 1.5-4 m) or an island (6-9 vertices, 0.5-1.5 m
    radius, convex or star-shaped), at the origin in a random orientation."""
    if rng.uniform() < 0.4:
        w, length = rng.uniform(0.3, 0.6), rng.uniform(1.5, 4.0)
        poly = Polygon([(0, -w / 2), (length, -w / 2), (length, w / 2), (0, w / 2)])
        poly = affinity.translate(poly, -length / 2, 0.0)
    else:
        n = int(rng.integers(6, 10))
        angle = np.sort(rng.uniform(0, 2 * np.pi, n))
        radius = rng.uniform(0.5, 1.5) * rng.uniform(0.6, 1.0, n)
        poly = Polygon(np.stack([radius * np.cos(angle), radius * np.sin(angle)], 1))
        if rng.uniform() < 0.5 or not poly.is_valid:
            poly = poly.convex_hull
    return affinity.rotate(poly, float(rng.uniform(0, 180)), origin=(0, 0))


def _placed(rng: np.random.Generator, shape: Polygon, anchor: Polygon | None,
            line: tuple[np.ndarray, np.ndarray]) -> Polygon:
    """shape moved near the route: onto a random point of it, or a passage of
    ``PASSAGE_M`` from anchor in a random direction (bisection on the distance)."""
    a, b = line
    if anchor is None:
        at = a + rng.uniform(0.3, 0.7) * (b - a) + rng.normal(0, 0.8, 2)
        return affinity.translate(shape, *at)
    width = rng.uniform(*PASSAGE_M)
    across = math.atan2(b[1] - a[1], b[0] - a[0]) + math.pi / 2
    theta = across + rng.choice([0.0, math.pi]) + rng.normal(0.0, 0.6)
    u = np.array([math.cos(theta), math.sin(theta)])
    c = np.array(anchor.centroid.coords[0])
    lo, hi = 0.0, 20.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if affinity.translate(shape, *(c + mid * u)).distance(anchor) < width:
            lo = mid
        else:
            hi = mid
    return affinity.translate(shape, *(c + hi * u))


def harbour_map(seed: int, index: int) -> Scenario:
    """Map ``index`` of the series ``seed``: start at the origin heading along +X, the goal
    6-12 m away within 40 degrees of ahead."""
    rng = np.random.default_rng([seed, index])
    vessel = load_vessel("icebreaker")
    footprint = Footprint()
    start = np.array([0.0, 0.0, 0.0])
    while True:
        dist, bearing = rng.uniform(*DISTANCE_M), rng.uniform(-0.7, 0.7)
        goal = np.array([dist * math.cos(bearing), dist * math.sin(bearing)])
        ends = shapely.union_all([Polygon(footprint.corners(start)[0]), Point(goal)])
        route = shapely.LineString([start[:2], goal])
        want = int(rng.integers(OBSTACLES[0], OBSTACLES[1] + 1))
        obstacles: list[Polygon] = []
        for _ in range(60 * want):
            if len(obstacles) == want:
                break
            anchor = obstacles[rng.integers(len(obstacles))] if obstacles else None
            poly = _placed(rng, _shape(rng), anchor, (start[:2], goal))
            others = [o for o in obstacles if o is not anchor]
            if (poly.distance(ends) >= CLEAR_OF_ENDS_M
                    and poly.distance(route) <= NEAR_ROUTE_M
                    and all(poly.distance(o) >= PASSAGE_M[0] for o in others)
                    and (anchor is None or poly.distance(anchor) >= PASSAGE_M[0] - 1e-6)):
                obstacles.append(poly)
        if len(obstacles) == want:
            break
    if rng.uniform() < CURRENT_SHARE:
        force = rng.uniform(0.3, 1.0) * MAX_FORCE
        angle = rng.uniform(0, 2 * np.pi)
        beta = vessel.beta.copy()
        beta[[PARAM_INDEX["fU"], PARAM_INDEX["fV"]]] = (force * math.cos(angle),
                                                        force * math.sin(angle))
        vessel = vessel.with_beta(beta)
    return Scenario(name=f"harbour_{seed}_{index}", vessel=vessel, start=start,
                    goal=(float(goal[0]), float(goal[1])), goal_tolerance=0.3, U=0.15,
                    R=math.radians(9.0), trim_duration=5.0,
                    obstacles=tuple(obstacles))


def harbour_maps(seed: int, count: int) -> list[Scenario]:
    """Maps 0 .. count-1 of the series ``seed``."""
    return [harbour_map(seed, k) for k in range(count)]


def current(scenario: Scenario) -> tuple[float, float]:
    """The mean force (fU, fV) of a map's vessel."""
    return (scenario.vessel.param("fU"), scenario.vessel.param("fV"))

