"""The search that sees the passages' risk (issue 19): its estimate against the exact
search, the bound it prints, the random maps it is measured on."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from shapely.geometry import Point, Polygon

from algorithms.model import load_vessel
from algorithms.obstacles import Footprint, ObstacleMap
from algorithms.planner import PlanningProblem, Termination, _Search, goal_probability, plan
from sim.harbour_maps import harbour_map, harbour_maps

# a 0.55 m gap on the straight line (7.5 cm each side of the hull is hit about one run
# in two), open water round the lower block
UPPER = Polygon([(2.0, 0.275), (3.0, 0.275), (3.0, 2.5), (2.0, 2.5)])
LOWER = Polygon([(2.0, -0.275), (3.0, -0.275), (3.0, -1.2), (2.0, -1.2)])
GAP = PlanningProblem(vessel=load_vessel(), start=np.zeros(3), start_letter="e",
                      goal=(5.0, 0.0), goal_tolerance=0.3, obstacles=(UPPER, LOWER), U=0.15,
                      R=math.radians(9.0), trim_duration=5.0)
EXACT = {"dominance_pruning": False, "risk_bound": False, "suboptimality": 0.0}


@pytest.fixture(scope="module")
def exact():
    return plan(replace(GAP, **EXACT))


@pytest.fixture(scope="module")
def guided():
    return plan(GAP)


def test_the_gap_is_a_passage_whose_estimated_risk_is_near_the_exact_searchs(exact):
    passages = _Search(GAP, False).heuristic.passages
    assert len(passages.log_clear) == 1
    q = -math.expm1(-passages.log_clear[0])
    assert 0.2 < q < 0.99
    assert exact.p_hit < 0.05  # the least-cost plan goes round


def test_the_estimate_is_never_above_the_cost_to_go_along_the_optimal_plan(exact):
    """On the exact search's plan, every prefix's least completion is that plan, of cost
    C*: the estimate over the prefix's survival must not exceed it (the lower bound,
    (T + h) / (1 - Phit), never does)."""
    search = _Search(GAP, False)
    ms = exact.plan.maneuvers
    node = _node_of(search, ())
    for k in range(len(ms) + 1):
        node = _node_of(search, ms[:k])
        G, h = search.heuristic.bound(node.pose[None, :2], node.T_cost)
        p = math.exp(node.log_clear)
        assert (node.T_cost + h[0]) / p <= G[0] / p <= exact.cost * (1 + 1e-9)
    p_goal = goal_probability(node.pose, node.mean, node.cov, GAP.goal, GAP.success_radius)
    assert node.cost(False, p_goal) == pytest.approx(exact.cost, rel=1e-9)


def _node_of(search: _Search, ms: tuple):
    """The search node at the end of maneuvers ms from the start (``_Search.child``)."""
    from algorithms.planner import _Node

    p = search.problem
    node = _Node(-1, (), np.asarray(p.start, float), search.trims[p.start_letter].nu,
                 np.zeros(6), np.zeros((6, 6)), 0.0, 0.0, 0.0)
    for m in ms:
        node = search.child(0, node, (m,))
    return node


def test_the_guided_search_finds_the_exact_plan_in_fewer_iterations_with_a_true_bound(
        exact, guided):
    # the same plan reached by another path of nodes gates its legs apart: 1e-7 in cost
    assert guided.cost <= exact.cost * (1 + GAP.suboptimality + 1e-6)
    assert guided.iterations < exact.iterations
    assert guided.bound >= 1.0
    assert guided.cost / guided.bound <= exact.cost * (1 + 1e-9)  # a lower bound


def test_a_budget_returns_a_plan_with_a_bound_that_holds(exact):
    result = plan(GAP, termination=Termination(max_expansions=max(3, exact.iterations // 8)))
    end = result.plan.end
    assert math.hypot(end[0] - GAP.goal[0], end[1]) <= GAP.goal_tolerance
    assert result.cost >= exact.cost * (1 - 1e-9)
    assert result.cost / result.bound <= exact.cost * (1 + 1e-9)


def test_a_map_where_only_a_detour_is_clear_gets_a_plan_within_few_iterations():
    """A wall across the route with a gap narrower than the hull: the visibility graph
    goes round it, and a spent iteration budget returns the best plan so far, not
    'no plan'."""
    wall = (Polygon([(2.5, 0.1), (2.8, 0.1), (2.8, 1.6), (2.5, 1.6)]),
            Polygon([(2.5, -0.1), (2.8, -0.1), (2.8, -1.6), (2.5, -1.6)]))
    problem = replace(GAP, obstacles=wall, max_iterations=60)
    result = plan(problem)
    poses = result.plan.reference(np.linspace(0, result.duration, 600))[1]
    assert not ObstacleMap(wall).hull_hits(poses, Footprint()).any()
    assert np.abs(poses[:, 1]).max() > 1.6  # round a wall's end
    assert result.bound >= 1.0


def test_the_random_maps_are_seeded_and_reproducible():
    a, b = harbour_maps(7, 3), harbour_maps(7, 3)
    assert [m.goal for m in a] == [m.goal for m in b]
    assert all(x.equals(y) for m, n in zip(a, b, strict=True)
               for x, y in zip(m.obstacles, n.obstacles, strict=True))
    assert [m.vessel.param("fV") for m in a] == [m.vessel.param("fV") for m in b]
    assert harbour_map(8, 0).goal != a[0].goal
    for m in a + harbour_maps(8, 2):
        assert 3 <= len(m.obstacles) <= 8
        assert 6.0 <= math.hypot(*m.goal) <= 12.0
        for k, o in enumerate(m.obstacles):
            assert o.distance(Point(m.goal)) >= 1.0
            gaps = [o.distance(q) for j, q in enumerate(m.obstacles) if j != k]
            assert min(gaps) >= 0.5 - 1e-6

