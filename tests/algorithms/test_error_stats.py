"""Predicted error statistics (thesis 3.6, Algorithm 5) against direct integration."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from algorithms.control import ControlError, design_controller
from algorithms.error_stats import (
    ALONG,
    CROSS,
    HEADING,
    _gaussian_correction,
    covariance_at,
    covariance_propagator,
    maneuver_dynamics,
    plan_controllers,
    predict,
    termination_map,
)
from algorithms.maneuvers import build_plan, trim_library
from algorithms.model import PARAM_INDEX, load_vessel
from algorithms.plan_io import parse_plan

MODEL = load_vessel()
TRIMS = trim_library(MODEL, 0.15, math.radians(9.0))


def _lyapunov_ode(A0, W, Sigma0, t):
    """Numerical integration of (3.62)."""
    n = A0.shape[0]
    sol = solve_ivp(lambda _t, s: (A0 @ s.reshape(n, n) + s.reshape(n, n) @ A0.T + W).ravel(),
                    (0, t), Sigma0.ravel(), rtol=1e-10, atol=1e-14)
    return sol.y[:, -1].reshape(n, n)


@pytest.mark.parametrize(("letter", "feedback"), [("a", True), ("b", True), ("d", False),
                                                  ("h", False)])
@pytest.mark.parametrize("t", [0.3, 4.0, 25.0])
def test_covariance_matches_numerical_integration_of_3_62(letter, feedback, t):
    ctrl = design_controller(MODEL, TRIMS[letter].nu, feedback)
    dyn = maneuver_dynamics(MODEL, ctrl, MODEL.W_nu)
    rng = np.random.default_rng(1)
    L = rng.normal(size=(6, 6)) * 0.01
    Sigma0 = L @ L.T
    got = covariance_at(dyn.A0, dyn.W, Sigma0, t)
    want = _lyapunov_ode(dyn.A0, dyn.W, Sigma0, t)
    assert got == pytest.approx(want, rel=1e-6, abs=1e-12)


def test_long_stable_steps_use_the_steady_state_exactly():
    ctrl = design_controller(MODEL, TRIMS["b"].nu, True)
    dyn = maneuver_dynamics(MODEL, ctrl, MODEL.W_nu)
    Phi, Qd = covariance_propagator(dyn.A0, dyn.W, 2000.0)  # e^{-A0^T t} overflows cond()
    from scipy.linalg import solve_continuous_lyapunov

    assert Qd == pytest.approx(solve_continuous_lyapunov(dyn.A0, -dyn.W), rel=1e-9)
    assert np.abs(Phi).max() < 1e-20


def _linear_reference(plan, model, t_end_samples):
    """Mean of (3.73) by direct integration, maneuver by maneuver, with the thesis's
    termination zeroing and the transition jump (3.75): the truth for linearize='reference'."""
    f_global = np.array([model.param("fU"), model.param("fV")])
    ctrls = plan_controllers(model, plan)
    mean = np.zeros(6)
    mean[:3] = plan.start_nu - plan.maneuvers[0].nu_r
    out = []
    for k, (m, ctrl) in enumerate(zip(plan.maneuvers, ctrls, strict=True)):
        dyn = maneuver_dynamics(model, ctrl, model.W_nu)

        def rhs(t, e, m=m, dyn=dyn):
            psi = m.start[2] + m.nu_r[2] * t
            c, s = math.cos(psi), math.sin(psi)
            force = np.zeros(6)
            force[:2] = [c * f_global[0] + s * f_global[1], -s * f_global[0] + c * f_global[1]]
            return dyn.A0 @ e + dyn.d + force

        sol = solve_ivp(rhs, (0, m.duration), mean, rtol=1e-10, atol=1e-13, dense_output=True)
        for tau in t_end_samples[k]:
            out.append(sol.sol(tau))
        T_end = termination_map(m.letter, m.nu_r)
        mean = sol.y[:, -1] if T_end is None else T_end @ sol.y[:, -1]
        if k + 1 < len(plan.maneuvers):
            mean[:3] -= plan.maneuvers[k + 1].nu_r - m.nu_r
    return np.array(out)


@pytest.mark.parametrize("plan_text", ["eccbaw", "ehhdfe", "bw(3,2)w(6,0)"])
def test_reference_mean_is_the_exact_solution_of_3_73_with_a_mean_force(plan_text):
    beta = MODEL.beta.copy()
    beta[PARAM_INDEX["fU"]], beta[PARAM_INDEX["fV"]] = 0.0004, -0.0007
    model = MODEL.with_beta(beta)
    start, items = parse_plan(plan_text)
    plan = build_plan(items, np.array([0.0, 0.0, 0.4]), TRIMS, trim_duration=5.0,
                      goal=(4.5, -1.0), start_letter=start)
    pred = predict(plan, model, dt=0.5, linearize="reference")
    samples = [pred.tau[(pred.maneuver == k) & (np.arange(len(pred.t)) < len(pred.t) - 1)]
               for k in range(len(plan.maneuvers))]
    want = _linear_reference(plan, model, samples)
    assert pred.mean[:-1] == pytest.approx(want, abs=1e-9)


def test_termination_zeroes_along_track_and_keeps_covariance_positive():
    start, items = parse_plan("eccbaw")
    plan = build_plan(items, np.zeros(3), TRIMS, trim_duration=5.0, goal=(4.5, -1.0),
                      start_letter=start)
    for mode in ("reference", "mean"):
        pred = predict(plan, MODEL, linearize=mode)
        first_of_each = [np.flatnonzero(pred.maneuver == k)[0] for k in range(1, 5)]
        assert pred.mean[first_of_each, ALONG] == pytest.approx(0.0, abs=1e-12)
        assert np.all(np.linalg.eigvalsh(pred.cov) > -1e-12)


def test_mean_linearisation_agrees_with_reference_when_errors_are_small():
    # Starting underway on the straight trim the reference mean stays at zero; the mean of
    # "mean" moves only by the second-order drift of the heading spread and its correlation
    # with sway (the Monte Carlo shows the same few mm ahead), which shifts each switch a
    # little (the covariance then differs by up to about 3%).
    start, items = parse_plan("bbbb")
    plan = build_plan(items, np.zeros(3), TRIMS, trim_duration=5.0, start_letter=start)
    a = predict(plan, MODEL, linearize="reference")
    b = predict(plan, MODEL, linearize="mean")
    assert a.cov == pytest.approx(b.cov, rel=0.05, abs=1e-9)
    assert np.abs(a.mean).max() < 1e-12
    assert 0.0 < np.abs(b.mean[:, ALONG]).max() < 0.01  # m


def test_second_order_mean_terms_are_the_gaussian_expectation():
    # E[g(e)] - g(E[e]) of the rotation terms, against 400,000 samples of the exact
    # reference-local kinematics and force rotation (see _jacobian).
    rng = np.random.default_rng(3)
    nu_r, f_ref = np.array([0.15, 0.002, 0.157]), np.array([0.004, -0.003])
    mean = np.array([-0.02, 0.01, 0.0, 0.05, -0.03, 0.2])
    L = rng.normal(size=(6, 6)) * 0.08
    cov = L @ L.T + np.diag([1e-4, 1e-4, 1e-4, 1e-3, 1e-3, 0.04])
    e = rng.multivariate_normal(mean, cov, size=400_000)

    def exact(e):
        u, v, psi = nu_r[0] + e[..., 0], nu_r[1] + e[..., 1], e[..., HEADING]
        c, s = np.cos(psi), np.sin(psi)
        return np.stack([c * f_ref[0] + s * f_ref[1], -s * f_ref[0] + c * f_ref[1],
                         c * u - s * v, s * u + c * v], axis=-1)

    got = _gaussian_correction(nu_r, mean, cov, f_ref)[[0, 1, ALONG, CROSS]]
    sample = exact(e)
    want = sample.mean(axis=0) - exact(mean)
    se = sample.std(axis=0) / math.sqrt(len(e))
    assert np.all(np.abs(got - want) < 4 * se)
    assert np.abs(got[2:]).min() > 10 * se[2:].max()  # the terms are not negligible here


def test_a_vessel_that_cannot_be_stabilised_is_refused():
    beta = MODEL.beta.copy()
    for name, value in (("a22", 0.05), ("a23", 0.0), ("a32", 0.0), ("b2", 0.0)):
        beta[PARAM_INDEX[name]] = value  # unstable sway that no input reaches
    start, items = parse_plan("ebb")
    plan = build_plan(items, np.zeros(3), TRIMS, trim_duration=5.0, start_letter=start)
    with pytest.raises(ControlError, match="LQR design failed") as info:
        predict(plan, MODEL.with_beta(beta))
    assert "\n" not in str(info.value)
