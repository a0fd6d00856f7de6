"""Algorithm 6 (particle absorption), the gate update and the optimal gate spacing."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.stats import multivariate_normal, norm
from shapely.geometry import Polygon

from algorithms.collision import (
    CollisionError,
    ObstacleGates,
    absorption_rate,
    gate_update,
    gate_windows,
    hull_constraints,
    optimal_sample_time,
    survival_probability,
    truncated_moments,
    window_samples,
)
from algorithms.error_stats import ALONG, CROSS
from algorithms.maneuvers import Maneuver
from algorithms.obstacles import Footprint, ObstacleMap
from sim.system2 import A2, C2, W2  # System 2 of 3.7.1: x = [v, r, y, psi]


@pytest.mark.parametrize(("mean", "V", "d"), [(0.0, 1.0, 0.5), (0.3, 0.04, 0.2),
                                             (-1.0, 2.0, 3.0)])
def test_truncated_moments_against_numerical_integration(mean, V, d):
    pdf = norm(mean, np.sqrt(V)).pdf
    mass = quad(pdf, -np.inf, d)[0]
    m1 = quad(lambda y: y * pdf(y), -np.inf, d)[0] / mass
    m2 = quad(lambda y: (y - m1) ** 2 * pdf(y), -np.inf, d)[0] / mass
    p, y_d, V_d = truncated_moments(np.array(mean), np.array(V), np.array(d))
    assert (p, y_d, V_d) == pytest.approx((mass, m1, m2), rel=1e-7)


def test_gate_update_matches_the_moments_of_the_truncated_joint_normal():
    rng = np.random.default_rng(3)
    L = rng.normal(size=(6, 6)) * 0.1
    cov = L @ L.T + 0.01 * np.eye(6)
    mean = rng.normal(size=6) * 0.05
    u = np.array([0.6, 0.8])
    h = np.zeros(6)
    h[ALONG], h[CROSS], h[5] = u[0], u[1], 0.3
    limit = h @ mean + 0.1
    p, new_mean, new_cov = gate_update(mean, cov, h, limit)
    # Numerical integration: importance-free exact sampling of the joint normal, cut at
    # the gate. 400k samples give moments to about 0.2% of their spread.
    x = multivariate_normal(mean, cov).rvs(400_000, random_state=rng)
    keep = x @ h < limit
    assert p == pytest.approx(keep.mean(), abs=3e-3)
    sd = np.sqrt(np.diag(cov))
    assert np.abs(new_mean - x[keep].mean(axis=0)) / sd == pytest.approx(0, abs=6e-3)
    emp = np.cov(x[keep].T)
    assert np.abs(new_cov - emp) / np.outer(sd, sd) == pytest.approx(0, abs=1e-2)


def test_a_deterministic_error_passes_a_gate_unchanged():
    h = np.zeros(6)
    h[CROSS] = 1.0
    p, m, S = gate_update(np.zeros(6), np.zeros((6, 6)), h, 0.2)
    assert p == 1.0 and not m.any() and not S.any()
    assert gate_update(np.zeros(6), np.zeros((6, 6)), h, -0.1)[0] == 0.0


def test_absorption_rate_vanishes_without_a_constraint_and_for_a_fast_receding_wall():
    assert absorption_rate(0.01, 0.01, np.inf, 0.0) == 0.0
    assert absorption_rate(0.01, 0.01, 0.1, 5.0) < 1e-6 * absorption_rate(0.01, 0.01, 0.1, 0.0)


def test_the_wall_absorbs_n0_at_once_then_decays():
    t = np.arange(0.0, 12.0, 0.01)
    d = np.where(t >= 5.0, 0.1, np.inf)
    pa = survival_probability(A2, W2, C2, t, d, np.zeros_like(t))
    assert pa[t < 5.0] == pytest.approx(1.0)
    assert pa[500] == pytest.approx(0.828, abs=1e-3)  # Figure 3-13: Pa(t0) = n0 = 0.828
    assert np.all(np.diff(pa) <= 1e-15)


def test_a_first_order_output_is_refused():
    with pytest.raises(CollisionError, match="directly"):
        survival_probability(np.array([[-1.0]]), np.array([[0.015]]), np.array([1.0]),
                             np.linspace(0, 1, 5), np.full(5, 0.1), np.zeros(5))


def test_optimal_gate_spacing_reproduces_the_wall_rate():
    dt = optimal_sample_time(A2, W2, index=2)
    assert 1.0 < dt < 4.0  # the thesis found 1.87 s for its (unstated) path-following case


def test_the_plan_time_grid_cuts_each_leg_into_gate_windows():
    assert gate_windows(0.0, 5.0, 2.0) == pytest.approx([0.0, 2.0, 4.0, 5.0])
    assert gate_windows(5.0, 5.0, 2.0) == pytest.approx([0.0, 1.0, 3.0, 5.0])
    assert gate_windows(5.0, 0.5, 2.0) == pytest.approx([0.0, 0.5])


def test_each_window_gates_once_just_past_its_peak_risk():
    # Driving along +X at 0.15 m/s past a post 0.2 m off the hull's port side at X = 1.5 m,
    # with a fixed error distribution: the risk peaks abreast of the post (bow passing it
    # from tau = 5.8 s, stern by 14.2 s), so the single window's one gate falls in between.
    post = ObstacleMap((Polygon([(1.45, 0.325), (1.55, 0.325), (1.55, 0.4), (1.45, 0.4)]),))
    leg = Maneuver("b", np.array([0.15, 0.0, 0.0]), np.zeros(3), 20.0, np.zeros(3))
    taus, window = window_samples(gate_windows(0.0, 20.0, 30.0), 0.5)
    gates = ObstacleGates(leg, post, Footprint(), taus, window)
    cov = np.diag([1e-4, 1e-4, 1e-4, 1e-3, 4e-3, 0.01])
    changed = [tau for tau in taus if not np.array_equal(gates(tau, np.zeros(6), cov)[1], cov)]
    assert len(changed) == 1 and 5.8 < changed[0] < 14.2
    assert 0.0 < -gates.log_clear < 0.1
    # Two windows, two gates; nothing near, nothing cut.
    taus, window = window_samples(gate_windows(0.0, 20.0, 10.0), 0.5)
    assert set(window) == {0, 1} and taus[window == 1][0] == pytest.approx(10.0)
    far = ObstacleGates(leg, ObstacleMap((Polygon([(0, 5), (1, 5), (1, 6)]),)), Footprint(),
                        taus, window)
    assert all(far(tau, np.zeros(6), cov)[1] is cov for tau in taus) and far.log_clear == 0.0


def test_a_wall_alongside_is_gated_at_both_ends_of_the_hull():
    # Hull at the origin heading +X, a wall 0.2 m off its port side: a heading error
    # swings the bow toward it one way and the stern the other, so both are constraints.
    wall = ObstacleMap((Polygon([(-3, 0.325), (3, 0.325), (3, 0.6), (-3, 0.6)]),))
    cov = np.diag([1e-4, 1e-4, 1e-4, 1e-3, 4e-3, 0.02])
    h, limit = hull_constraints(np.zeros(3), np.zeros(6), cov, wall, Footprint())
    assert len(h) == 2
    assert h[:, CROSS] == pytest.approx([1.0, 1.0])
    assert sorted(h[:, 5]) == pytest.approx([-0.625, 0.625])
    assert limit == pytest.approx([0.2, 0.2])
    # Far beyond reach of the error, nothing is gated.
    h, _ = hull_constraints(np.zeros(3), np.zeros(6), cov * 1e-4, wall, Footprint())
    assert len(h) == 0
