"""`usv mc --learn`: every run on its own true parameters, its own learner redesigning its
own controllers after every maneuver (tools.integrated_runs)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from algorithms.error_stats import plan_controllers
from algorithms.execution import PlanExecutor
from algorithms.learning import a_priori
from algorithms.model import PARAM_INDEX
from algorithms.obstacles import Footprint, ObstacleMap
from algorithms.plan_io import read_plan_argument
from algorithms.scenario import load_scenario
from tools.cli import main
from tools.commands._shared import prior_of
from tools.integrated_runs import integrated_runs
from tools.learning_runs import RunwiseExecutor

ROOT = Path(__file__).resolve().parents[2]
PASSAGE = str(ROOT / "scenarios" / "learn_passage.toml")
B3 = PARAM_INDEX["b3"]


def _plan(text: str):
    scenario = load_scenario(PASSAGE)
    return scenario, scenario.plan(*read_plan_argument(text))


def test_runwise_executor_commands_as_the_shared_one_until_a_run_is_redesigned():
    scenario, plan = _plan("edfw(5,0)")
    ctrls = plan_controllers(scenario.vessel, plan)
    rng = np.random.default_rng(1)
    shared, runwise = (cls(plan, ctrls, 6, 1.0) for cls in (PlanExecutor, RunwiseExecutor))
    for ex in (shared, runwise):
        ex.k[:] = np.arange(6) % len(plan.maneuvers)
        ex.tau[:] = 1.5
    nu, eta = rng.normal(0, 0.1, (6, 3)), rng.normal(0, 0.5, (6, 3))
    np.testing.assert_allclose(runwise.command(nu, eta), shared.command(nu, eta), atol=1e-12)
    np.testing.assert_allclose(runwise.pace, shared.pace, rtol=1e-12)
    other = plan_controllers(scenario.vessel.with_beta(
        np.where(np.arange(10) == B3, 2 * scenario.vessel.beta, scenario.vessel.beta)), plan)
    runwise.replace_run_controllers(4, 1, other)
    tau = runwise.command(nu, eta)
    assert not np.allclose(tau[4], shared.command(nu, eta)[4])
    np.testing.assert_allclose(np.delete(tau, 4, 0), np.delete(shared.command(nu, eta), 4, 0),
                               atol=1e-12)


def test_each_run_learns_its_own_truth():
    scenario, plan = _plan("edfw(5,0)")
    free, P0 = prior_of({"b3": 0.02})
    prior = a_priori(scenario.vessel.beta, P0, free)
    mc = integrated_runs(plan, scenario.vessel, prior, ObstacleMap(scenario.obstacles),
                         Footprint(), runs=16, rate_hz=1.0, seed=3)
    truth, final = mc.truth[:, 0], mc.final[:, 0]
    assert np.corrcoef(truth, final)[0, 1] > 0.85  # each learner followed its own plant
    assert np.std(final - truth, ddof=1) < 0.6 * np.std(truth, ddof=1)


def test_usv_mc_learn_prints_the_measured_rate_beside_the_prediction(capsys):
    assert main(["mc", PASSAGE, "--plan", "ew(5,0)", "--learn", "b3=0.02", "--runs", "8"]) == 0
    out = capsys.readouterr().out
    assert "true b3 ~ N(-0.0527, 0.02^2) per run" in out
    assert "with model uncertainty (2nd-order quadrature, 2 points" in out
    assert "with the model known" in out and "measured " in out and "95% (" in out


def test_convergence_needs_learn(capsys):
    assert main(["mc", PASSAGE, "--plan", "ew(5,0)", "--convergence"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--convergence needs --learn" in err
