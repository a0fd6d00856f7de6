"""Predicted parameter convergence (thesis 4.2-4.4): the moments of R, the Hessians of 4.3.8,
the partitions, the prior as the bound, incrementality, and the CLI's --learn."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from algorithms.convergence import (
    add_sample,
    advance_leg,
    expected_inverse,
    inverse_hessians,
    learning_problem,
    parameter_covariance,
    predict_convergence,
    propagate,
    start,
)
from algorithms.error_stats import maneuver_dynamics, plan_controllers, predict, predict_leg
from algorithms.plan_io import read_plan_argument
from algorithms.scenario import load_scenario
from tools.cli import main
from tools.commands._shared import prior_of

ROOT = Path(__file__).resolve().parents[2]
FIG48 = str(ROOT / "scenarios" / "fig48_ebbbawaw.toml")
PLAN = "ebbbaw(4.2,1.0)aw"


def _scalar_ar1(a: float, b: float, W: float, N: int):
    """The prediction's state for the scalar system (4.37) phi_i+1 = a phi_i + b + w from 0."""
    state, mean, var = start(1, error_dim=1), 0.0, 0.0
    for _ in range(N):
        mean, var = a * mean + b, a * a * var + W
        state = propagate(state, np.array([[a]]))
        state = add_sample(state, np.array([[1.0]]), np.array([mean]), np.array([[var]]))
    return state


def test_scalar_correlated_case_against_a_direct_monte_carlo_of_R_inverse():
    """(4.50), var(R) and (4.58)-(4.60) for correlated, non-central data from phi_0 = 0, with
    a prior R0: E[R] and var(R) are exact, the second-order E[R^-1] is within 1% of the
    Monte Carlo where the zeroth order 1/E[R] is 4% low."""
    a, b, W, N, R0 = 0.9, 0.05, 0.04, 40, 3.0
    state = _scalar_ar1(a, b, W, N)
    rng = np.random.default_rng(3)
    runs = 200_000
    phi, R = np.zeros(runs), np.zeros(runs)
    for _ in range(N):
        phi = a * phi + b + np.sqrt(W) * rng.standard_normal(runs)
        R += phi**2
    assert state.moment[0, 0] == pytest.approx(R.mean(), rel=0.005)
    assert state.cov4[0, 0, 0, 0] == pytest.approx(R.var(), rel=0.02)
    mc = np.mean(1.0 / (R + R0))
    second = expected_inverse(np.array([[state.moment[0, 0] + R0]]), state.cov4)[0, 0]
    zeroth = 1.0 / (state.moment[0, 0] + R0)
    assert second == pytest.approx(mc, rel=0.01)
    assert zeroth < 0.97 * mc


def test_cross_moments_of_a_two_dimensional_correlated_system_against_monte_carlo():
    """cov(R_a, R_b) of (4.56) for m = 2 with a non-symmetric filter a (the dlyap trap of
    the thesis notes, ../shared/thesis/INDEX.md): every element within 3% of a Monte Carlo."""
    a = np.array([[0.8, 0.15], [-0.1, 0.6]])
    b, W, N = np.array([0.1, -0.05]), np.array([[0.02, 0.005], [0.005, 0.01]]), 25
    state, mean, cov = start(2, error_dim=2), np.zeros(2), np.zeros((2, 2))
    for _ in range(N):
        mean, cov = a @ mean + b, a @ cov @ a.T + W
        state = add_sample(propagate(state, a), np.eye(2), mean, cov)
    rng = np.random.default_rng(4)
    runs = 100_000
    L = np.linalg.cholesky(W)
    phi, R = np.zeros((runs, 2)), np.zeros((runs, 2, 2))
    for _ in range(N):
        phi = phi @ a.T + b + rng.standard_normal((runs, 2)) @ L.T
        R += phi[:, :, None] * phi[:, None, :]
    flat = R.reshape(runs, 4)
    mc = np.cov(flat.T).reshape(2, 2, 2, 2)
    np.testing.assert_allclose(state.moment, R.mean(axis=0), rtol=0.01)
    np.testing.assert_allclose(state.cov4, mc, rtol=0.03, atol=0.03 * np.abs(mc).max())


