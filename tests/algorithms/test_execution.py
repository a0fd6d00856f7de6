"""The plan executor's pacing: below the thrust limit its clock runs at the plan's rate; a
saturated command slows it by limit / |tau|, which keeps a saturated vessel nearer its
path in a Monte Carlo of the nonlinear plant on the real actuator."""

from __future__ import annotations

import numpy as np
import pytest

from algorithms.error_stats import plan_controllers, predict
from algorithms.execution import PlanExecutor
from algorithms.plan_io import parse_plan
from algorithms.scenario import load_scenario
from sim.montecarlo import run_plan
from sim.validation import path_deviation

SCENARIO = load_scenario("scenarios/eccbaw.toml")


def _executor(thrust_max: float, runs: int = 2) -> PlanExecutor:
    plan = SCENARIO.plan(*parse_plan("bb5b5"))
    return PlanExecutor(plan, plan_controllers(SCENARIO.vessel, plan), runs, thrust_max)


def test_the_clock_runs_at_the_plans_rate_within_the_limit():
    ex = _executor(np.inf)
    m = ex.plan.maneuvers[0]
    eta = np.array([m.reference(np.array([0.0]))[0], [5.0, 5.0, 2.0]])  # on and far off
    ex.command(np.tile(m.nu_r, (2, 1)), eta)
    ex.advance(0.1, eta)
    np.testing.assert_allclose(ex.tau, [0.1, 0.1])


def test_a_saturated_command_slows_the_clock_by_the_limit_over_the_command():
    ex = _executor(1.0)
    m = ex.plan.maneuvers[0]
    eta = np.array([m.reference(np.array([0.0]))[0], [-1.0, 0.5, 0.3]])
    tau = ex.command(np.tile(m.nu_r, (2, 1)), eta)
    magnitude = np.hypot(tau[:, 0], tau[:, 1])
    assert magnitude[0] < 1.0 < magnitude[1]
    ex.advance(0.1, eta)
    assert ex.tau == pytest.approx([0.1, 0.1 / magnitude[1]], rel=1e-12)


def test_pacing_keeps_a_saturated_vessel_nearer_its_path():
    # The SITL mission's plan from rest on the real actuator, 200 runs (benchmark, 500:
    # median path deviation 0.585 m at the plan's rate, 0.382 m paced, 0.154 m with the
    # ideal actuator; the end's 95th-percentile miss 0.269 and 0.176 m).
    plan = SCENARIO.plan(*parse_plan("ec5c5a5a5b5aw(4.5,-1)"))
    real = SCENARIO.vessel  # the scenario's actuator: the vessel's real one
    ctrls = plan_controllers(SCENARIO.vessel, plan)
    pred = predict(plan, SCENARIO.vessel, controllers=ctrls)
    kw = dict(runs=200, samples=(pred.maneuver, pred.tau), seed=5, keep_trajectories=200)
    rate = run_plan(plan, ctrls, real, executor_thrust_max=np.inf, **kw)
    paced = run_plan(plan, ctrls, real, **kw)
    assert np.median(path_deviation(paced, plan)) < 0.8 * np.median(path_deviation(rate, plan))
    assert paced.saturated_fraction < rate.saturated_fraction
    assert paced.timeouts == 0 and paced.unfinished == 0
