"""Algorithm 6 (particle absorption), the gate update, the optimal gate spacing and the
compiled leg of Algorithm 7."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.stats import multivariate_normal, norm
from shapely.geometry import Polygon
from trim_dynamics import TRIMS, trim_dynamics

from algorithms.collision import (
    CollisionError,
    absorption_rate,
    leg_with_gates,
    optimal_sample_time,
    survival_probability,
    truncated_moments,
)
from algorithms.error_stats import (
    ALONG,
    CROSS,
    HEADING,
    predict_leg,
)
from algorithms.gate_kernel import NO_MEMORY, gate_update, gated_leg, hull_gates, leg_samples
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
    new_mean, new_cov = mean.copy(), cov.copy()
    p = gate_update(new_mean, new_cov, h, limit)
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
    m, S = np.zeros(6), np.zeros((6, 6))
    assert gate_update(m, S, h, 0.2) == 1.0 and not m.any() and not S.any()
    assert gate_update(m, S, h, -0.1) == 0.0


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


def test_samples_run_from_the_leg_start_and_fall_in_plan_time_windows():
    taus, window = leg_samples(0.0, 5.0, 2.0, 0.5)
    assert taus == pytest.approx(np.arange(0.0, 5.0, 0.5))
    assert window.tolist() == [0, 0, 0, 0, 1, 1, 1, 1, 2, 2]
    taus, window = leg_samples(5.0, 5.0, 2.0, 0.5)
    assert window.tolist() == [2, 2, 3, 3, 3, 3, 4, 4, 4, 4]
    assert leg_samples(5.0, 0.7, 2.0, 0.5)[0] == pytest.approx([0.0, 0.5])


def _frozen_leg(obstacles: ObstacleMap, dt_obs: float, cov: np.ndarray):
    """gated_leg along +X at 0.15 m/s for 20 s with propagators that hold the error
    distribution fixed: what changes it is a gate. Returns (status, log_clear, sample
    times, sample covariances)."""
    nu = np.array([0.15, 0.0, 0.0])
    taus = np.arange(0.0, 20.0, 0.5)
    out_mean, out_cov = np.empty((len(taus), 6)), np.empty((len(taus), 6, 6))
    eye, zero = np.eye(6), np.zeros((6, 6))
    e = obstacles.edges
    status, log_clear, _, _, _ = gated_leg(
        np.zeros(6), cov, nu, nu, np.zeros(3), 20.0, 0.0, dt_obs, 0.5, -1, np.zeros(2), zero,
        np.zeros(6), zero, np.eye(13), eye, zero, eye, zero, eye, zero, 0.625, 0.125, e.edges,
        e.starts, -np.inf, out_mean, out_cov, NO_MEMORY, True)
    return status, log_clear, taus, out_cov


def test_each_window_gates_once_just_past_its_peak_risk():
    # Driving along +X at 0.15 m/s past a post 0.2 m off the hull's port side at X = 1.5 m,
    # with a fixed error distribution: the risk peaks abreast of the post (bow passing it
    # from tau = 5.8 s, stern by 14.2 s), so the single window's one gate falls in between.
    post = ObstacleMap((Polygon([(1.45, 0.325), (1.55, 0.325), (1.55, 0.4), (1.45, 0.4)]),))
    cov = np.diag([1e-4, 1e-4, 1e-4, 1e-3, 4e-3, 0.01])
    status, log_clear, taus, out_cov = _frozen_leg(post, 30.0, cov)
    changed = [taus[j - 1] for j in range(1, len(taus))
               if not np.array_equal(out_cov[j], out_cov[j - 1])]
    assert status == 0 and len(changed) == 1 and 5.8 < changed[0] < 14.2
    assert 0.0 < -log_clear < 0.1
    # Two windows, two gates; nothing near, nothing cut.
    far = ObstacleMap((Polygon([(0, 5), (1, 5), (1, 6)]),))
    status, log_clear, _, out_cov = _frozen_leg(far, 10.0, cov)
    assert status == 0 and log_clear == 0.0 and np.all(out_cov == cov)


def test_a_wall_alongside_is_gated_at_both_ends_of_the_hull():
    # Hull at the origin heading +X, a wall 0.2 m off its port side: a heading error
    # swings the bow toward it one way and the stern the other, so both are constraints.
    e = ObstacleMap((Polygon([(-3, 0.325), (3, 0.325), (3, 0.6), (-3, 0.6)]),)).edges
    cov = np.diag([1e-4, 1e-4, 1e-4, 1e-3, 4e-3, 0.02])
    h, limit = np.empty((5, 6)), np.empty(5)
    n = hull_gates(np.zeros(3), np.zeros(6), cov, 0.625, 0.125, e.edges, e.starts, h, limit,
                   False)
    assert n == 2
    assert h[:n, CROSS] == pytest.approx([1.0, 1.0])
    assert sorted(h[:n, HEADING]) == pytest.approx([-0.625, 0.625])
    assert limit[:n] == pytest.approx([0.2, 0.2])
    # Far beyond reach of the error, nothing is gated.
    assert hull_gates(np.zeros(3), np.zeros(6), cov * 1e-4, 0.625, 0.125, e.edges, e.starts,
                      h, limit, True) == 0


@pytest.mark.parametrize("letter", ["a", "b", "d", "h"])
def test_the_compiled_leg_without_obstacles_is_the_mean_path_prediction(letter):
    # A 5 s trim (whole steps only) from a transition with a large mean error: every
    # sample and the end after the termination criterion equal predict_leg's.
    trim, dyn = trim_dynamics(letter)
    m = Maneuver(letter, trim.nu, trim.tau, 5.0, np.array([1.0, -2.0, 0.4]))
    rng = np.random.default_rng(5)
    L = rng.normal(size=(6, 6)) * 0.02
    mean, cov, prev = rng.normal(size=6) * 0.01, L @ L.T, TRIMS["e"].nu
    f = np.array([0.0, -0.002])
    leg, log_clear, _ = leg_with_gates(m, dyn, prev, mean, cov, start_time=3.0, dt_obs=2.0,
                                       obstacles=ObstacleMap(()), footprint=Footprint(),
                                       f_global=f)
    ref = predict_leg(m, dyn, prev, mean, cov, np.arange(0.0, 5.0, 0.5), f_global=f,
                      max_step=0.5, linearize="mean-path")
    assert log_clear == 0.0
    for a, b in ((leg.mean, ref.mean), (leg.cov, ref.cov), (leg.end_mean, ref.end_mean),
                 (leg.end_cov, ref.end_cov)):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-14)


def test_a_leg_stops_once_its_survival_falls_below_the_floor():
    trim, dyn = trim_dynamics("b")
    m = Maneuver("b", trim.nu, trim.tau, 5.0, np.zeros(3))
    wall = ObstacleMap((Polygon([(0, 0.2), (3, 0.2), (3, 0.6), (0, 0.6)]),))
    cov = np.diag([1e-4, 1e-4, 1e-4, 1e-3, 4e-3, 0.01])
    kw = dict(start_time=0.0, dt_obs=2.0, obstacles=wall, footprint=Footprint(),
              f_global=np.zeros(2))
    _, log_clear, _ = leg_with_gates(m, dyn, trim.nu, np.zeros(6), cov, **kw)
    assert log_clear < -0.1
    assert leg_with_gates(m, dyn, trim.nu, np.zeros(6), cov, stop_below=-0.1, **kw) is None
