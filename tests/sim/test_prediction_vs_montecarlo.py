"""The predicted error statistics against a Monte Carlo of the nonlinear plant.

The benchmark (benchmarks/error_prediction.py, 10,000 runs) measured the worst
disagreement over each plan: cross-track sd within 3.3%, cross-track mean within 0.08 sd,
heading sd within 5.5%. With N = 2,000 runs a sample sd has relative standard error
1/sqrt(2N) = 1.6% and a sample mean 1/sqrt(N) = 2.2% of the sd, so the tolerances below
are the measured worst case plus three standard errors: a regression of the prediction
fails them, sampling noise does not. Every check here is of the thesis's idealisation,
the ideal actuator (``Scenario.ideal_actuator``): the real one's saturation is not in the
prediction (benchmarks/actuator_vs_montecarlo.py measures it).
"""

from __future__ import annotations

import pytest

from algorithms.error_stats import CROSS, HEADING, plan_controllers, predict
from algorithms.plan_io import parse_plan
from algorithms.scenario import load_scenario
from sim.montecarlo import run_plan
from sim.validation import compare

RUNS = 2000
CROSS_SD_TOL = 0.033 + 3 * 0.016
CROSS_MEAN_TOL = 0.08 + 3 * 0.022
HEADING_SD_TOL = 0.055 + 3 * 0.016


def _against_monte_carlo(scenario: str, plan_text: str):
    """The plan's prediction against a RUNS-run Monte Carlo: (samples, cross-track and
    heading comparisons)."""
    sc = load_scenario(scenario).ideal_actuator()
    plan = sc.plan(*parse_plan(plan_text))
    pred = predict(plan, sc.vessel)
    mc = run_plan(plan, plan_controllers(sc.vessel, plan), sc.vessel, runs=RUNS,
                  samples=(pred.maneuver, pred.tau), seed=11)
    assert mc.timeouts == 0 and mc.unfinished == 0
    return (len(pred.t), compare(pred, mc, "cross", floor=0.1 * float(pred.std(CROSS).max())),
            compare(pred, mc, "heading", floor=0.1 * float(pred.std(HEADING).max())))


@pytest.mark.slow
@pytest.mark.parametrize(
    ("scenario", "plan_text"),
    [
        ("scenarios/eccbaw.toml", "eccbaw"),  # the thesis's Figure 3-10, from rest
        ("scenarios/reverse.toml", "ehhdhh"),  # reverse and turn in place, no position feedback
        ("scenarios/waypoints.toml", "ew(3,2)w(6,0)w"),  # waypoint legs in a mean current
    ],
)
def test_prediction_matches_the_nonlinear_plant(scenario, plan_text):
    samples, cross, heading = _against_monte_carlo(scenario, plan_text)
    assert cross.samples > 0.8 * samples
    assert cross.worst_std_ratio < CROSS_SD_TOL
    assert cross.worst_mean_gap < CROSS_MEAN_TOL
    assert heading.worst_std_ratio < HEADING_SD_TOL


def test_thesis_linearisation_misses_the_start_from_rest():
    # The one-linearisation-per-maneuver mean of (3.74) is off by several sd after the
    # start from rest; this is why predict() relinearises at the mean.
    sc = load_scenario("scenarios/eccbaw.toml").ideal_actuator()
    plan = sc.plan(*parse_plan("eccbaw"))
    pred = predict(plan, sc.vessel, linearize="reference")
    mc = run_plan(plan, plan_controllers(sc.vessel, plan), sc.vessel, runs=300,
                  samples=(pred.maneuver, pred.tau), seed=5)
    cross = compare(pred, mc, "cross", floor=0.1 * float(pred.std(CROSS).max()))
    assert cross.worst_mean_gap > 0.5


@pytest.mark.slow
def test_a_reversal_switches_where_the_executor_does():
    # Reverse 5 s, then a short forward turn: the vehicle is still backing up at the
    # turn's planned end, ahead of its end pose, so its along-track criterion fired before
    # (execution.finished). A Newton iteration on the switch time diverged here (cross sd
    # off by 3.6x, heading mean by 3.7 sd, in this test's Monte Carlo); the marched switch
    # of error_flow.switch measured 0.28 and 0.10 (cross-track mean 0.14 sd): tolerances
    # are those plus three standard errors.
    _, cross, heading = _against_monte_carlo("scenarios/wall_backout.toml",
                                             "ei5cw(0.075,-0.625)c5a5b5b5")
    assert cross.worst_std_ratio < 0.28 + 3 * 0.016
    assert cross.worst_mean_gap < 0.15 + 3 * 0.022
    assert heading.worst_mean_gap < 0.10 + 3 * 0.022
