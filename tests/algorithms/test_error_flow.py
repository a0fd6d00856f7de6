"""The compiled error flows (algorithms/error_flow.py) against the exact exponentials."""

from __future__ import annotations

import numpy as np
from trim_dynamics import TRIMS, trim_dynamics

from algorithms.error_flow import flow_cov, flow_mean, switch
from algorithms.error_stats import ALONG, CROSS, covariance_propagator


def test_runge_kutta_flows_match_the_exact_exponentials():
    # The leg's last partial step and the switch shift have no cached exponential.
    _, dyn = trim_dynamics("b")
    rng = np.random.default_rng(2)
    L = rng.normal(size=(6, 6)) * 0.05
    S0 = L @ L.T
    for h in (0.37, -1.3, 4.2):
        Phi, Qd = covariance_propagator(dyn.A0, dyn.W, abs(h))
        exact = Phi @ S0 @ Phi.T + Qd if h > 0 else np.linalg.solve(Phi, S0) @ np.linalg.inv(
            Phi).T
        got = flow_cov(S0, dyn.A0, dyn.W, h, h > 0)
        assert np.abs(got - exact).max() < 3e-5 * np.abs(exact).max()
    # the linear mean with a rotating force against the augmented exponential of (3.74)
    _, dyn = trim_dynamics("a")
    e0, f = rng.normal(size=6) * 0.01, np.array([0.001, -0.002])
    g = np.array([f[0], f[1], 0, 0, 0, 0])  # psi_r(0) = 0
    exact = (dyn.mean_propagator(2.3) @ np.concatenate([e0, [1.0], g]))[:6]
    got = flow_mean(e0, 0.0, 2.3, TRIMS["a"].nu, 0.0, dyn.A0, dyn.d, f, False)
    assert np.abs(got - exact).max() < 3e-5 * np.abs(exact).max()


def test_a_run_behind_on_a_straight_switches_late_on_the_end_line():
    # Trim b, 5 s, 5 cm behind at the planned end and at the reference speed: the criterion
    # fires about 0.05 / 0.15 s later, with the along-track error zeroed there and the
    # cross-track error carried through.
    trim, dyn = trim_dynamics("b")
    mean = np.zeros(6)
    mean[ALONG], mean[CROSS] = -0.05, 0.02
    cov = np.diag([1e-5, 1e-5, 1e-5, 1e-4, 1e-4, 1e-4])
    out, out_cov = switch(mean, cov, trim.nu, np.zeros(3), 5.0, True, dyn.A0, dyn.d, dyn.W,
                          np.zeros(2))
    assert out[ALONG] == 0.0 and abs(out[CROSS] - 0.02) < 2e-3
    assert np.all(np.isfinite(out_cov)) and out_cov[ALONG, ALONG] < 1e-12
    # ahead instead: the criterion fired earlier, and the error is carried back to it
    mean[ALONG] = 0.05
    back, _ = switch(mean, cov, trim.nu, np.zeros(3), 5.0, True, dyn.A0, dyn.d, dyn.W,
                     np.zeros(2))
    assert back[ALONG] == 0.0 and abs(back[CROSS] - 0.02) < 2e-3
