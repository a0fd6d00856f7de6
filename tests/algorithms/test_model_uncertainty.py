"""Model uncertainty by Gauss-Hermite quadrature (thesis 5.3-5.4): the rule, the mapping
(5.31), the points' true closed loops (5.32)-(5.33) and the integrated planner."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.linalg import expm
from shapely.geometry import Polygon

from algorithms.collision import plan_collision_probability
from algorithms.control import closed_loop_matrix
from algorithms.model import PARAM_INDEX, load_vessel
from algorithms.model_uncertainty import (
    ModelUncertainty,
    _expm,
    hermite_rule,
    initial_state,
    parameter_points,
    plan_risk,
    point_dynamics,
)
from algorithms.plan_io import format_plan, parse_plan
from algorithms.planner import PlanningProblem, _Node, _Search, plan, plan_risk_of
from algorithms.scenario import load_scenario

SCENARIO = load_scenario("scenarios/eccbaw.toml")
BLOCK = Polygon([(1.0, -0.8), (1.6, -0.8), (1.6, -0.3), (1.0, -0.3)])


def _small(vessel=None, **kw) -> PlanningProblem:
    """A block beside the way to a goal 3 m ahead (plans in a few dozen iterations)."""
    return PlanningProblem(vessel=load_vessel() if vessel is None else vessel,
                           start=np.zeros(3), start_letter="e", goal=(3.0, 0.0),
                           goal_tolerance=0.4, obstacles=(BLOCK,), U=0.15,
                           R=math.radians(9.0), trim_duration=5.0, **kw)


def _normal_moment(k: int) -> float:
    """E[x^k] for x ~ N(0, 1): 0 for odd k, (k - 1)!! for even k."""
    return 0.0 if k % 2 else float(math.prod(range(k - 1, 0, -2)))


@pytest.mark.parametrize("order", [1, 2, 3, 4, 6, 8])
def test_the_rule_integrates_every_polynomial_of_degree_2n_minus_1(order):
    x, w = hermite_rule(order, 2)
    assert x.shape == (order**2, 2) and math.isclose(w.sum(), 1.0, rel_tol=1e-13)
    for i in range(2 * order):
        for j in range(2 * order):
            exact = _normal_moment(i) * _normal_moment(j)
            terms = w * x[:, 0] ** i * x[:, 1] ** j
            scale = float(np.abs(terms).sum())  # the rounding of a sum of large terms
            assert float(terms.sum()) == pytest.approx(exact, abs=1e-13 * scale), (i, j)
    # and no more: x^(2 n) is where the rule stops being exact
    assert float(np.dot(w, x[:, 0] ** (2 * order))) != pytest.approx(
        _normal_moment(2 * order), rel=1e-6)


def test_the_mapping_is_the_worked_example_5_38_to_5_40():
    x, _ = hermite_rule(2, 2)
    np.testing.assert_array_equal(x.T, [[-1, -1, 1, 1], [-1, 1, -1, 1]])  # (5.38)
    mean = np.array([1.0, 0.0])
    np.testing.assert_allclose(parameter_points(mean, np.diag([4.0, 4.0]), x).T,
                               [[-1, -1, 3, 3], [-2, 2, -2, 2]], atol=1e-14)  # (5.39)
    np.testing.assert_allclose(parameter_points(mean, np.diag([1.0, 0.25]), x).T,
                               [[0, 0, 2, 2], [-0.5, 0.5, -0.5, 0.5]], atol=1e-14)  # (5.40)


def test_a_point_stays_itself_when_the_variances_swap_order():
    """A sorting eigen-solver's V sqrt(D) pairs x's first coordinate with the smaller
    variance, so when the variances cross the points swap; the symmetric root does not."""
    x, _ = hermite_rule(2, 2)
    for P in (np.diag([4.0, 1.0]), np.diag([1.0, 4.0]), np.array([[2.0, 0.3], [0.3, 1.0]])):
        offsets = parameter_points(np.zeros(2), P, x)
        assert np.all(np.sign(offsets) == np.sign(x))


def test_the_compiled_exponential_is_scipys():
    rng = np.random.default_rng(4)
    for scale in (0.01, 0.5, 3.0, 20.0):
        Z = scale * rng.standard_normal((13, 13))
        np.testing.assert_allclose(_expm(Z), expm(Z), rtol=1e-11, atol=1e-11 * np.abs(
            expm(Z)).max())


@pytest.fixture(scope="module")
def search():
    u = ModelUncertainty(("b3",), np.array([[0.01**2]]))
    return _Search(PlanningProblem.from_scenario(SCENARIO, uncertainty=u), False)


def test_at_the_estimate_a_points_loop_is_the_nominal_loop(search):
    ctrl = search.controllers["a"]
    pts = point_dynamics(SCENARIO.vessel, SCENARIO.vessel.beta[None], ctrl,
                         search.dyn["a"].W, 0.5)
    np.testing.assert_allclose(pts.A0[0], closed_loop_matrix(SCENARIO.vessel, ctrl),
                               atol=1e-15)
    np.testing.assert_allclose(pts.d[0], search.dyn["a"].d, atol=1e-15)
    assert not pts.unstable[0]


def _risk(search, text: str, **kw):
    p = SCENARIO.plan(*parse_plan(text))
    ctrls = tuple(search.controllers[m.letter] for m in p.maneuvers)
    dyns = tuple(search.dyn[m.letter] for m in p.maneuvers)
    risk = search.risk if not kw else type(search.risk)(**{**search.risk.__dict__, **kw})
    return p, ctrls, plan_risk(p, risk, search.obstacles, search.problem.footprint,
                               dt_obs=search.dt_obs, controllers=ctrls, dynamics=dyns)


def test_a_sign_flipped_yaw_gain_is_an_unstable_point_counted_as_a_collision(search):
    """b3 = -0.053 with a prior sd of 0.05: the outer points of n_H = 6 reach b3 > 0, where
    the estimate's controller turns the bow the wrong way."""
    u = ModelUncertainty(("b3",), np.array([[0.05**2]]), order=6)
    wide = _Search(PlanningProblem.from_scenario(SCENARIO, uncertainty=u), False)
    _, _, risk = _risk(wide, "ecb")
    b3 = risk.betas[0, :, 0]
    assert np.any(b3 > 0) and np.all(risk.unstable == (b3 > 0))
    assert np.all(risk.p_hit_points[risk.unstable] == 1.0)
    assert np.isfinite(risk.p_hit) and risk.p_hit >= risk.weights[risk.unstable].sum()


