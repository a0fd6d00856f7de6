"""The predicted command against the thrust limit: the planar normal's mass outside a
circle against the exact law and sampling, the mean command against the control law
itself, and the expected time over the limit against a Monte Carlo of the nonlinear plant
that counts (ideal actuator) the commands above it."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import ncx2

from algorithms.control import control_law
from algorithms.error_stats import plan_controllers, predict
from algorithms.plan_io import format_plan, parse_plan
from algorithms.planner import PlanningProblem, plan
from algorithms.saturation import (
    Saturation,
    mean_commands,
    predicted_saturation,
    probability_outside,
)
from algorithms.scenario import load_scenario
from daemon.planner_service import PlanJob, compute_plan
from sim.montecarlo import run_plan


def test_mass_outside_a_circle_matches_the_noncentral_chi_square_and_sampling():
    # isotropic: |x|^2 / s^2 is non-central chi-square with 2 degrees of freedom
    for m, s, radius in ([(0.3, -0.2), 0.4, 1.0], [(2.0, 1.0), 0.3, 1.0], [(0.0, 0.0), 1e-3, 1.0]):
        want = ncx2.sf((radius / s) ** 2, 2, (np.hypot(*m) / s) ** 2)
        got = probability_outside(np.array(m), s**2 * np.eye(2), radius)
        assert got == pytest.approx(want, abs=1e-9)
    # correlated, some nearly degenerate: a million samples (standard error below 5e-4)
    rng = np.random.default_rng(2)
    for _ in range(6):
        m = rng.normal(0.0, 0.8, 2)
        L = rng.normal(0.0, 0.5, (2, 2)) * [[1.0, 1.0], [1.0, rng.choice([1.0, 1e-3])]]
        S = L @ L.T
        x = rng.multivariate_normal(m, S, 1_000_000)
        want = np.mean(np.hypot(x[:, 0], x[:, 1]) > 1.0)
        assert probability_outside(m, S, 1.0) == pytest.approx(want, abs=2.5e-3)
    # a deterministic command: inside or outside
    assert probability_outside(np.array([0.5, 0.0]), np.zeros((2, 2)), 1.0) == 0.0
    assert probability_outside(np.array([1.5, 0.0]), np.zeros((2, 2)), 1.0) == 1.0
    assert probability_outside(np.array([5.0, 0.0]), np.eye(2), np.inf) == 0.0


def test_mean_command_is_the_control_law_at_the_mean_state():
    sc = load_scenario("scenarios/eccbaw.toml")
    p = sc.plan(*parse_plan("eccbaw"))
    ctrls = plan_controllers(sc.vessel, p)
    pred = predict(p, sc.vessel, controllers=ctrls)
    pose, nu_r = pred.mean_pose, pred.ref_nu
    want = np.stack([control_law(ctrls[k], nu_r[i] + pred.mean[i, :3], pose[i], pred.ref_pose[i])
                     for i, k in enumerate(pred.maneuver)])
    np.testing.assert_allclose(mean_commands(pred, ctrls), want, rtol=0, atol=1e-12)


@pytest.mark.parametrize(("scenario", "plan_text"), [
    ("scenarios/eccbaw.toml", "eccbaw"),   # from rest, then the turns' switches
    ("scenarios/reverse.toml", "ehhdhh"),  # reversing and turning in place
    ("scenarios/eccbaw.toml", "bb5b5b5"),  # at trim b's speed: only the noise
])
def test_expected_time_over_the_limit_matches_the_monte_carlo(scenario, plan_text):
    # Measured (1,000 runs): 20.1%, 5.5%, 2.2% of the commands; predicted at 0.1 s
    # samples 20.3%, 6.2%, 2.0% and at the planner's 0.5 s (coarser samples smear the
    # decay after each switch's jump, conservatively) 21.6%, 7.8%, 2.0%. Tolerances:
    # those gaps and about three times the 500-run Monte Carlo's spread over seeds.
    sc = load_scenario(scenario).ideal_actuator()  # counted, not applied
    p = sc.plan(*parse_plan(plan_text))
    ctrls = plan_controllers(sc.vessel, p)
    fine = predict(p, sc.vessel, controllers=ctrls, dt=0.1)
    coarse = predict(p, sc.vessel, controllers=ctrls)
    mc = run_plan(p, ctrls, sc.vessel, runs=500, samples=(coarse.maneuver, coarse.tau),
                  seed=3, count_above=1.0)
    measured = mc.saturated_fraction
    predicted = predicted_saturation(fine, ctrls, 1.0).expected_fraction
    assert abs(predicted - measured) < 0.015, (predicted, measured)
    planner_rate = predicted_saturation(coarse, ctrls, 1.0).expected_fraction
    assert measured - 0.01 < planner_rate < measured + 0.035, (planner_rate, measured)


def test_the_planner_and_the_daemon_say_when_a_plan_needs_more_thrust():
    limited = load_scenario("scenarios/wall_backout.toml")  # the vessel's real actuator
    sc = limited.ideal_actuator()
    ideal = plan(PlanningProblem.from_scenario(sc))
    assert ideal.saturation.describe().startswith("Ideal actuator: no thrust limit")
    result = plan(PlanningProblem.from_scenario(limited))
    assert result.saturation.exceeded and result.saturation.peak > 2.0
    assert format_plan(result.plan) == format_plan(ideal.plan)  # the search ignores the limit
    assert "exceed the thrust limit of 1 model unit of tau " in result.saturation.describe()
    outcome = compute_plan(PlanJob(1, limited, limited.start))
    assert outcome.saturation == result.saturation.describe()
    assert compute_plan(PlanJob(2, sc, sc.start)).saturation == ""


def test_the_thrust_sentence_is_one_finished_sentence_with_its_unit():
    over = Saturation(1.0, 0.35, 12.04, 3.21, 0.5, 60.0)
    assert over.describe() == (
        "The predicted commands exceed the thrust limit of 1 model unit of tau 35% of the "
        "time (the mean command for 12.0 s of 60.0 s, peaking at 3.2 times the limit at "
        "0.5 s), so the error envelope and Phit, which assume every command is applied in "
        "full, are likely optimistic.")
    within = Saturation(1.0, 0.003, 0.0, 0.8, 2.0, 60.0)
    assert within.describe() == ("The predicted commands stay within the thrust limit of 1 "
                                 "model unit of tau (above it 0.3% of the time).")
    ideal = Saturation(float("inf"), 0.0, 0.0, 0.52, 1.0, 60.0)
    assert ideal.describe() == ("Ideal actuator: no thrust limit (the mean command peaks at "
                                "0.52 model units of tau).")