def test_hessians_of_the_inverse_against_finite_differences_and_the_printed_2x2_case():
    rng = np.random.default_rng(5)
    A = rng.standard_normal((3, 3))
    R = A @ A.T + 3 * np.eye(3)
    iu, ju = np.triu_indices(3)

    def f(r: np.ndarray) -> np.ndarray:
        M = np.zeros((3, 3))
        M[iu, ju] = r
        M[ju, iu] = r
        return np.linalg.inv(M)[iu, ju]

    r0, h = R[iu, ju], 1e-4
    K = len(r0)
    fd = np.zeros((K, K, K))
    for p in range(K):
        for q in range(K):
            ep, eq = np.eye(K)[p] * h, np.eye(K)[q] * h
            fd[:, p, q] = (f(r0 + ep + eq) - f(r0 + ep - eq) - f(r0 - ep + eq)
                           + f(r0 - ep - eq)) / (4 * h * h)
    np.testing.assert_allclose(inverse_hessians(R), fd, rtol=1e-5, atol=1e-7)
    # (4.80)-(4.82) for m = 2
    R11, R12, R22 = 2.0, 0.7, 1.5
    det = R11 * R22 - R12**2
    C1, C2 = R12**2 + R11 * R22, 3 * R12**2 + R11 * R22
    H1 = np.array([[2 * R22**3, -4 * R12 * R22**2, 2 * R12**2 * R22],
                   [-4 * R12 * R22**2, 2 * R22 * C2, -2 * R12 * C1],
                   [2 * R12**2 * R22, -2 * R12 * C1, 2 * R12**2 * R11]]) / det**3
    H3 = np.array([[2 * R12**2 * R22, -2 * R12 * C1, 2 * R11 * R12**2],
                   [-2 * R12 * C1, 2 * R11 * C2, -4 * R11**2 * R12],
                   [2 * R11 * R12**2, -4 * R11**2 * R12, 2 * R11**3]]) / det**3
    H = inverse_hessians(np.array([[R11, R12], [R12, R22]]))
    np.testing.assert_allclose(H[0], H1, rtol=1e-12)
    np.testing.assert_allclose(H[2], H3, rtol=1e-12)


@pytest.fixture(scope="module")
def fig48():
    sc = load_scenario(FIG48)
    start_letter, items, _ = read_plan_argument(PLAN)
    plan = sc.plan(start_letter, items)
    vessel = sc.vessel
    ctrls = plan_controllers(vessel, plan)
    dyns = tuple(maneuver_dynamics(vessel, c, vessel.W_nu) for c in ctrls)
    errors = predict(plan, vessel, dt=0.5, controllers=ctrls)
    return sc, plan, ctrls, dyns, errors


def _problem(vessel, sd: dict[str, float], rate: float = 1.0):
    free, P0 = prior_of(sd)
    return learning_problem(vessel, free, P0, rate)


def test_a_channel_without_free_parameters_contributes_nothing(fig48):
    """a11 alone and a11 beside the yaw channel's b3 and a33: the same a11 prediction, and
    the problem has only the rows of the channels with free parameters."""
    sc, plan, ctrls, dyns, errors = fig48
    alone = _problem(sc.vessel, {"a11": 0.1})
    both = _problem(sc.vessel, {"a11": 0.1, "a33": 1.0, "b3": 0.04})
    assert alone.xi_map.shape == (1, 7) and both.xi_map.shape == (3, 7)
    p1 = predict_convergence(plan, ctrls, dyns, errors, alone)
    p3 = predict_convergence(plan, ctrls, dyns, errors, both)
    np.testing.assert_allclose(p1.std[:, 0], p3.std[:, 0], rtol=1e-12)
    assert p3.std[-1, 0] < 0.3 * p3.prior_std[0]


def test_a_parameter_the_plan_cannot_excite_keeps_its_prior(fig48):
    """b3 on a straight line (trims b only): tau_y only follows the noise, so b3 keeps its
    prior (within 5%); with a prior so weak that E[R] is the data's alone, nearly singular
    (r and tau_y move together), the prediction is still finite, positive and <= the prior."""
    sc = fig48[0]
    start_letter, items, _ = read_plan_argument("ebbbbb")
    plan = sc.plan(start_letter, items)
    ctrls = plan_controllers(sc.vessel, plan)
    dyns = tuple(maneuver_dynamics(sc.vessel, c, sc.vessel.W_nu) for c in ctrls)
    errors = predict(plan, sc.vessel, dt=0.5, controllers=ctrls)
    for sd in (0.04, 1e4):
        p = predict_convergence(plan, ctrls, dyns, errors,
                                _problem(sc.vessel, {"b3": sd, "a33": 25 * sd}))
        assert np.all(np.isfinite(p.std)) and np.all(p.std > 0)
        assert np.all(p.std <= p.prior_std * (1 + 1e-12))
        if sd == 0.04:
            assert p.names == ("a33", "b3") and p.std[-1, 1] > 0.95 * sd