def test_one_point_is_the_known_model(search):
    """n_H = 1 is the estimate alone: Phit of Algorithm 7, and the known planner's plan."""
    from algorithms.model_uncertainty import hermite_rule as rule
    x, w = rule(1, 1)
    p, ctrls, risk = _risk(search, "ecw(1.225,-1.475)a5a5b5b5a5", x=x, w=w)
    known = plan_collision_probability(p, SCENARIO.vessel, search.obstacles,
                                       search.problem.footprint, dt_obs=search.dt_obs,
                                       controllers=ctrls)
    assert risk.p_hit == pytest.approx(known, rel=1e-12)
    u = ModelUncertainty(("b3",), np.array([[0.01**2]]), order=1)
    one = plan(_small(uncertainty=u))
    base = plan(_small())
    assert format_plan(one.plan) == format_plan(base.plan)
    assert one.p_hit == pytest.approx(base.p_hit, rel=1e-12)
    assert one.phit_known == pytest.approx(base.p_hit, rel=1e-12)
    assert base.phit_known is None and base.risk is None and base.parameter_sd == {}


def test_the_learning_plan_narrows_the_points(search):
    _, _, risk = _risk(search, "ecw(1.225,-1.475)a5a5b5b5a5")
    sd = risk.parameter_sd[:, 0]
    assert sd[0] == pytest.approx(0.01) and np.all(np.diff(sd) <= 1e-15) and sd[-1] < sd[0] - 1e-4
    spread = np.ptp(risk.betas[:, :, 0], axis=1)  # (5.38)-(5.40): toward the estimate
    np.testing.assert_allclose(spread, 2 * sd[:-1], rtol=1e-12)
    assert risk.p_hit > 0.0 and np.all(np.isfinite(risk.mean_pose))


