"""Collision predictions against Monte Carlo: Algorithm 6 on System 2 (3.7.1), Algorithm 7
on the nonlinear plant.

System 2, wall at d0 = 0.1 from t0 = 5 s: benchmarks/collision_vs_montecarlo.py (20,000
runs) measured the prediction within 1.7 points of the Monte Carlo to t = 25 s. With 4,000
runs the survival fraction has a standard error of at most 0.8 points, so the tolerance is
1.7 + 3 x 0.8 points. The plant test uses 400 runs of the narrow passage's direct plan
(measured rate about 0.6, standard error 2.4 points) and accepts the factor 1.5 of the
issue on top of three standard errors, on the thesis's ideal actuator.
"""

from __future__ import annotations

import numpy as np
import pytest

from algorithms.collision import plan_collision_probability, survival_probability
from algorithms.error_stats import plan_controllers, predict
from algorithms.obstacles import Footprint, ObstacleMap
from algorithms.plan_io import parse_plan
from algorithms.scenario import load_scenario
from sim.collisions import hull_contact
from sim.montecarlo import run_plan
from sim.system2 import A2, W2, survival


def test_algorithm_6_matches_system_2_past_a_wall():
    t = np.arange(0.0, 25.0 + 1e-9, 0.01)
    d = np.where(t >= 5.0, 0.1, np.inf)
    predicted = survival_probability(A2, W2, np.array([0, 0, 1.0, 0]), t, d, np.zeros_like(t))
    measured = survival(d, t, 4000, seed=2)
    assert np.abs(predicted - measured).max() < 0.017 + 3 * 0.008


def test_algorithm_7_matches_the_plant_on_the_narrow_gap():
    sc = load_scenario("scenarios/narrow_passage.toml").ideal_actuator()
    plan = sc.plan(*parse_plan("ew(6,0)"))
    obstacles, fp = ObstacleMap(sc.obstacles), Footprint()
    p_pred = plan_collision_probability(plan, sc.vessel, obstacles, fp)
    pred = predict(plan, sc.vessel)
    mc = run_plan(plan, plan_controllers(sc.vessel, plan), sc.vessel, runs=400,
                  samples=(pred.maneuver, pred.tau), seed=4, contact=hull_contact(obstacles, fp))
    rate = mc.collision_rate()
    se = np.sqrt(rate * (1 - rate) / 400)
    assert rate / 1.5 - 3 * se < p_pred < 1.5 * rate + 3 * se
    assert rate > 0.3  # the direct route through the gap is dangerous
    with pytest.raises(ValueError, match="without a contact test"):
        run_plan(plan, plan_controllers(sc.vessel, plan), sc.vessel, runs=2,
                 samples=(pred.maneuver, pred.tau)).collision_rate()