def test_inverse_wishart_is_undefined_until_N_exceeds_m_plus_1(fig48):
    sc, plan, ctrls, dyns, errors = fig48
    p = predict_convergence(plan, ctrls, dyns, errors,
                            _problem(sc.vessel, {"a11": 0.1, "a33": 1.0, "b3": 0.04}))
    np.testing.assert_array_equal(np.isnan(p.std_iw[:, 0]), p.n <= 2)
    np.testing.assert_array_equal(np.isnan(p.std_iw[:, 2]), p.n <= 3)
    assert np.all(p.std_iw[p.n > 3] > p.std[p.n > 3])


def test_a_plan_predicted_maneuver_by_maneuver_equals_the_whole_plan(fig48):
    """Each leg from the previous leg's state only (pickled between legs, as a planner's
    node would keep it) and its own error prediction: the plan's numbers to 1e-12."""
    sc, plan, ctrls, dyns, _ = fig48
    problem = _problem(sc.vessel, {"a11": 0.1, "a33": 1.0, "b3": 0.04})
    state, mean, cov, prev_nu = start(problem), np.zeros(6), np.zeros((6, 6)), plan.start_nu
    f_global = np.zeros(2)
    for m, ctrl, dyn in zip(plan.maneuvers, ctrls, dyns, strict=True):
        taus = np.arange(0.0, m.duration - 1e-9, 0.5)
        leg = predict_leg(m, dyn, prev_nu, mean, cov, taus, f_global=f_global)
        conv = advance_leg(pickle.loads(pickle.dumps(state)), problem, m, ctrl, dyn, leg.tau,
                           leg.mean, leg.cov)
        state, mean, cov, prev_nu = conv.end, leg.end_mean, leg.end_cov, m.nu_r
    errors = predict(plan, sc.vessel, dt=0.5, controllers=ctrls)
    whole = predict_convergence(plan, ctrls, dyns, errors, problem)
    np.testing.assert_allclose(parameter_covariance(state, problem).std, whole.std[-1],
                               rtol=1e-12, atol=0)


@pytest.mark.parametrize("learn, message", [
    ("x1=0.1", "is not NAME=STD"),
    ("a11=0", "must be > 0"),
    ("a11=-0.1", "must be > 0"),
    ("a11=nan", "must be > 0"),
    ("a11=0.1,a11=0.2", "twice"),
    ("a11=abc", "is not a number"),
])
def test_bad_learn_input_is_one_clear_line(capsys, learn, message):
    for command in ("predict", "mc"):
        assert main([command, FIG48, "--plan", PLAN, "--learn", learn]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "--learn" in err and message in err


def test_predict_and_mc_with_learn_write_the_convergence(tmp_path, capsys):
    """`usv predict --learn`: a row per maneuver, per-sample JSON (null where inverse-Wishart
    is undefined), a PNG; `usv mc --learn` adds the learner's measured sd per sample."""
    out, png = tmp_path / "p.json", tmp_path / "p.png"
    assert main(["predict", FIG48, "--plan", PLAN, "--learn", "a11=0.1,a33=1,b3=0.04",
                 "--json", str(out), "--png", str(png)]) == 0
    text = capsys.readouterr().out
    assert "a11 sd" in text and len([ln for ln in text.splitlines() if ln[:5].strip().isdigit()
                                      ]) == 7
    conv = json.loads(out.read_text())["convergence"]
    assert conv["parameters"] == ["a11", "a33", "b3"] and conv["n"][-1] == len(conv["t"])
    assert conv["std_inverse_wishart"][0] == [None, None, None]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out = tmp_path / "mc.json"
    assert main(["mc", FIG48, "--plan", PLAN, "--learn", "a11=0.1,b3=0.04", "--runs", "8",
                 "--convergence", "--json", str(out)]) == 0
    measured = json.loads(out.read_text())["measured"]
    assert len(measured["std"]) == len(conv["t"]) and max(measured["runs"]) == 8
