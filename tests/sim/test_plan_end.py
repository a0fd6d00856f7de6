"""The end of a maneuver and of a plan, defined once (issue 16, gap 5): the instant its
termination criterion fires, in the prediction and in the Monte Carlo alike."""

from __future__ import annotations

import numpy as np

from algorithms.error_stats import ALONG, plan_controllers, predict
from algorithms.plan_io import parse_plan
from algorithms.scenario import load_scenario
from sim.montecarlo import run_plan
from sim.validation import at_switch, compare


def test_the_switches_are_the_same_instant_in_the_prediction_and_the_monte_carlo():
    sc = load_scenario("scenarios/islands_current.toml").ideal_actuator()
    plan = sc.plan(*parse_plan("eb5b5"))
    pred = predict(plan, sc.vessel)
    mc = run_plan(plan, plan_controllers(sc.vessel, plan), sc.vessel, runs=200,
                  samples=(pred.maneuver, pred.tau), seed=3)
    held = at_switch(pred)
    switch, end = int(np.flatnonzero(pred.maneuver == 1)[0]), len(pred.t) - 1
    # trim b's along-track criterion, at the second leg's first sample and the plan's end
    assert np.flatnonzero(held.any(axis=1)).tolist() == [switch, end]
    assert held[switch].tolist() == held[end].tolist() == [i == ALONG for i in range(6)]
    # every run of the Monte Carlo is there within one 0.02 s plant step past the
    # criterion (at up to twice the trim's speed)
    step = 0.02 * 2.0 * abs(plan.maneuvers[-1].nu_r[0])
    for j in (switch, end):
        assert np.all((mc.e0[:, j, ALONG] >= 0.0) & (mc.e0[:, j, ALONG] <= step))
    along = compare(pred, mc, "along", floor=0.0)
    assert along.at_switches == 2 and 0.0 < along.switch_sd_mc <= step
    assert along.at_time_std not in (pred.t[switch], pred.t[end])
