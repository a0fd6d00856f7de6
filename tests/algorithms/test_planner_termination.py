"""A Termination (planner budget) returns the best plan so far with a valid bound."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from shapely.geometry import Polygon

from algorithms.model import load_vessel
from algorithms.obstacles import Footprint, ObstacleMap
from algorithms.plan_io import format_plan
from algorithms.planner import NoPlanError, PlanningProblem, Termination, plan

BLOCK = Polygon([(1.5, -0.6), (2.5, -0.6), (2.5, 0.6), (1.5, 0.6)])
PROBLEM = PlanningProblem(vessel=load_vessel(), start=np.zeros(3), start_letter="e",
                          goal=(4.0, 0.0), goal_tolerance=0.4, obstacles=(BLOCK,), U=0.15,
                          R=math.radians(9.0), trim_duration=5.0, suboptimality=0.0)


@pytest.fixture(scope="module")
def exact():
    return plan(PROBLEM)


def _check_plan(result, exact) -> None:
    """Reaches the goal clear of the block; its bound holds against the exact optimum."""
    end = result.plan.end
    assert math.hypot(end[0] - 4.0, end[1]) <= 0.4
    poses = result.plan.reference(np.linspace(0, result.duration, 800))[1]
    assert not ObstacleMap((BLOCK,)).hull_hits(poses, Footprint()).any()
    assert result.cost >= exact.cost - 1e-9
    assert result.bound >= 1.0
    assert result.cost / result.bound <= exact.cost + 1e-9  # cost / bound: a lower bound


def test_an_unspent_budget_returns_the_exact_plan_proved_optimal(exact):
    result = plan(PROBLEM, termination=Termination(budget_s=math.inf))
    assert format_plan(result.plan) == format_plan(exact.plan)
    assert result.cost == exact.cost and result.bound == 1.0 and exact.bound == 1.0


def test_a_budget_spent_before_any_route_round_the_block_is_a_clear_no_plan():
    with pytest.raises(NoPlanError) as err:  # the start's direct approach hits the block
        plan(PROBLEM, termination=Termination(max_expansions=0))
    assert err.value.reason == "budget_exhausted"


@pytest.mark.parametrize("share", [0.3, 0.7])
def test_an_expansion_budget_returns_the_best_plan_so_far_with_its_bound(exact, share):
    assert exact.iterations >= 6
    budget = int(share * exact.iterations)
    result = plan(PROBLEM, termination=Termination(max_expansions=budget))
    assert result.iterations == budget
    _check_plan(result, exact)


def test_a_clock_budget_stops_within_one_expansion_of_it(exact):
    ticks = itertools.count()  # a clock that advances one second per reading
    budget_s = exact.iterations // 2
    result = plan(PROBLEM, termination=Termination(budget_s=budget_s,
                                                   clock=lambda: float(next(ticks))))
    assert result.iterations <= budget_s + 1
    assert result.iterations < exact.iterations
    _check_plan(result, exact)