@pytest.mark.parametrize("bad", [
    dict(names=("b4",), covariance=[[1.0]]),
    dict(names=("b3", "b3"), covariance=np.eye(2)),
    dict(names=("b3",), covariance=[[0.0]]),
    dict(names=("b3",), covariance=[[np.nan]]),
    dict(names=("b3",), covariance=[[1.0]], order=0),
    dict(names=("b3",), covariance=[[1.0]], learning_rate_hz=0.0),
])
def test_bad_uncertainty_is_refused(bad):
    with pytest.raises(ValueError):
        ModelUncertainty(**bad)


def test_names_are_kept_in_the_order_of_beta():
    u = ModelUncertainty(("b3", "a11"), np.array([[4.0, 1.0], [1.0, 9.0]]))
    assert u.names == ("a11", "b3")
    np.testing.assert_array_equal(u.covariance, [[9.0, 1.0], [1.0, 4.0]])
    assert u.free[PARAM_INDEX["a11"]] and u.free[PARAM_INDEX["b3"]] and u.free.sum() == 2


def _evaluated(problem: PlanningProblem, p) -> tuple[float, float]:
    """(cost, Phit) of plan p as the integrated planner scores it, maneuver by maneuver."""
    s = _Search(problem, False)
    node = _Node(-1, (), problem.start, s.trims[problem.start_letter].nu, np.zeros(6),
                 np.zeros((6, 6)), 0.0, 0.0, 0.0, initial_state(s.risk))
    for m in p.maneuvers:
        node = s.uncertain_child(0, node, (m,))
    return node.cost(False, s.goal_probability(node)), float(-math.expm1(node.log_clear))


def test_practicing_emerges_with_a_large_prior_and_not_with_a_small_one():
    """Thesis 5.5.1 (ecaabaw against ebbawaw). With the thesis's small measurement noise
    (the vessel's W_s / 100; INDEX.md: its Table 5.2 implies far more information per
    mission than A.4's W_s gives) and b3's prior sd 0.05, the plan turns in place first and
    learns b3 before it passes the block, at a lower cost and risk than the known-model plan
    carries with that uncertainty; with sd 0.005 the known-model plan is the plan."""
    base = load_vessel()
    vessel = replace(base, W_s=base.W_s / 100)
    known = plan(_small(vessel))
    for sd, practices in ((0.005, False), (0.05, True)):
        problem = _small(vessel, uncertainty=ModelUncertainty(("b3",), np.array([[sd**2]])))
        integrated = plan(problem)
        same = format_plan(integrated.plan) == format_plan(known.plan)
        assert same != practices, (sd, format_plan(integrated.plan))
        if practices:
            assert integrated.plan.maneuvers[0].letter in "df"  # a turn in place
            cost, p_hit = _evaluated(problem, known.plan)
            assert integrated.cost < cost and integrated.p_hit < p_hit
            assert integrated.parameter_sd["b3"] < 0.2 * sd


def test_a_plans_risk_is_the_planners():
    problem = _small(uncertainty=ModelUncertainty(("a33", "b3"), np.diag([4e-4, 1e-4])))
    result = plan(problem)
    again = plan_risk_of(problem, result.plan)
    assert again.p_hit == result.p_hit == result.risk.p_hit
    assert dict(zip(again.names, again.parameter_sd[-1], strict=True)) == result.parameter_sd
    with pytest.raises(ValueError):
        plan_risk_of(_small(), result.plan)
