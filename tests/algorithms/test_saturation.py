"""The predicted command against the thrust limit: the planar normal's mass outside a
circle against the exact law and sampling, the mean command against the control law
itself, the expected time over the limit against a Monte Carlo of the nonlinear plant
that counts (ideal actuator) the commands above it; the statistical linearisation of the
limit against sampling, and the prediction that carries it against the limited vessel."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import ncx2

from algorithms.control import control_law
from algorithms.error_stats import plan_controllers, predict
from algorithms.plan_io import format_plan, parse_plan
from algorithms.planner import PlanningProblem, plan
from algorithms.saturated_command import saturated_command
from algorithms.saturation import (
    Saturation,
    mean_commands,
    predicted_saturation,
    probability_outside,
)
from algorithms.scenario import load_scenario
from daemon.planner_service import PlanJob, compute_plan
from sim.montecarlo import run_plan
from sim.validation import COMPONENTS, compare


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
    predicted = predicted_saturation(fine, ctrls, 1.0, paced=False).expected_fraction
    assert abs(predicted - measured) < 0.015, (predicted, measured)
    planner_rate = predicted_saturation(coarse, ctrls, 1.0, paced=False).expected_fraction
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


def _sampled_saturation(mean, cov, limit, n=1_000_000, seed=4):
    """E[sat], E[sat'], E[pace], E[pace'] over samples of tau ~ N(mean, cov), pointwise."""
    tau = np.random.default_rng(seed).multivariate_normal(mean, cov, n)
    size = np.hypot(tau[:, 0], tau[:, 1])
    over = size > limit
    scale = np.minimum(1.0, limit / size)
    u = tau / size[:, None]
    jac = np.where(over[:, None, None],
                   scale[:, None, None] * (np.eye(2) - u[:, :, None] * u[:, None, :]), np.eye(2))
    pace_jac = np.where(over[:, None], -limit * tau / size[:, None] ** 3, 0.0)
    return (tau * scale[:, None]).mean(0), jac.mean(0), scale.mean(), pace_jac.mean(0)


@pytest.mark.parametrize(("mean", "cov"), [
    ((0.131, 0.0), [[0.025**2, 0.0], [0.0, 0.435**2]]),  # trim b's stationary command
    ((2.5, 0.3), [[0.5, 0.0], [0.0, 0.2]]),              # after a switch: far over the limit
    ((0.9, 0.1), [[0.3, 0.1], [0.1, 0.05]]),             # correlated, at the limit
    ((0.0, 0.0), [[1.0, 0.0], [0.0, 1.0]]),              # centred on zero
    ((3.0, 1.0), [[0.01, 0.0], [0.0, 0.0]]),             # no spread along one axis
])
def test_statistical_linearisation_matches_sampling(mean, cov):
    # Against a million samples of the pointwise derivatives (standard errors below 1e-3).
    # The Gauss-Hermite rule converges slowly across the limit's kink: its error on the
    # gain reaches 1e-2 (the correlated case; 2e-3 on the others), on the mean 3e-4.
    mean, cov = np.array(mean), np.array(cov)
    got = saturated_command(mean, cov, 1.0)
    want_mean, want_gain, want_pace, want_pace_gain = _sampled_saturation(mean, cov, 1.0)
    np.testing.assert_allclose(got.mean, want_mean, atol=2e-3)
    np.testing.assert_allclose(got.gain, want_gain, atol=1.2e-2)
    assert got.pace == pytest.approx(want_pace, abs=2e-3)
    np.testing.assert_allclose(got.pace_gain, want_pace_gain, atol=1.2e-2)


def test_statistical_linearisation_of_certain_commands_and_an_ideal_actuator():
    inside = saturated_command(np.array([0.3, -0.4]), np.zeros((2, 2)), 1.0)
    np.testing.assert_allclose(inside.mean, [0.3, -0.4], atol=1e-12)
    np.testing.assert_allclose(inside.gain, np.eye(2), atol=1e-12)
    over = saturated_command(np.array([0.0, 2.0]), np.zeros((2, 2)), 1.0)
    np.testing.assert_allclose(over.mean, [0.0, 1.0], atol=1e-12)  # the direction is kept
    np.testing.assert_allclose(over.gain, [[0.5, 0.0], [0.0, 0.0]], atol=1e-12)
    assert over.pace == pytest.approx(0.5)
    ideal = saturated_command(np.array([5.0, 0.0]), np.eye(2), np.inf)
    assert ideal.pace == 1.0 and np.all(ideal.gain == np.eye(2))


def test_the_prediction_holds_on_the_real_actuator_from_rest():
    # The start from rest asks for 3x the thrust limit; the limited, paced vessel (300
    # runs) against the prediction with the statistically linearised thruster, and the
    # same prediction that assumes the force applied, which misses it. Left out: the
    # first second and the end sample after the termination criterion. The servo's swing
    # from rest to the first command's azimuth is not modelled: the heading mean is off by
    # up to 0.7 sd in the first second and 0.5 sd at 1.5 s (0.16 sd with an unlimited
    # slew rate).
    sc = load_scenario("scenarios/eccbaw.toml")
    p = sc.plan(*parse_plan("ec7.5"))
    ctrls = plan_controllers(sc.vessel, p)
    pred = predict(p, sc.vessel, controllers=ctrls)
    ideal = predict(p, sc.ideal_actuator().vessel, controllers=ctrls)
    mc = run_plan(p, ctrls, sc.vessel, runs=300, samples=(pred.maneuver, pred.tau), seed=7)
    keep = (pred.t > 1.0) & (pred.t < p.duration - 0.1)
    for name in ("cross", "heading"):
        floor = 0.1 * float(pred.std(COMPONENTS[name]).max())
        real = compare(pred, mc, name, floor=floor, keep=keep)
        assert real.worst_std_ratio < 0.2 and real.worst_mean_gap < 0.6, real
        assumed = compare(ideal, mc, name, floor=floor, keep=keep)
        assert assumed.worst_std_ratio > 0.4 or assumed.worst_mean_gap > 1.2, assumed
    sat = predicted_saturation(pred, ctrls, 1.0)
    assert sat.expected_fraction == pytest.approx(mc.saturated_fraction, abs=0.06)
