"""The real goal: a plan succeeds only if the vessel ends within the goal tolerance, so the
predicted P_goal enters the plan's cost T / ((1 - Phit) P_goal). On reverse_out, backing
straight out (40 s, astern trims without position feedback: predicted end cross-track sd
1.1 m against a 0.3 m tolerance) is the shortest plan and as clear of the wall as any;
the planner chooses a longer one that ends at the goal, checked by a Monte Carlo of the
nonlinear plant (300 runs: a measured 0.9 has a standard error of 1.7 points)."""

from __future__ import annotations

import numpy as np
import pytest

from algorithms.error_stats import CROSS, plan_controllers, predict
from algorithms.plan_io import format_plan, parse_plan
from algorithms.planner import PlanningProblem, goal_probability, plan
from algorithms.scenario import load_scenario
from sim.montecarlo import run_plan

SCENARIO = load_scenario("scenarios/reverse_out.toml")
BACK_OUT = "eh5h5h5h5h5h5h5h5"


def _measured_p_goal(text: str, runs: int = 300) -> float:
    p = SCENARIO.plan(*parse_plan(text))
    pred = predict(p, SCENARIO.vessel)
    mc = run_plan(p, plan_controllers(SCENARIO.vessel, p), SCENARIO.vessel, runs=runs,
                  samples=(pred.maneuver, pred.tau), seed=3)
    assert mc.unfinished == 0
    end = mc.pose[:, -1, :2]  # every run at its plan's end, where its criterion put it
    return float(np.mean(np.hypot(*(end - np.array(SCENARIO.goal)).T)
                         <= SCENARIO.goal_tolerance))


@pytest.fixture(scope="module")
def chosen():
    return plan(PlanningProblem.from_scenario(SCENARIO))


def test_the_shortest_plan_backs_out_without_reaching_the_goal():
    back = SCENARIO.plan(*parse_plan(BACK_OUT))
    pred = predict(back, SCENARIO.vessel)
    assert np.hypot(*(back.end[:2] - SCENARIO.goal)) <= SCENARIO.goal_tolerance
    assert pred.std(CROSS)[-1] == pytest.approx(1.1, abs=0.1)
    assert goal_probability(pred.ref_pose[-1], pred.mean[-1], pred.cov[-1], SCENARIO.goal,
                            SCENARIO.goal_tolerance) < 0.2
    assert _measured_p_goal(BACK_OUT) < 0.2
    # the time-only search (and T / (1 - Phit) alone, no obstacle near) picks it
    assert plan(PlanningProblem.from_scenario(SCENARIO), time_only=True).duration == 40.0


def test_the_chosen_plan_ends_at_the_goal(chosen):
    text = format_plan(chosen.plan)
    assert chosen.duration > 40.0 and "w" in text  # longer, with position feedback
    assert chosen.p_goal >= 0.9 and chosen.p_hit < 0.01
    assert chosen.cost == pytest.approx(chosen.duration / ((1 - chosen.p_hit) * chosen.p_goal))
    assert _measured_p_goal(text) >= 0.9
