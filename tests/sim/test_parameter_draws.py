"""Per-run true parameters in the Monte Carlo (``run_plan(betas=...)``, ``parameter_draws``)."""

from __future__ import annotations

import numpy as np

from algorithms.error_stats import plan_controllers, predict
from algorithms.model import PARAM_INDEX
from algorithms.plan_io import parse_plan
from algorithms.scenario import load_scenario
from sim.montecarlo import parameter_draws, run_plan

SCENARIO = load_scenario("scenarios/eccbaw.toml")


def _run(betas: np.ndarray | None, runs: int = 6):
    plan = SCENARIO.plan(*parse_plan("ecb"))
    pred = predict(plan, SCENARIO.vessel)
    return run_plan(plan, plan_controllers(SCENARIO.vessel, plan), SCENARIO.vessel, runs=runs,
                    samples=(pred.maneuver, pred.tau), seed=3, betas=betas)


def test_the_truths_own_parameters_change_nothing():
    beta = np.tile(SCENARIO.vessel.beta, (6, 1))
    np.testing.assert_allclose(_run(beta).e0, _run(None).e0, rtol=0, atol=1e-12)


def test_each_run_flies_its_own_model():
    beta = np.tile(SCENARIO.vessel.beta, (6, 1))
    beta[3, PARAM_INDEX["b3"]] *= 2.0  # run 3 turns twice as hard for the same command
    base, other = _run(None).e0, _run(beta).e0
    changed = np.nanmax(np.abs(other - base), axis=(1, 2))
    assert changed[3] > 1e-3 and np.all(changed[[0, 1, 2, 4, 5]] < 1e-12)


def test_draws_keep_the_fixed_parameters_and_spread_the_free_ones():
    beta = SCENARIO.vessel.beta
    free = np.zeros(10, dtype=bool)
    free[[PARAM_INDEX["a11"], PARAM_INDEX["b3"]]] = True
    P = np.array([[1e-4, 2e-5], [2e-5, 4e-4]])
    draws = parameter_draws(beta, free, P, 20000, np.random.default_rng(0))
    assert np.all(draws[:, ~free] == beta[~free])
    np.testing.assert_allclose(draws[:, free].mean(axis=0), beta[free], atol=5e-4)
    np.testing.assert_allclose(np.cov(draws[:, free].T), P, rtol=0.05, atol=1e-6)
